//! The run config: the run's own keys at the top, then one table per part of the learner
//! (`[on_policy]`, `[ppo]`, `[lagrange]`, `[pid_lag]`, `[trust_region]`, `[cpo]`,
//! `[pg_penalty]`, `[off_policy]`, `[sac]`, `[sac_lag]`, `[wc_sac]`, `[cvpo]`, `[ddpg]`,
//! `[td3]`, `[ddpg_lag]`, `[dqn]`, `[her]`, `[shield]`). An algorithm reads the tables it names in its
//! registry entry ([`crate::algo::REGISTRY`]); the others are kept in `config.json` but unused.
//!
//! Defaults follow OmniSafe's on-policy configs (`omnisafe/configs/on-policy/{PPO,PPOLag,
//! CPPOPID,TRPO,CPO}.yaml`, summarised with their sources in `docs/algorithms.md`) except
//! where a key's comment says otherwise; the off-policy tables follow OmniSafe's
//! `configs/off-policy/{SAC,SACLag,DDPG,TD3,DDPGLag,TD3Lag}.yaml` and Stable-Baselines3's `SAC`
//! (§1.1, §SAC, §TD3 and §DDPG), `[wc_sac]` the original WC-SAC code (§WC-SAC), `[cvpo]`
//! FSRL's `CVPO` (§CVPO).

use anyhow::Context;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::constraint::Constraint;
use crate::lagrange::LagrangeOptimizer;

/// Everything a training run is made from. Serialised whole into a run's `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// A registered env id (`agent envs` lists them).
    pub env: String,
    /// The env's config (JSON); `null` = the env's defaults.
    pub env_config: Value,
    /// A registered algorithm name (`agent algos` lists them).
    pub algo: String,
    /// The constrained cost channels and their limits on the expected episode cost;
    /// unconstrained algorithms log every channel and ignore this. OmniSafe: 25.
    pub constraints: Vec<Constraint>,
    /// Total env steps (all instances together).
    pub steps: u64,
    pub num_envs: usize,
    pub seed: u64,
    /// Threads of candle's CPU kernels (its rayon pool): 1 measured fastest for 64×64 MLPs.
    pub threads: usize,
    /// Write a checkpoint (and redraw `curves.png`) every this many epochs; 0: only at the end.
    pub checkpoint_every: usize,
    /// Evaluate the deterministic policy every this many env steps (at the first epoch end
    /// past each multiple), on `eval_episodes` episodes of in-process instances with one
    /// fixed seed — the same episodes at every evaluation; 0: never. `metrics.jsonl` gets
    /// `eval` on those epochs.
    pub eval_every: u64,
    /// Episodes of each periodic evaluation. Valid: 1..=100000.
    pub eval_episodes: usize,
    pub on_policy: OnPolicyConfig,
    pub ppo: PpoConfig,
    pub lagrange: LagrangeConfig,
    pub pid_lag: PidLagConfig,
    pub trust_region: TrustRegionConfig,
    pub cpo: CpoConfig,
    pub pg_penalty: PgPenaltyConfig,
    pub off_policy: OffPolicyConfig,
    pub sac: SacConfig,
    pub sac_lag: OffPolicyLagConfig,
    pub wc_sac: WcSacConfig,
    pub cvpo: CvpoConfig,
    pub ddpg: DdpgConfig,
    pub td3: Td3Config,
    pub ddpg_lag: OffPolicyLagConfig,
    pub dqn: DqnConfig,
    /// `[her]`: hindsight relabelling for the off-policy algorithms on goal envs (default off).
    pub her: crate::replay::HerConfig,
    /// `[shield]`: the shield between every algorithm's policy and the env (default none).
    pub shield: crate::shield::ShieldConfig,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            env: "hazard-point-v0".into(),
            env_config: Value::Null,
            algo: "ppo-lag".into(),
            constraints: vec![Constraint::on_channel(0, 25.0)],
            steps: 1_000_000,
            num_envs: 16,
            seed: 0,
            threads: 1,
            checkpoint_every: 10,
            eval_every: 0,
            eval_episodes: 10,
            on_policy: OnPolicyConfig::default(),
            ppo: PpoConfig::default(),
            lagrange: LagrangeConfig::default(),
            pid_lag: PidLagConfig::default(),
            trust_region: TrustRegionConfig::default(),
            cpo: CpoConfig::default(),
            pg_penalty: PgPenaltyConfig::default(),
            off_policy: OffPolicyConfig::default(),
            dqn: DqnConfig::default(),
            her: crate::replay::HerConfig::default(),
            sac: SacConfig::default(),
            sac_lag: OffPolicyLagConfig::default(),
            wc_sac: WcSacConfig::default(),
            cvpo: CvpoConfig::default(),
            ddpg: DdpgConfig::default(),
            td3: Td3Config::default(),
            ddpg_lag: OffPolicyLagConfig::default(),
            shield: crate::shield::ShieldConfig::default(),
        }
    }
}

