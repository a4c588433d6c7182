//! `grifdata train-policy` and `grifdata rollout`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use grifdata_rollout::{Agent, RolloutOptions, RolloutReport};
use grifdata_train::bc::{PolicyMethod, PolicyModel, PolicyOptions};
use grifdata_train::policy::Readout;

use super::train::set_threads;
use crate::cli::{PolicyMethodArg, ReadoutArg, RolloutArgs, TrainPolicyArgs};
use crate::exit::Outcome;
use crate::{output, progress};

/// `WxH` for `flag`.
pub fn parse_wxh(flag: &str, text: &str) -> anyhow::Result<(u32, u32)> {
    let bad = || format!("{flag} {text:?}: expected WxH, e.g. 160x120");
    let (w, h) = text.split_once(['x', 'X']).with_context(bad)?;
    let w: u32 = w.trim().parse().with_context(bad)?;
    let h: u32 = h.trim().parse().with_context(bad)?;
    if !(8..=4096).contains(&w) || !(8..=4096).contains(&h) {
        anyhow::bail!("{flag} {text:?}: sides must be between 8 and 4096 pixels");
    }
    Ok((w, h))
}

pub fn method(m: PolicyMethodArg) -> PolicyMethod {
    match m {
        PolicyMethodArg::Grif => PolicyMethod::Grif,
        PolicyMethodArg::Lcbc => PolicyMethod::Lcbc,
        PolicyMethodArg::Gcbc => PolicyMethod::Gcbc,
    }
}

pub fn train(args: &TrainPolicyArgs, quiet: bool) -> anyhow::Result<Outcome> {
    set_threads(args.threads);
    let mut o = PolicyOptions::new(method(args.method), args.budget);
    o.seed = args.seed;
    o.steps = args.steps;
    o.batch_size = args.batch_size;
    o.lr = args.lr;
    o.align_run.clone_from(&args.align_run);
    o.freeze_towers = args.freeze_towers;
    o.freeze_policy = args.freeze_policy;
    o.align_weight = args.align_weight;
    o.augment = !args.no_augment;
    o.augment_strength = args.augment_strength;
    o.readout = match args.readout {
        ReadoutArg::Flatten => Readout::Flatten,
        ReadoutArg::Keypoints => Readout::Keypoints,
        ReadoutArg::Attention => Readout::Attention,
    };
    o.channels.clone_from(&args.channels);
    o.film_identity = args.film_identity;
    o.with_start = args.with_start;
    o.coords = args.coords;
    o.init_run.clone_from(&args.init_run);
    o.target = match args.target {
        crate::cli::TargetArg::Delta => grifdata_train::target::ActionTarget::Delta,
        crate::cli::TargetArg::Waypoint => grifdata_train::target::ActionTarget::Waypoint,
    };
    o.chunk = args.chunk.max(1);
    o.ema = args.ema;
    o.checkpoint_every = args.checkpoint_every;
    let out = args.out.clone().unwrap_or_else(|| o.default_run_dir());
    let bar = progress::Bar::new("", quiet);
    let m = grifdata_train::bc::train_policy(&args.dataset, &out, &o, args.resume, &bar)
        .map_err(super::train::run_fix)?;
    bar.finish();
    let part = |name: &str, v: Option<f32>| v.map(|l| format!("{name} {l:.3}"));
    let losses: Vec<String> = [
        part("goal BC", m.final_goal_loss),
        part("language BC", m.final_language_loss),
        part("alignment", m.final_align_loss),
    ]
    .into_iter()
    .flatten()
    .collect();
    output::note(&format!(
        "{} policy: {} steps on {} episodes ({} labeled; {} goal rows, {} language rows) in {:.0} s; last 50 steps: {}",
        o.method.name(),
        o.steps,
        m.episodes,
        m.labeled_episodes,
        m.goal_rows,
        m.language_rows,
        m.train_s,
        losses.join(", ")
    ));
    if !m.heldout_action_error.is_empty() {
        let parts: Vec<String> = m
            .heldout_action_error
            .iter()
            .map(|e| format!("{e:.3}"))
            .collect();
        output::note(&format!(
            "held-out episodes: squared action error per component (normalized; 1 = the mean): {}",
            parts.join(" ")
        ));
    }
    if let Some(t) = &m.task_separation {
        output::note(&format!(
            "text tower: f(l) of the {} labeled instructions, mean cosine {:.3} between two; {} of {} pairs alike (cosine >= {}); closest: \"{}\" and \"{}\" at {:.3}",
            t.instructions,
            t.mean_cosine,
            t.alike_pairs,
            t.pairs,
            grifdata_train::bc::ALIKE,
            t.closest.0,
            t.closest.1,
            t.closest.2
        ));
        if t.alike_pairs > 0 {
            output::note(
                "  the policy is told those tasks alike and cannot follow them apart; a text tower trained by behaviour cloning alone keeps only what the policy already uses: start it from an alignment run (--align-run RUN --freeze-towers, RUN from `grifdata train`)",
            );
        }
    }
    output::note(&format!(
        "evaluate it in closed loop: grifdata rollout {}",
        out.display()
    ));
    Ok(Outcome::Clean)
}

