//! Skills: a task (what should change, in words) and a waypoint plan that makes it happen,
//! driven through the world's kinematics by a controller. Three policies share the plans:
//! scripted (clean primitives), teleop-like (speed changes, pauses, overshoot and
//! correction, the odd regrasp) and play (wandering and partial skills, unlabeled).
//!
//! The synthetic annotator words each skill one way ("put X in the sink", never also "place
//! X into the sink"); objects are named by colour and kind, or by kind alone when that is
//! unambiguous. Wording variety is the paraphraser's job (`grifdata augment`): synonyms
//! baked into the base instructions would make the same change two different retrieval
//! classes, which no image can tell apart.

use std::f64::consts::PI;

use crate::world::{
    FixtureKind, Held, Rng, Scene, Shape, World, dist, knob_position, random_free_spot,
};

/// The skills.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Skill {
    /// Put an object into a container fixture.
    PutIn,
    /// Put an object onto a surface fixture.
    PutOn,
    /// Take an object out of a container.
    TakeOut,
    /// Push an object to the left or right.
    PushSide,
    /// Sweep an object toward the front or back.
    Sweep,
    /// Open a drawer.
    OpenDrawer,
    /// Close a drawer.
    CloseDrawer,
    /// Turn an object upside down.
    Flip,
    /// Fold a cloth.
    Fold,
    /// Unfold a cloth.
    Unfold,
    /// Stack one object on another.
    Stack,
    /// Knock a tall object over.
    KnockOver,
    /// Turn a stove knob on or off.
    TurnKnob,
    /// Move an object next to another.
    MoveNextTo,
}

/// Every skill, in a fixed order.
pub const SKILLS: [Skill; 14] = [
    Skill::PutIn,
    Skill::PutOn,
    Skill::TakeOut,
    Skill::PushSide,
    Skill::Sweep,
    Skill::OpenDrawer,
    Skill::CloseDrawer,
    Skill::Flip,
    Skill::Fold,
    Skill::Unfold,
    Skill::Stack,
    Skill::KnockOver,
    Skill::TurnKnob,
    Skill::MoveNextTo,
];

impl Skill {
    /// Short name.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::PutIn => "put_in",
            Self::PutOn => "put_on",
            Self::TakeOut => "take_out",
            Self::PushSide => "push_to_side",
            Self::Sweep => "sweep",
            Self::OpenDrawer => "open_drawer",
            Self::CloseDrawer => "close_drawer",
            Self::Flip => "flip",
            Self::Fold => "fold",
            Self::Unfold => "unfold",
            Self::Stack => "stack",
            Self::KnockOver => "knock_over",
            Self::TurnKnob => "turn_knob",
            Self::MoveNextTo => "move_next_to",
        }
    }
    /// The skill whose [`Skill::name`] is `name`.
    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        SKILLS.iter().copied().find(|s| s.name() == name)
    }

    /// An example instruction.
    #[must_use]
    pub fn example(self) -> &'static str {
        match self {
            Self::PutIn => "put the red cup in the sink",
            Self::PutOn => "put the banana on the cutting board",
            Self::TakeOut => "take the spoon out of the tray",
            Self::PushSide => "push the blue block to the left",
            Self::Sweep => "sweep the sponge to the front of the table",
            Self::OpenDrawer => "open the drawer",
            Self::CloseDrawer => "close the drawer",
            Self::Flip => "flip the white bowl upside down",
            Self::Fold => "fold the blue towel",
            Self::Unfold => "unfold the pink cloth",
            Self::Stack => "stack the red block on the green block",
            Self::KnockOver => "knock over the green bottle",
            Self::TurnKnob => "turn on the left burner",
            Self::MoveNextTo => "move the lemon next to the pot",
        }
    }
}

/// A task to perform.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// Skill.
    pub skill: Skill,
    /// Object acted on.
    pub object: Option<usize>,
    /// Second object (stack, move next to).
    pub other: Option<usize>,
    /// Fixture involved.
    pub fixture: Option<usize>,
    /// Direction or knob: -1 / +1.
    pub side: i8,
    /// Target point for placing or pushing.
    pub target: [f64; 2],
    /// The instruction.
    pub instruction: String,
    /// World state at the start, for the success test.
    start: World,
}