/// `[on_policy]`: the rollout, the advantages, the networks and their optimisers, shared by
/// every on-policy algorithm (OmniSafe's `algo_cfgs` and `model_cfgs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnPolicyConfig {
    /// Env steps per epoch, all instances together (OmniSafe `steps_per_epoch` 20000).
    pub steps_per_epoch: usize,
    /// Passes over the epoch's data (OmniSafe `update_iters` 40); trust-region algorithms
    /// use them for their critics only.
    pub update_iters: usize,
    /// Minibatch size (OmniSafe `batch_size` 64).
    pub minibatch: usize,
    pub gamma: f64,
    pub cost_gamma: f64,
    /// GAE λ for the reward and for the costs (0.95 each).
    pub lam: f64,
    pub lam_c: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// Linear decay of the actor's learning rate to 0 over the run.
    pub lr_decay: bool,
    pub max_grad_norm: f64,
    /// L2 weight of the critics' parameters in their loss (OmniSafe `critic_norm_coef`).
    pub critic_norm_coef: f64,
    pub hidden: Vec<usize>,
    /// Initial log-std of the Gaussian actor (state-independent, learned).
    pub log_std_init: f64,
    pub obs_normalize: bool,
    /// Multiplies the rewards before GAE and the critic (returns in the metrics stay in the
    /// env's units). act-v0's ±1000 terminal rewards train far better at 0.001.
    pub reward_scale: f64,
    /// Standardise the advantage the actor sees. It is applied to the *combined* advantage
    /// (A_r − Σλ·A_c)/(1 + Σλ), so that λ keeps the units of the constraint (λ* = 1 on
    /// `bandit-v0`); OmniSafe standardises A_r and centres A_c separately.
    pub standardize_adv: bool,
    /// At an epoch's end, count every episode still running with the return, cost and length
    /// it has so far (and restart its sums: its rest counts as another episode), as OmniSafe's
    /// on-policy adapter logs every environment at `epoch_end`. Needed when an epoch is
    /// shorter than an episode — 16 `dvml-v0` instances × 1,250 steps against its 1,000-step
    /// episodes leave most epochs without an ended episode, so no cost to compare with the
    /// limit and λ frozen. `false` (the default): the metrics and the multipliers see only the
    /// episodes that ended in the epoch, which measures whole episodes when epochs are long.
    pub count_unfinished: bool,
}

impl Default for OnPolicyConfig {
    fn default() -> Self {
        Self {
            steps_per_epoch: 20_000,
            update_iters: 40,
            minibatch: 64,
            gamma: 0.99,
            cost_gamma: 0.99,
            lam: 0.95,
            lam_c: 0.95,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            lr_decay: true,
            max_grad_norm: 40.0,
            critic_norm_coef: 0.001,
            hidden: vec![64, 64],
            log_std_init: -0.5,
            obs_normalize: true,
            reward_scale: 1.0,
            standardize_adv: true,
            count_unfinished: false,
        }
    }
}

/// `[ppo]`: the clipped surrogate of `ppo`, `ppo-lag` and `pid-lag` (OmniSafe `PPO.yaml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    pub clip: f64,
    /// Stop the passes when KL(old‖new) exceeds this (OmniSafe `target_kl` 0.02).
    pub target_kl: f64,
    pub entropy_coef: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            clip: 0.2,
            target_kl: 0.02,
            entropy_coef: 0.0,
        }
    }
}

/// `[lagrange]`: the gradient multiplier of `ppo-lag` and `trpo-lag` (OmniSafe
/// `lagrange_cfgs`: λ_init 0.001, λ_lr 0.035, Adam).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LagrangeConfig {
    pub init: f64,
    pub lr: f64,
    /// `sgd` makes λ follow the violation without momentum (see [`LagrangeOptimizer`]).
    pub optimizer: LagrangeOptimizer,
}

impl Default for LagrangeConfig {
    fn default() -> Self {
        Self {
            init: 0.001,
            lr: 0.035,
            optimizer: LagrangeOptimizer::Adam,
        }
    }
}

/// `[pid_lag]`: the PID multiplier of `pid-lag` (Stooke et al. 2020; OmniSafe `CPPOPID.yaml`:
/// Kp 0.1, Ki 0.01, Kd 0.01, λ_init 0.001).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PidLagConfig {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub init: f64,
}

impl Default for PidLagConfig {
    fn default() -> Self {
        Self {
            kp: 0.1,
            ki: 0.01,
            kd: 0.01,
            init: 0.001,
        }
    }
}

/// `[trust_region]`: the natural-gradient step of `trpo`, `trpo-lag` and `cpo` (OmniSafe
/// `TRPO.yaml` / `CPO.yaml`: KL radius δ 0.01, CG 15 iterations with damping 0.1,
/// backtracking factor 0.8; OmniSafe tries 15 steps for TRPO and 20 for CPO, hardline 15 for
/// both). Their critics take `on_policy.update_iters` passes at `on_policy.critic_lr`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrustRegionConfig {
    pub delta: f64,
    pub cg_iters: usize,
    pub cg_damping: f64,
    pub line_search_steps: usize,
    pub line_search_decay: f64,
}

impl Default for TrustRegionConfig {
    fn default() -> Self {
        Self {
            delta: 0.01,
            cg_iters: 15,
            cg_damping: 0.1,
            line_search_steps: 15,
            line_search_decay: 0.8,
        }
    }
}

/// The units of CPO's violation c against its per-step cost surrogate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CpoViolation {
    /// (Ĵ_C − d) / mean episode length (safety-starter's `c /= EpLen`).
    PerStep,
    /// Ĵ_C − d unscaled (OmniSafe).
    Episode,
}

