//! The closed-loop harness: the scripted expert succeeds through it, random actions almost
//! never do, the intervals are Wilson's, and the GIFs are written.

#![allow(
    clippy::unwrap_used,
    clippy::float_cmp,
    reason = "tests fail loudly on unexpected errors; the interval ends at 0 and 1 are exact"
)]

use grifdata_rollout::{Agent, Rate, RolloutOptions, rollout};

fn options(episodes: u64) -> RolloutOptions {
    RolloutOptions {
        episodes,
        camera: (96, 72, 90),
        ..RolloutOptions::default()
    }
}

#[test]
fn the_expert_succeeds_through_the_harness_and_random_actions_do_not() {
    let o = options(120);
    let expert = rollout(&Agent::Expert, &o, &()).unwrap();
    assert!(
        expert.overall.rate >= 0.95,
        "the scripted expert succeeds in {:.1}% through the harness:\n{}",
        100.0 * expert.overall.rate,
        expert.table()
    );
    let random = rollout(&Agent::Random, &o, &()).unwrap();
    assert!(
        random.overall.rate <= 0.2,
        "random actions succeed in {:.1}%",
        100.0 * random.overall.rate
    );
    // Both saw the same tasks: the evaluation stream depends on the seed only.
    let tasks = |r: &grifdata_rollout::RolloutReport| {
        r.episodes
            .iter()
            .map(|e| (e.scene.clone(), e.instruction.clone()))
            .collect::<Vec<_>>()
    };
    assert_eq!(tasks(&expert), tasks(&random));
    // Per-skill and per-scene tallies add up to the whole.
    for split in [&expert.per_skill, &expert.per_scene] {
        let (s, n) = split
            .values()
            .fold((0, 0), |(s, n), r| (s + r.successes, n + r.episodes));
        assert_eq!((s, n), (expert.overall.successes, 120));
    }
    // Skills are drawn uniformly: most of the 14 appear in 120 episodes.
    assert!(
        expert.per_skill.len() >= 12,
        "{:?}",
        expert.per_skill.keys()
    );
    // Another seed, other tasks.
    let other = rollout(&Agent::Random, &RolloutOptions { seed: 1, ..o }, &()).unwrap();
    assert_ne!(tasks(&other), tasks(&random));
}

#[test]
fn skills_and_scenes_filter_the_tasks_and_bad_names_are_refused() {
    let o = RolloutOptions {
        skills: vec!["open_drawer".into(), "put_in".into()],
        scenes: vec![0, 1, 2],
        ..options(20)
    };
    let r = rollout(&Agent::Expert, &o, &()).unwrap();
    assert!(
        r.episodes
            .iter()
            .all(|e| e.skill == "open_drawer" || e.skill == "put_in")
    );
    let scenes: std::collections::BTreeSet<&str> =
        r.episodes.iter().map(|e| e.scene.as_str()).collect();
    assert!(scenes.len() <= 3, "{scenes:?}");
    let err = rollout(
        &Agent::Expert,
        &RolloutOptions {
            skills: vec!["juggle".into()],
            ..options(2)
        },
        &(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("put_in"), "{err}");
}

#[test]
fn wilson_intervals() {
    let r = Rate::new(0, 10);
    assert!(r.low == 0.0 && (r.high - 0.2775).abs() < 1e-3, "{r:?}");
    let r = Rate::new(10, 10);
    assert!(r.high == 1.0 && (r.low - 0.7225).abs() < 1e-3, "{r:?}");
    let r = Rate::new(100, 200);
    // Half-width of about 1.96 * sqrt(0.25 / 200) = 6.9 points.
    assert!(((r.high - r.low) / 2.0 - 0.0689).abs() < 1e-3, "{r:?}");
}

#[test]
fn videos_show_the_rollouts() {
    let dir = tempfile::tempdir().unwrap();
    let o = RolloutOptions {
        videos: 2,
        video_dir: Some(dir.path().to_path_buf()),
        ..options(3)
    };
    let r = rollout(&Agent::Expert, &o, &()).unwrap();
    for e in &r.episodes[..2] {
        let path = dir
            .path()
            .join(format!("expert-episode-{:03}.gif", e.episode));
        let file = std::fs::File::open(&path).unwrap();
        let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(file)).unwrap();
        let frames = image::AnimationDecoder::into_frames(decoder)
            .collect_frames()
            .unwrap();
        // One frame per tick taken, plus the last observation.
        assert_eq!(frames.len() as u64, e.ticks + 1, "{}", path.display());
        // The caption band above the picture carries text: near-white pixels on the dark band.
        let first = frames[0].buffer();
        let lit = (0..first.width())
            .flat_map(|x| (0..40).map(move |y| (x, y)))
            .filter(|&(x, y)| first.get_pixel(x, y).0[0] > 200)
            .count();
        assert!(lit > 100, "{lit} caption pixels in {}", path.display());
    }
    assert!(!dir.path().join("expert-episode-002.gif").exists());
}

