//! Why a rollout failed, read off the world: which object moved most, whether the gripper
//! touched the object the instruction names, and which way that object went. A failure is
//! then one of four classes, checked in this order:
//!
//! - **wrong object**: another object moved more than [`MOVED_M`] and more than the named
//!   one (the policy grounded the words to the wrong thing);
//! - **no contact**: the named object was never touched (neither pushed nor grasped);
//! - **wrong direction**: the named object moved more than [`MOVED_M`], but more than 60
//!   degrees off the way the task moves it;
//! - **other**: the rest (touched but not moved far enough, still held at the horizon, or a
//!   task that moves no object across the table: drawers, knobs, flips, folds).
//!
//! The classes separate the parts of a language-conditioned policy: grounding (wrong
//! object), reaching (no contact) and the skill itself (wrong direction, other).

use std::collections::BTreeMap;

use grifdata_sim::Env;
use grifdata_sim::world::{Held, Object, World};
use serde::{Deserialize, Serialize};

/// An object counts as moved once its footprint's centre is this far (metres) from where it
/// started; the push skills move theirs 0.12 m and succeed at 0.06 m.
pub const MOVED_M: f64 = 0.01;

/// A failed episode's class.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Failure {
    /// Another object moved more than the named one.
    WrongObject,
    /// The named object was never touched.
    NoContact,
    /// The named object moved, the wrong way.
    WrongDirection,
    /// Anything else.
    Other,
}

impl Failure {
    /// Every class, in report order.
    pub const ALL: [Failure; 4] = [
        Failure::WrongObject,
        Failure::NoContact,
        Failure::WrongDirection,
        Failure::Other,
    ];

    /// Name in tables: `wrong object`, `no contact`, `wrong direction`, `other`.
    #[must_use]
    pub fn label(self) -> &'static str {
        match self {
            Failure::WrongObject => "wrong object",
            Failure::NoContact => "no contact",
            Failure::WrongDirection => "wrong direction",
            Failure::Other => "other",
        }
    }
}

/// What one episode did to the world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Diagnosis {
    /// The object that moved most ("red block"), when any moved more than [`MOVED_M`].
    pub most_moved: Option<String>,
    /// How far it moved, metres.
    pub most_moved_m: f64,
    /// The object the instruction names, when it names one.
    pub named: Option<String>,
    /// The gripper pushed or grasped the named object at some tick.
    pub touched_named: bool,
    /// The named object's displacement, x and y in metres.
    pub named_moved: Option<[f64; 2]>,
    /// The way the named object went (`left`, `right`, `front`, `back`), when it moved more
    /// than [`MOVED_M`].
    pub direction: Option<String>,
    /// How close the gripper came to the named object across the table (metres between
    /// the gripper's and the object's centres, at the tick they were closest).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closest_m: Option<f64>,
    /// The gripper's height at that tick, over the object's top (metres; a push needs it
    /// below the top by 5 mm, so 0 or more means it passed over).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub above_top_at_closest_m: Option<f64>,
    /// A failed episode's class (`None` for a success).
    pub failure: Option<Failure>,
}

/// Follows one episode tick by tick: the world at the start and whether the named object
/// has been touched.
#[derive(Debug, Clone)]
pub struct Watch {
    start: World,
    named: Option<usize>,
    touched: bool,
    /// Closest lateral approach to the named object so far, and the height over its top
    /// then.
    closest: Option<(f64, f64)>,
    /// The named object's pose after the last step.
    last: Option<Pose>,
}

/// What of an object a touch changes.
type Pose = ([f64; 2], f64, bool, bool, f64, Option<usize>, Option<usize>);

fn pose(o: &Object) -> Pose {
    (o.pos, o.z, o.lying, o.flipped, o.folded, o.inside, o.on)
}

impl Watch {
    /// Starts watching `env` at its reset.
    #[must_use]
    pub fn new(env: &Env) -> Self {
        let named = env.task().and_then(|t| t.object);
        Watch {
            start: env.world.clone(),
            named,
            touched: false,
            closest: None,
            last: named.and_then(|i| env.world.objects.get(i)).map(pose),
        }
    }

    /// Call after every step.
    pub fn after_step(&mut self, env: &Env) {
        let Some(i) = self.named else { return };
        let now = &env.world;
        let held = matches!(now.held, Held::Object { index, .. } if index == i);
        let pose_now = now.objects.get(i).map(pose);
        let changed = pose_now.is_some() && self.last.is_some() && pose_now != self.last;
        self.last = pose_now;
        self.touched |= held || changed;
        if let Some(o) = now.objects.get(i) {
            let d = grifdata_sim::world::dist([now.eef[0], now.eef[1]], o.pos);
            if self.closest.is_none_or(|(best, _)| d < best) {
                self.closest = Some((d, now.eef[2] - o.top()));
            }
        }
    }