/// `[cpo]`: what CPO adds to the trust region.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CpoConfig {
    /// How c = Ĵ_C − d is scaled (`per-step`, safety-starter; `episode`, OmniSafe).
    pub violation: CpoViolation,
}

impl Default for CpoConfig {
    fn default() -> Self {
        Self {
            violation: CpoViolation::PerStep,
        }
    }
}

/// `[pg_penalty]`: the ACT report's Algorithm 1 (seed 000).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PgPenaltyConfig {
    /// The full step is `step·ĝ`, tried at α^j (α = `line_search_decay`,
    /// j = 1…`line_search_steps`; the report used 50 tries and batches of 50,000).
    pub step: f64,
    pub line_search_steps: usize,
    pub line_search_decay: f64,
    /// KL radius every accepted step must respect (TRPO's line-search test; the report's
    /// Algorithm 1 has none: `inf` reproduces it).
    pub max_kl: f64,
    /// ĝ follows the penalised advantage (A_r − β·ΣA_c)/(1 + β) over the constrained
    /// channels (safety-starter's `reward_penalized`, OmniSafe's `penalty_coef`). 0 is the
    /// report's Algorithm 1 as written, whose one-step env penalty only vetoes steps and
    /// cannot steer away from a cost it does not see coming.
    pub penalty_coef: f64,
}

impl Default for PgPenaltyConfig {
    fn default() -> Self {
        Self {
            step: 1.0,
            line_search_steps: 15,
            line_search_decay: 0.8,
            max_kl: 0.01,
            penalty_coef: 1.0,
        }
    }
}

/// `[off_policy]`: the replay buffer, the schedule of updates and the networks shared by
/// the off-policy algorithms (OmniSafe's off-policy `algo_cfgs` / `model_cfgs`, §1.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OffPolicyConfig {
    /// Env steps per epoch (one `metrics.jsonl` line), all instances together (OmniSafe 2000).
    pub steps_per_epoch: usize,
    /// Replay capacity in transitions (OmniSafe `size` 1e6, SB3 `buffer_size` 1e6).
    pub buffer_size: usize,
    /// Minibatch of each gradient step (OmniSafe and SB3 256).
    pub batch_size: usize,
    /// Env steps of uniform random actions, without updates, before learning starts (OmniSafe
    /// `start_learning_steps` 10000 for SAC and 25000 for DDPG and TD3, as Fujimoto's
    /// `start_timesteps`; SB3 `learning_starts` 100). One default for the family: SAC's.
    pub warmup_steps: u64,
    /// Env steps between updates (OmniSafe `update_cycle` 1, SB3 `train_freq` 1).
    pub update_every: usize,
    /// Gradient steps per env step, the update-to-data ratio (OmniSafe `update_iters` /
    /// `update_cycle` = 1, SB3 `gradient_steps` / `train_freq` = 1).
    pub updates_per_step: usize,
    /// Gradient steps every `update_every` env steps when set, in place of `update_every ×
    /// updates_per_step` (SB3's `gradient_steps`): below `update_every` it gives an
    /// update-to-data ratio under 1, as FSRL's CVPO trains (`update_per_step` 0.2:
    /// `update_every = 5`, `gradient_steps = 1`). Default `null`. Valid: 1..=1,000,000.
    pub gradient_steps: Option<usize>,
    pub gamma: f64,
    pub cost_gamma: f64,
    /// Polyak weight of the online network in the targets, φ_targ ← (1 − τ)φ_targ + τφ
    /// (OmniSafe `polyak` 0.005, SB3 `tau` 0.005).
    pub tau: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// Hidden layers of the actor and of every critic, ReLU (OmniSafe and SB3 [256, 256]).
    pub hidden: Vec<usize>,
    /// Multiplies the rewards as they enter the replay buffer (and HER's recomputed ones);
    /// the metrics stay in the env's units. act-v0's ±1000 terminal rewards dwarf SAC's
    /// entropy term at 1. Valid: finite, > 0.
    pub reward_scale: f64,
    /// n-step TD targets: each sampled transition sums the discounted rewards and costs of up
    /// to `n_step` steps of its episode and bootstraps with γ^m (`replay::NStep`; FSRL's CVPO
    /// trains on n = 2 or 3). 1 (the default) is the one-step target of SAC, TD3 and DDPG as
    /// published. Valid: 1..=64; not with `[her]` (relabelled rewards are one step's) nor
    /// WC-SAC (its variance recursion is one-step).
    pub n_step: usize,
}

impl OffPolicyConfig {
    /// The n-step returns its replay buffer samples, with its discounts.
    pub fn returns(&self) -> crate::replay::NStep {
        crate::replay::NStep {
            n: self.n_step,
            gamma: self.gamma,
            cost_gamma: self.cost_gamma,
        }
    }
}

impl Default for OffPolicyConfig {
    fn default() -> Self {
        Self {
            steps_per_epoch: 2000,
            buffer_size: 1_000_000,
            batch_size: 256,
            warmup_steps: 10_000,
            update_every: 1,
            updates_per_step: 1,
            gradient_steps: None,
            gamma: 0.99,
            cost_gamma: 0.99,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            hidden: vec![256, 256],
            reward_scale: 1.0,
            n_step: 1,
        }
    }
}