/// "the red cup", or "the cup" when no other cup is in the scene (sometimes).
fn object_phrase(world: &World, i: usize, rng: &mut Rng) -> String {
    let kind = world.objects[i].kind;
    let unique = world
        .objects
        .iter()
        .filter(|o| o.kind.base == kind.base)
        .count()
        == 1;
    if unique && rng.chance(0.35) {
        format!("the {}", kind.base().noun)
    } else {
        format!("the {}", kind.name())
    }
}

fn graspable(world: &World, i: usize) -> bool {
    let o = &world.objects[i];
    let stacked_on = world.objects.iter().any(|x| x.on == Some(i));
    !stacked_on && o.kind.base().shape != Shape::Cloth && !o.lying
}

/// Proposes a feasible task of `skill` in `world`, or `None`.
#[must_use]
#[allow(clippy::too_many_lines, reason = "one case per skill")]
pub fn propose(world: &World, scene: &Scene, skill: Skill, rng: &mut Rng) -> Option<Task> {
    let n = world.objects.len();
    let objects: Vec<usize> = (0..n).collect();
    let choose = |rng: &mut Rng, candidates: Vec<usize>| -> Option<usize> {
        (!candidates.is_empty()).then(|| candidates[rng.index(candidates.len())])
    };
    let fixtures_of = |pred: &dyn Fn(FixtureKind) -> bool| -> Vec<usize> {
        (0..scene.fixtures.len())
            .filter(|&f| pred(scene.fixtures[f].kind))
            .collect()
    };
    let mut task = Task {
        skill,
        object: None,
        other: None,
        fixture: None,
        side: 1,
        target: [0.0, 0.0],
        instruction: String::new(),
        start: world.clone(),
    };
    match skill {
        Skill::PutIn | Skill::PutOn => {
            let want_container = skill == Skill::PutIn;
            let fixtures =
                fixtures_of(&|k| k != FixtureKind::Stove && k.is_container() == want_container);
            let f = choose(
                rng,
                fixtures
                    .into_iter()
                    .filter(|&f| {
                        scene.fixtures[f].kind != FixtureKind::Drawer || world.drawer_open[f] > 0.5
                    })
                    .collect(),
            )?;
            let i = choose(
                rng,
                objects
                    .iter()
                    .copied()
                    .filter(|&i| graspable(world, i) && world.objects[i].inside != Some(f))
                    .collect(),
            )?;
            let fx = &scene.fixtures[f];
            task.object = Some(i);
            task.fixture = Some(f);
            task.target = [
                fx.centre[0] + rng.range(-0.4, 0.4) * fx.half[0],
                fx.centre[1] + rng.range(-0.3, 0.3) * fx.half[1],
            ];
            let prep = if want_container { "in" } else { "on" };
            task.instruction = format!(
                "put {} {prep} the {}",
                object_phrase(world, i, rng),
                fx.kind.noun()
            );
        }
        Skill::TakeOut => {
            let i = choose(
                rng,
                objects
                    .iter()
                    .copied()
                    .filter(|&i| graspable(world, i) && world.objects[i].inside.is_some())
                    .collect(),
            )?;
            let f = world.objects[i].inside?;
            task.object = Some(i);
            task.fixture = Some(f);
            task.target = random_free_spot(scene, &world.objects, rng);
            let fx = scene.fixtures[f].kind;
            let prep = if fx.is_container() { "out of" } else { "off" };
            task.instruction = format!(
                "take {} {prep} the {}",
                object_phrase(world, i, rng),
                fx.noun()
            );
        }
        Skill::PushSide | Skill::Sweep => {
            let i = choose(
                rng,
                objects
                    .iter()
                    .copied()
                    .filter(|&i| {
                        world.objects[i].inside.is_none()
                            && world.objects[i].on.is_none()
                            && !world.objects.iter().any(|x| x.on == Some(i))
                    })
                    .collect(),
            )?;
            let o = &world.objects[i];
            task.object = Some(i);
            task.side = if rng.chance(0.5) { -1 } else { 1 };
            let axis = usize::from(skill == Skill::Sweep);
            let mut target = o.pos;
            target[axis] += f64::from(task.side) * 0.12;
            let bounds = [[-0.32, 0.32], [0.22, 0.72]][axis];
            if target[axis] < bounds[0] || target[axis] > bounds[1] {
                task.side = -task.side;
                target[axis] = o.pos[axis] + f64::from(task.side) * 0.12;
            }
            task.target = target;
            let what = object_phrase(world, i, rng);
            task.instruction = if skill == Skill::PushSide {
                let side = if task.side < 0 { "left" } else { "right" };
                format!("push {what} to the {side}")
            } else {
                let side = if task.side < 0 { "front" } else { "back" };
                format!("sweep {what} to the {side} of the table")
            };
        }
        Skill::OpenDrawer | Skill::CloseDrawer => {
            let open = skill == Skill::OpenDrawer;
            let f = choose(
                rng,
                fixtures_of(&|k| k == FixtureKind::Drawer)
                    .into_iter()
                    .filter(|&f| (world.drawer_open[f] > 0.5) != open)
                    .collect(),
            )?;
            task.fixture = Some(f);
            task.instruction = if open {
                "open the drawer".to_owned()
            } else {
                "close the drawer".to_owned()
            };
        }
        Skill::Flip => {
            let i = choose(
                rng,
                objects
                    .iter()
                    .copied()
                    .filter(|&i| {
                        graspable(world, i)
                            && matches!(
                                world.objects[i].kind.base().shape,
                                Shape::Ring | Shape::Round
                            )
                            && world.objects[i].inside.is_none()
                    })
                    .collect(),
            )?;
            task.object = Some(i);
            let what = object_phrase(world, i, rng);
            task.instruction = if world.objects[i].flipped {
                format!("turn {what} right side up")
            } else {
                format!("flip {what} upside down")
            };
        }
        Skill::Fold | Skill::Unfold => {
            let fold = skill == Skill::Fold;
            let i = choose(
                rng,
                objects
                    .iter()
                    .copied()
                    .filter(|&i| {
                        let o = &world.objects[i];
                        o.kind.base().shape == Shape::Cloth
                            && (o.folded > 0.5) != fold
                            && o.inside.is_none()
                    })
                    .collect(),
            )?;
            task.object = Some(i);
            let what = object_phrase(world, i, rng);
            task.instruction = if fold {
                format!("fold {what}")
            } else {
                format!("unfold {what}")
            };
        }
        Skill::Stack | Skill::MoveNextTo => {
            let i = choose(
                rng,
                objects
                    .iter()
                    .copied()
                    .filter(|&i| graspable(world, i))
                    .collect(),
            )?;
            let j = choose(
                rng,
                objects
                    .iter()
                    .copied()
                    .filter(|&j| {
                        j != i
                            && !world.objects[j].lying
                            && world.objects[j].kind.base().shape != Shape::Cloth
                            && (skill == Skill::MoveNextTo
                                || (world.objects[j].kind.base().shape == Shape::Block
                                    || world.objects[j].kind.base().shape == Shape::Ring)
                                    && !world.objects.iter().any(|x| x.on == Some(j)))
                    })
                    .collect(),
            )?;
            task.object = Some(i);
            task.other = Some(j);
            let (a, b) = (object_phrase(world, i, rng), object_phrase(world, j, rng));
            if skill == Skill::Stack {
                task.target = world.objects[j].pos;
                task.instruction = format!("stack {a} on {b}");
            } else {
                let side = if world.objects[j].pos[0] > 0.0 {
                    -1.0
                } else {
                    1.0
                };
                let gap = world.objects[i].radius() + world.objects[j].radius() + 0.03;
                task.target = [
                    world.objects[j].pos[0] + side * gap,
                    world.objects[j].pos[1],
                ];
                task.instruction = format!("move {a} next to {b}");
            }
        }
        Skill::KnockOver => {
            let i = choose(
                rng,
                objects
                    .iter()
                    .copied()
                    .filter(|&i| {
                        let o = &world.objects[i];
                        o.kind.base().shape == Shape::Round
                            && !o.lying
                            && o.kind.base().height > 0.05
                            && o.inside.is_none()
                            && o.on.is_none()
                    })
                    .collect(),
            )?;
            task.object = Some(i);
            task.side = if world.objects[i].pos[0] > 0.0 { -1 } else { 1 };
            task.instruction = format!("knock over {}", object_phrase(world, i, rng));
        }
        Skill::TurnKnob => {
            let f = choose(rng, fixtures_of(&|k| k == FixtureKind::Stove))?;
            let k = rng.index(2);
            task.fixture = Some(f);
            task.side = k as i8;
            let on = world.knobs[f][k] < 0.5;
            let which = if k == 0 { "left" } else { "right" };
            task.instruction = if on {
                format!("turn on the {which} burner")
            } else {
                format!("turn off the {which} burner")
            };
        }
    }
    Some(task)
}

