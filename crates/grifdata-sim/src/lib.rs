//! The built-in synthetic tabletop world: the embedded default data source of grifdata.
//!
//! [`world`] holds the scenes, the object catalog and a kinematic simulator; [`skills`] the
//! tasks, their language and the three policies; [`render`] a software rasterizer; [`write`]
//! the source formats (ROS 2 MCAP, BridgeData raw with numpy pickles). [`synth`] writes a
//! whole source set; [`Env`] is the steppable environment (reset, step, observe) for closed-
//! loop evaluation. Everything is deterministic from a seed.

#![allow(
    clippy::too_many_lines,
    clippy::too_many_arguments,
    clippy::many_single_char_names,
    clippy::needless_range_loop,
    reason = "geometry and generation code: short names (x, y, z, r, g, b), index loops over coordinates, long straight-line builders"
)]

mod env;
pub mod render;
pub mod skills;
pub mod world;
mod write;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use grifdata_format::progress::Counter;
use grifdata_format::{BadOption, Progress};
use rayon::prelude::*;

pub use env::{EVAL_STREAM, Env, Suite, TaskFilter};
use skills::{Controller, Policy, Skill, Task};
use world::{Held, Rng, World};
pub use write::WriteError;

/// Control period at 5 Hz, ns.
pub const PERIOD_NS: i64 = 200_000_000;
/// Longest episode, in control ticks.
pub const MAX_TICKS: usize = 70;

/// What `grifdata synth` writes.
#[derive(Debug, Clone)]
pub struct SynthOptions {
    /// Output folder (sources, not a dataset).
    pub out: PathBuf,
    /// Episodes in all.
    pub episodes: usize,
    /// Seed.
    pub seed: u64,
    /// Share of labeled episodes (the paper's 7k of 54k by default).
    pub labeled_fraction: f64,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Camera rate of the MCAP logs (a multiple of 5 Hz).
    pub camera_hz: u32,
    /// JPEG quality of the frames.
    pub jpeg_quality: u8,
    /// The scenes and skills episodes are drawn from (all by default).
    pub filter: TaskFilter,
}

impl SynthOptions {
    /// Defaults: 13% labeled, 640x480, 10 Hz camera.
    #[must_use]
    pub fn new(out: &Path, episodes: usize) -> Self {
        Self {
            out: out.to_path_buf(),
            episodes,
            seed: 0,
            labeled_fraction: 7.0 / 54.0,
            width: 640,
            height: 480,
            camera_hz: 10,
            jpeg_quality: 90,
            filter: TaskFilter::default(),
        }
    }
}

/// One generated episode's facts (also written to `synth_manifest.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeFacts {
    /// Episode number.
    pub index: usize,
    /// File or folder written, relative to the output.
    pub path: String,
    /// `mcap` or `bridge_raw`.
    pub format: &'static str,
    /// Scene id.
    pub scene: String,
    /// `scripted`, `teleop` or `play`.
    pub policy: &'static str,
    /// Skill performed (none for play).
    pub skill: Option<&'static str>,
    /// Instruction, if labeled.
    pub instruction: Option<String>,
    /// Control ticks (frames at 5 Hz).
    pub ticks: usize,
    /// Camera frames written.
    pub camera_frames: usize,
}

/// Encodes RGB8 pixels as the JPEG a synthetic camera writes (`jpeg-encoder`, 4:2:0).
///
/// # Errors
/// When the encoder refuses the size.
pub fn encode(rgb: &[u8], width: usize, height: usize, quality: u8) -> Result<Vec<u8>, WriteError> {
    let mut out = Vec::new();
    jpeg_encoder::Encoder::new(&mut out, quality)
        .encode(
            rgb,
            width as u16,
            height as u16,
            jpeg_encoder::ColorType::Rgb,
        )
        .map_err(|cause| WriteError::Encode {
            width,
            height,
            cause,
        })?;
    Ok(out)
}