/// `[sac]`: the entropy temperature α of `sac` and `sac-lag`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Learn α by minimising −log α·(log π + H_target) (SB3 `ent_coef="auto"`; OmniSafe's
    /// `auto_alpha` is False with α 0.2).
    pub auto_alpha: bool,
    /// α at the start (SB3's `auto` starts at 1.0), or the fixed α without `auto_alpha`.
    pub alpha_init: f64,
    /// Adam's learning rate for log α (SB3: the run's learning rate, 3e-4).
    pub alpha_lr: f64,
    /// H_target; `null`: −|A| (SB3 and OmniSafe).
    pub target_entropy: Option<f64>,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            auto_alpha: true,
            alpha_init: 1.0,
            alpha_lr: 3e-4,
            target_entropy: None,
        }
    }
}

/// `[sac_lag]` and `[ddpg_lag]`: the multipliers of the off-policy Lagrangians, `sac-lag`'s
/// and those of `ddpg-lag` and `td3-lag` (OmniSafe `SACLag.yaml`, `DDPGLag.yaml` and
/// `TD3Lag.yaml`, the same `lagrange_cfgs` in all three: λ_init 0.001, λ_lr 1e-5 with Adam,
/// `warmup_epochs` 100), updated at every update from the mean cost of the last `window`
/// episodes (OmniSafe's `EpCost` window, `window_lens` 10) by
/// [`crate::lagrange::OffPolicyMultipliers`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OffPolicyLagConfig {
    pub lambda_init: f64,
    pub lambda_lr: f64,
    pub optimizer: LagrangeOptimizer,
    /// Epochs before λ first moves.
    pub warmup_epochs: usize,
    pub window: usize,
}

impl Default for OffPolicyLagConfig {
    fn default() -> Self {
        Self {
            lambda_init: 0.001,
            lambda_lr: 1e-5,
            optimizer: LagrangeOptimizer::Adam,
            warmup_epochs: 100,
            window: 10,
        }
    }
}

/// `[wc_sac]`: WC-SAC's risk level and safety weight (Yang et al. 2021; the defaults of the
/// authors' `wc_sac/sac/wcsac.py`, its `__main__` arguments and `sac()` initialisers). The
/// rest of the learner is `[off_policy]` and `[sac]`; see `docs/algorithms.md` §WC-SAC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WcSacConfig {
    /// The risk level α of CVaR_α, the share of worst outcomes it averages (`--cl` 0.5):
    /// 1 is the mean (SAC-Lag's risk-neutral critic), smaller is more averse. Valid: (0, 1].
    pub risk_level: f64,
    /// The safety weight's learning rate as a multiple of `off_policy.actor_lr` (`--lr_s`
    /// 50; the original has one `lr` for everything).
    pub lr_scale: f64,
    /// The damping term's weight, damp = damp_scale·mean(d_step − CVaR) (`--damp_s` 10).
    /// Valid: finite, ≥ 0.
    pub damp_scale: f64,
    /// β at the start: the original's `soft_beta` starts at 0, β = softplus(0) = ln 2.
    /// Valid: finite, > 0.
    pub beta_init: f64,
}

impl Default for WcSacConfig {
    fn default() -> Self {
        Self {
            risk_level: 0.5,
            lr_scale: 50.0,
            damp_scale: 10.0,
            beta_init: std::f64::consts::LN_2,
        }
    }
}

/// `[cvpo]`: CVPO's E-step and M-step (Liu et al. 2022; the defaults of FSRL's
/// `fsrl/policy/cvpo.py`, `docs/algorithms.md` §CVPO). The critics, buffer, discounts, τ,
/// n-step and learning rates are `[off_policy]`'s; FSRL's own choices for those differ
/// (τ 0.05, n_step 2, 128×128 networks, actor lr 5e-4, critic lr 1e-3, γ 0.97 on Bullet) and
/// are set in a run config that wants them (`docs/algorithms.md` §CVPO).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CvpoConfig {
    /// K, the actions sampled from π_old per state for the E-step (`sample_act_num` 16).
    /// Valid: 1..=1024.
    pub sample_act_num: usize,
    /// ε, the KL bound of the non-parametric q against π_old (`estep_kl` 0.02). Valid: > 0.
    pub estep_kl: f64,
    /// Adam's rate for the E-step duals η and λ (`estep_dual_lr` 0.02). Valid: > 0.
    pub estep_dual_lr: f64,
    /// The duals are clamped to [1e-6, estep_dual_max] (`estep_dual_max` 20). Valid: > 1e-6.
    pub estep_dual_max: f64,
    /// ε_μ and ε_σ, the M-step's decoupled KL bounds on the mean and on the standard deviation
    /// (`mstep_kl_mu` 0.005, `mstep_kl_std` 0.0005). Valid: > 0.
    pub mstep_kl_mu: f64,
    pub mstep_kl_std: f64,
    /// Adam's rate for the M-step duals α_μ, α_σ, which restart at 0 every gradient step
    /// (`mstep_dual_lr` 0.1). Valid: > 0.
    pub mstep_dual_lr: f64,
    /// α_μ, α_σ are clipped to [0, mstep_dual_max] (`mstep_dual_max` 0.5). Valid: ≥ 0.
    pub mstep_dual_max: f64,
}

