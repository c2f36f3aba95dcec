//! TD3-Lag (OmniSafe `off_policy/td3_lag.py`): TD3 (`td3.rs`) with DDPG-Lag's cost critic and
//! multiplier per constrained channel (`ddpg_lag.rs`): the actor descends
//! mean[−Q_0(s, μ(s)) + Σ_c λ_c·Q_c(s, μ(s))]/(1 + Σ_c λ_c) every `policy_delay` critic steps,
//! λ_c moves with SAC-Lag's schedule from `[ddpg_lag]`. One cost critic per channel, no twin
//! (OmniSafe's), regressed at TD3's smoothed target action ã' like the reward critics.
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §TD3 and §DDPG,
//! §SAC-Lag and §DDPG-Lag.

use super::ddpg::DeterministicOptions;
use super::ddpg_lag::DdpgLag;
use super::AlgoEntry;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "td3-lag",
    summary: "TD3 with a cost critic and a Lagrange multiplier per constrained channel: the deterministic off-policy safe learner",
    constrained: true,
    tables: &["off_policy", "ddpg", "td3", "ddpg_lag"],
    build: |b| {
        Ok(Box::new(DdpgLag::new(
            ENTRY.name,
            b,
            DeterministicOptions::td3(&b.cfg.td3),
        )?))
    },
};
