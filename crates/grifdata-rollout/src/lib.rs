//! `grifdata rollout`: closed-loop evaluation in the synthetic world.
//!
//! Each episode resets the simulator to a fresh task from the world's own task sampler
//! (`grifdata_sim::Env::evaluation`, a seed stream disjoint from every generated
//! episode's), shows the agent each tick's camera image through the preprocessing the
//! training frames went through (render at the source camera's size, that camera's JPEG,
//! ingest's decode, resize and JPEG, the trainer's decode), steps its action at the 5 Hz
//! control rate and judges success with the task's own test. An episode succeeds the first
//! tick the test holds; it fails at the horizon.
//!
//! Three kinds of agent go through the same harness: a trained policy, the scripted expert
//! (the harness's check: it must succeed almost always) and a random-action policy (the
//! floor). Rates come with Wilson 95% intervals, overall and per skill and scene.

#![allow(
    clippy::doc_markdown,
    reason = "skill and scene names in prose (put_in, kitchen_03) are not code"
)]

pub mod diagnose;
mod video;

pub use diagnose::{Diagnosis, Failure};
pub use video::VideoError;

/// DejaVu Sans, embedded: the one font of grifdata's pictures (the rollout videos' captions,
/// the sweep's plots), so no system font is needed.
pub static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers [`FONT`] with plotters as "sans-serif" (once per process).
pub fn register_font() {
    static REGISTER: std::sync::Once = std::sync::Once::new();
    REGISTER.call_once(|| {
        let _ =
            plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT);
    });
}

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use grifdata_format::progress::Counter;
use grifdata_format::rng::Rng;
use grifdata_format::{BadOption, Progress};
use grifdata_ingest::frame::{FrameInput, process};
use grifdata_ingest::{Fit, ImageOptions};
use grifdata_sim::skills::Skill;
use grifdata_sim::{Env, TaskFilter};
use grifdata_train::bc::PolicyModel;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Why a rollout could not run.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    /// An option value that cannot work.
    #[error("{0}")]
    Option(#[from] BadOption),
    /// The policy failed.
    #[error(transparent)]
    Train(#[from] grifdata_train::TrainError),
    /// An observation could not be made.
    #[error("observation of episode {episode}: {message}")]
    Observation {
        /// Episode.
        episode: u64,
        /// What failed.
        message: String,
    },
    /// A GIF could not be written.
    #[error(transparent)]
    Video(#[from] VideoError),
    /// A file could not be written.
    #[error("cannot write {}: {message}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

/// Result alias.
pub type Result<T> = std::result::Result<T, RolloutError>;

/// Options of a rollout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutOptions {
    /// Episodes.
    pub episodes: u64,
    /// Seed of the evaluation stream (tasks and worlds).
    pub seed: u64,
    /// Control ticks before an episode fails.
    pub horizon: u64,
    /// The world.
    #[serde(default)]
    pub suite: grifdata_sim::Suite,
    /// Scene numbers within the suite (all when empty).
    pub scenes: Vec<usize>,
    /// Skill names (all when empty).
    pub skills: Vec<String>,
    /// The source camera: width, height and JPEG quality of the frames the dataset was
    /// ingested from (the synthetic world's: `grifdata synth`'s image size).
    pub camera: (usize, usize, u8),
    /// The stored frames: width, height and JPEG quality (`grifdata ingest`'s).
    pub stored: (u32, u32, u8),
    /// Write this many episodes as animated GIFs into `video_dir`.
    pub videos: usize,
    /// Where the GIFs go.
    pub video_dir: Option<PathBuf>,
    /// Also write the first success and the first failure as GIFs into `video_dir`
    /// (`{agent}-success-episode-N.gif`, `{agent}-failure-episode-N.gif`), whichever
    /// episodes they are. Every episode's frames are kept until the end: about 12 kB a
    /// tick an episode at 64x64 (150 MB for 200 episodes of 60 ticks).
    #[serde(default)]
    pub examples: bool,
    /// Drive the world with the scripted expert's actions and measure the policy's
    /// predictions against them (a diagnostic: the policy's error on the evaluation
    /// worlds, seen through the harness, to set beside its training loss).
    #[serde(default)]
    pub open_loop: bool,
    /// Actions of a chunking policy's chunk carried out before it looks again (`None`: the
    /// whole chunk; the default is 1, looking every tick, which measured 21.5% against
    /// 12.0% for the whole chunk of 4 on the blocks suite's GCBC; the open-loop diagnostic
    /// always looks every tick).
    #[serde(default)]
    pub execute: Option<u64>,
}

impl Default for RolloutOptions {
    fn default() -> Self {
        RolloutOptions {
            episodes: 200,
            seed: 0,
            horizon: 60,
            suite: grifdata_sim::Suite::Full,
            scenes: Vec::new(),
            skills: Vec::new(),
            camera: (160, 120, 90),
            stored: (64, 64, 90),
            videos: 0,
            video_dir: None,
            examples: false,
            open_loop: false,
            execute: Some(1),
        }
    }
}

impl RolloutOptions {
    fn filter(&self) -> Result<TaskFilter> {
        Ok(TaskFilter::from_names(
            self.suite,
            &self.scenes,
            &self.skills,
        )?)
    }

    fn check(&self) -> Result<()> {
        if self.episodes == 0 {
            return Err(BadOption::new("episodes", 0, "must be at least 1").into());
        }
        if self.horizon == 0 {
            return Err(BadOption::new("horizon", 0, "must be at least 1").into());
        }
        Ok(())
    }
}

/// Who acts.
pub enum Agent<'a> {
    /// The scripted expert: the task's own plan through the scripted controller.
    Expert,
    /// Uniformly random actions in the range of the expert's.
    Random,
    /// A trained policy: told the task by its instruction, or (GCBC) by the expert's
    /// final image.
    Policy(&'a PolicyModel),
    /// A language-conditioned policy (GRIF) told the task by its goal tower instead:
    /// z = h(s0, g), with g the expert's final image for the same task. Beside the same
    /// policy's z = f(l) it separates "cannot reach the goal" from "cannot ground the
    /// words".
    OracleGoal(&'a PolicyModel),
}

impl Agent<'_> {
    /// Name in reports: `expert`, `random`, or the policy's method.
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Agent::Expert => "expert",
            Agent::Random => "random",
            Agent::Policy(p) => p.method.name(),
            Agent::OracleGoal(p) => match p.method {
                grifdata_train::bc::PolicyMethod::Grif => "grif-oracle-goal",
                grifdata_train::bc::PolicyMethod::Lcbc => "lcbc-oracle-goal",
                grifdata_train::bc::PolicyMethod::Gcbc => "gcbc",
            },
        }
    }

    fn model(&self) -> Option<&PolicyModel> {
        match self {
            Agent::Policy(p) | Agent::OracleGoal(p) => Some(p),
            Agent::Expert | Agent::Random => None,
        }
    }

    /// Told the task by a goal image (GCBC, or the oracle-goal reference).
    fn told_by_goal(&self) -> bool {
        match self {
            Agent::Policy(p) => !p.method.follows_language(),
            Agent::OracleGoal(_) => true,
            Agent::Expert | Agent::Random => false,
        }
    }
}