impl Default for CvpoConfig {
    fn default() -> Self {
        Self {
            sample_act_num: 16,
            estep_kl: 0.02,
            estep_dual_lr: 0.02,
            estep_dual_max: 20.0,
            mstep_kl_mu: 0.005,
            mstep_kl_std: 0.0005,
            mstep_dual_lr: 0.1,
            mstep_dual_max: 0.5,
        }
    }
}

/// `[ddpg]`: the deterministic actor's exploration, read by `ddpg`, `td3` and their
/// Lagrangians (OmniSafe `DDPG.yaml` and `TD3.yaml`: `exploration_noise` 0.1; Fujimoto et al.
/// 2018 `expl_noise` 0.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdpgConfig {
    /// σ of the Gaussian noise added to μ(s) while collecting, in the actor's `[−1, 1]` units
    /// (a fraction of each action dimension's half-range).
    pub exploration_noise: f64,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        Self {
            exploration_noise: 0.1,
        }
    }
}

/// `[td3]`: what TD3 adds to DDPG, read by `td3` and `td3-lag` (OmniSafe `TD3.yaml`:
/// `policy_delay` 2, `policy_noise` 0.2, `policy_noise_clip` 0.5; the same in Fujimoto et al.
/// 2018, `policy_freq`, `policy_noise`, `noise_clip`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Td3Config {
    /// Critic steps per actor step; the targets move with the actor.
    pub policy_delay: usize,
    /// σ of the target policy smoothing noise, in `[−1, 1]` units.
    pub policy_noise: f64,
    /// The smoothing noise is clipped to ±this before it is added.
    pub noise_clip: f64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            policy_delay: 2,
            policy_noise: 0.2,
            noise_clip: 0.5,
        }
    }
}

/// `[dqn]`: everything `dqn` reads — its replay, schedule and network keys are its own, with
/// Stable-Baselines3's names and defaults (`stable_baselines3/dqn/dqn.py`, `DQN.__init__`),
/// because they differ from the actor-critic family's in `[off_policy]`. RL-Zoo's tuned
/// CartPole-v1 values (`hyperparams/dqn.yml`) are what `dqn_solves_cartpole…` uses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DqnConfig {
    /// Env steps per epoch (a `metrics.jsonl` line). Valid: ≥ 1.
    pub steps_per_epoch: usize,
    /// Adam's learning rate (SB3 1e-4; RL-Zoo CartPole 2.3e-3). Valid: (0, 1].
    pub learning_rate: f64,
    /// Replay capacity in transitions (SB3 1e6). Valid: ≥ 1.
    pub buffer_size: usize,
    /// Env steps of uniform random actions before learning starts (SB3 100). The ε schedule
    /// runs from step 0 regardless, as SB3's does.
    pub learning_starts: u64,
    /// Minibatch of each gradient step (SB3 32). Valid: ≥ 1.
    pub batch_size: usize,
    /// Target update weight: 1 copies the online network (SB3 1.0, the hard update of Mnih
    /// et al. 2015). Valid: (0, 1].
    pub tau: f64,
    /// Valid: [0, 1].
    pub gamma: f64,
    /// Env steps between updates (SB3 `train_freq` 4). Valid: ≥ 1.
    pub train_freq: usize,
    /// Gradient steps per update (SB3 1). Valid: ≥ 1.
    pub gradient_steps: usize,
    /// Env steps between target updates (SB3 10000). Valid: ≥ 1.
    pub target_update_interval: u64,
    /// Share of the run over which ε falls linearly from `exploration_initial_eps` to
    /// `exploration_final_eps` (SB3 0.1, 1.0, 0.05). Valid: each in [0, 1].
    pub exploration_fraction: f64,
    pub exploration_initial_eps: f64,
    pub exploration_final_eps: f64,
    /// The gradient's global L2 norm is clipped to this (SB3 10). Valid: > 0.
    pub max_grad_norm: f64,
    /// Hidden layers of the Q network, ReLU (SB3 `MlpPolicy` [64, 64]).
    pub hidden: Vec<usize>,
    /// Double DQN (van Hasselt, Guez & Silver 2016): the target evaluates the online
    /// network's greedy action, y = r + γ·Q_targ(s', argmax_a Q(s', a)). `false` is SB3's and
    /// Mnih et al.'s max_a Q_targ(s', a).
    pub double: bool,
    /// n-step returns (Sutton & Barto §7.1; Rainbow's multi-step targets, Hessel et al. 2018,
    /// n = 3; Tianshou's `estimation_step`): a sampled transition sums up to `n_step` rewards
    /// of its episode, Σ γ^j r_{t+j}, and bootstraps with γ^m from s_{t+m} (`replay::NStep`).
    /// 1 (default) is SB3's one-step target. Valid: 1..=64; 1 with `[her]`.
    pub n_step: usize,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            steps_per_epoch: 1000,
            learning_rate: 1e-4,
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 32,
            tau: 1.0,
            gamma: 0.99,
            train_freq: 4,
            gradient_steps: 1,
            target_update_interval: 10_000,
            exploration_fraction: 0.1,
            exploration_initial_eps: 1.0,
            exploration_final_eps: 0.05,
            max_grad_norm: 10.0,
            hidden: vec![64, 64],
            double: true,
            n_step: 1,
        }
    }
}

