//! The algorithms: one file each, behind one trait and one registry.
//!
//! A [`Trainer`](crate::Trainer) only collects, updates, logs and checkpoints; everything that
//! makes PPO-Lag PPO-Lag — its multiplier, its combined advantage, its clipped passes — is in
//! `ppo_lag.rs` (and the PPO passes it reuses in `ppo.rs`). An algorithm says how it wants its
//! experience collected ([`Collection`]), acts through its networks, and turns what was
//! collected ([`Experience`]) into an update and an [`UpdateReport`].
//!
//! Adding one: a file here with a struct implementing [`Algorithm`], its config table in
//! [`crate::config`] with cited defaults, and an entry in [`REGISTRY`].

use hardline_envs::{EnvSpec, QueryVecEnv};
use rand_chacha::ChaCha8Rng;

use crate::config::Config;
use crate::constraint::Constraints;
use crate::nets::{Act, ActorCritic, Params};
use crate::replay::{Her, NStep, ReplayBuffer, Sampler};
use crate::rollout::{EpisodeStats, Rollout};
use crate::Result;

mod cpo;
mod cvpo;
mod ddpg;
mod ddpg_lag;
mod dqn;
mod pg_penalty;
mod pid_lag;
mod ppo;
mod ppo_lag;
mod sac;
mod sac_lag;
mod td3;
mod td3_lag;
mod trpo;
mod trpo_lag;
mod wc_sac;

pub use cpo::{cpo_step, Cpo};
pub use cvpo::Cvpo;
pub use ddpg::{Ddpg, DeterministicNets, DeterministicOptions};
pub use ddpg_lag::DdpgLag;
pub use dqn::{Dqn, EpsilonGreedy};
pub use pg_penalty::{penalty, PgPenalty};
pub use pid_lag::PidLag;
pub use ppo::{actor_step, candle_actor_loss, candle_step, clipped_passes, Ppo, PpoParams};
pub use ppo_lag::PpoLag;
pub use sac::{Sac, SacExtension, SacNets};
pub use sac_lag::SacLag;
pub use td3::{smooth, smoothed};
pub use trpo::{natural_gradient_step, NaturalGradientStats, Trpo, TrpoParams};
pub use trpo_lag::TrpoLag;
pub use wc_sac::{
    gaussian_targets, normal_quantile, pdf_cdf, per_step_threshold, wasserstein_variance_loss,
    WcSac,
};

/// How an algorithm wants its experience collected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Collection {
    /// On-policy: `Config::horizon()` steps of every instance with the current policy, then
    /// one update on that epoch. `snapshots`: keep every state's snapshot, for algorithms
    /// that ask the env what other actions would have cost there.
    Epoch { snapshots: bool },
    /// Off-policy: every transition goes into a replay buffer of `capacity`; the first
    /// `warmup_steps` env steps take uniform random actions and trigger no update; after them,
    /// the algorithm acts with its exploring actor (SAC's samples, DDPG's and TD3's μ(s) plus
    /// noise, DQN's ε-greedy: `act(.., deterministic = false, ..)`) and, every `update_every`
    /// env steps, gets `gradient_steps` gradient steps (SB3's `train_freq` and
    /// `gradient_steps`; `gradient_steps / update_every` is the update-to-data ratio). When
    /// the instances step past `update_every` (it is not a multiple of their number), the
    /// gradient steps scale with the env steps taken: ⌊pending × gradient_steps /
    /// update_every⌋, the remainder carried to the next update (so a ratio under 1 —
    /// `gradient_steps < update_every` — is kept exactly over a run).
    /// `reward_scale` multiplies every reward as it is stored (and HER's recomputed ones);
    /// `returns` says how many steps a sampled transition sums, with the algorithm's discounts.
    Replay {
        capacity: usize,
        warmup_steps: u64,
        update_every: usize,
        gradient_steps: usize,
        reward_scale: f32,
        returns: NStep,
    },
}

/// What an algorithm learns from, as the trainer collected it.
pub enum Experience<'a> {
    /// One epoch of transitions of the current policy.
    Rollout(&'a Rollout),
    /// Everything in the replay buffer, HER's relabelling when it is on, and how many
    /// gradient steps to take now.
    Replay {
        buffer: &'a ReplayBuffer,
        her: Option<&'a Her>,
        updates: usize,
    },
}