/// A success rate with its Wilson 95% interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Rate {
    /// Successful episodes.
    pub successes: u64,
    /// Episodes.
    pub episodes: u64,
    /// Successes / episodes.
    pub rate: f64,
    /// Lower end of the 95% interval.
    pub low: f64,
    /// Upper end.
    pub high: f64,
}

impl Rate {
    /// The rate of `successes` in `episodes`, with the Wilson score interval (z = 1.96),
    /// which stays inside [0, 1] and is honest at 0 and at 1.
    #[must_use]
    pub fn new(successes: u64, episodes: u64) -> Self {
        if episodes == 0 {
            return Rate {
                successes,
                episodes,
                rate: 0.0,
                low: 0.0,
                high: 1.0,
            };
        }
        let (k, n, z) = (successes as f64, episodes as f64, 1.96_f64);
        let p = k / n;
        let denom = 1.0 + z * z / n;
        let centre = (p + z * z / (2.0 * n)) / denom;
        let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
        Rate {
            successes,
            episodes,
            rate: p,
            low: (centre - half).max(0.0),
            high: (centre + half).min(1.0),
        }
    }
}

/// One episode's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// Episode number in the evaluation stream.
    pub episode: u64,
    /// Scene id.
    pub scene: String,
    /// Skill name.
    pub skill: String,
    /// The instruction.
    pub instruction: String,
    /// The task's test held before the horizon.
    pub success: bool,
    /// Ticks taken (to success, or the horizon).
    pub ticks: u64,
    /// The proprioceptive state at the end (`x, y, z, roll, pitch, yaw, gripper`): where
    /// the gripper was left.
    #[serde(default)]
    pub final_state: Vec<f64>,
    /// What the episode did to the world, and a failure's class.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diagnosis: Option<Diagnosis>,
}