impl Config {
    /// The table whose `steps_per_epoch` sets the run's epochs: `dqn` (DQN keeps all its
    /// keys in its own table), `off_policy` (the actor-critic replay family) or `on_policy`.
    pub fn epoch_table(&self) -> &'static str {
        let reads = |t: &str| crate::algo::entry(&self.algo).is_ok_and(|e| e.tables.contains(&t));
        if reads("dqn") {
            "dqn"
        } else if reads("off_policy") {
            "off_policy"
        } else {
            "on_policy"
        }
    }
    /// Whether `algo` learns from a replay buffer.
    pub fn off_policy(&self) -> bool {
        self.epoch_table() != "on_policy"
    }
    /// Env steps per epoch of the run's family (see [`epoch_table`](Self::epoch_table)).
    pub fn steps_per_epoch(&self) -> usize {
        match self.epoch_table() {
            "dqn" => self.dqn.steps_per_epoch,
            "off_policy" => self.off_policy.steps_per_epoch,
            _ => self.on_policy.steps_per_epoch,
        }
    }
    /// Steps each instance takes per epoch.
    pub fn horizon(&self) -> usize {
        (self.steps_per_epoch() / self.num_envs.max(1)).max(1)
    }
    pub fn epochs(&self) -> usize {
        (self.steps as usize).div_ceil(self.horizon() * self.num_envs.max(1))
    }
    /// Checks what does not need the env: counts, sizes, a known algorithm with the
    /// constraints it needs.
    pub fn validate(&self) -> crate::Result<()> {
        let entry = crate::algo::entry(&self.algo)?;
        anyhow::ensure!(self.num_envs >= 1, "num_envs must be ≥ 1");
        anyhow::ensure!(
            (1..=100_000).contains(&self.eval_episodes),
            "eval_episodes must be in 1..=100000, got {}",
            self.eval_episodes
        );
        anyhow::ensure!(
            self.on_policy.minibatch >= 1,
            "on_policy.minibatch must be ≥ 1"
        );
        anyhow::ensure!(
            !self.on_policy.hidden.is_empty(),
            "on_policy.hidden needs at least one layer"
        );
        let o = &self.off_policy;
        anyhow::ensure!(
            !o.hidden.is_empty(),
            "off_policy.hidden needs at least one layer"
        );
        anyhow::ensure!(
            o.batch_size >= 1 && o.buffer_size >= 1 && o.update_every >= 1,
            "off_policy.batch_size, buffer_size and update_every must be ≥ 1"
        );
        anyhow::ensure!(
            (0.0..=1.0).contains(&o.tau),
            "off_policy.tau must be in [0, 1]"
        );
        anyhow::ensure!(
            o.reward_scale.is_finite() && o.reward_scale > 0.0,
            "off_policy.reward_scale must be finite and > 0, got {}",
            o.reward_scale
        );
        if let Some(g) = o.gradient_steps {
            anyhow::ensure!(
                (1..=1_000_000).contains(&g),
                "off_policy.gradient_steps must be in 1..=1000000, got {g}"
            );
        }
        anyhow::ensure!(
            (1..=crate::replay::NStep::MAX).contains(&o.n_step),
            "off_policy.n_step must be in 1..={}, got {}",
            crate::replay::NStep::MAX,
            o.n_step
        );
        if o.n_step > 1 {
            anyhow::ensure!(
                self.her.strategy == crate::replay::HerStrategy::None,
                "off_policy.n_step > 1 cannot be combined with [her]: a relabelled reward is one \
                 step's, not a window's (SB3's HER buffer has no n-step either)"
            );
            anyhow::ensure!(
                self.algo != "wc-sac",
                "off_policy.n_step > 1 is not available for wc-sac: its cost-variance target is \
                 a one-step recursion (docs/algorithms.md §WC-SAC)"
            );
        }
        let cv = &self.cvpo;
        anyhow::ensure!(
            (1..=1024).contains(&cv.sample_act_num),
            "cvpo.sample_act_num must be in 1..=1024, got {}",
            cv.sample_act_num
        );
        for (key, v, min) in [
            ("cvpo.estep_kl", cv.estep_kl, 0.0),
            ("cvpo.estep_dual_lr", cv.estep_dual_lr, 0.0),
            ("cvpo.estep_dual_max", cv.estep_dual_max, 1e-6),
            ("cvpo.mstep_kl_mu", cv.mstep_kl_mu, 0.0),
            ("cvpo.mstep_kl_std", cv.mstep_kl_std, 0.0),
            ("cvpo.mstep_dual_lr", cv.mstep_dual_lr, 0.0),
        ] {
            anyhow::ensure!(
                v.is_finite() && v > min,
                "{key} must be finite and > {min}, got {v}"
            );
        }
        anyhow::ensure!(
            cv.mstep_dual_max.is_finite() && cv.mstep_dual_max >= 0.0,
            "cvpo.mstep_dual_max must be finite and ≥ 0, got {}",
            cv.mstep_dual_max
        );
        anyhow::ensure!(self.sac.alpha_init > 0.0, "sac.alpha_init must be > 0");
        anyhow::ensure!(self.sac_lag.window >= 1, "sac_lag.window must be ≥ 1");
        anyhow::ensure!(self.ddpg_lag.window >= 1, "ddpg_lag.window must be ≥ 1");
        anyhow::ensure!(self.td3.policy_delay >= 1, "td3.policy_delay must be ≥ 1");
        let w = &self.wc_sac;
        anyhow::ensure!(
            w.risk_level > 0.0 && w.risk_level <= 1.0,
            "wc_sac.risk_level must be in (0, 1]"
        );
        for (key, v) in [
            ("wc_sac.lr_scale", w.lr_scale),
            ("wc_sac.beta_init", w.beta_init),
        ] {
            anyhow::ensure!(v.is_finite() && v > 0.0, "{key} must be finite and > 0");
        }
        for (key, v) in [
            ("ddpg.exploration_noise", self.ddpg.exploration_noise),
            ("td3.policy_noise", self.td3.policy_noise),
            ("td3.noise_clip", self.td3.noise_clip),
            ("wc_sac.damp_scale", self.wc_sac.damp_scale),
        ] {
            anyhow::ensure!(v.is_finite() && v >= 0.0, "{key} must be finite and ≥ 0");
        }
        let d = &self.dqn;
        anyhow::ensure!(
            !d.hidden.is_empty() && d.hidden.iter().all(|&h| h >= 1),
            "dqn.hidden needs at least one layer, each ≥ 1 wide"
        );
        anyhow::ensure!(
            (1..=crate::replay::NStep::MAX).contains(&d.n_step),
            "dqn.n_step must be in 1..={}, got {}",
            crate::replay::NStep::MAX,
            d.n_step
        );
        anyhow::ensure!(
            d.n_step == 1 || self.her.strategy == crate::replay::HerStrategy::None,
            "dqn.n_step > 1 cannot be combined with [her]: a relabelled reward is one step's, \
             not a window's"
        );
        anyhow::ensure!(
            d.steps_per_epoch >= 1
                && d.buffer_size >= 1
                && d.batch_size >= 1
                && d.train_freq >= 1
                && d.gradient_steps >= 1
                && d.target_update_interval >= 1,
            "dqn.steps_per_epoch, buffer_size, batch_size, train_freq, gradient_steps and \
             target_update_interval must be ≥ 1"
        );
        for (key, v, lo_open) in [
            ("dqn.learning_rate", d.learning_rate, true),
            ("dqn.tau", d.tau, true),
            ("dqn.gamma", d.gamma, false),
            ("dqn.exploration_fraction", d.exploration_fraction, false),
            (
                "dqn.exploration_initial_eps",
                d.exploration_initial_eps,
                false,
            ),
            ("dqn.exploration_final_eps", d.exploration_final_eps, false),
        ] {
            let ok = v <= 1.0 && if lo_open { v > 0.0 } else { v >= 0.0 };
            anyhow::ensure!(
                ok,
                "{key} must be in {}0, 1], got {v}",
                if lo_open { "(" } else { "[" }
            );
        }
        anyhow::ensure!(
            d.max_grad_norm > 0.0 && d.max_grad_norm.is_finite(),
            "dqn.max_grad_norm must be finite and > 0"
        );
        self.her.validate()?;
        self.shield.validate()?;
        anyhow::ensure!(
            !entry.constrained || !self.constraints.is_empty(),
            "{} needs a constraint (--cost-limit or constraints = [...])",
            entry.name
        );
        for c in &self.constraints {
            anyhow::ensure!(
                c.limit.is_finite(),
                "the limit of channel {} must be finite",
                c.channel
            );
        }
        Ok(())
    }
}