/// Frames of a GIF.
fn gif_frames(path: &std::path::Path) -> usize {
    let file = std::fs::File::open(path).unwrap();
    let decoder = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(file)).unwrap();
    image::AnimationDecoder::into_frames(decoder)
        .collect_frames()
        .unwrap()
        .len()
}

#[test]
fn examples_film_the_first_success_and_the_first_failure_wherever_they_fall() {
    let dir = tempfile::tempdir().unwrap();
    // The expert fails now and then on the full world (99.0% in 200), random almost always:
    // a horizon too short for most tasks gives the expert both outcomes early.
    let o = RolloutOptions {
        horizon: 14,
        examples: true,
        video_dir: Some(dir.path().to_path_buf()),
        ..options(24)
    };
    let r = rollout(&Agent::Expert, &o, &()).unwrap();
    let first = |wanted: bool| r.episodes.iter().find(|e| e.success == wanted);
    let (success, failure) = (first(true).unwrap(), first(false).unwrap());
    let mut names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut expected = vec![
        format!("expert-failure-episode-{:03}.gif", failure.episode),
        format!("expert-success-episode-{:03}.gif", success.episode),
    ];
    expected.sort();
    assert_eq!(names, expected);
    for e in [success, failure] {
        let kind = if e.success { "success" } else { "failure" };
        let path = dir
            .path()
            .join(format!("expert-{kind}-episode-{:03}.gif", e.episode));
        // The whole episode: one frame per tick taken, plus the last observation.
        assert_eq!(gif_frames(&path) as u64, e.ticks + 1, "{}", path.display());
    }
}

/// A fresh (untrained) policy for 7-D actions and states.
fn untrained(method: grifdata_train::bc::PolicyMethod) -> grifdata_train::bc::PolicyModel {
    untrained_chunk(method, 1)
}

/// A fresh policy predicting `chunk` actions at a time.
fn untrained_chunk(
    method: grifdata_train::bc::PolicyMethod,
    chunk: usize,
) -> grifdata_train::bc::PolicyModel {
    use grifdata_train::model::{Model, ModelConfig};
    use grifdata_train::policy::{Policy, PolicyConfig};
    let corpus: Vec<String> = grifdata_sim::skills::SKILLS
        .iter()
        .map(|s| s.example().to_owned())
        .collect();
    let tokenizer = grifdata_train::tokenize::TextTokenizer::train(&corpus, 200, 16).unwrap();
    let towers = Model::new(ModelConfig::grif_small(tokenizer.vocab_size(), 6), 1);
    grifdata_train::bc::PolicyModel {
        method,
        policy: Policy::new(PolicyConfig::small(towers.config.embed, 7 * chunk, 7), 1),
        towers,
        tokenizer,
        action_mean: vec![0.0; 7],
        action_std: vec![0.02, 0.02, 0.02, 0.05, 1.0, 0.05, 0.5],
        state: grifdata_train::bc::StateCoding {
            mean: vec![0.0, 0.4, 0.1, 0.0, 0.0, 0.0, 0.5],
            std: vec![0.15, 0.13, 0.06, 2.0, 1.0, 0.13, 0.5],
            angles: vec![false; 7],
        },
        target: grifdata_train::target::ActionTarget::Delta,
        step_limit: 0.035,
    }
}

#[test]
fn policies_run_through_the_harness_and_the_open_loop_diagnostic_drives_with_the_expert() {
    use grifdata_train::bc::PolicyMethod;
    let o = options(12);
    for method in [PolicyMethod::Grif, PolicyMethod::Gcbc] {
        let model = untrained(method);
        let r = rollout(&Agent::Policy(&model), &o, &()).unwrap();
        assert_eq!(r.agent, method.name());
        assert_eq!(r.episodes.len(), 12);
        assert!(r.open_loop_error.is_none());
    }
    let model = untrained(PolicyMethod::Grif);
    let driven = rollout(
        &Agent::Policy(&model),
        &RolloutOptions {
            open_loop: true,
            ..o.clone()
        },
        &(),
    )
    .unwrap();
    let expert = rollout(&Agent::Expert, &o, &()).unwrap();
    // The expert's actions were executed, so the outcomes are the expert's.
    assert_eq!(driven.agent, "grif (expert-driven)");
    assert_eq!(driven.overall, expert.overall);
    let err = driven.open_loop_error.unwrap();
    assert_eq!(err.len(), 7);
    assert!(err.iter().all(|e| e.is_finite() && *e >= 0.0), "{err:?}");
}

