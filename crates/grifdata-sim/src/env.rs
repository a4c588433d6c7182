//! The steppable environment for closed-loop evaluation: reset to a task drawn by the
//! world's own task sampler, step 7-D actions, observe images, judge success with the
//! task's own test. Evaluation episodes draw from [`EVAL_STREAM`], disjoint from the
//! streams of generated episodes, so no evaluation world is a training world.

use grifdata_format::BadOption;

use crate::skills::{Controller, Policy, SKILLS, Skill, Task, propose};
use crate::world::{self, Rng, SCENES, Scene, World};
use crate::{MAX_TICKS, render};

/// The random stream of evaluation episode `k` is `EVAL_STREAM + k`. Generated episodes
/// use their index as the stream (below 2^32), so the two never meet.
pub const EVAL_STREAM: u64 = 0x4556_414c_0000_0000;

/// Which scenes and skills episodes are drawn from, generated or evaluated (all when
/// empty).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TaskFilter {
    /// Scene numbers (0..SCENES).
    pub scenes: Vec<usize>,
    /// Skills.
    pub skills: Vec<Skill>,
}

impl TaskFilter {
    /// The filter of scene numbers and skill names (the options `scenes` and `skills`).
    ///
    /// # Errors
    /// A scene number out of range or an unknown skill name, with the valid ones.
    pub fn from_names(scenes: &[usize], skills: &[String]) -> Result<Self, BadOption> {
        if let Some(bad) = scenes.iter().find(|s| **s >= SCENES) {
            return Err(BadOption::new(
                "scenes",
                bad,
                format!("scenes are numbered 0 to {}", SCENES - 1),
            ));
        }
        let skills = skills
            .iter()
            .map(|name| {
                Skill::from_name(name).ok_or_else(|| {
                    let known: Vec<&str> = SKILLS.iter().map(|s| s.name()).collect();
                    BadOption::new(
                        "skills",
                        name,
                        format!("is not a skill; the skills are {}", known.join(", ")),
                    )
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(TaskFilter {
            scenes: scenes.to_vec(),
            skills,
        })
    }

    /// The scenes to draw from: the filter's, or every scene.
    #[must_use]
    pub fn scene_list(&self) -> Vec<usize> {
        if self.scenes.is_empty() {
            (0..SCENES).collect()
        } else {
            self.scenes.iter().map(|s| s % SCENES).collect()
        }
    }

    /// The skills to draw from: the filter's, or every skill.
    #[must_use]
    pub fn skill_list(&self) -> &[Skill] {
        if self.skills.is_empty() {
            &SKILLS
        } else {
            &self.skills
        }
    }
}

/// A steppable environment: reset to a task, step 7-D actions, observe images.
pub struct Env {
    /// The world.
    pub world: World,
    scene: Scene,
    task: Option<Task>,
    width: usize,
    height: usize,
    ticks: u64,
}

impl Env {
    /// A fresh arrangement of `scene_index` with a feasible task of `skill` (any skill when
    /// `None`), from stream 0 of `seed`; returns the environment and the instruction.
    #[must_use]
    pub fn reset(
        scene_index: usize,
        seed: u64,
        skill: Option<Skill>,
        width: usize,
        height: usize,
    ) -> (Self, Option<String>) {
        let mut rng = Rng::new(seed, 0);
        let env = Self::with_task(scene_index % SCENES, skill, &mut rng, width, height);
        let instruction = env.instruction().map(str::to_owned);
        (env, instruction)
    }

    /// Evaluation episode `episode` of `seed`: a scene and skill drawn uniformly (from
    /// `filter` when it names some), a fresh world and a task of that skill, from stream
    /// [`EVAL_STREAM`]` + episode`, accepted by the generator's own rule: the skill proposes
    /// a task and the scripted plan achieves it within the longest episode (generated
    /// episodes are the attempts that passed it). Returns the environment and how many draws
    /// were turned down because the plan did not achieve the proposed task.
    #[must_use]
    pub fn evaluation(
        seed: u64,
        episode: u64,
        filter: &TaskFilter,
        width: usize,
        height: usize,
    ) -> (Self, u32) {
        let mut rng = Rng::new(seed, EVAL_STREAM.wrapping_add(episode));
        let scenes = filter.scene_list();
        let skills = filter.skill_list();
        let mut last = None;
        let mut unsolved = 0;
        for _ in 0..200 {
            let scene_index = scenes[rng.index(scenes.len())];
            let skill = skills[rng.index(skills.len())];
            let env = Self::with_task(scene_index, Some(skill), &mut rng, width, height);
            if env.task.is_some() {
                if env.expert_solves() {
                    return (env, unsolved);
                }
                unsolved += 1;
            }
            last = Some(env);
        }
        (
            last.unwrap_or_else(|| Self::with_task(0, None, &mut rng, width, height)),
            unsolved,
        )
    }

    /// Whether the scripted plan achieves the task within the longest episode.
    fn expert_solves(&self) -> bool {
        let actions = self.expert_actions();
        let Some(task) = &self.task else {
            return false;
        };
        let mut world = self.world.clone();
        for a in &actions {
            world.step(a, &self.scene);
        }
        actions.len() <= MAX_TICKS && task.succeeded(&world)
    }

    fn with_task(
        scene_index: usize,
        skill: Option<Skill>,
        rng: &mut Rng,
        width: usize,
        height: usize,
    ) -> Self {
        let scene = world::scene(scene_index);
        for _ in 0..100 {
            let world = World::random(scene_index, rng);
            let s = skill.unwrap_or(SKILLS[rng.index(SKILLS.len())]);
            if let Some(task) = propose(&world, &scene, s, rng) {
                return Self {
                    world,
                    scene,
                    task: Some(task),
                    width,
                    height,
                    ticks: 0,
                };
            }
        }
        Self {
            world: World::random(scene_index, rng),
            scene,
            task: None,
            width,
            height,
            ticks: 0,
        }
    }

    /// The task's instruction, as the synthetic annotator words it.
    #[must_use]
    pub fn instruction(&self) -> Option<&str> {
        self.task.as_ref().map(|t| t.instruction.as_str())
    }

    /// The task's skill.
    #[must_use]
    pub fn skill(&self) -> Option<Skill> {
        self.task.as_ref().map(|t| t.skill)
    }

    /// The scene's id (`kitchen_03`, ...).
    #[must_use]
    pub fn scene_id(&self) -> &str {
        &self.scene.id
    }

    /// Applies one action (x, y, z, roll, pitch, yaw deltas; gripper 1 open, 0 closed).
    pub fn step(&mut self, action: &[f64; 7]) {
        self.world.step(action, &self.scene);
        self.ticks += 1;
    }

    /// Control ticks taken since the reset.
    #[must_use]
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// The current camera image, RGB8 `width x height`, before any encoding.
    #[must_use]
    pub fn observe(&self) -> Vec<u8> {
        render::render(
            &self.world,
            &self.scene,
            self.width,
            self.height,
            self.ticks,
        )
    }

    /// The camera image of `world` in this scene (a goal image for goal-conditioned
    /// policies).
    #[must_use]
    pub fn render_world(&self, world: &World) -> Vec<u8> {
        render::render(world, &self.scene, self.width, self.height, self.ticks)
    }

    /// The 7-D end-effector state as the robot reports it: x, y, z, then roll, pitch and
    /// yaw in (-π, π] (the range a pose message's orientation converts to, and so the
    /// range of an ingested teleop log's state), then the gripper.
    #[must_use]
    pub fn state(&self) -> [f64; 7] {
        let mut s = self.world.state();
        for a in &mut s[3..6] {
            *a = wrap_angle(*a);
        }
        s
    }

    /// True once the task's change is visible and the gripper let go.
    #[must_use]
    pub fn success(&self) -> bool {
        self.task.as_ref().is_some_and(|t| t.succeeded(&self.world))
    }

    /// The scripted plan for the task from the current state (an oracle for tests).
    #[must_use]
    pub fn oracle_plan(&self) -> Vec<[f64; 6]> {
        self.task
            .as_ref()
            .map(|t| t.plan(&self.world, &self.scene))
            .unwrap_or_default()
    }

    /// The scripted expert's actions for the task from the current state: the plan driven
    /// by the scripted controller on a copy of the world (the world is deterministic, so
    /// playing them back reproduces it exactly), then two still ticks with the gripper
    /// open, as generated episodes end.
    #[must_use]
    pub fn expert_actions(&self) -> Vec<[f64; 7]> {
        let plan = self.oracle_plan();
        let mut world = self.world.clone();
        let scene = &self.scene;
        let mut actions = Vec::new();
        let mut controller = Controller::new(Policy::Scripted, Rng::new(0, 0));
        controller.run(&mut world, &plan, MAX_TICKS - 2, &mut |w, a| {
            actions.push(*a);
            let mut next = w.clone();
            next.step(a, scene);
            next
        });
        actions.extend([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]; 2]);
        actions
    }

    /// The world after the expert's actions: the goal image's world.
    #[must_use]
    pub fn expert_goal(&self) -> World {
        let mut world = self.world.clone();
        for a in self.expert_actions() {
            world.step(&a, &self.scene);
        }
        world
    }
}

/// `a` in (-π, π].
fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI { w + t } else { w }
}
