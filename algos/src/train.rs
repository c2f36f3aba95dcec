//! The training loop: collect an epoch, update the multipliers, run the policy update, log.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::config::{Algo, Config, CpoViolation};
use crate::gae::standardize;
use crate::lagrange::{Lagrange, PidLagrange};
use crate::nets::{ActionKind, ActorCritic, DEVICE};
use crate::normalize::RunningNorm;
use crate::oracle::TrainEnv;
use crate::ppo::{adam, fit_critics, update, PpoParams, UpdateData, UpdateStats};
use crate::rollout::{mean, Collector, EpisodeStats};
use crate::trpo::{step as trpo_step, TrpoParams};
use crate::Result;

/// One line of `metrics.jsonl`. Means are over the episodes that ended in the epoch (`null`
/// when none did).
#[derive(Debug, Clone, Serialize)]
pub struct EpochMetrics {
    pub epoch: usize,
    pub env_steps: u64,
    pub episodes: usize,
    pub ep_return: f64,
    /// Mean episode cost per channel.
    pub ep_cost: Vec<f64>,
    pub ep_len: f64,
    pub success_rate: f64,
    pub collision_rate: f64,
    /// λ per constrained channel, after this epoch's update (empty for `ppo`).
    pub multipliers: Vec<f64>,
    pub kl: f64,
    pub entropy: f64,
    pub policy_passes: usize,
    pub actor_loss: f64,
    pub critic_loss: f64,
    /// Trust-region algorithms: the accepted backtracking exponent (`null`: step rejected).
    pub line_search_step: Option<usize>,
    /// CPO's optimisation case (0: infeasible recovery … 4: no cost gradient).
    pub cpo_case: Option<u8>,
    /// Env steps per second of the rollout phase (stepping + acting).
    pub env_steps_per_s: f64,
    pub rollout_time_s: f64,
    pub update_time_s: f64,
}

enum Multiplier {
    Grad(Lagrange),
    Pid(PidLagrange),
}

impl Multiplier {
    fn update(&mut self, cost: f64) -> f64 {
        match self {
            Multiplier::Grad(l) => l.update(cost),
            Multiplier::Pid(p) => p.update(cost),
        }
    }
    fn value(&self) -> f64 {
        match self {
            Multiplier::Grad(l) => l.lambda,
            Multiplier::Pid(p) => p.lambda,
        }
    }
}

/// A training run over any [`VecEnv`].
pub struct Trainer {
    pub cfg: Config,
    pub env: Box<dyn TrainEnv>,
    pub ac: ActorCritic,
    pub collector: Collector,
    actor_opt: AdamW,
    critic_opt: AdamW,
    multipliers: Vec<Multiplier>,
    rng: ChaCha8Rng,
    pub epoch: usize,
    pub env_steps: u64,
    /// Every episode that ended so far.
    pub history: EpisodeStats,
    /// CPO's last (episode cost, episode length), for epochs in which no episode ended.
    last_cpo_cost: Option<(f64, f64)>,
}

