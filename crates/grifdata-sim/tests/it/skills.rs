//! Every skill can be performed and changes the picture; the world is deterministic.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use grifdata_sim::skills::{Policy, SKILLS, Skill};
use grifdata_sim::world::{Rng, SCENES, World, scene};
use grifdata_sim::{Env, render::render};

/// Rolls out `skill` with the scripted controller in some scene where it is feasible.
fn perform(skill: Skill, seed: u64) -> (usize, usize, Option<(World, World, String)>) {
    let mut tried = 0;
    let mut found = None;
    for attempt in 0..200_u64 {
        let scene_index = ((seed + attempt) % SCENES as u64) as usize;
        let (mut env, instruction) =
            Env::reset(scene_index, seed * 1000 + attempt, Some(skill), 64, 48);
        let Some(instruction) = instruction else {
            continue;
        };
        tried += 1;
        let start = env.world.clone();
        let plan = env.oracle_plan();
        let mut world = env.world.clone();
        let sc = scene(scene_index);
        let mut controller =
            grifdata_sim::skills::Controller::new(Policy::Scripted, Rng::new(attempt, 0));
        controller.run(&mut world, &plan, 80, &mut |w, a| {
            let mut next = w.clone();
            next.step(a, &sc);
            next
        });
        env.world = world;
        if env.success() {
            found.get_or_insert((start, env.world.clone(), instruction));
            return (tried, 1, found);
        }
        if tried >= 30 {
            break;
        }
    }
    (tried, 0, found)
}

#[test]
fn every_skill_succeeds_and_changes_the_image() {
    let mut report = Vec::new();
    for skill in SKILLS {
        let (tried, _, result) = perform(skill, 1);
        let Some((start, end, instruction)) = result else {
            report.push(format!(
                "{}: never succeeded in {tried} feasible tries",
                skill.name()
            ));
            continue;
        };
        let sc = scene(start.scene);
        // Compare with the gripper parked at the same place, so only the task's change counts.
        let mut a = start.clone();
        let mut b = end.clone();
        a.eef = grifdata_sim::world::HOME;
        b.eef = grifdata_sim::world::HOME;
        a.gripper = 1.0;
        b.gripper = 1.0;
        let (ia, ib) = (render(&a, &sc, 160, 120, 0), render(&b, &sc, 160, 120, 0));
        let changed = ia
            .iter()
            .zip(&ib)
            .filter(|(x, y)| x.abs_diff(**y) > 24)
            .count();
        if changed < 20 {
            report.push(format!(
                "{} ({instruction}): only {changed} pixels change",
                skill.name()
            ));
        }
    }
    assert!(report.is_empty(), "{report:#?}");
}

#[test]
fn the_same_seed_gives_the_same_world_and_image() {
    let a = World::random(5, &mut Rng::new(9, 0));
    let b = World::random(5, &mut Rng::new(9, 0));
    assert_eq!(a, b);
    let sc = scene(5);
    assert_eq!(render(&a, &sc, 80, 60, 3), render(&b, &sc, 80, 60, 3));
    let c = World::random(5, &mut Rng::new(10, 0));
    assert_ne!(a, c);
}

/// GRIF's point: the change from start to goal, not the goal alone, tells the task. So goal
/// states must often hold other objects in fixtures too (an object in the sink at the end
/// does not say which one was put there), and different tasks in a scene must end alike.
#[test]
fn goal_images_alone_are_ambiguous() {
    let mut placements = 0;
    let mut ambiguous = 0;
    let mut rng = Rng::new(5, 0);
    for i in 0..120 {
        let roll = grifdata_sim::rollout(i % SCENES, Policy::Scripted, &SKILLS, &mut rng);
        let Some(task) = roll.task else { continue };
        let Some(object) = task.object else { continue };
        if !matches!(task.skill, Skill::PutIn | Skill::PutOn) {
            continue;
        }
        placements += 1;
        let goal = roll.worlds.last().unwrap();
        let others_placed = goal
            .objects
            .iter()
            .enumerate()
            .any(|(j, o)| j != object && o.inside.is_some());
        ambiguous += usize::from(others_placed);
    }
    eprintln!("{ambiguous} of {placements} placement goals show another placed object");
    assert!(placements >= 10, "{placements} placements");
    assert!(
        ambiguous * 10 >= placements * 4,
        "only {ambiguous} of {placements} placement goals show another placed object"
    );
}

#[test]
fn evaluation_episodes_repeat_differ_and_come_from_their_own_stream() {
    use grifdata_sim::{EVAL_STREAM, TaskFilter};
    let all = TaskFilter::default();
    let (a, _) = Env::evaluation(0, 7, &all, 64, 48);
    let (b, _) = Env::evaluation(0, 7, &all, 64, 48);
    let (c, _) = Env::evaluation(0, 8, &all, 64, 48);
    assert_eq!(a.world, b.world);
    assert_eq!(a.instruction(), b.instruction());
    assert_ne!(a.world, c.world);
    // Generated episode i draws from stream i (an index far below 2^32).
    const { assert!(EVAL_STREAM > u32::MAX as u64) };
    // The expert's actions achieve every accepted task.
    for k in 0..20 {
        let (mut env, _) = Env::evaluation(3, k, &all, 64, 48);
        assert!(env.instruction().is_some());
        for a in env.expert_actions() {
            env.step(&a);
        }
        assert!(env.success(), "episode {k}: {:?}", env.instruction());
    }
}