    /// The diagnosis at the episode's end.
    #[must_use]
    pub fn finish(&self, env: &Env, success: bool) -> Diagnosis {
        let now = &env.world;
        let moved = |i: usize| {
            let (a, b) = (&self.start.objects[i], &now.objects[i]);
            [b.pos[0] - a.pos[0], b.pos[1] - a.pos[1]]
        };
        let n = self.start.objects.len().min(now.objects.len());
        let (most, most_m) = (0..n)
            .map(|i| {
                let d = moved(i);
                (i, d[0].hypot(d[1]))
            })
            .fold((None, 0.0_f64), |(bi, bm), (i, m)| {
                if m > bm { (Some(i), m) } else { (bi, bm) }
            });
        let most = most.filter(|_| most_m > MOVED_M);
        let named_moved = self.named.filter(|&i| i < n).map(moved);
        let direction = named_moved.filter(|d| d[0].hypot(d[1]) > MOVED_M).map(|d| {
            if d[0].abs() >= d[1].abs() {
                if d[0] < 0.0 { "left" } else { "right" }
            } else if d[1] < 0.0 {
                "front"
            } else {
                "back"
            }
            .to_owned()
        });
        let failure = (!success).then(|| {
            let named_m = named_moved.map_or(0.0, |d| d[0].hypot(d[1]));
            if let (Some(m), Some(i)) = (most, self.named)
                && m != i
                && most_m > named_m
            {
                return Failure::WrongObject;
            }
            if self.named.is_some() && !self.touched {
                return Failure::NoContact;
            }
            let intended = env.task().and_then(grifdata_sim::skills::Task::direction);
            if let (Some(want), Some(d)) = (intended, named_moved)
                && named_m > MOVED_M
                && (want[0] * d[0] + want[1] * d[1]) / named_m < 0.5
            {
                return Failure::WrongDirection;
            }
            Failure::Other
        });
        Diagnosis {
            most_moved: most.map(|i| now.objects[i].kind.name()),
            most_moved_m: most_m,
            named: self.named.map(|i| self.start.objects[i].kind.name()),
            touched_named: self.touched,
            named_moved,
            direction,
            closest_m: self.closest.map(|c| c.0),
            above_top_at_closest_m: self.closest.map(|c| c.1),
            failure,
        }
    }
}

/// Failed episodes per class, every class present (zero counts included).
#[must_use]
pub fn tally<'a>(diagnoses: impl Iterator<Item = &'a Diagnosis>) -> BTreeMap<Failure, u64> {
    let mut counts: BTreeMap<Failure, u64> = Failure::ALL.iter().map(|f| (*f, 0)).collect();
    for d in diagnoses {
        if let Some(f) = d.failure {
            *counts.entry(f).or_default() += 1;
        }
    }
    counts
}

/// "wrong object 80, no contact 30, wrong direction 12, other 5".
#[must_use]
pub fn summary(counts: &BTreeMap<Failure, u64>) -> String {
    Failure::ALL
        .iter()
        .map(|f| format!("{} {}", f.label(), counts.get(f).copied().unwrap_or(0)))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;
    use grifdata_sim::{Suite, TaskFilter};

    /// A blocks-suite push task, with the index of its named object and its way (+1 right,
    /// -1 left).
    fn push_task() -> (Env, usize, f64) {
        let filter = TaskFilter {
            suite: Suite::Blocks,
            ..TaskFilter::default()
        };
        let (env, _) = Env::evaluation(0, 3, &filter, 64, 48);
        let task = env.task().expect("a task");
        let (named, side) = (task.object.expect("a named object"), task.side);
        (env, named, f64::from(side))
    }

    /// Moves object `i` by `dx` in x as a step would, and tells the watch.
    fn nudge(env: &mut Env, watch: &mut Watch, i: usize, dx: f64) {
        env.world.objects[i].pos[0] += dx;
        watch.after_step(env);
    }

    #[test]
    fn each_failure_class_is_told_from_what_the_world_shows() {
        let (env, named, way) = push_task();
        let other = (0..env.world.objects.len()).find(|&i| i != named).unwrap();

        let watch = Watch::new(&env);
        let d = watch.finish(&env, false);
        assert_eq!(d.failure, Some(Failure::NoContact));
        assert_eq!(d.most_moved, None);
        assert!(!d.touched_named);
        assert_eq!(d.named, Some(env.world.objects[named].kind.name()));

        let (mut e, mut w) = (push_task().0, Watch::new(&env));
        nudge(&mut e, &mut w, other, 0.05);
        let d = w.finish(&e, false);
        assert_eq!(d.failure, Some(Failure::WrongObject));
        assert_eq!(d.most_moved, Some(e.world.objects[other].kind.name()));
        assert!((d.most_moved_m - 0.05).abs() < 1e-9);

        let (mut e, mut w) = (push_task().0, Watch::new(&env));
        nudge(&mut e, &mut w, named, -way * 0.04);
        let d = w.finish(&e, false);
        assert_eq!(d.failure, Some(Failure::WrongDirection));
        assert!(d.touched_named);
        let expected = if way > 0.0 { "left" } else { "right" };
        assert_eq!(d.direction.as_deref(), Some(expected));

        let (mut e, mut w) = (push_task().0, Watch::new(&env));
        nudge(&mut e, &mut w, named, way * 0.03);
        let d = w.finish(&e, false);
        assert_eq!(
            d.failure,
            Some(Failure::Other),
            "the right way, not far enough"
        );
        let d = w.finish(&e, true);
        assert_eq!(d.failure, None, "a success has no failure class");

        let counts = tally([d].iter());
        assert_eq!(counts.len(), 4);
        assert!(counts.values().all(|n| *n == 0));
    }
}