/// `rollouts.json`: what a rollout measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutReport {
    /// The agent (`expert`, `random`, `grif`, `lcbc`, `gcbc`).
    pub agent: String,
    /// Options.
    pub options: RolloutOptions,
    /// Overall.
    pub overall: Rate,
    /// Per skill.
    pub per_skill: BTreeMap<String, Rate>,
    /// Per scene.
    pub per_scene: BTreeMap<String, Rate>,
    /// Draws the task sampler turned down because the scripted plan did not achieve the
    /// proposed task (the generator turns the same ones down).
    pub unsolvable_draws: u64,
    /// With `open_loop`: the policy's mean squared error per action component against
    /// the expert's actions, in the training data's normalized units (1 is the error of
    /// always predicting the mean).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub open_loop_error: Option<Vec<f64>>,
    /// Failed episodes per class (`diagnose`): wrong object, no contact, wrong direction,
    /// other.
    #[serde(default)]
    pub failures: BTreeMap<Failure, u64>,
    /// Every episode.
    pub episodes: Vec<EpisodeOutcome>,
}

impl RolloutReport {
    /// A plain-text table: overall, then per skill.
    #[must_use]
    pub fn table(&self) -> String {
        let pct = |r: &Rate| {
            format!(
                "{:5.1}%  [{:4.1}, {:5.1}]  {:>3}/{}",
                100.0 * r.rate,
                100.0 * r.low,
                100.0 * r.high,
                r.successes,
                r.episodes
            )
        };
        let mut out = format!("{:<16} {}\n", self.agent, pct(&self.overall));
        for (skill, r) in &self.per_skill {
            let _ = writeln!(out, "  {skill:<14} {}", pct(r));
        }
        if self.failures.values().any(|n| *n > 0) {
            let _ = writeln!(out, "  failures: {}", diagnose::summary(&self.failures));
        }
        out
    }
}

/// The harness's view of the world: an observation made exactly as the training frames
/// were, from the camera's render to the trainer's decoded 64x64 frame.
struct Camera {
    width: usize,
    height: usize,
    quality: u8,
    stored: ImageOptions,
}

impl Camera {
    fn new(o: &RolloutOptions) -> Self {
        Camera {
            width: o.camera.0,
            height: o.camera.1,
            quality: o.camera.2,
            stored: ImageOptions {
                width: o.stored.0,
                height: o.stored.1,
                fit: Fit::Squash,
                codec: grifdata_format::ImageCodec::Jpeg {
                    quality: o.stored.2,
                },
                ..ImageOptions::default()
            },
        }
    }

    /// RGB8 of the stored frame size.
    // A String: it only becomes `RolloutError::Observation`'s message, whichever of the three
    // crates (sim, ingest, format) failed.
    fn frame(&self, rgb: &[u8]) -> std::result::Result<Vec<u8>, String> {
        let jpeg = grifdata_sim::encode(rgb, self.width, self.height, self.quality)
            .map_err(|e| e.to_string())?;
        let stored =
            process(&FrameInput::Encoded(jpeg), &self.stored).map_err(|e| e.to_string())?;
        let decoded = grifdata_format::decode_rgb(&stored.bytes).map_err(|e| e.to_string())?;
        Ok(decoded.into_raw())
    }
}

/// The state of one episode in flight.
struct Episode {
    env: Env,
    /// Draws turned down before this episode's task.
    unsolved: u32,
    number: u64,
    /// Expert actions to play back.
    script: Vec<[f64; 7]>,
    rng: Rng,
    gripper: f64,
    /// Task embedding for a policy.
    z: Vec<f32>,
    /// A policy's actions still to carry out (the rest of its last chunk).
    pending: std::collections::VecDeque<[f64; 7]>,
    done: Option<(bool, u64)>,
    frames: Vec<Vec<u8>>,
    watch: diagnose::Watch,
    /// The first observation (a policy that takes it sees it beside the current one).
    start: Vec<u8>,
}