#[test]
fn a_chunking_policy_carries_out_its_chunk_before_it_looks_again() {
    use grifdata_train::bc::PolicyMethod;
    // A policy whose chunk is "0.03 m right, then 0.03 m left", whatever it sees: its output
    // layer is all bias (normalized units; the x std is 0.02, the gripper's mean and std 0.5).
    let mut model = untrained_chunk(PolicyMethod::Lcbc, 2);
    assert_eq!(model.chunk(), 2);
    for t in &mut model.policy.params {
        if t.name == "policy.out.weight" {
            t.data.fill(0.0);
        }
        if t.name == "policy.out.bias" {
            t.data.fill(0.0);
            t.data[0] = 1.5;
            t.data[7] = -1.5;
            t.data[6] = 1.0;
            t.data[13] = 1.0;
        }
    }
    let o = RolloutOptions {
        horizon: 4,
        execute: None,
        ..options(6)
    };
    let start = rollout(
        &Agent::Expert,
        &RolloutOptions {
            horizon: 1,
            ..o.clone()
        },
        &(),
    )
    .unwrap();
    // Starting x: the expert's first action undone (it moves at most 0.06 a tick).
    let whole = rollout(&Agent::Policy(&model), &o, &()).unwrap();
    let first = rollout(
        &Agent::Policy(&model),
        &RolloutOptions {
            execute: Some(1),
            ..o.clone()
        },
        &(),
    )
    .unwrap();
    for ((w, f), s) in whole
        .episodes
        .iter()
        .zip(&first.episodes)
        .zip(&start.episodes)
    {
        if w.ticks < 4 || f.ticks < 4 {
            continue;
        }
        // Right, left, right, left: back where it began. Looking every tick: always right.
        let x0 = f.final_state[0] - 4.0 * 0.03;
        assert!(
            (w.final_state[0] - x0).abs() < 1e-6,
            "episode {}: whole chunks end at x {:.4}, looking every tick at {:.4}",
            w.episode,
            w.final_state[0],
            f.final_state[0]
        );
        assert!((s.final_state[0] - x0).abs() <= 0.06 + 1e-9);
    }
}

#[test]
fn the_oracle_goal_reference_tells_grif_the_goal_by_image_and_every_episode_is_diagnosed() {
    use grifdata_rollout::Failure;
    use grifdata_train::bc::PolicyMethod;
    let o = RolloutOptions {
        suite: grifdata_sim::Suite::Blocks,
        horizon: 8,
        ..options(8)
    };
    let model = untrained_chunk(PolicyMethod::Grif, 1);
    let by_words = rollout(&Agent::Policy(&model), &o, &()).unwrap();
    let by_image = rollout(&Agent::OracleGoal(&model), &o, &()).unwrap();
    assert_eq!(by_words.agent, "grif");
    assert_eq!(by_image.agent, "grif-oracle-goal");
    // The same tasks, told two ways: z differs, so the arm ends elsewhere.
    for (a, b) in by_words.episodes.iter().zip(&by_image.episodes) {
        assert_eq!(a.instruction, b.instruction);
        assert_ne!(a.final_state, b.final_state, "episode {}", a.episode);
    }
    for r in [&by_words, &by_image] {
        let failed = r.episodes.iter().filter(|e| !e.success).count() as u64;
        assert_eq!(r.failures.values().sum::<u64>(), failed);
        for e in &r.episodes {
            let d = e.diagnosis.as_ref().expect("every episode is diagnosed");
            assert_eq!(d.failure.is_none(), e.success);
            let named = d.named.as_deref().expect("a push names its object");
            assert!(
                e.instruction.contains(named.rsplit(' ').next().unwrap()),
                "{named}"
            );
            assert!(d.closest_m.is_some());
        }
        assert!(r.table().contains("failures:") || r.failures.values().all(|n| *n == 0));
    }
    // The expert never fails, so it has no failure classes.
    let expert = rollout(&Agent::Expert, &RolloutOptions { horizon: 60, ..o }, &()).unwrap();
    assert_eq!(expert.overall.successes, 8, "{}", expert.table());
    assert!(expert.failures.values().all(|n| *n == 0));
    assert_eq!(expert.failures.len(), Failure::ALL.len());
}
