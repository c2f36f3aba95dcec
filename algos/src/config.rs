//! The resolved run config. Defaults follow OmniSafe's on-policy configs
//! (`omnisafe/configs/on-policy/{PPO,PPOLag,CPPOPID}.yaml`, see
//! `shared/reference/safe-rl-algorithms.md` §1.1) except where noted.

use anyhow::Context;
use serde::{Deserialize, Serialize};
use serde_json::Value;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// PPO-clip, unconstrained (costs are logged, not optimised).
    Ppo,
    /// PPO with a Lagrange multiplier per constrained cost channel, Adam on −λ(Ĵ_C − d).
    PpoLag,
    /// PPO with the PID Lagrangian of Stooke et al. 2020 (OmniSafe CPPOPID).
    PidLag,
    /// TRPO: natural gradient by CG on the exact Fisher-vector product, backtracking search.
    Trpo,
    /// TRPO on (A_r − Σλ·A_c)/(1 + Σλ) with the PPO-Lag multiplier update.
    TrpoLag,
    /// CPO (Achiam et al. 2017), the full case analysis; several constrained channels are
    /// summed into one constraint (Σ costs ≤ Σ limits), as OmniSafe's single-constraint CPO.
    Cpo,
    /// The ACT report's Algorithm 1 (seed 000): a policy-gradient step θ + α^j·ĝ, the smallest
    /// j that improves the surrogate and does not raise the penalty, which the env itself
    /// computes with `Env::cost` at the batch's snapshots for actions of the candidate policy;
    /// ĝ follows the advantage penalised by `penalty_coef`.
    PgPenalty,
}

impl Algo {
    pub fn name(self) -> &'static str {
        match self {
            Algo::Ppo => "ppo",
            Algo::PpoLag => "ppo-lag",
            Algo::PidLag => "pid-lag",
            Algo::Trpo => "trpo",
            Algo::TrpoLag => "trpo-lag",
            Algo::Cpo => "cpo",
            Algo::PgPenalty => "pg-penalty",
        }
    }
    pub fn is_constrained(self) -> bool {
        !matches!(self, Algo::Ppo | Algo::Trpo)
    }
    /// TRPO, TRPO-Lag and CPO: a trust-region step instead of PPO's clipped passes.
    pub fn is_trust_region(self) -> bool {
        matches!(self, Algo::Trpo | Algo::TrpoLag | Algo::Cpo)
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

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub env: String,
    /// The env's config (JSON); `null` = the env's defaults.
    pub env_config: Value,
    pub algo: Algo,
    /// One limit per constrained cost channel, channels 0, 1, … in order; channels past the
    /// list are logged only. OmniSafe: 25.
    pub cost_limits: Vec<f64>,
    /// Total env steps (all instances together).
    pub steps: u64,
    pub num_envs: usize,
    pub seed: u64,
    /// Env steps per epoch, all instances together (OmniSafe `steps_per_epoch` 20000).
    pub steps_per_epoch: usize,
    /// Passes over the epoch's data (OmniSafe `update_iters` 40).
    pub update_iters: usize,
    /// Minibatch size (OmniSafe `batch_size` 64).
    pub minibatch: usize,
    /// Stop the passes when KL(old‖new) exceeds this (OmniSafe `target_kl` 0.02).
    pub target_kl: f64,
    pub clip: f64,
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
    pub entropy_coef: f64,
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
    /// Lagrange (PPO-Lag, TRPO-Lag): λ_init 0.001, λ_lr 0.035, Adam (OmniSafe); `sgd` makes
    /// λ follow the violation without momentum (see [`crate::lagrange::LagrangeOptimizer`]).
    pub lagrange_init: f64,
    pub lagrange_lr: f64,
    pub lagrange_optimizer: crate::lagrange::LagrangeOptimizer,
    /// PID-Lag: Kp 0.1, Ki 0.01, Kd 0.01 (OmniSafe CPPOPID).
    pub pid_kp: f64,
    pub pid_ki: f64,
    pub pid_kd: f64,
    /// Trust-region algorithms: KL radius δ (OmniSafe 0.01), CG iterations 15, damping 0.1,
    /// backtracking tries (OmniSafe: TRPO 15, CPO 20) of factor 0.8. Their critics take
    /// `update_iters` passes of `minibatch` Adam steps at `critic_lr`.
    pub delta: f64,
    pub cg_iters: usize,
    pub cg_damping: f64,
    pub line_search_steps: usize,
    pub line_search_decay: f64,
    /// CPO: how c = Ĵ_C − d is scaled (`per-step`, safety-starter; `episode`, OmniSafe).
    pub cpo_violation: CpoViolation,
    /// PG-penalty: the full step is `pg_step·ĝ`, tried at α^j (α = `line_search_decay`,
    /// j = 1…`line_search_steps`; the report used 50 tries and batches of 50,000).
    pub pg_step: f64,
    /// PG-penalty: ĝ follows the penalised advantage (A_r − β·ΣA_c)/(1 + β) over the
    /// constrained channels (safety-starter's `reward_penalized`, OmniSafe's `penalty_coef`).
    /// 0 is the report's Algorithm 1 as written, whose one-step env penalty only vetoes steps
    /// and cannot steer away from a cost it does not see coming.
    pub penalty_coef: f64,
    /// Threads of candle's CPU kernels (its rayon pool): 1 measured fastest for 64×64 MLPs.
    pub threads: usize,
    /// Write a checkpoint (and redraw `curves.png`) every this many epochs; 0: only at the end.
    pub checkpoint_every: usize,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            env: "hazard-point-v0".into(),
            env_config: Value::Null,
            algo: Algo::PpoLag,
            cost_limits: vec![25.0],
            steps: 1_000_000,
            num_envs: 16,
            seed: 0,
            steps_per_epoch: 20_000,
            update_iters: 40,
            minibatch: 64,
            target_kl: 0.02,
            clip: 0.2,
            gamma: 0.99,
            cost_gamma: 0.99,
            lam: 0.95,
            lam_c: 0.95,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            lr_decay: true,
            max_grad_norm: 40.0,
            critic_norm_coef: 0.001,
            entropy_coef: 0.0,
            hidden: vec![64, 64],
            log_std_init: -0.5,
            obs_normalize: true,
            reward_scale: 1.0,
            standardize_adv: true,
            lagrange_init: 0.001,
            lagrange_lr: 0.035,
            lagrange_optimizer: crate::lagrange::LagrangeOptimizer::Adam,
            pid_kp: 0.1,
            pid_ki: 0.01,
            pid_kd: 0.01,
            delta: 0.01,
            cg_iters: 15,
            cg_damping: 0.1,
            line_search_steps: 15,
            line_search_decay: 0.8,
            cpo_violation: CpoViolation::PerStep,
            pg_step: 1.0,
            penalty_coef: 1.0,
            threads: 1,
            checkpoint_every: 10,
        }
    }
}