/// Writes the filmed episodes' GIFs: the first `o.videos` episodes as
/// `{agent}-episode-N.gif`, and with `o.examples` the first success and the first failure
/// as `{agent}-success-episode-N.gif` and `{agent}-failure-episode-N.gif`.
fn write_videos(
    agent: &Agent,
    o: &RolloutOptions,
    episodes: &mut [Episode],
    dir: &Path,
    observe: impl Fn(u64, &[u8]) -> Result<Vec<u8>>,
) -> Result<()> {
    let (sw, sh) = (o.stored.0 as usize, o.stored.1 as usize);
    let outcome = |e: &Episode| e.done.is_some_and(|(success, _)| success);
    let mut names: Vec<(usize, String)> = Vec::new();
    for (i, e) in episodes.iter().enumerate() {
        if (e.number as usize) < o.videos {
            names.push((i, format!("{}-episode-{:03}.gif", agent.name(), e.number)));
        }
    }
    if o.examples {
        for wanted in [true, false] {
            if let Some((i, e)) = episodes
                .iter()
                .enumerate()
                .find(|(_, e)| outcome(e) == wanted)
            {
                let kind = if wanted { "success" } else { "failure" };
                names.push((
                    i,
                    format!("{}-{kind}-episode-{:03}.gif", agent.name(), e.number),
                ));
            }
        }
    }
    let mut ended: Vec<usize> = names.iter().map(|(i, _)| *i).collect();
    ended.sort_unstable();
    ended.dedup();
    for i in ended {
        // The last observation, after the final step.
        let last = observe(episodes[i].number, &episodes[i].env.observe())?;
        episodes[i].frames.push(last);
    }
    for (i, name) in names {
        let e = &episodes[i];
        let caption = format!(
            "{}: {}",
            agent.name(),
            e.env.instruction().unwrap_or("(no instruction)")
        );
        video::write_gif(&dir.join(name), &e.frames, sw, sh, outcome(e), &caption)?;
    }
    Ok(())
}

/// The random policy's action: translations and rotations uniform in the expert's range,
/// the gripper toggled now and then.
fn random_action(rng: &mut Rng, gripper: &mut f64) -> [f64; 7] {
    let t = 0.035;
    if rng.chance(0.1) {
        *gripper = 1.0 - *gripper;
    }
    [
        rng.range(-t, t),
        rng.range(-t, t),
        rng.range(-t, t),
        rng.range(-0.1, 0.1),
        0.0,
        rng.range(-0.3, 0.3),
        *gripper,
    ]
}