impl Task {
    /// The way the task moves its object across the table, as a unit vector in x and y,
    /// for the skills that move one somewhere (push, sweep, put, take out, stack, move next
    /// to); `None` for the others (flip, fold, knock over, drawers, knobs) and for a target
    /// on the object's own spot.
    #[must_use]
    pub fn direction(&self) -> Option<[f64; 2]> {
        let i = self.object?;
        let d = match self.skill {
            Skill::PushSide => [f64::from(self.side), 0.0],
            Skill::Sweep => [0.0, f64::from(self.side)],
            Skill::PutIn | Skill::PutOn | Skill::TakeOut | Skill::Stack | Skill::MoveNextTo => {
                let from = self.start.objects.get(i)?.pos;
                [self.target[0] - from[0], self.target[1] - from[1]]
            }
            _ => return None,
        };
        let n = d[0].hypot(d[1]);
        (n > 1e-6).then(|| [d[0] / n, d[1] / n])
    }

    /// True when the world shows the intended change.
    #[must_use]
    pub fn succeeded(&self, world: &World) -> bool {
        if !matches!(world.held, Held::Nothing) {
            return false;
        }
        let obj = |w: &World| self.object.map(|i| w.objects[i].clone());
        match self.skill {
            Skill::PutIn | Skill::PutOn => obj(world).is_some_and(|o| o.inside == self.fixture),
            Skill::TakeOut => obj(world).is_some_and(|o| o.inside.is_none()),
            Skill::PushSide | Skill::Sweep => {
                let axis = usize::from(self.skill == Skill::Sweep);
                match (obj(&self.start), obj(world)) {
                    (Some(a), Some(b)) => (b.pos[axis] - a.pos[axis]) * f64::from(self.side) > 0.06,
                    _ => false,
                }
            }
            Skill::OpenDrawer => self.fixture.is_some_and(|f| world.drawer_open[f] > 0.8),
            Skill::CloseDrawer => self.fixture.is_some_and(|f| world.drawer_open[f] < 0.2),
            Skill::Flip => match (obj(&self.start), obj(world)) {
                (Some(a), Some(b)) => a.flipped != b.flipped,
                _ => false,
            },
            Skill::Fold => obj(world).is_some_and(|o| o.folded > 0.8),
            Skill::Unfold => obj(world).is_some_and(|o| o.folded < 0.2),
            Skill::Stack => obj(world).is_some_and(|o| o.on == self.other),
            Skill::KnockOver => obj(world).is_some_and(|o| o.lying),
            Skill::TurnKnob => self.fixture.is_some_and(|f| {
                let k = self.side as usize;
                let was_on = self.start.knobs[f][k] > 0.5;
                (world.knobs[f][k] > 0.5) != was_on
            }),
            Skill::MoveNextTo => match (obj(world), self.other.map(|j| world.objects[j].clone())) {
                (Some(a), Some(b)) => {
                    dist(a.pos, b.pos) < a.radius() + b.radius() + 0.07 && a.on.is_none()
                }
                _ => false,
            },
        }
    }