/// Everything an update may use.
pub struct UpdateInput<'a> {
    pub experience: Experience<'a>,
    /// The episodes that ended while the experience was collected (off-policy: since the
    /// last update).
    pub episodes: &'a EpisodeStats,
    /// The env, for algorithms that ask it about states (PG-penalty's penalty).
    pub env: &'a mut dyn QueryVecEnv,
    /// The run's random stream (minibatch order); it is shared with the collector so that a
    /// run is one reproducible sequence of draws.
    pub rng: &'a mut ChaCha8Rng,
    /// The epoch being updated (0-based).
    pub epoch: usize,
    /// Env steps taken so far, all instances together.
    pub env_steps: u64,
}

impl<'a> UpdateInput<'a> {
    /// The on-policy rollout; an error for replay experience.
    pub fn rollout(&self) -> Result<&'a Rollout> {
        match self.experience {
            Experience::Rollout(r) => Ok(r),
            Experience::Replay { .. } => {
                anyhow::bail!("an on-policy algorithm was given replay experience")
            }
        }
    }

    /// What to sample minibatches from (the buffer, through HER when it is on), the
    /// gradient steps to take and the run's random stream; an error for a rollout.
    pub fn replay(&mut self) -> Result<(Sampler<'_>, usize, &mut ChaCha8Rng)> {
        match self.experience {
            Experience::Replay {
                buffer,
                her,
                updates,
            } => {
                let sampler = match her {
                    None => Sampler::Plain(buffer),
                    Some(her) => Sampler::Her {
                        buffer,
                        her,
                        env: &mut *self.env,
                    },
                };
                Ok((sampler, updates, &mut *self.rng))
            }
            Experience::Rollout(_) => {
                anyhow::bail!("an off-policy algorithm was given an on-policy rollout")
            }
        }
    }
}

/// What an update did, for `metrics.jsonl`.
#[derive(Debug, Clone, Default)]
pub struct UpdateReport {
    /// Mean KL(old ‖ new) over the epoch's data after the update.
    pub kl: f64,
    pub entropy: f64,
    /// Passes over the data completed (PPO's KL early stop ends them sooner).
    pub passes: usize,
    pub actor_loss: f64,
    pub critic_loss: f64,
    /// Line-search algorithms: the accepted backtracking exponent (`None`: step rejected).
    pub line_search_step: Option<usize>,
    /// CPO's optimisation case (0: infeasible recovery … 4: no cost gradient).
    pub cpo_case: Option<u8>,
    /// SAC's entropy temperature α after the update.
    pub alpha: Option<f64>,
}

/// A safe-RL learner the [`Trainer`](crate::Trainer) can drive.
pub trait Algorithm {
    /// Its registry name.
    fn name(&self) -> &'static str;
    /// How the trainer collects its experience.
    fn collection(&self) -> Collection;
    /// On-policy algorithms: the networks the collector acts and estimates values with.
    fn actor_critic(&self) -> Option<&ActorCritic> {
        None
    }
    /// The actor that collectors and evaluation act through.
    fn policy(&self) -> &dyn Act;
    /// Every parameter, by name: what a checkpoint holds and loads into.
    fn params(&self) -> &Params;
    /// Called before epoch `epoch` of `epochs` is collected (learning-rate schedules).
    fn begin_epoch(&mut self, _epoch: usize, _epochs: usize) {}
    /// Off-policy: called before each batched step is collected, with the env steps taken so
    /// far and the run's total (exploration schedules such as DQN's ε).
    fn before_step(&mut self, _env_steps: u64, _total_steps: u64) {}
    /// Learns from what was collected.
    fn update(&mut self, input: UpdateInput<'_>) -> Result<UpdateReport>;
    /// λ per constrained channel after the last update (empty when it has none).
    fn multipliers(&self) -> Vec<f64> {
        vec![]
    }
    /// Whether the constrained channels are enforced as one summed constraint Σ J_c ≤ Σ d_c
    /// (CPO) rather than each against its own limit — what the curves draw.
    fn sums_constraints(&self) -> bool {
        false
    }
}

/// What a registry entry builds an algorithm from.
pub struct BuildContext<'a> {
    pub cfg: &'a Config,
    pub spec: &'a EnvSpec,
    pub constraints: &'a Constraints,
}

/// A registered algorithm.
pub struct AlgoEntry {
    pub name: &'static str,
    /// One line: what it is and when to use it.
    pub summary: &'static str,
    /// Whether it needs at least one constraint.
    pub constrained: bool,
    /// The config tables it reads besides the run's own keys.
    pub tables: &'static [&'static str],
    pub build: fn(&BuildContext) -> Result<Box<dyn Algorithm>>,
}