/// A world between two ticks, for camera frames faster than the control rate: the gripper
/// and what it holds move smoothly, everything else changes at the later tick.
#[must_use]
pub fn interpolate(a: &World, b: &World, t: f64) -> World {
    let mut w = if t < 0.5 { a.clone() } else { b.clone() };
    for i in 0..6 {
        w.eef[i] = a.eef[i] + (b.eef[i] - a.eef[i]) * t;
    }
    w.gripper = a.gripper + (b.gripper - a.gripper) * t;
    if let Held::Object { index, .. } = b.held
        && index < w.objects.len()
    {
        let (pa, pb) = (a.objects[index].pos, b.objects[index].pos);
        w.objects[index].pos = [pa[0] + (pb[0] - pa[0]) * t, pa[1] + (pb[1] - pa[1]) * t];
        w.objects[index].z = a.objects[index].z + (b.objects[index].z - a.objects[index].z) * t;
    }
    w
}

/// A rolled-out episode: the world at every tick and the actions between them.
pub struct Rollout {
    /// Worlds at ticks 0..=n.
    pub worlds: Vec<World>,
    /// Actions, one per transition.
    pub actions: Vec<[f64; 7]>,
    /// The task, for labeled and scripted/teleop episodes.
    pub task: Option<Task>,
}

/// Rolls out one episode with `policy` in `scene`, a skill drawn from `skills`; retries
/// other worlds and skills until a skill succeeds (play always succeeds).
#[must_use]
pub fn rollout(scene_index: usize, policy: Policy, skills: &[Skill], rng: &mut Rng) -> Rollout {
    let scene = world::scene(scene_index);
    for attempt in 0..40 {
        let mut world = World::random(scene_index, rng);
        let start = world.clone();
        let mut controller = Controller::new(policy, rng.fork(attempt));
        let mut worlds = vec![world.clone()];
        let mut actions = Vec::new();
        let mut record = |w: &World, a: &[f64; 7]| -> World {
            let mut next = w.clone();
            next.step(a, &scene);
            worlds.push(next.clone());
            actions.push(*a);
            next
        };
        if policy == Policy::Play {
            let count = 3 + rng.index(4);
            let plan = controller.wander(&world, count);
            controller.run(&mut world, &plan, MAX_TICKS - 2, &mut record);
            return Rollout {
                worlds,
                actions,
                task: None,
            };
        }
        let skill = skills[rng.index(skills.len())];
        let Some(task) = skills::propose(&start, &scene, skill, rng) else {
            continue;
        };
        let plan = task.plan(&world, &scene);
        let plan = controller.humanize(&plan);
        let ticks = controller.run(&mut world, &plan, MAX_TICKS - 2, &mut record);
        if ticks < MAX_TICKS - 2 && task.succeeded(&world) && ticks >= 6 {
            // Settle: two still ticks with the gripper open.
            for _ in 0..2 {
                let hold = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
                world = record(&world, &hold);
            }
            return Rollout {
                worlds,
                actions,
                task: Some(task),
            };
        }
    }
    // Every attempt failed (a scene without feasible tasks): play instead.
    rollout(scene_index, Policy::Play, skills, rng)
}

/// Is episode `i` labeled, for an exact share `fraction` spread evenly over the indices.
#[must_use]
pub fn is_labeled(i: usize, fraction: f64) -> bool {
    ((i + 1) as f64 * fraction).floor() > (i as f64 * fraction).floor()
}

