//! Safe-RL learners for hardline environments.
//!
//! * [`algo`] — the [`Algorithm`] trait, its registry and one file per algorithm: PPO,
//!   PPO-Lag, PID-Lag, TRPO, TRPO-Lag, CPO, PG-penalty, SAC, SAC-Lag.
//! * [`train`] — the [`Trainer`]: collect → update → metrics → checkpoint, over any
//!   [`hardline_envs::QueryVecEnv`] (in process, or a remote one from `hardline-client`).
//! * [`config`] — the run config with one table per part of the learner; [`constraint`] —
//!   constrained channels and their limits.
//! * [`on_policy`] — what every on-policy update shares (networks and optimisers, combined
//!   advantage, critic fitting); [`flat`] — flat parameters, CG, the exact Fisher-vector
//!   product; [`lagrange`] — gradient and PID multipliers.
//! * [`off_policy`] — what the off-policy updates share (the tanh-squashed Gaussian actor,
//!   Q-networks, Polyak targets); [`replay`] — the replay buffer and its collector step.
//! * [`nets`] — candle MLPs (orthogonal init, seeded), Gaussian / categorical actor, critics,
//!   safetensors checkpoints; [`fastnet`] — the same MLPs on flat `f32` buffers (forward, exact
//!   backward, fused Adam) for the on-policy updates and the collector; [`gae`], [`normalize`], [`rollout`] — the on-policy collector.
//! * [`shield`] — hard constraints for any learner: the one-step, lookahead, ISSA and
//!   safety-layer shields between policy and env, in training and evaluation;
//!   [`safety_layer`] — Dalal et al.'s learned linear correction.
//! * [`certify`] — proving a violation unavoidable: branch and bound over the env's
//!   discretised actions through `rollout_at`.
//! * [`eval`] — evaluation of a trained actor or the braking baseline on fixed, seeded
//!   episodes, with intervals ([`stats`]), paired comparisons, safety margins and
//!   a GIF of an episode; [`plot`] — the learning curves as a PNG.
//!
//! The crate sees environments only through the traits of `hardline-envs`; errors are
//! `anyhow` because they end at a person, never at a protocol.

pub mod algo;
pub mod certify;
pub mod config;
pub mod constraint;
pub mod eval;
pub mod fastnet;
pub mod flat;
pub mod gae;
pub mod lagrange;
pub mod nets;
pub mod normalize;
pub mod off_policy;
pub mod on_policy;
pub mod plot;
pub mod replay;
pub mod rollout;
pub mod safety_layer;
pub mod shield;
pub mod stats;
pub mod train;

pub use anyhow::Error;
pub type Result<T, E = Error> = std::result::Result<T, E>;

pub use algo::Algorithm;
pub use config::Config;
pub use constraint::{Channel, Constraint};
pub use train::{evaluate, EpochMetrics, EvalMetrics, Trainer};

/// Pins candle's CPU kernels to `n` threads: candle reads `RAYON_NUM_THREADS` on every matmul
/// (1 thread → no rayon at all) and rayon reads it when its global pool starts. Call it before
/// the first tensor op, from the main thread.
pub fn set_threads(n: usize) {
    std::env::set_var("RAYON_NUM_THREADS", n.max(1).to_string());
}