    /// The waypoints: x, y, z, roll, yaw, gripper.
    #[must_use]
    pub fn plan(&self, world: &World, scene: &Scene) -> Vec<[f64; 6]> {
        let roll = PI;
        let yaw = world.eef[5];
        let mut w: Vec<[f64; 6]> = Vec::new();
        let mut at = |x: f64, y: f64, z: f64, r: f64, yw: f64, g: f64| w.push([x, y, z, r, yw, g]);
        let pick_and_place = |at: &mut dyn FnMut(f64, f64, f64, f64, f64, f64),
                              i: usize,
                              dest: [f64; 2],
                              dest_z: f64| {
            let o = &world.objects[i];
            let grip_z = (o.top() - 0.012).max(o.z + 0.005);
            at(o.pos[0], o.pos[1], o.top() + 0.08, roll, yaw, 1.0);
            at(o.pos[0], o.pos[1], grip_z, roll, yaw, 1.0);
            at(o.pos[0], o.pos[1], grip_z, roll, yaw, 0.0);
            at(o.pos[0], o.pos[1], 0.17, roll, yaw, 0.0);
            at(dest[0], dest[1], 0.17, roll, yaw, 0.0);
            at(
                dest[0],
                dest[1],
                dest_z + (grip_z - o.z) + 0.01,
                roll,
                yaw,
                0.0,
            );
            at(
                dest[0],
                dest[1],
                dest_z + (grip_z - o.z) + 0.01,
                roll,
                yaw,
                1.0,
            );
            at(dest[0], dest[1], 0.17, roll, yaw, 1.0);
        };
        match self.skill {
            Skill::PutIn | Skill::PutOn | Skill::TakeOut | Skill::MoveNextTo => {
                let i = self.object.unwrap_or(0);
                let floor = match (self.skill, self.fixture.map(|f| scene.fixtures[f].kind)) {
                    (Skill::PutIn | Skill::PutOn, Some(FixtureKind::Shelf)) => 0.06,
                    (Skill::PutOn, _) => 0.012,
                    _ => 0.0,
                };
                pick_and_place(&mut at, i, self.target, floor);
            }
            Skill::Stack => {
                let i = self.object.unwrap_or(0);
                let j = self.other.unwrap_or(0);
                pick_and_place(&mut at, i, world.objects[j].pos, world.objects[j].top());
            }
            Skill::PushSide | Skill::Sweep => {
                let o = &world.objects[self.object.unwrap_or(0)];
                let axis = usize::from(self.skill == Skill::Sweep);
                let s = f64::from(self.side);
                let mut start = o.pos;
                start[axis] -= s * (o.radius() + 0.04);
                let mut end = self.target;
                end[axis] -= s * (o.radius() + 0.005);
                let z = (o.z + 0.012).min(o.top() - 0.005).max(0.008);
                at(start[0], start[1], 0.12, roll, yaw, 0.0);
                at(start[0], start[1], z, roll, yaw, 0.0);
                at(end[0], end[1], z, roll, yaw, 0.0);
                at(end[0], end[1], 0.12, roll, yaw, 1.0);
            }
            Skill::OpenDrawer | Skill::CloseDrawer => {
                let f = self.fixture.unwrap_or(0);
                let fx = &scene.fixtures[f];
                let open = world.drawer_open[f];
                let handle = [fx.centre[0], fx.centre[1] - fx.half[1] - 0.10 * open];
                let dy = if self.skill == Skill::OpenDrawer {
                    -0.11
                } else {
                    0.11
                };
                at(handle[0], handle[1], 0.10, roll, yaw, 1.0);
                at(handle[0], handle[1], 0.03, roll, yaw, 1.0);
                at(handle[0], handle[1], 0.03, roll, yaw, 0.0);
                at(handle[0], handle[1] + dy, 0.03, roll, yaw, 0.0);
                at(handle[0], handle[1] + dy, 0.03, roll, yaw, 1.0);
                at(handle[0], handle[1] + dy, 0.12, roll, yaw, 1.0);
            }
            Skill::Flip => {
                let o = &world.objects[self.object.unwrap_or(0)];
                let grip_z = (o.top() - 0.012).max(o.z + 0.005);
                at(o.pos[0], o.pos[1], o.top() + 0.08, roll, yaw, 1.0);
                at(o.pos[0], o.pos[1], grip_z, roll, yaw, 1.0);
                at(o.pos[0], o.pos[1], grip_z, roll, yaw, 0.0);
                at(o.pos[0], o.pos[1], 0.16, roll, yaw, 0.0);
                at(o.pos[0], o.pos[1], 0.16, roll - 1.6, yaw, 0.0);
                at(o.pos[0], o.pos[1], grip_z + 0.01, roll - 1.6, yaw, 0.0);
                at(o.pos[0], o.pos[1], grip_z + 0.01, roll - 1.6, yaw, 1.0);
                at(o.pos[0], o.pos[1], 0.15, roll, yaw, 1.0);
            }
            Skill::Fold | Skill::Unfold => {
                let o = &world.objects[self.object.unwrap_or(0)];
                let size = o.kind.base().size;
                let (from, to) = if self.skill == Skill::Fold {
                    (o.pos[0] + size * 0.8, o.pos[0] + size * 0.8 - size * 1.5)
                } else {
                    (o.pos[0], o.pos[0] - size * 1.5 + size * 3.0)
                };
                at(from, o.pos[1], 0.08, roll, yaw, 1.0);
                at(from, o.pos[1], 0.01, roll, yaw, 1.0);
                at(from, o.pos[1], 0.01, roll, yaw, 0.0);
                at(to, o.pos[1], 0.02, roll, yaw, 0.0);
                at(to, o.pos[1], 0.02, roll, yaw, 1.0);
                at(to, o.pos[1], 0.10, roll, yaw, 1.0);
            }
            Skill::KnockOver => {
                let o = &world.objects[self.object.unwrap_or(0)];
                let s = f64::from(self.side);
                let z = o.z + o.kind.base().height * 0.75;
                at(o.pos[0] - s * 0.08, o.pos[1], z + 0.05, roll, yaw, 0.0);
                at(o.pos[0] - s * 0.08, o.pos[1], z, roll, yaw, 0.0);
                at(o.pos[0] + s * 0.06, o.pos[1], z, roll, yaw, 0.0);
                at(o.pos[0] + s * 0.06, o.pos[1], 0.15, roll, yaw, 1.0);
            }
            Skill::TurnKnob => {
                let f = self.fixture.unwrap_or(0);
                let k = self.side as usize;
                let p = knob_position(&scene.fixtures[f], k);
                let turn = if world.knobs[f][k] < 0.5 { 1.55 } else { -1.55 };
                at(p[0], p[1], 0.10, roll, yaw, 1.0);
                at(p[0], p[1], 0.03, roll, yaw, 1.0);
                at(p[0], p[1], 0.03, roll, yaw, 0.0);
                at(p[0], p[1], 0.03, roll, yaw + turn, 0.0);
                at(p[0], p[1], 0.03, roll, yaw + turn, 1.0);
                at(p[0], p[1], 0.12, roll, yaw, 1.0);
            }
        }
        w
    }
}

