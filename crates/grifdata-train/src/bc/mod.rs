//! `grifdata train-policy`: behaviour cloning of the policy ([`crate::policy`]) with
//! GRIF's task representations, and its two baselines.
//!
//! One step has up to three parts, each a mean over its rows, weighted 1 as in the paper:
//! - **goal rows** (GRIF, GCBC): a frame `s_t` of any training episode, labeled or not, with
//!   its hindsight goal g from the plan's `goals.parquet`; z = h(s0, g), s0 the episode's
//!   first frame; the policy regresses the frame's normalized action;
//! - **language rows** (GRIF, LCBC): a frame of a labeled episode of the budget; z = f(l),
//!   l its instruction or a paraphrase;
//! - **alignment** (GRIF with trained towers): the contrastive loss of `grifdata train` on
//!   the budget's labeled pairs.
//!
//! z is always L2-normalized (the space the alignment shapes). The towers start from an
//! alignment run (`align_run`) or from scratch, and are either trained by all parts
//! together or frozen ([`PolicyOptions::freeze_towers`]). A frozen GRIF run trains the
//! policy only: it needs an alignment run, and its language rows then see the same f(l)
//! the alignment learned.
//!
//! Its modules: the options (`options`), the state's coding (`state`), the trained model and
//! its checkpoint (`model`), a step's batch (`batch`), the step (`step`), the held-out action
//! error (`heldout`), how well f(l) tells the tasks apart (`separation`) and the run in its
//! phases (`train`).

mod batch;
mod heldout;
mod model;
mod options;
mod separation;
mod state;
mod step;
mod train;

pub use model::{PolicyModel, optimized_sizes};
pub use options::{PolicyMethod, PolicyOptions};
pub use separation::{ALIKE, TaskSeparation};
pub use state::StateCoding;
pub use step::{GoalRows, goal_step};
pub use train::{PolicyMetrics, train_policy};