impl Trainer {
    pub fn new(cfg: Config, mut env: Box<dyn TrainEnv>) -> Result<Self> {
        cfg.validate()?;
        anyhow::ensure!(
            env.num_envs() == cfg.num_envs,
            "the VecEnv has {} instances, the config says {}",
            env.num_envs(),
            cfg.num_envs
        );
        let spec = env.spec().clone();
        anyhow::ensure!(
            !cfg.algo.is_constrained() || cfg.cost_limits.len() <= spec.num_costs(),
            "{} cost limits given, `{}` has {} cost channel(s): {:?}",
            cfg.cost_limits.len(),
            spec.id,
            spec.num_costs(),
            spec.cost_channels
        );
        let action = ActionKind::of(&spec.action_space)?;
        let ac = ActorCritic::new(
            spec.obs_dim(),
            action,
            spec.num_costs(),
            &cfg.hidden,
            cfg.log_std_init,
            cfg.seed,
        )?;
        let actor_opt = adam(ac.actor.vars(), cfg.actor_lr)?;
        let critic_opt = adam(ac.critic_vars(), cfg.critic_lr)?;
        let multipliers = match cfg.algo {
            Algo::Ppo | Algo::Trpo | Algo::Cpo | Algo::PgPenalty => vec![],
            Algo::PpoLag | Algo::TrpoLag => cfg
                .cost_limits
                .iter()
                .map(|&d| {
                    let mut l = Lagrange::new(d, cfg.lagrange_init, cfg.lagrange_lr);
                    l.optimizer = cfg.lagrange_optimizer;
                    Multiplier::Grad(l)
                })
                .collect(),
            Algo::PidLag => cfg
                .cost_limits
                .iter()
                .map(|&d| {
                    Multiplier::Pid(PidLagrange::new(
                        d,
                        cfg.pid_kp,
                        cfg.pid_ki,
                        cfg.pid_kd,
                        cfg.lagrange_init,
                    ))
                })
                .collect(),
        };
        let mut collector = Collector::new(&spec, cfg.num_envs, cfg.obs_normalize);
        collector.reward_scale = cfg.reward_scale as f32;
        collector.reset(env.as_mut(), cfg.seed)?;
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed_0f_a9e47),
            cfg,
            env,
            ac,
            collector,
            actor_opt,
            critic_opt,
            multipliers,
            epoch: 0,
            env_steps: 0,
            history: EpisodeStats::default(),
            last_cpo_cost: None,
        })
    }

    pub fn multipliers(&self) -> Vec<f64> {
        self.multipliers.iter().map(|m| m.value()).collect()
    }

    /// Collects one epoch and updates the multipliers and the networks.
    pub fn epoch(&mut self) -> Result<EpochMetrics> {
        let cfg = &self.cfg;
        let t = cfg.horizon();
        if cfg.lr_decay {
            let frac = 1.0 - self.epoch as f64 / cfg.epochs().max(1) as f64;
            self.actor_opt
                .set_learning_rate(cfg.actor_lr * frac.max(0.0));
        }
        let start = Instant::now();
        let mut stats = EpisodeStats::default();
        let rollout = self.collector.collect(
            self.env.as_mut(),
            &self.ac,
            t,
            &mut self.rng,
            &mut stats,
            cfg.algo == Algo::PgPenalty,
        )?;
        let rollout_time = start.elapsed().as_secs_f64();
        let steps = (t * cfg.num_envs) as u64;
        self.env_steps += steps;

        let update_start = Instant::now();
        // 1. The multipliers, from the episodic cost, before the policy update.
        for (c, m) in self.multipliers.iter_mut().enumerate() {
            if let Some(cost) = stats.mean_cost(c) {
                m.update(cost);
            }
        }
        // 2. Advantages: A = (A_r − Σλ_c·A_c)/(1 + Σλ_c), then standardised.
        let a = rollout.advantages(
            cfg.gamma as f32,
            cfg.lam as f32,
            cfg.cost_gamma as f32,
            cfg.lam_c as f32,
        );
        let lambdas: Vec<f64> = if cfg.algo == Algo::PgPenalty {
            vec![cfg.penalty_coef; cfg.cost_limits.len()]
        } else {
            self.multipliers.iter().map(|m| m.value()).collect()
        };
        let total: f64 = lambdas.iter().sum();
        let mut adv: Vec<f32> = a.adv.clone();
        if !lambdas.is_empty() {
            for (k, v) in adv.iter_mut().enumerate() {
                let penalty: f64 = lambdas
                    .iter()
                    .enumerate()
                    .map(|(c, l)| l * a.cost_adv[c][k] as f64)
                    .sum();
                *v = ((*v as f64 - penalty) / (1.0 + total)) as f32;
            }
        }
        if cfg.standardize_adv {
            standardize(&mut adv);
        }
        let data = UpdateData::new(&self.ac, &rollout, &adv, &a.ret, &a.cost_ret)?;
        let params = PpoParams {
            update_iters: cfg.update_iters,
            minibatch: cfg.minibatch,
            clip: cfg.clip,
            target_kl: cfg.target_kl,
            max_grad_norm: cfg.max_grad_norm,
            critic_norm_coef: cfg.critic_norm_coef,
            entropy_coef: cfg.entropy_coef,
        };
        let (u, line_search_step, cpo_case) = if cfg.algo == Algo::PgPenalty {
            let step = crate::pg_penalty::step(
                &self.ac,
                self.env.as_mut(),
                &rollout,
                &data,
                &crate::pg_penalty::PgParams {
                    step: cfg.pg_step,
                    decay: cfg.line_search_decay,
                    iters: cfg.line_search_steps,
                    channels: cfg.cost_limits.len(),
                    max_kl: cfg.delta,
                    seed: cfg.seed.wrapping_add(self.epoch as u64),
                },
            )?;
            let critic_loss = fit_critics(
                &self.ac,
                &mut self.critic_opt,
                &data,
                &params,
                &mut self.rng,
            )?;
            let u = UpdateStats {
                kl: step.kl,
                entropy: step.entropy,
                passes: 1,
                actor_loss: step.penalty,
                critic_loss,
            };
            (u, Some(step.accepted), None)
        } else if cfg.algo.is_trust_region() {
            let tp = TrpoParams {
                target_kl: cfg.delta,
                cg_iters: cfg.cg_iters,
                cg_damping: cfg.cg_damping,
                line_search_steps: cfg.line_search_steps,
                line_search_decay: cfg.line_search_decay,
            };
            let cost = if cfg.algo == Algo::Cpo {
                // One constraint: the constrained channels summed, advantages centred. c is
                // safety-starter's (Achiam's own code): (Ĵ_C − d) / mean episode length, the
                // violation per step, in the units of the per-step surrogate b differentiates.
                // OmniSafe's unscaled c against that per-step b put the hazard robot into
                // bang-bang case 3 / case 0 (infeasible recovery) epochs around the limit.
                let k = cfg.cost_limits.len();
                let mut adv_c: Vec<f32> = (0..adv.len())
                    .map(|i| (0..k).map(|c| a.cost_adv[c][i]).sum())
                    .collect();
                let m = adv_c.iter().map(|&x| x as f64).sum::<f64>() / adv_c.len().max(1) as f64;
                adv_c.iter_mut().for_each(|x| *x -= m as f32);
                let ep_cost: Option<f64> = (0..k).map(|c| stats.mean_cost(c)).sum();
                let ep_len = mean(&stats.lengths.iter().map(|&l| l as f64).collect::<Vec<_>>());
                let (ep_cost, ep_len) = match (ep_cost, ep_len) {
                    (Some(c), Some(l)) => (c, l),
                    _ => self.last_cpo_cost.unwrap_or((0.0, t as f64)),
                };
                self.last_cpo_cost = Some((ep_cost, ep_len));
                let limit: f64 = cfg.cost_limits.iter().sum();
                let c = match cfg.cpo_violation {
                    CpoViolation::PerStep => (ep_cost - limit) / ep_len.max(1.0),
                    CpoViolation::Episode => ep_cost - limit,
                };
                Some((Tensor::from_vec(adv_c, adv.len(), &DEVICE)?, c))
            } else {
                None
            };
            let t = trpo_step(
                &self.ac,
                &data,
                &data.adv,
                cost.as_ref().map(|(t, c)| (t, *c)),
                &tp,
            )?;
            let critic_loss = fit_critics(
                &self.ac,
                &mut self.critic_opt,
                &data,
                &params,
                &mut self.rng,
            )?;
            let u = UpdateStats {
                kl: t.kl,
                entropy: t.entropy,
                passes: 1,
                actor_loss: 0.0,
                critic_loss,
            };
            (u, Some(t.accepted), t.case)
        } else {
            let u = update(
                &self.ac,
                &mut self.actor_opt,
                &mut self.critic_opt,
                &data,
                &params,
                &mut self.rng,
            )?;
            (u, None, None)
        };
        let update_time = update_start.elapsed().as_secs_f64();

        let nc = self.env.spec().num_costs();
        let rate = |v: &[bool]| {
            mean(&v.iter().map(|&b| b as u8 as f64).collect::<Vec<_>>()).unwrap_or(f64::NAN)
        };
        let m = EpochMetrics {
            epoch: self.epoch,
            env_steps: self.env_steps,
            episodes: stats.len(),
            ep_return: stats.mean_return().unwrap_or(f64::NAN),
            ep_cost: (0..nc)
                .map(|c| stats.mean_cost(c).unwrap_or(f64::NAN))
                .collect(),
            ep_len: mean(&stats.lengths.iter().map(|&l| l as f64).collect::<Vec<_>>())
                .unwrap_or(f64::NAN),
            success_rate: rate(&stats.successes),
            collision_rate: rate(&stats.collisions),
            multipliers: self.multipliers(),
            kl: u.kl,
            entropy: u.entropy,
            policy_passes: u.passes,
            actor_loss: u.actor_loss,
            critic_loss: u.critic_loss,
            line_search_step: line_search_step.flatten(),
            cpo_case,
            env_steps_per_s: steps as f64 / rollout_time.max(1e-9),
            rollout_time_s: rollout_time,
            update_time_s: update_time,
        };
        self.history.returns.extend(stats.returns);
        self.history.costs.extend(stats.costs);
        self.history.lengths.extend(stats.lengths);
        self.history.successes.extend(stats.successes);
        self.history.collisions.extend(stats.collisions);
        self.epoch += 1;
        Ok(m)
    }

    /// Trains for `cfg.steps`; with `out`, writes there `config.json`, `metrics.jsonl` (a
    /// line per epoch), `checkpoint.safetensors` (the latest), `checkpoints/epoch-NNNNN.safetensors`
    /// every `cfg.checkpoint_every` epochs and `curves.png`. `on_epoch` sees every epoch's
    /// metrics.
    pub fn train(
        &mut self,
        out: Option<&Path>,
        mut on_epoch: impl FnMut(&EpochMetrics),
    ) -> Result<Vec<EpochMetrics>> {
        let mut log = match out {
            Some(dir) => {
                std::fs::create_dir_all(dir.join("checkpoints"))?;
                std::fs::write(
                    dir.join("config.json"),
                    serde_json::to_string_pretty(&self.cfg)?,
                )?;
                Some(std::io::BufWriter::new(std::fs::File::create(
                    dir.join("metrics.jsonl"),
                )?))
            }
            None => None,
        };
        let mut all = vec![];
        while self.env_steps < self.cfg.steps {
            let m = self.epoch()?;
            if let Some(log) = &mut log {
                writeln!(log, "{}", serde_json::to_string(&m)?)?;
                log.flush()?;
            }
            on_epoch(&m);
            all.push(m);
            let every = self.cfg.checkpoint_every;
            if let Some(dir) = out.filter(|_| every > 0 && self.epoch % every == 0) {
                self.save(&dir.join(format!("checkpoints/epoch-{:05}.safetensors", self.epoch)))?;
                self.save(&dir.join("checkpoint.safetensors"))?;
                self.plot(&dir.join("curves.png"), &all)?;
            }
        }
        if let Some(dir) = out {
            self.save(&dir.join("checkpoint.safetensors"))?;
            self.plot(&dir.join("curves.png"), &all)?;
        }
        Ok(all)
    }

    /// Draws the learning curves so far.
    pub fn plot(&self, path: &Path, metrics: &[EpochMetrics]) -> Result<()> {
        let spec = self.env.spec();
        let title = format!(
            "{} · {} · seed {}",
            spec.id,
            self.cfg.algo.name(),
            self.cfg.seed
        );
        let limits = if self.cfg.algo.is_constrained() {
            &self.cfg.cost_limits[..]
        } else {
            &[]
        };
        crate::plot::learning_curves(path, &title, metrics, &spec.cost_channels, limits)
    }

    /// Saves the networks and the observation normaliser.
    pub fn save(&self, path: &Path) -> Result<()> {
        self.ac
            .save(path, &norm_tensors(self.collector.norm.as_ref())?)
    }
}