/// Options of a rollout from its flags.
pub fn rollout_options(args: &RolloutArgs) -> anyhow::Result<RolloutOptions> {
    let (cw, ch) = parse_wxh("--camera-size", &args.camera_size)?;
    let (sw, sh) = parse_wxh("--stored-size", &args.stored_size)?;
    Ok(RolloutOptions {
        episodes: args.episodes,
        seed: args.seed,
        horizon: args.horizon,
        suite: args.suite.suite(),
        scenes: args.scenes.clone(),
        skills: args.skills.clone(),
        camera: (cw as usize, ch as usize, 90),
        stored: (sw, sh, 90),
        videos: if args.video.is_some() { args.videos } else { 0 },
        video_dir: args.video.clone(),
        examples: args.examples,
        open_loop: args.open_loop,
        execute: (args.execute > 0).then_some(args.execute),
    })
}

/// Runs the rollout of `run_dir` (`expert`, `random` or a policy run) and writes
/// `rollouts.json` into `out`.
pub fn run_rollout(
    run_dir: &Path,
    oracle_goal: bool,
    o: &RolloutOptions,
    out: &Path,
    quiet: bool,
) -> anyhow::Result<RolloutReport> {
    let loaded;
    let agent = match run_dir.to_str() {
        Some("expert") => Agent::Expert,
        Some("random") => Agent::Random,
        _ => {
            loaded = PolicyModel::load(run_dir)?;
            if oracle_goal {
                if loaded.method != PolicyMethod::Grif {
                    anyhow::bail!(
                        "--oracle-goal needs a GRIF policy (its goal tower h(s0, g) is trained with the policy); {} is a {} run",
                        run_dir.display(),
                        loaded.method.name()
                    );
                }
                Agent::OracleGoal(&loaded)
            } else {
                Agent::Policy(&loaded)
            }
        }
    };
    let bar = progress::Bar::new("", quiet);
    let report = grifdata_rollout::rollout(&agent, o, &bar)?;
    bar.finish();
    std::fs::create_dir_all(out)?;
    grifdata_rollout::write_report(&out.join("rollouts.json"), &report)?;
    Ok(report)
}

pub fn rollout(args: &RolloutArgs, quiet: bool) -> anyhow::Result<Outcome> {
    set_threads(args.threads);
    let o = rollout_options(args)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| match args.run_dir.to_str() {
            Some(name @ ("expert" | "random")) => PathBuf::from("rollouts").join(name),
            _ => args.run_dir.clone(),
        });
    let out = if args.oracle_goal && args.out.is_none() {
        out.join("oracle-goal")
    } else {
        out
    };
    let report = run_rollout(&args.run_dir, args.oracle_goal, &o, &out, quiet)?;
    if args.json {
        output::json(&serde_json::json!({
            "agent": report.agent, "overall": report.overall, "per_skill": report.per_skill,
        }))?;
    } else {
        output::data_line(report.table().trim_end());
        if let Some(err) = &report.open_loop_error {
            let parts: Vec<String> = err.iter().map(|e| format!("{e:.3}")).collect();
            output::data_line(&format!(
                "open loop: the policy's squared error against the expert's actions per component (normalized; 1 = the mean): {}",
                parts.join(" ")
            ));
        }
    }
    output::note(&format!(
        "{} episodes, horizon {} ticks: {}",
        o.episodes,
        o.horizon,
        out.join("rollouts.json").display()
    ));
    Ok(Outcome::Clean)
}