/// How an episode is driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policy {
    /// Clean motion primitives.
    Scripted,
    /// Human-like: speed variation, pauses, overshoot and correction, regrasps.
    Teleop,
    /// Unstructured play: wandering, partial skills, no instruction.
    Play,
}

/// Turns waypoints into per-tick 7-D actions (deltas plus absolute gripper).
pub struct Controller {
    /// Maximum translation per tick.
    pub speed: f64,
    rng: Rng,
    policy: Policy,
}

impl Controller {
    /// A controller for `policy`.
    #[must_use]
    pub fn new(policy: Policy, rng: Rng) -> Self {
        Self {
            speed: 0.035,
            rng,
            policy,
        }
    }

    /// Adds teleop-style imperfections to a plan.
    #[must_use]
    pub fn humanize(&mut self, plan: &[[f64; 6]]) -> Vec<[f64; 6]> {
        if self.policy == Policy::Scripted {
            return plan.to_vec();
        }
        let mut out = Vec::new();
        let mut regrasped = false;
        for (k, w) in plan.iter().enumerate() {
            let moving = k > 0 && dist([w[0], w[1]], [plan[k - 1][0], plan[k - 1][1]]) > 0.05;
            if moving && self.rng.chance(0.35) {
                // Overshoot past the waypoint, then correct.
                let prev = plan[k - 1];
                let over = 1.0 + self.rng.range(0.08, 0.2);
                let mut o = *w;
                o[0] = prev[0] + (w[0] - prev[0]) * over;
                o[1] = prev[1] + (w[1] - prev[1]) * over;
                out.push(o);
            }
            out.push(*w);
            let closing = k > 0 && plan[k - 1][5] > 0.5 && w[5] < 0.5;
            if closing && !regrasped && self.rng.chance(0.15) {
                regrasped = true;
                let mut up = *w;
                up[5] = 1.0;
                out.push(up);
                up[2] += 0.03;
                out.push(up);
                out.push(*w);
            }
        }
        out
    }