/// Runs `o.episodes` episodes of `agent`, all in lockstep (one batched policy call per
/// tick), and reports their success.
#[allow(
    clippy::too_many_lines,
    reason = "the episode loop in order: reset, task embeddings, ticks, videos, report"
)]
pub fn rollout(
    agent: &Agent,
    o: &RolloutOptions,
    progress: &dyn Progress,
) -> Result<RolloutReport> {
    o.check()?;
    let filter = o.filter()?;
    let camera = Camera::new(o);
    let (sw, sh) = (o.stored.0 as usize, o.stored.1 as usize);
    let observe = |ep: u64, rgb: &[u8]| {
        camera
            .frame(rgb)
            .map_err(|message| RolloutError::Observation {
                episode: ep,
                message,
            })
    };
    let mut episodes: Vec<Episode> = (0..o.episodes)
        .into_par_iter()
        .map(|k| {
            let (env, unsolved) = Env::evaluation(o.seed, k, &filter, camera.width, camera.height);
            let script = match agent {
                Agent::Expert => env.expert_actions(),
                Agent::Policy(_) | Agent::OracleGoal(_) if o.open_loop => env.expert_actions(),
                _ => Vec::new(),
            };
            let watch = diagnose::Watch::new(&env);
            let start = match agent.model() {
                Some(p) if p.policy.config.with_start => observe(k, &env.observe())?,
                _ => Vec::new(),
            };
            Ok(Episode {
                start,
                watch,
                env,
                unsolved,
                number: k,
                script,
                rng: Rng::new(o.seed, 0x5241_4e44_0000_0000 ^ k),
                gripper: 1.0,
                z: Vec::new(),
                pending: std::collections::VecDeque::new(),
                done: None,
                frames: Vec::new(),
            })
        })
        .collect::<Result<_>>()?;
    if let Some(p) = agent.model() {
        if agent.told_by_goal() {
            // GCBC (and the oracle-goal reference) is told the goal by picture: the
            // expert's final world, seen through the same camera, with the episode's first
            // frame as s0.
            let pairs: Vec<(Vec<u8>, Vec<u8>)> = episodes
                .par_iter()
                .map(|e| {
                    let s0 = observe(e.number, &e.env.observe())?;
                    let g = observe(e.number, &e.env.render_world(&e.env.expert_goal()))?;
                    Ok((s0, g))
                })
                .collect::<Result<_>>()?;
            let refs: Vec<(&[u8], &[u8])> = pairs
                .iter()
                .map(|(a, b)| (a.as_slice(), b.as_slice()))
                .collect();
            let z = p.goal_embeddings(&refs, sw, sh);
            let d = z.len() / episodes.len().max(1);
            for (e, row) in episodes.iter_mut().zip(z.chunks(d)) {
                e.z = row.to_vec();
            }
        } else {
            let texts: Vec<&str> = episodes
                .iter()
                .map(|e| e.env.instruction().unwrap_or(""))
                .collect();
            let z = p.instruction_embeddings(&texts)?;
            let d = z.len() / episodes.len().max(1);
            for (e, row) in episodes.iter_mut().zip(z.chunks(d)) {
                e.z = row.to_vec();
            }
        }
    }
    let keep_frames = o.video_dir.is_some() && (o.videos > 0 || o.examples);
    let filmed = |number: u64| keep_frames && (o.examples || (number as usize) < o.videos);
    let hold = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    let mut open_loop: Vec<(f64, u64)> = Vec::new();
    let counter = Counter::start(progress, "rollout ticks", o.horizon);
    for tick in 0..o.horizon {
        let active: Vec<usize> = (0..episodes.len())
            .filter(|i| episodes[*i].done.is_none())
            .collect();
        if active.is_empty() {
            break;
        }
        let actions: Vec<[f64; 7]> = match agent {
            Agent::Expert => active
                .iter()
                .map(|&i| {
                    let e = &episodes[i];
                    e.script.get(tick as usize).copied().unwrap_or(hold)
                })
                .collect(),
            Agent::Random => active
                .iter()
                .map(|&i| {
                    let e = &mut episodes[i];
                    random_action(&mut e.rng, &mut e.gripper)
                })
                .collect(),
            Agent::Policy(p) | Agent::OracleGoal(p) => {
                let execute = if o.open_loop {
                    1
                } else {
                    o.execute
                        .map_or(p.chunk(), |n| n as usize)
                        .clamp(1, p.chunk())
                };
                // Episodes whose last chunk is carried out look again; the filmed ones are
                // observed every tick.
                let watch: Vec<usize> = active
                    .iter()
                    .copied()
                    .filter(|&i| episodes[i].pending.is_empty() || filmed(episodes[i].number))
                    .collect();
                let mut frames: Vec<Vec<u8>> = watch
                    .par_iter()
                    .map(|&i| observe(episodes[i].number, &episodes[i].env.observe()))
                    .collect::<Result<_>>()?;
                let mut asking = Vec::new();
                let mut asked = Vec::new();
                for (&i, f) in watch.iter().zip(&mut frames) {
                    let wants = episodes[i].pending.is_empty();
                    if filmed(episodes[i].number) {
                        episodes[i]
                            .frames
                            .push(if wants { f.clone() } else { std::mem::take(f) });
                    }
                    if wants {
                        asking.push(i);
                        asked.push(std::mem::take(f));
                    }
                }
                if !asking.is_empty() {
                    let z: Vec<f32> = asking.iter().flat_map(|&i| episodes[i].z.clone()).collect();
                    let refs: Vec<&[u8]> = asked.iter().map(Vec::as_slice).collect();
                    let states: Vec<Vec<f64>> = asking
                        .iter()
                        .map(|&i| episodes[i].env.state().to_vec())
                        .collect();
                    let starts: Vec<&[u8]> = asking
                        .iter()
                        .map(|&i| episodes[i].start.as_slice())
                        .collect();
                    let acts = p.act(&refs, &starts, sw, sh, &z, &states);
                    for (&i, chunk) in asking.iter().zip(&acts) {
                        let steps = chunk.chunks(7).take(execute).map(|a| {
                            let mut out = [0.0; 7];
                            for (o, v) in out.iter_mut().zip(a) {
                                *o = *v;
                            }
                            out[6] = out[6].clamp(0.0, 1.0);
                            out
                        });
                        episodes[i].pending.extend(steps);
                    }
                }
                if o.open_loop {
                    open_loop.resize(7, (0.0, 0));
                    let expert: Vec<[f64; 7]> = active
                        .iter()
                        .map(|&i| {
                            let episode = &mut episodes[i];
                            let predicted = episode.pending.pop_front().unwrap_or(hold);
                            let expert = episode.script.get(tick as usize).copied().unwrap_or(hold);
                            for (d, slot) in open_loop.iter_mut().enumerate() {
                                let std = f64::from(p.action_std.get(d).copied().unwrap_or(1.0));
                                slot.0 += ((predicted[d] - expert[d]) / std).powi(2);
                                slot.1 += 1;
                            }
                            expert
                        })
                        .collect();
                    expert
                } else {
                    active
                        .iter()
                        .map(|&i| episodes[i].pending.pop_front().unwrap_or(hold))
                        .collect()
                }
            }
        };
        if keep_frames && agent.model().is_none() {
            for &i in &active {
                if filmed(episodes[i].number) {
                    let f = observe(episodes[i].number, &episodes[i].env.observe())?;
                    episodes[i].frames.push(f);
                }
            }
        }
        let horizon = o.horizon;
        for (&i, a) in active.iter().zip(&actions) {
            let e = &mut episodes[i];
            e.env.step(a);
            e.watch.after_step(&e.env);
            if e.env.success() {
                e.done = Some((true, tick + 1));
            } else if tick + 1 == horizon {
                e.done = Some((false, horizon));
            }
        }
        counter.add(1);
    }
    if keep_frames && let Some(dir) = &o.video_dir {
        write_videos(agent, o, &mut episodes, dir, observe)?;
    }
    let outcomes: Vec<EpisodeOutcome> = episodes
        .iter()
        .map(|e| {
            let (success, ticks) = e.done.unwrap_or((false, o.horizon));
            EpisodeOutcome {
                episode: e.number,
                scene: e.env.scene_id().to_owned(),
                skill: e.env.skill().map_or("none", Skill::name).to_owned(),
                instruction: e.env.instruction().unwrap_or("").to_owned(),
                success,
                ticks,
                final_state: e.env.state().to_vec(),
                diagnosis: Some(e.watch.finish(&e.env, success)),
            }
        })
        .collect();
    let unsolvable = episodes.iter().map(|e| u64::from(e.unsolved)).sum();
    // Driven by the expert, the successes are the expert's, and the name says so.
    let name = if o.open_loop && agent.model().is_some() {
        format!("{} (expert-driven)", agent.name())
    } else {
        agent.name().to_owned()
    };
    let mut r = report(&name, o, outcomes, unsolvable);
    if o.open_loop && !open_loop.is_empty() {
        r.open_loop_error = Some(
            open_loop
                .iter()
                .map(|(sum, n)| sum / (*n).max(1) as f64)
                .collect(),
        );
    }
    Ok(r)
}