fn norm_tensors(norm: Option<&RunningNorm>) -> Result<BTreeMap<String, Tensor>> {
    let mut m = BTreeMap::new();
    if let Some(n) = norm {
        let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        m.insert("obs_norm.mean".into(), Tensor::new(f(&n.mean), &DEVICE)?);
        m.insert("obs_norm.var".into(), Tensor::new(f(&n.var), &DEVICE)?);
        m.insert(
            "obs_norm.count".into(),
            Tensor::new(&[n.count as f32], &DEVICE)?,
        );
    }
    Ok(m)
}

/// Rebuilds the normaliser saved by [`Trainer::save`] (`None` when the run had none).
pub fn norm_from(extra: &BTreeMap<String, Tensor>) -> Result<Option<RunningNorm>> {
    let Some(mean) = extra.get("obs_norm.mean") else {
        return Ok(None);
    };
    let mean: Vec<f32> = mean.to_vec1()?;
    let var: Vec<f32> = extra
        .get("obs_norm.var")
        .ok_or_else(|| anyhow::anyhow!("checkpoint lacks obs_norm.var"))?
        .to_vec1()?;
    let mut n = RunningNorm::new(mean.len());
    n.mean = mean.iter().map(|&x| x as f64).collect();
    n.var = var.iter().map(|&x| x as f64).collect();
    if let Some(c) = extra.get("obs_norm.count") {
        n.count = c.to_vec1::<f32>()?[0] as f64;
    }
    Ok(Some(n))
}

/// Runs `episodes` episodes of the trained actor on `env` (every instance in parallel) and
/// returns their statistics; [`crate::eval::run`] also gives the safety margins.
pub fn evaluate(
    ac: &ActorCritic,
    norm: Option<&RunningNorm>,
    env: &mut dyn TrainEnv,
    episodes: usize,
    deterministic: bool,
    seed: u64,
) -> Result<EpisodeStats> {
    let policy = crate::eval::Policy::Net {
        ac,
        norm,
        deterministic,
    };
    Ok(crate::eval::run(&policy, env, episodes, seed)?.episodes)
}
