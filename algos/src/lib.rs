//! On-policy safe-RL agents for hardline environments.
//!
//! * [`nets`] — candle MLPs (orthogonal init, seeded), Gaussian / categorical actor, critics,
//!   safetensors checkpoints.
//! * [`gae`], [`normalize`] — GAE(λ) with truncation bootstrapping, running obs normalisation.
//! * [`rollout`] — a rollout buffer filled from any [`hardline_envs::VecEnv`] (in-process or
//!   `RemoteVecEnv`), with per-cost-channel advantages.
//! * [`lagrange`] — the gradient and PID Lagrange multipliers.
//! * [`ppo`] — the PPO-clip update shared by `ppo`, `ppo-lag` and `pid-lag`.
//! * [`train`] — the training loop, metrics and checkpoints behind the `agent` binary.
//! * [`eval`] — evaluation of a trained actor or the braking baseline, with safety margins and
//!   a GIF of an episode.
//! * [`plot`] — the learning curves as a PNG.

pub mod bench;
pub mod concat;
pub mod config;
pub mod eval;
pub mod flat;
pub mod gae;
pub mod lagrange;
pub mod nets;
pub mod normalize;
pub mod oracle;
pub mod pg_penalty;
pub mod plot;
pub mod ppo;
pub mod rollout;
pub mod train;
pub mod trpo;

pub use anyhow::Error;
pub type Result<T, E = Error> = std::result::Result<T, E>;

pub use config::{Algo, Config};
pub use train::{evaluate, EpochMetrics, Trainer};

/// Pins candle's CPU kernels to `n` threads: candle reads `RAYON_NUM_THREADS` on every matmul
/// (1 thread → no rayon at all) and rayon reads it when its global pool starts. Call it before
/// the first tensor op, from the main thread.
pub fn set_threads(n: usize) {
    std::env::set_var("RAYON_NUM_THREADS", n.max(1).to_string());
}