fn report(
    agent: &str,
    o: &RolloutOptions,
    episodes: Vec<EpisodeOutcome>,
    unsolvable_draws: u64,
) -> RolloutReport {
    let tally = |key: &dyn Fn(&EpisodeOutcome) -> String| {
        let mut counts: BTreeMap<String, (u64, u64)> = BTreeMap::new();
        for e in &episodes {
            let c = counts.entry(key(e)).or_default();
            c.0 += u64::from(e.success);
            c.1 += 1;
        }
        counts
            .into_iter()
            .map(|(k, (s, n))| (k, Rate::new(s, n)))
            .collect()
    };
    let successes = episodes.iter().filter(|e| e.success).count() as u64;
    RolloutReport {
        agent: agent.to_owned(),
        options: o.clone(),
        overall: Rate::new(successes, episodes.len() as u64),
        per_skill: tally(&|e| e.skill.clone()),
        per_scene: tally(&|e| e.scene.clone()),
        unsolvable_draws,
        open_loop_error: None,
        failures: diagnose::tally(episodes.iter().filter_map(|e| e.diagnosis.as_ref())),
        episodes,
    }
}

/// Writes `report` as pretty JSON to `path` (temporary file, then rename).
pub fn write_report(path: &Path, report: &RolloutReport) -> Result<()> {
    let bad = |message: String| RolloutError::Write {
        path: path.to_path_buf(),
        message,
    };
    let mut text = serde_json::to_string_pretty(report).map_err(|e| bad(e.to_string()))?;
    text.push('\n');
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(|e| bad(e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| bad(e.to_string()))
}
