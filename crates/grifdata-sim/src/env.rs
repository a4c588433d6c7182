//! The steppable environment for closed-loop evaluation: reset to a task drawn by the
//! world's own task sampler, step 7-D actions, observe images, judge success with the
//! task's own test. Evaluation episodes draw from [`EVAL_STREAM`], disjoint from the
//! streams of generated episodes, so no evaluation world is a training world.

use grifdata_format::BadOption;

use crate::skills::{Controller, Policy, SKILLS, Skill, Task, propose};
use crate::world::{self, ALL_SCENES, BLOCKS_SCENES, Rng, SCENES, Scene, World};
use crate::{MAX_TICKS, render};

/// The random stream of evaluation episode `k` is `EVAL_STREAM + k`. Generated episodes
/// use their index as the stream (below 2^32), so the two never meet.
pub const EVAL_STREAM: u64 = 0x4556_414c_0000_0000;

/// A world to generate and evaluate in.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Suite {
    /// The full world: 24 scenes with fixtures, 61 object kinds, 14 skills (the retrieval
    /// demo's).
    #[default]
    Full,
    /// Language-Table's scale: 4 bare-table scenes, 8 kinds (a block and a ball in red,
    /// blue, green and yellow), 4-5 objects a scene, pushes to the left or right: 16 tasks,
    /// so 15-20 annotations name most objects (the policy demo's).
    Blocks,
}

impl Suite {
    /// Every suite.
    pub const ALL: [Suite; 2] = [Suite::Full, Suite::Blocks];

    /// `full` or `blocks`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Suite::Full => "full",
            Suite::Blocks => "blocks",
        }
    }

    /// The suite called `name`.
    ///
    /// # Errors
    /// An unknown name, with the known ones.
    pub fn from_name(name: &str) -> Result<Self, BadOption> {
        Self::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .ok_or_else(|| {
                BadOption::new(
                    "suite",
                    name,
                    "is not a suite; the suites are full and blocks",
                )
            })
    }

    /// Scenes in the suite.
    #[must_use]
    pub fn scenes(self) -> usize {
        match self {
            Suite::Full => SCENES,
            Suite::Blocks => BLOCKS_SCENES,
        }
    }

    /// The world's scene index of the suite's scene `k`.
    fn scene_index(self, k: usize) -> usize {
        match self {
            Suite::Full => k % SCENES,
            Suite::Blocks => SCENES + k % BLOCKS_SCENES,
        }
    }

    /// The skills the suite draws from when none are named.
    fn skills(self) -> &'static [Skill] {
        match self {
            Suite::Full => &SKILLS,
            Suite::Blocks => &[Skill::PushSide],
        }
    }
}

/// Which suite, scenes and skills episodes are drawn from, generated or evaluated (the
/// suite's all when empty).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TaskFilter {
    /// The world.
    pub suite: Suite,
    /// Scene numbers within the suite (0..[`Suite::scenes`]).
    pub scenes: Vec<usize>,
    /// Skills.
    pub skills: Vec<Skill>,
}

impl TaskFilter {
    /// The filter of a suite, scene numbers and skill names (the options `suite`, `scenes`
    /// and `skills`).
    ///
    /// # Errors
    /// A scene number out of range, an unknown skill name, or a skill the suite cannot
    /// pose, with the valid ones.
    pub fn from_names(
        suite: Suite,
        scenes: &[usize],
        skills: &[String],
    ) -> Result<Self, BadOption> {
        if let Some(bad) = scenes.iter().find(|s| **s >= suite.scenes()) {
            return Err(BadOption::new(
                "scenes",
                bad,
                format!(
                    "the {} suite's scenes are numbered 0 to {}",
                    suite.name(),
                    suite.scenes() - 1
                ),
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
        if suite == Suite::Blocks
            && let Some(bad) = skills
                .iter()
                .find(|s| !matches!(s, Skill::PushSide | Skill::Sweep))
        {
            return Err(BadOption::new(
                "skills",
                bad.name(),
                "the blocks suite has a bare table and only pushable objects: its skills are push_to_side and sweep",
            ));
        }
        Ok(TaskFilter {
            suite,
            scenes: scenes.to_vec(),
            skills,
        })
    }

    /// The world's scene indices to draw from: the filter's, or every scene of the suite.
    #[must_use]
    pub fn scene_list(&self) -> Vec<usize> {
        if self.scenes.is_empty() {
            (0..self.suite.scenes())
                .map(|k| self.suite.scene_index(k))
                .collect()
        } else {
            self.scenes
                .iter()
                .map(|&k| self.suite.scene_index(k))
                .collect()
        }
    }

    /// The skills to draw from: the filter's, or every skill of the suite.
    #[must_use]
    pub fn skill_list(&self) -> &[Skill] {
        if self.skills.is_empty() {
            self.suite.skills()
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
        let env = Self::with_task(scene_index % ALL_SCENES, skill, &mut rng, width, height);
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

    /// The task: what should change, and the object it names.
    #[must_use]
    pub fn task(&self) -> Option<&Task> {
        self.task.as_ref()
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