    /// Drives `world` through `waypoints`, calling `on_step` with each action; stops after
    /// `max_ticks`.
    pub fn run(
        &mut self,
        world: &mut World,
        waypoints: &[[f64; 6]],
        max_ticks: usize,
        on_step: &mut dyn FnMut(&World, &[f64; 7]) -> World,
    ) -> usize {
        let mut ticks = 0;
        for w in waypoints {
            let gripper_change = (w[5] - world.gripper).abs() > 0.5;
            let speed = match self.policy {
                Policy::Scripted => self.speed,
                _ => self.speed * self.rng.range(0.55, 1.35),
            };
            loop {
                if ticks >= max_ticks {
                    return ticks;
                }
                if self.policy != Policy::Scripted && self.rng.chance(0.04) {
                    // A pause.
                    let hold = [
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                        if world.gripper > 0.5 { 1.0 } else { 0.0 },
                    ];
                    *world = on_step(world, &hold);
                    ticks += 1;
                    continue;
                }
                let e = world.eef;
                let d = [w[0] - e[0], w[1] - e[1], w[2] - e[2]];
                let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let scale = if norm > speed { speed / norm } else { 1.0 };
                let noise = if self.policy == Policy::Scripted {
                    0.0
                } else {
                    0.002
                };
                let mut action = [0.0; 7];
                for a in 0..3 {
                    action[a] = d[a] * scale + self.rng.range(-noise, noise);
                }
                action[3] = (w[3] - e[3]).clamp(-0.45, 0.45);
                action[5] = (w[4] - e[5]).clamp(-0.45, 0.45);
                action[6] = w[5];
                *world = on_step(world, &action);
                ticks += 1;
                let done_moving = norm <= speed
                    && (w[3] - world.eef[3]).abs() < 0.05
                    && (w[4] - world.eef[5]).abs() < 0.05;
                if done_moving && (!gripper_change || (w[5] - world.gripper).abs() < 0.3) {
                    break;
                }
            }
        }
        ticks
    }

    /// Random wandering waypoints for play data.
    pub fn wander(&mut self, world: &World, count: usize) -> Vec<[f64; 6]> {
        let mut out = Vec::new();
        let mut gripper = 1.0;
        for _ in 0..count {
            let target = if !world.objects.is_empty() && self.rng.chance(0.6) {
                let o = &world.objects[self.rng.index(world.objects.len())];
                [
                    o.pos[0] + self.rng.range(-0.03, 0.03),
                    o.pos[1] + self.rng.range(-0.03, 0.03),
                    self.rng.range(0.01, 0.12),
                ]
            } else {
                [
                    self.rng.range(-0.3, 0.3),
                    self.rng.range(0.22, 0.72),
                    self.rng.range(0.03, 0.2),
                ]
            };
            if self.rng.chance(0.4) {
                gripper = 1.0 - gripper;
            }
            out.push([
                target[0],
                target[1],
                target[2],
                PI + self.rng.range(-0.2, 0.2),
                world.eef[5] + self.rng.range(-0.3, 0.3),
                gripper,
            ]);
        }
        out.push([world.eef[0], world.eef[1], 0.18, PI, world.eef[5], 1.0]);
        out
    }
}
