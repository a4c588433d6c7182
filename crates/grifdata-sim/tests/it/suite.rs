//! The blocks suite: Language-Table's scale (8 kinds, pushes), where the scripted expert
//! solves every drawn task and 16 tasks cover what a policy must tell apart.

use std::collections::BTreeSet;

use grifdata_sim::world::{SCENES, blocks_kinds};
use grifdata_sim::{Env, Suite, TaskFilter};

fn blocks() -> TaskFilter {
    TaskFilter {
        suite: Suite::Blocks,
        ..TaskFilter::default()
    }
}

#[test]
fn the_blocks_suite_draws_16_push_tasks_the_expert_solves() {
    let kinds: BTreeSet<String> = blocks_kinds()
        .iter()
        .map(grifdata_sim::world::ObjectKind::name)
        .collect();
    assert_eq!(kinds.len(), 8, "{kinds:?}");
    let mut tasks = BTreeSet::new();
    let mut unsolved = 0;
    for k in 0..300 {
        let (env, turned_down) = Env::evaluation(7, k, &blocks(), 64, 48);
        unsolved += turned_down;
        assert!(env.scene_id().starts_with("blocks_"), "{}", env.scene_id());
        assert!(env.world.scene >= SCENES);
        let n = env.world.objects.len();
        assert!((4..=5).contains(&n), "{n} objects");
        for o in &env.world.objects {
            assert!(
                kinds.contains(&o.kind.name()),
                "{} is not a suite kind",
                o.kind.name()
            );
            assert!(o.inside.is_none());
        }
        let task = env.task().expect("every draw has a task");
        let i = task.object.expect("a push names its object");
        let side = if task.side < 0 { "left" } else { "right" };
        let text = env.instruction().unwrap().to_owned();
        assert!(
            text.starts_with("push the ") && text.ends_with(side),
            "{text}"
        );
        tasks.insert((env.world.objects[i].kind.name(), side));

        let mut e = env;
        for a in e.expert_actions() {
            e.step(&a);
        }
        assert!(e.success(), "the expert fails episode {k}: {text}");
    }
    assert_eq!(tasks.len(), 16, "{tasks:?}");
    assert!(unsolved < 15, "{unsolved} draws turned down");
}

#[test]
fn the_suite_names_its_skills_and_scenes() {
    let pushes = TaskFilter::from_names(Suite::Blocks, &[3], &["sweep".to_owned()]).unwrap();
    assert_eq!(pushes.scene_list(), vec![SCENES + 3]);
    let err = TaskFilter::from_names(Suite::Blocks, &[4], &[]).unwrap_err();
    assert!(err.to_string().contains("0 to 3"), "{err}");
    let err = TaskFilter::from_names(Suite::Blocks, &[], &["put_in".to_owned()]).unwrap_err();
    assert!(err.to_string().contains("push_to_side and sweep"), "{err}");
    assert_eq!(TaskFilter::default().scene_list().len(), SCENES);
}