/// Every algorithm `agent train --algo NAME` knows.
pub const REGISTRY: &[AlgoEntry] = &[
    ppo::ENTRY,
    ppo_lag::ENTRY,
    pid_lag::ENTRY,
    trpo::ENTRY,
    trpo_lag::ENTRY,
    cpo::ENTRY,
    pg_penalty::ENTRY,
    sac::ENTRY,
    sac_lag::ENTRY,
    wc_sac::ENTRY,
    cvpo::ENTRY,
    td3::ENTRY,
    td3_lag::ENTRY,
    ddpg::ENTRY,
    ddpg_lag::ENTRY,
    dqn::ENTRY,
];

/// The entry named `name`; an unknown name is an error that lists the known ones.
pub fn entry(name: &str) -> Result<&'static AlgoEntry> {
    REGISTRY.iter().find(|e| e.name == name).ok_or_else(|| {
        anyhow::anyhow!(
            "unknown algorithm `{name}`; the algorithms are {:?}",
            REGISTRY.iter().map(|e| e.name).collect::<Vec<_>>()
        )
    })
}

/// Builds the algorithm `cfg.algo` for an env of `spec`.
pub fn build(
    cfg: &Config,
    spec: &EnvSpec,
    constraints: &Constraints,
) -> Result<Box<dyn Algorithm>> {
    (entry(&cfg.algo)?.build)(&BuildContext {
        cfg,
        spec,
        constraints,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The env each entry is tried on: the hazard robot, or CartPole for the Discrete-only DQN.
    fn env_for(e: &AlgoEntry) -> Box<dyn hardline_envs::Env> {
        let id = if e.name == "dqn" {
            "cartpole-v1"
        } else {
            "hazard-point-v0"
        };
        hardline_envs::Registry::builtin()
            .make(id, &serde_json::Value::Null)
            .unwrap()
    }

    /// What the trainer resolves: the constraints of a constrained algorithm, else none.
    fn constraints_for(
        e: &AlgoEntry,
        c: &[crate::constraint::Constraint],
        spec: &EnvSpec,
    ) -> Constraints {
        if e.constrained {
            Constraints::resolve(c, spec).unwrap()
        } else {
            Constraints::default()
        }
    }

    #[test]
    fn every_entry_builds_under_its_own_name() {
        for e in REGISTRY {
            let env = env_for(e);
            let cfg = Config {
                algo: e.name.into(),
                ..Config::default()
            };
            cfg.validate().unwrap();
            let c = constraints_for(e, &cfg.constraints, env.spec());
            let algo = build(&cfg, env.spec(), &c).unwrap();
            assert_eq!(algo.name(), e.name);
            // The Lagrangians' λ, WC-SAC's safety weight β and CVPO's E-step λ, one per
            // constraint.
            assert_eq!(
                algo.multipliers().len(),
                usize::from(e.name.ends_with("-lag") || e.name == "wc-sac" || e.name == "cvpo"),
                "{}",
                e.name
            );
        }
        assert!(entry("sacc").is_err());
    }

    /// What `agent eval` does: build the run's algorithm, load its checkpoint, act.
    #[test]
    fn every_checkpoint_loads_into_a_fresh_build_and_acts_the_same() {
        use rand::SeedableRng;
        let dir = std::env::temp_dir().join(format!("hardline-ck-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for e in REGISTRY {
            let env = env_for(e);
            let spec = env.spec();
            let obs =
                crate::nets::matrix(&vec![0.3f32; 2 * spec.obs_dim()], spec.obs_dim()).unwrap();
            let cfg = |seed| {
                let mut cfg = Config {
                    algo: e.name.into(),
                    seed,
                    ..Config::default()
                };
                cfg.on_policy.hidden = vec![16];
                cfg.off_policy.hidden = vec![16];
                cfg.dqn.hidden = vec![16];
                cfg
            };
            let c = constraints_for(e, &cfg(0).constraints, spec);
            let trained = build(&cfg(0), spec, &c).unwrap();
            let path = dir.join(format!("{}.safetensors", e.name));
            crate::nets::save_params(trained.params(), &path, &Default::default()).unwrap();
            let fresh = build(&cfg(1), spec, &c).unwrap();
            crate::nets::load_params(fresh.params(), &path).unwrap();
            let act = |a: &dyn Algorithm| {
                let mut out = vec![];
                let mut rng = ChaCha8Rng::seed_from_u64(0);
                a.policy().act(&obs, true, &mut rng, &mut out).unwrap();
                out
            };
            assert_eq!(act(trained.as_ref()), act(fresh.as_ref()), "{}", e.name);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