/// Generates episode `index` and writes its source files.
pub fn write_episode(options: &SynthOptions, index: usize) -> Result<EpisodeFacts, WriteError> {
    let mut rng = Rng::new(options.seed, index as u64);
    let labeled = is_labeled(index, options.labeled_fraction);
    // Odd episodes are scripted BridgeData folders, even ones teleop MCAP logs; half of the
    // unlabeled teleop ones are play.
    let bridge = index % 2 == 1;
    let policy = if bridge {
        Policy::Scripted
    } else if !labeled && rng.chance(0.5) {
        Policy::Play
    } else {
        Policy::Teleop
    };
    let scenes = options.filter.scene_list();
    let scene_index = scenes[rng.index(scenes.len())];
    let scene = world::scene(scene_index);
    let roll = rollout(scene_index, policy, options.filter.skill_list(), &mut rng);
    let instruction = if labeled {
        roll.task.as_ref().map(|t| t.instruction.clone())
    } else {
        None
    };
    let skill = roll.task.as_ref().map(|t| t.skill.name());
    let ticks = roll.worlds.len();
    let (w, h) = (options.width, options.height);
    let frame = |world: &World, k: usize| -> Result<Vec<u8>, WriteError> {
        let rgb = render::render(world, &scene, w, h, (index as u64) << 20 | k as u64);
        encode(&rgb, w, h, options.jpeg_quality)
    };
    let states: Vec<[f64; 7]> = roll.worlds.iter().map(World::state).collect();
    let policy_name = match policy {
        Policy::Scripted => "scripted",
        Policy::Teleop => "teleop",
        Policy::Play => "play",
    };
    if bridge {
        let images: Vec<Vec<u8>> = roll
            .worlds
            .iter()
            .enumerate()
            .map(|(k, w)| frame(w, k))
            .collect::<Result<_, _>>()?;
        let minutes = index;
        let date = format!(
            "2025-01-{:02}_{:02}-{:02}-00",
            1 + minutes / 1440 % 28,
            minutes / 60 % 24,
            minutes % 60
        );
        let task_folder = skill.unwrap_or("play");
        let relative = format!(
            "bridge_raw/synth_scripted/{}/{task_folder}/00/{date}/raw/traj_group0/traj0",
            scene.id
        );
        let dir = options.out.join(&relative);
        let dated = dir
            .parent()
            .and_then(Path::parent)
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_default();
        write::write_bridge_trajectory(
            &dir,
            &write::BridgeTrajectory {
                images: &images,
                states: &states,
                actions: &roll.actions,
                instruction: instruction.as_deref(),
            },
            1_735_689_600.0 + index as f64 * 60.0,
        )?;
        let meta = serde_json::json!({"collection": "synth_scripted", "scene": scene.id, "robot": "synthetic 7-dof arm", "camera_names": ["images0"]});
        let path = dated.join("collection_metadata.json");
        std::fs::write(&path, serde_json::to_vec_pretty(&meta).unwrap_or_default())
            .map_err(write::io("write", &path))?;
        let config =
            serde_json::json!({"policy": "ScriptedPolicy", "control_hz": 5, "image_size": [w, h]});
        let path = dated.join("config.json");
        std::fs::write(
            &path,
            serde_json::to_vec_pretty(&config).unwrap_or_default(),
        )
        .map_err(write::io("write", &path))?;
        return Ok(EpisodeFacts {
            index,
            path: relative,
            format: "bridge_raw",
            scene: scene.id,
            policy: policy_name,
            skill,
            instruction,
            ticks,
            camera_frames: images.len(),
        });
    }
    let per_tick = (options.camera_hz / 5).max(1) as usize;
    let camera_period = PERIOD_NS / per_tick as i64;
    let mut camera = Vec::new();
    for k in 0..=(ticks - 1) * per_tick {
        let (tick, sub) = (k / per_tick, k % per_tick);
        let world = if sub == 0 {
            roll.worlds[tick].clone()
        } else {
            interpolate(
                &roll.worlds[tick],
                &roll.worlds[tick + 1],
                sub as f64 / per_tick as f64,
            )
        };
        camera.push((k as i64 * camera_period, frame(&world, k)?));
    }
    let timed = |v: &[[f64; 7]]| -> Vec<(i64, [f64; 7])> {
        v.iter()
            .enumerate()
            .map(|(k, s)| (k as i64 * PERIOD_NS, *s))
            .collect()
    };
    // Joint states at 25 Hz from a smooth stand-in for inverse kinematics.
    let mut joints = Vec::new();
    for k in 0..=(ticks - 1) * 5 {
        let (tick, sub) = (k / 5, k % 5);
        let a = states[tick];
        let b = states[(tick + 1).min(ticks - 1)];
        let t = sub as f64 / 5.0;
        let s: Vec<f64> = (0..7).map(|i| a[i] + (b[i] - a[i]) * t).collect();
        let q = [
            s[0].atan2(s[1]),
            0.8 - s[2] * 2.0,
            s[0] * 0.5,
            -2.0 + s[1],
            s[5] * 0.3,
            1.6 + s[2],
            s[5],
        ];
        joints.push((k as i64 * PERIOD_NS / 5, q));
    }
    let mut metadata = BTreeMap::from([
        ("scene".to_owned(), scene.id.clone()),
        ("source_kind".to_owned(), "teleop".to_owned()),
        ("robot".to_owned(), "synthetic 7-dof arm".to_owned()),
    ]);
    if let Some(text) = &instruction {
        metadata.insert("instruction".to_owned(), text.clone());
    }
    let relative = format!("mcap/{}/episode_{index:05}.mcap", scene.id);
    let path = options.out.join(&relative);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(write::io("create", parent))?;
    }
    write::write_mcap(
        &path,
        &write::McapEpisode {
            t0: 1_735_689_600_000_000_000 + index as i64 * 60_000_000_000,
            camera: &camera,
            states: &timed(&states),
            actions: &timed(&roll.actions),
            joints: &joints,
            instruction: instruction.as_deref(),
            metadata,
            period: PERIOD_NS,
        },
    )?;
    Ok(EpisodeFacts {
        index,
        path: relative,
        format: "mcap",
        scene: scene.id,
        policy: policy_name,
        skill: if instruction.is_some() || policy != Policy::Play {
            skill
        } else {
            None
        },
        instruction,
        ticks,
        camera_frames: camera.len(),
    })
}