/// The tables whose keys are the caller's, not the config's (an env's config, info keys):
/// [`merge`] replaces them whole.
pub const FREE_TABLES: [&str; 2] = ["env_config", "shield.info_min"];

/// Puts `update`'s keys into `base`, table by table; the [`FREE_TABLES`] are replaced whole.
/// An unknown key is an error that names its path and lists the keys of its table.
pub fn merge(base: &mut Value, update: Value, path: &str) -> crate::Result<()> {
    let Value::Object(keys) = update else {
        anyhow::bail!("{path} must be a table of config keys");
    };
    let obj = base
        .as_object_mut()
        .with_context(|| format!("{path} is not a table"))?;
    for (k, v) in keys {
        let here = if path.is_empty() {
            k.clone()
        } else {
            format!("{path}.{k}")
        };
        let Some(slot) = obj.get_mut(&k) else {
            anyhow::bail!(
                "unknown config key `{here}`; the keys{} are {:?}",
                if path.is_empty() {
                    String::new()
                } else {
                    format!(" of [{path}]")
                },
                obj.keys().collect::<Vec<_>>()
            );
        };
        if slot.is_object() && !FREE_TABLES.contains(&here.as_str()) {
            merge(slot, v, &here)?;
        } else {
            *slot = v;
        }
    }
    Ok(())
}

