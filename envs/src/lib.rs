//! The environment core of hardline and its simulators.
//!
//! Everything above this crate (the server, the clients, the learners) talks to environments
//! through three things defined here:
//!
//! * [`Env`] — one instance: `reset`, `step`, the side-effect-free [`Env::cost`] query,
//!   `snapshot`/`restore` and `render`. Outputs go into caller-owned slices, so a step allocates
//!   nothing.
//! * [`VecEnv`] — N instances stepped together into a struct-of-arrays [`Batch`] with
//!   Gymnasium's same-step autoreset; [`LocalVecEnv`] is the in-process implementation,
//!   [`ConcatVecEnv`] puts several behind one, and [`QueryVecEnv`] adds the questions that
//!   do not move an instance (snapshots, cost at a snapshot).
//! * [`Registry`] — env id → description, default config (JSON) and constructor.
//!
//! The crate knows nothing of networking or learning.

pub mod act;
mod baseline;
mod concat;
mod config;
pub mod driving;
pub mod dvml;
mod env;
mod error;
mod query;
mod registry;
pub mod render;
mod rollout;
mod snapshot;
mod space;
pub mod testbed;
mod vec_env;

pub use baseline::Brake;
pub use concat::ConcatVecEnv;
pub use config::{check_interval, check_range, parse_config, positive_up_to, Checked};
pub use env::{
    not_a_goal_env, spec_memory_bound, Env, EnvOutput, EnvSpec, Episode, GoalLayout, StepResult,
    TaskMetric, BASE_INSTANCE_BYTES,
};
pub use error::EnvError;
pub use query::{check_each, QueryVecEnv};
pub use registry::{EnvEntry, Registry};
pub use render::Image;
pub use rollout::{check_plan, rollout_by_restore, RolloutOutcome, RolloutPlan, MAX_ROLLOUT_STEPS};
pub use snapshot::{SnapshotReader, SnapshotWriter};
pub use space::{BoxSpace, Space};
pub use vec_env::{check_actions, instance_seed, Batch, LocalVecEnv, VecEnv};