/// Why [`synth`] wrote nothing, or stopped.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// An option whose value cannot work.
    #[error("{0}")]
    Option(#[from] BadOption),
    /// A source file could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// Writes every episode (in parallel; each is its own file, so the bytes do not depend on the
/// thread count), then `synth_manifest.json`.
pub fn synth(
    options: &SynthOptions,
    progress: &dyn Progress,
) -> Result<Vec<EpisodeFacts>, SynthError> {
    if options.episodes == 0 {
        return Err(BadOption::new("episodes", 0, "must be at least 1").into());
    }
    if options.width < 32 || options.height < 24 || options.width > 4096 || options.height > 4096 {
        return Err(BadOption::new(
            "image_size",
            format!("{}x{}", options.width, options.height),
            "out of range (32x24 .. 4096x4096)",
        )
        .into());
    }
    if options.camera_hz == 0 || !options.camera_hz.is_multiple_of(5) || options.camera_hz > 60 {
        return Err(BadOption::new(
            "camera_hz",
            options.camera_hz,
            "must be a multiple of the 5 Hz control rate, at most 60",
        )
        .into());
    }
    if !(0.0..=1.0).contains(&options.labeled_fraction) {
        return Err(BadOption::new(
            "labeled_fraction",
            options.labeled_fraction,
            "must be between 0 and 1",
        )
        .into());
    }
    let counter = Counter::start(progress, "synth", options.episodes as u64);
    let facts: Vec<EpisodeFacts> = (0..options.episodes)
        .into_par_iter()
        .map(|i| {
            let f = write_episode(options, i)?;
            counter.add(1);
            Ok(f)
        })
        .collect::<Result<_, WriteError>>()?;
    let manifest = serde_json::json!({
        "generator": format!("grifdata-sim {}", env!("CARGO_PKG_VERSION")),
        "seed": options.seed,
        "image_size": [options.width, options.height],
        "camera_hz": options.camera_hz,
        "episodes": facts,
    });
    let path = options.out.join("synth_manifest.json");
    std::fs::write(
        &path,
        serde_json::to_vec_pretty(&manifest).unwrap_or_default(),
    )
    .map_err(write::io("write", &path))?;
    Ok(facts)
}