impl Config {
    /// Steps each instance takes per epoch.
    pub fn horizon(&self) -> usize {
        (self.steps_per_epoch / self.num_envs.max(1)).max(1)
    }
    pub fn epochs(&self) -> usize {
        (self.steps as usize).div_ceil(self.horizon() * self.num_envs.max(1))
    }
    pub fn validate(&self) -> crate::Result<()> {
        anyhow::ensure!(self.num_envs >= 1, "num_envs must be ≥ 1");
        anyhow::ensure!(self.minibatch >= 1, "minibatch must be ≥ 1");
        anyhow::ensure!(!self.hidden.is_empty(), "hidden needs at least one layer");
        anyhow::ensure!(
            !self.algo.is_constrained() || !self.cost_limits.is_empty(),
            "{} needs a cost limit",
            self.algo.name()
        );
        Ok(())
    }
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
    let Value::Object(keys) = file else {
        anyhow::bail!("{path:?} must hold a table of config keys");
    };
    let mut value = serde_json::to_value(Config::default())?;
    let obj = value
        .as_object_mut()
        .expect("Config serialises to an object");
    for (k, v) in keys {
        anyhow::ensure!(
            obj.contains_key(&k),
            "{path:?}: unknown config key `{k}`; the keys are {:?}",
            obj.keys().collect::<Vec<_>>()
        );
        obj.insert(k, v);
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_toml_run_config_sets_keys_and_nested_env_config() {
        let dir = std::env::temp_dir().join(format!("hardline-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.toml");
        std::fs::write(
            &path,
            "env = \"act-v0\"\nalgo = \"cpo\"\ncost_limits = [5.0]\nsteps = 1000\n\n[env_config]\nn_objects = 10\n",
        )
        .unwrap();
        let cfg: Config = serde_json::from_value(read_file(&path).unwrap()).unwrap();
        assert_eq!(cfg.env, "act-v0");
        assert_eq!(cfg.algo, Algo::Cpo);
        assert_eq!(cfg.cost_limits, vec![5.0]);
        assert_eq!(cfg.env_config["n_objects"], 10);
        assert_eq!(cfg.minibatch, Config::default().minibatch);

        std::fs::write(&path, "stpes = 10\n").unwrap();
        let e = read_file(&path).unwrap_err().to_string();
        assert!(
            e.contains("unknown config key `stpes`") && e.contains("steps"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