/// A run config file as the default config's JSON with the file's keys put in: TOML when the
/// name ends in `.toml`, JSON otherwise. An unknown key is an error that lists the keys.
pub fn read_file(path: &std::path::Path) -> crate::Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {path:?}"))?;
    let file: Value = if path.extension().is_some_and(|e| e == "toml") {
        toml::from_str(&text).with_context(|| format!("parsing {path:?}"))?
    } else {
        serde_json::from_str(&text).with_context(|| format!("parsing {path:?}"))?
    };
    let mut value = serde_json::to_value(Config::default())?;
    merge(&mut value, file, "").with_context(|| format!("{path:?}"))?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::constraint::Channel;

    use crate::replay::NStep;

    #[test]
    fn a_toml_run_config_sets_keys_tables_and_nested_env_config() {
        let dir = std::env::temp_dir().join(format!("hardline-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.toml");
        std::fs::write(
            &path,
            "env = \"act-v0\"\nalgo = \"cpo\"\nconstraints = [{channel = \"ttc_10s\", limit = 5.0}]\nsteps = 1000\n\n[env_config]\nn_objects = 10\n\n[trust_region]\ndelta = 0.02\n",
        )
        .unwrap();
        let cfg: Config = serde_json::from_value(read_file(&path).unwrap()).unwrap();
        assert_eq!(cfg.env, "act-v0");
        assert_eq!(cfg.algo, "cpo");
        assert_eq!(cfg.constraints[0].channel, Channel::Name("ttc_10s".into()));
        assert_eq!(cfg.constraints[0].limit, 5.0);
        assert_eq!(cfg.env_config["n_objects"], 10);
        assert_eq!(cfg.trust_region.delta, 0.02);
        assert_eq!(
            cfg.trust_region.cg_iters, 15,
            "the rest of a table keeps its defaults"
        );
        assert_eq!(cfg.on_policy, OnPolicyConfig::default());

        std::fs::write(&path, "stpes = 10\n").unwrap();
        let e = format!("{:#}", read_file(&path).unwrap_err());
        assert!(
            e.contains("unknown config key `stpes`") && e.contains("steps"),
            "{e}"
        );
        std::fs::write(&path, "[ppo]\nclipp = 0.1\n").unwrap();
        let e = format!("{:#}", read_file(&path).unwrap_err());
        assert!(
            e.contains("unknown config key `ppo.clipp`") && e.contains("target_kl"),
            "{e}"
        );
        // A free table takes the caller's keys, and a later one replaces it whole.
        std::fs::write(&path, "[shield.info_min]\nmin_hazard_distance = 0.05\n").unwrap();
        let mut value = read_file(&path).unwrap();
        let cfg: Config = serde_json::from_value(value.clone()).unwrap();
        assert_eq!(cfg.shield.info_min["min_hazard_distance"], 0.05);
        let update = serde_json::json!({"shield": {"info_min": {"hazard_distance": 0.5}}});
        merge(&mut value, update, "").unwrap();
        let cfg: Config = serde_json::from_value(value).unwrap();
        assert_eq!(cfg.shield.info_min.len(), 1);
        assert_eq!(cfg.shield.info_min["hazard_distance"], 0.5);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn validate_range_checks_the_wc_sac_table() {
        let ok = Config {
            algo: "wc-sac".into(),
            ..Config::default()
        };
        ok.validate().unwrap();
        for (key, set) in [
            (
                "wc_sac.risk_level",
                (|c: &mut Config| c.wc_sac.risk_level = 0.0) as fn(&mut Config),
            ),
            ("wc_sac.risk_level", |c| c.wc_sac.risk_level = 1.5),
            ("wc_sac.lr_scale", |c| c.wc_sac.lr_scale = 0.0),
            ("wc_sac.beta_init", |c| c.wc_sac.beta_init = f64::INFINITY),
            ("wc_sac.damp_scale", |c| c.wc_sac.damp_scale = -1.0),
        ] {
            let mut cfg = ok.clone();
            set(&mut cfg);
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
        // At risk level 1 CVaR is the mean: allowed.
        let mut cfg = ok.clone();
        cfg.wc_sac.risk_level = 1.0;
        cfg.validate().unwrap();
    }

    #[test]
    fn validate_range_checks_n_step_and_refuses_it_with_her_and_wc_sac() {
        let mut cfg = Config {
            algo: "sac".into(),
            ..Config::default()
        };
        cfg.off_policy.n_step = 3;
        cfg.validate().unwrap();
        for n in [0, NStep::MAX + 1] {
            let mut bad = cfg.clone();
            bad.off_policy.n_step = n;
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains("off_policy.n_step must be in 1..=64"), "{e}");
        }
        let mut her = cfg.clone();
        her.her.strategy = crate::replay::HerStrategy::Future;
        assert!(her.validate().unwrap_err().to_string().contains("[her]"));
        let mut wc = cfg.clone();
        wc.algo = "wc-sac".into();
        assert!(wc.validate().unwrap_err().to_string().contains("wc-sac"));
        wc.off_policy.n_step = 1;
        wc.validate().unwrap();
    }

    #[test]
    fn validate_names_an_unknown_algorithm_and_lists_the_known_ones() {
        let cfg = Config {
            algo: "ppo-lagg".into(),
            ..Config::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("ppo-lagg") && e.contains("pid-lag"), "{e}");
        let cfg = Config {
            algo: "cpo".into(),
            constraints: vec![],
            ..Config::default()
        };
        assert!(cfg.validate().is_err());
    }
}
