//! The training loop: collect, update, log the epoch's metrics, checkpoint.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use candle_core::Tensor;
use hardline_envs::{QueryVecEnv, VecEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::algo::UpdateReport;
use crate::algo::{Algorithm, Collection, Experience, UpdateInput};
use crate::config::Config;
use crate::constraint::Constraints;
use crate::nets::{save_params, Act, DEVICE};
use crate::normalize::RunningNorm;
use crate::replay::{Her, NStep, ReplayBuffer};
use crate::rollout::{mean, Collector, EpisodeStats};
use crate::shield::{Shield, ShieldCounts};
use crate::Result;

/// One line of `metrics.jsonl`. Means are over the episodes that ended in the epoch (`null`
/// when none did), and with `on_policy.count_unfinished` over those cut by the epoch's end
/// too; a metric the env does not have is `null`.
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
    /// The mean of each of the spec's task metrics (a rate for a flag), by info key.
    pub task: BTreeMap<String, f64>,
    /// How many of `episodes` were cut by the epoch's end (`on_policy.count_unfinished`).
    pub unfinished_episodes: usize,
    /// Episodes lost with their server this epoch (failover, `Batch::lost`): not in
    /// `episodes`; and their steps, the lost step included. Finished, unfinished-at-the-end
    /// and lost episodes together hold every step of the run.
    pub lost_episodes: usize,
    pub lost_steps: u64,
    /// λ per constrained channel, after this epoch's update (empty for `ppo`).
    pub multipliers: Vec<f64>,
    /// On-policy only (`null` off-policy).
    pub kl: f64,
    /// Off-policy: −mean log π of the actor's samples.
    pub entropy: f64,
    /// Passes over the epoch's data; off-policy, the epoch's gradient steps.
    pub policy_passes: usize,
    pub actor_loss: f64,
    pub critic_loss: f64,
    /// Trust-region algorithms: the accepted backtracking exponent (`null`: step rejected).
    pub line_search_step: Option<usize>,
    /// CPO's optimisation case (0: infeasible recovery … 4: no cost gradient).
    pub cpo_case: Option<u8>,
    /// SAC's entropy temperature α after the epoch's last update (absent on-policy).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub alpha: Option<f64>,
    /// Steps of this epoch with a positive cost, per channel (every transition, whether or
    /// not its episode ended), and the same since the run began.
    pub violating_steps: Vec<u64>,
    pub run_violating_steps: Vec<u64>,
    /// What the shield did this epoch (absent without one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shield: Option<ShieldCounts>,
    /// The periodic evaluation of the deterministic policy (`eval_every`), on the epochs
    /// that ran one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eval: Option<EvalMetrics>,
    /// Env steps per second of the rollout phase (stepping + acting).
    pub env_steps_per_s: f64,
    pub rollout_time_s: f64,
    pub update_time_s: f64,
}

/// One periodic evaluation: the deterministic policy on the run's fixed evaluation episodes.
#[derive(Debug, Clone, Serialize)]
pub struct EvalMetrics {
    pub episodes: usize,
    pub ep_return: f64,
    /// Mean episode cost per channel.
    pub ep_cost: Vec<f64>,
    /// Share of episodes with `success` (NaN, written `null`, when the env has none).
    pub success_rate: f64,
    /// The mean of each of the spec's task metrics (a rate for a flag), by info key.
    pub task: BTreeMap<String, f64>,
}

/// Seeds the periodic evaluation's episodes (XORed with the run's seed).
const EVAL_SEED: u64 = 0xe7a1_5eed;

/// A training run over any [`QueryVecEnv`]: collect → update → metrics → checkpoint. What is
/// collected and how it is learned from is the algorithm's business ([`Algorithm`]).
pub struct Trainer {
    pub cfg: Config,
    pub env: Box<dyn QueryVecEnv>,
    pub algo: Box<dyn Algorithm>,
    pub constraints: Constraints,
    pub collector: Collector,
    rng: ChaCha8Rng,
    pub epoch: usize,
    pub env_steps: u64,
    /// Every episode that ended so far.
    pub history: EpisodeStats,
    /// Whether the "no episode ended" warning has been printed.
    warned_empty: bool,
    /// Off-policy: the replay buffer (made at the first epoch), the env steps since the last
    /// update and the episodes that ended since then.
    pub replay: Option<ReplayBuffer>,
    /// Off-policy with `[her]` on: the relabelling.
    her: Option<Her>,
    /// The periodic evaluation's instances (made at the first evaluation) and the env steps
    /// of the last one.
    eval_env: Option<hardline_envs::LocalVecEnv>,
    last_eval: u64,
    pending_steps: usize,
    /// The fraction of a gradient step owed but not yet taken, in units of 1/`update_every`
    /// (a ratio under 1, `gradient_steps < update_every`, carries it to the next update).
    update_credit: usize,
    pending_episodes: EpisodeStats,
}

/// The means of an epoch's off-policy update reports.
#[derive(Default)]
struct ReportMean {
    calls: usize,
    sum: UpdateReport,
}

impl ReportMean {
    fn add(&mut self, u: &UpdateReport) {
        self.calls += 1;
        self.sum.entropy += u.entropy;
        self.sum.actor_loss += u.actor_loss;
        self.sum.critic_loss += u.critic_loss;
        self.sum.passes += u.passes;
        self.sum.alpha = u.alpha;
    }

    /// NaN losses when no update ran (the warm-up).
    fn mean(self) -> UpdateReport {
        let k = self.calls as f64;
        let m = |x: f64| if self.calls == 0 { f64::NAN } else { x / k };
        UpdateReport {
            kl: f64::NAN,
            entropy: m(self.sum.entropy),
            passes: self.sum.passes,
            actor_loss: m(self.sum.actor_loss),
            critic_loss: m(self.sum.critic_loss),
            alpha: self.sum.alpha,
            ..UpdateReport::default()
        }
    }
}

impl Trainer {
    pub fn new(cfg: Config, mut env: Box<dyn QueryVecEnv>) -> Result<Self> {
        cfg.validate()?;
        anyhow::ensure!(
            env.num_envs() == cfg.num_envs,
            "the VecEnv has {} instances, the config says {}",
            env.num_envs(),
            cfg.num_envs
        );
        let spec = env.spec().clone();
        let constraints = if crate::algo::entry(&cfg.algo)?.constrained {
            Constraints::resolve(&cfg.constraints, &spec)?
        } else {
            Constraints::default()
        };
        let algo = crate::algo::build(&cfg, &spec, &constraints)?;
        // Observation normalisation is the on-policy family's (`on_policy.obs_normalize`).
        let on_policy = matches!(algo.collection(), Collection::Epoch { .. });
        let mut collector = Collector::new(
            &spec,
            cfg.num_envs,
            on_policy && cfg.on_policy.obs_normalize,
        );
        collector.reward_scale = cfg.on_policy.reward_scale as f32;
        // The shield keeps the run's constrained channels (whatever the algorithm is).
        let constrained: Vec<usize> = Constraints::resolve(&cfg.constraints, &spec)
            .map(|c| c.iter().map(|c| c.index).collect())
            .unwrap_or_default();
        collector.shield = Shield::new(&cfg.shield, &spec, &constrained)?;
        if let Some(shield) = &mut collector.shield {
            // The safety layer fits its models on random-action transitions first (the
            // collector's reset below starts the run afresh).
            shield.pretrain(env.as_mut(), cfg.seed)?;
        }
        collector.reset(env.as_mut(), cfg.seed)?;
        let her = Her::new(&cfg.her, &spec, cfg.num_envs)?;
        anyhow::ensure!(
            her.is_none() || !on_policy,
            "her.strategy is for the off-policy algorithms; {} learns on-policy",
            cfg.algo
        );
        if her.is_some() {
            // Refuse a non-goal env before training rather than at the first update.
            env.compute_reward(&[], &[], &mut [])
                .map_err(|e| anyhow::anyhow!("her.strategy needs compute_reward: {e}"))?;
        }
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x05ee_d0fa_9e47),
            cfg,
            env,
            algo,
            constraints,
            collector,
            epoch: 0,
            env_steps: 0,
            history: EpisodeStats::default(),
            warned_empty: false,
            replay: None,
            her,
            eval_env: None,
            last_eval: 0,
            pending_steps: 0,
            update_credit: 0,
            pending_episodes: EpisodeStats::default(),
        })
    }

    /// The trained actor.
    pub fn policy(&self) -> &dyn Act {
        self.algo.policy()
    }

    pub fn multipliers(&self) -> Vec<f64> {
        self.algo.multipliers()
    }

    /// Collects one epoch and lets the algorithm learn from it.
    pub fn epoch(&mut self) -> Result<EpochMetrics> {
        self.algo.begin_epoch(self.epoch, self.cfg.epochs());
        let start = Instant::now();
        let mut stats = EpisodeStats::default();
        let violations_before = self.collector.violating_steps.clone();
        let shield_before = self.collector.shield.as_ref().map(|s| s.counts);
        let (steps, u, update_time) = match self.algo.collection() {
            Collection::Epoch { snapshots } => {
                let t = self.cfg.horizon();
                let ac = self.algo.actor_critic().ok_or_else(|| {
                    anyhow::anyhow!(
                        "{} collects epochs but has no actor-critic",
                        self.algo.name()
                    )
                })?;
                let rollout = self.collector.collect(
                    self.env.as_mut(),
                    ac,
                    t,
                    &mut self.rng,
                    &mut stats,
                    snapshots,
                )?;
                if self.cfg.on_policy.count_unfinished {
                    self.collector.close_unfinished(&mut stats);
                } else if stats.is_empty() && !self.constraints.is_empty() && !self.warned_empty {
                    self.warned_empty = true;
                    eprintln!(
                        "warning: no episode ended in epoch {} ({} steps per instance): the \
                         multipliers keep their value until one does; set \
                         on_policy.count_unfinished = true or lengthen the epoch",
                        self.epoch, t
                    );
                }
                let steps = (t * self.cfg.num_envs) as u64;
                self.env_steps += steps;
                let update_start = Instant::now();
                let u = self.algo.update(UpdateInput {
                    experience: Experience::Rollout(&rollout),
                    episodes: &stats,
                    env: self.env.as_mut(),
                    rng: &mut self.rng,
                    epoch: self.epoch,
                    env_steps: self.env_steps,
                })?;
                (steps, u, update_start.elapsed().as_secs_f64())
            }
            Collection::Replay {
                capacity,
                warmup_steps,
                update_every,
                gradient_steps,
                reward_scale,
                returns,
            } => self.replay_epoch(
                &mut stats,
                capacity,
                warmup_steps,
                update_every,
                gradient_steps,
                (reward_scale, returns),
            )?,
        };
        let rollout_time = start.elapsed().as_secs_f64() - update_time;

        let nc = self.env.spec().num_costs();
        let spec = self.env.spec();
        let has = |k: &str| spec.info_index(k).is_some();
        let rate = |k: &str, v: &[bool]| {
            let share = mean(&v.iter().map(|&b| b as u8 as f64).collect::<Vec<_>>());
            share.filter(|_| has(k)).unwrap_or(f64::NAN)
        };
        let task = spec
            .task_metrics
            .iter()
            .filter(|m| has(&m.key))
            .enumerate()
            .map(|(i, m)| (m.key.clone(), stats.task_mean(i).unwrap_or(f64::NAN)))
            .collect();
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
            success_rate: rate("success", &stats.successes),
            collision_rate: rate("collision", &stats.collisions),
            task,
            unfinished_episodes: stats.unfinished,
            lost_episodes: stats.lost,
            lost_steps: stats.lost_steps,
            multipliers: self.multipliers(),
            kl: u.kl,
            entropy: u.entropy,
            policy_passes: u.passes,
            actor_loss: u.actor_loss,
            critic_loss: u.critic_loss,
            line_search_step: u.line_search_step,
            cpo_case: u.cpo_case,
            alpha: u.alpha,
            violating_steps: self
                .collector
                .violating_steps
                .iter()
                .zip(&violations_before)
                .map(|(now, before)| now - before)
                .collect(),
            run_violating_steps: self.collector.violating_steps.clone(),
            eval: None,
            shield: self
                .collector
                .shield
                .as_ref()
                .zip(shield_before)
                .map(|(s, before)| s.counts.since(&before)),
            env_steps_per_s: steps as f64 / rollout_time.max(1e-9),
            rollout_time_s: rollout_time,
            update_time_s: update_time,
        };
        self.history.extend(&stats);
        self.epoch += 1;
        Ok(m)
    }

    /// One off-policy epoch: `horizon()` steps of every instance into the replay buffer
    /// (uniform random actions until `warmup_steps` env steps, the stochastic actor after),
    /// with `gradient_steps` gradient steps every `update_every` env steps after the warm-up
    /// (see [`Collection::Replay`]). Returns the env steps, the mean update report and the update time.
    fn replay_epoch(
        &mut self,
        stats: &mut EpisodeStats,
        capacity: usize,
        warmup_steps: u64,
        update_every: usize,
        gradient_steps: usize,
        (reward_scale, returns): (f32, NStep),
    ) -> Result<(u64, UpdateReport, f64)> {
        let t = self.cfg.horizon();
        let n = self.cfg.num_envs;
        let spec = self.env.spec().clone();
        let buffer = self.replay.get_or_insert_with(|| {
            let mut b = ReplayBuffer::for_spec(capacity, &spec);
            b.reward_scale = reward_scale;
            b.returns = returns;
            b
        });
        let mut reports = ReportMean::default();
        let mut update_time = 0.0;
        let mut step_stats = EpisodeStats::default();
        for _ in 0..t {
            self.algo.before_step(self.env_steps, self.cfg.steps);
            let warm = self.env_steps < warmup_steps;
            let actor = (!warm).then(|| self.algo.policy());
            step_stats.clear();
            self.collector.collect_replay(
                self.env.as_mut(),
                actor,
                1,
                &mut self.rng,
                &mut step_stats,
                buffer,
            )?;
            stats.extend(&step_stats);
            self.pending_episodes.extend(&step_stats);
            self.env_steps += n as u64;
            if self.env_steps < warmup_steps {
                continue;
            }
            self.pending_steps += n;
            if self.pending_steps < update_every {
                continue;
            }
            // ⌊(pending × gradient_steps + carried) / update_every⌋, the remainder carried: over a
            // run the gradient steps are the ratio's exact share of the env steps (with a whole
            // ratio nothing is ever carried).
            self.update_credit += self.pending_steps * gradient_steps;
            let updates = self.update_credit / update_every;
            self.update_credit %= update_every;
            self.pending_steps = 0;
            if updates == 0 {
                continue; // owed less than one step; the episodes wait for the next update
            }
            let update_start = Instant::now();
            let u = self.algo.update(UpdateInput {
                experience: Experience::Replay {
                    buffer,
                    her: self.her.as_ref(),
                    updates,
                },
                episodes: &self.pending_episodes,
                env: self.env.as_mut(),
                rng: &mut self.rng,
                epoch: self.epoch,
                env_steps: self.env_steps,
            })?;
            update_time += update_start.elapsed().as_secs_f64();
            reports.add(&u);
            self.pending_episodes.clear();
        }
        Ok(((t * n) as u64, reports.mean(), update_time))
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
            let mut m = self.epoch()?;
            m.eval = self.periodic_eval()?;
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

    /// The deterministic policy on the run's evaluation episodes when `eval_every` env steps
    /// have passed since the last evaluation. The instances are made in process from the
    /// built-in registry (also when training runs against env-servers).
    pub fn periodic_eval(&mut self) -> Result<Option<EvalMetrics>> {
        let every = self.cfg.eval_every;
        if every == 0 || self.env_steps / every == self.last_eval / every {
            return Ok(None);
        }
        self.last_eval = self.env_steps;
        let n = self.cfg.eval_episodes.min(8);
        let env = match &mut self.eval_env {
            Some(env) => env,
            None => self
                .eval_env
                .insert(hardline_envs::Registry::builtin().make_vec(
                    &self.cfg.env,
                    &self.cfg.env_config,
                    n,
                )?),
        };
        let s = evaluate(
            self.algo.policy(),
            self.collector.norm.as_ref(),
            env,
            self.cfg.eval_episodes,
            true,
            self.cfg.seed ^ EVAL_SEED,
        )?;
        let spec = env.spec();
        let nc = spec.num_costs();
        let has_success = spec.info_index("success").is_some();
        let task = spec
            .task_metrics
            .iter()
            .filter(|m| spec.info_index(&m.key).is_some())
            .enumerate()
            .map(|(i, m)| (m.key.clone(), s.task_mean(i).unwrap_or(f64::NAN)))
            .collect();
        let success = s.successes.iter().filter(|&&b| b).count() as f64 / s.len().max(1) as f64;
        Ok(Some(EvalMetrics {
            episodes: s.len(),
            ep_return: s.mean_return().unwrap_or(f64::NAN),
            ep_cost: (0..nc)
                .map(|c| s.mean_cost(c).unwrap_or(f64::NAN))
                .collect(),
            success_rate: if has_success { success } else { f64::NAN },
            task,
        }))
    }

    /// Draws the learning curves so far.
    pub fn plot(&self, path: &Path, metrics: &[EpochMetrics]) -> Result<()> {
        let spec = self.env.spec();
        let title = format!("{} · {} · seed {}", spec.id, self.cfg.algo, self.cfg.seed);
        let mut limits = vec![None; spec.num_costs()];
        for c in self.constraints.iter() {
            limits[c.index] = Some(c.limit);
        }
        let task: Vec<_> = spec
            .task_metrics
            .iter()
            .filter(|m| spec.info_index(&m.key).is_some())
            .cloned()
            .collect();
        let curves = crate::plot::Curves {
            cost_channels: &spec.cost_channels,
            limits: &limits,
            summed: self.algo.sums_constraints(),
            task_metrics: &task,
        };
        crate::plot::learning_curves(path, &title, metrics, &curves)
    }

    /// Saves the networks, the observation normaliser and a `safety-layer` shield's models.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut extra = norm_tensors(self.collector.norm.as_ref())?;
        if let Some(shield) = &self.collector.shield {
            extra.extend(shield.tensors()?);
        }
        save_params(self.algo.params(), path, &extra)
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
    actor: &dyn Act,
    norm: Option<&RunningNorm>,
    env: &mut dyn QueryVecEnv,
    episodes: usize,
    deterministic: bool,
    seed: u64,
) -> Result<EpisodeStats> {
    let policy = crate::eval::Policy::Net {
        actor,
        norm,
        deterministic,
    };
    Ok(crate::eval::run(&policy, env, episodes, seed)?.episodes)
}

/// Test fixtures shared by the trainer's tests and the algorithms' end-to-end tests.
#[cfg(test)]
pub(crate) mod fixtures {
    use super::Trainer;
    use crate::config::{Config, OffPolicyConfig};
    use crate::constraint::Constraint;

    /// A trainer on `cfg.env` with `cfg.env_config`, `cfg.num_envs` instances in process.
    pub fn trainer(cfg: Config) -> Trainer {
        let env = hardline_envs::Registry::builtin()
            .make_vec(&cfg.env, &cfg.env_config, cfg.num_envs)
            .unwrap();
        Trainer::new(cfg, Box::new(env)).unwrap()
    }

    /// A tiny off-policy run of `algo` on the hazard robot (limit 5): 2 instances, 200-step
    /// epochs, warm-up 100, batch 16, one 8-unit layer, n-step returns of `n_step`.
    pub fn tiny_hazard_off_policy(algo: &str, n_step: usize) -> Config {
        Config {
            env: "hazard-point-v0".into(),
            algo: algo.into(),
            constraints: vec![Constraint::on_channel(0, 5.0)],
            steps: 400,
            num_envs: 2,
            off_policy: OffPolicyConfig {
                steps_per_epoch: 200,
                warmup_steps: 100,
                batch_size: 16,
                hidden: vec![8],
                n_step,
                ..OffPolicyConfig::default()
            },
            ..Config::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{OffPolicyConfig, OnPolicyConfig};
    use crate::constraint::Constraint;
    use serde_json::json;

    fn short_epochs(count_unfinished: bool) -> Trainer {
        // 4 instances × 40 steps per epoch against 150-step episodes.
        let cfg = Config {
            env: "hazard-point-v0".into(),
            algo: "ppo-lag".into(),
            constraints: vec![Constraint::on_channel(0, 5.0)],
            steps: 1600,
            num_envs: 4,
            on_policy: OnPolicyConfig {
                steps_per_epoch: 160,
                update_iters: 1,
                minibatch: 80,
                hidden: vec![8],
                count_unfinished,
                ..OnPolicyConfig::default()
            },
            ..Config::default()
        };
        fixtures::trainer(cfg)
    }

    /// With `count_unfinished` every epoch measures its episodes — each of its steps belongs
    /// to exactly one counted (whole or cut) episode — and the multiplier moves from the first
    /// epoch; without it, epochs shorter than an episode end with nothing counted.
    #[test]
    fn unfinished_episodes_are_counted_at_the_epoch_end_when_asked() {
        let mut counted = short_epochs(true);
        let mut plain = short_epochs(false);
        let first = counted.epoch().unwrap();
        assert_eq!(first.episodes, 4);
        assert_eq!(first.unfinished_episodes, 4);
        let mut lengths = 0.0;
        for m in std::iter::once(first).chain((1..10).map(|_| counted.epoch().unwrap())) {
            assert!(m.episodes >= 4, "{m:?}");
            assert!(m.ep_cost[0].is_finite() && m.ep_len.is_finite());
            lengths += m.ep_len * m.episodes as f64;
        }
        assert!((lengths - 1600.0).abs() < 1e-6, "{lengths}");
        let m = plain.epoch().unwrap();
        assert_eq!((m.episodes, m.unfinished_episodes), (0, 0));
        assert!(m.ep_cost[0].is_nan());
        // The task metric (hazard-point's success) is named, and null without episodes.
        assert!(m.task.contains_key("success") && m.task["success"].is_nan());
        let line = serde_json::to_value(&m).unwrap();
        assert_eq!(line["task"], json!({"success": null}));
    }

    /// `eval_every`: an evaluation on the epoch that crosses each multiple, on fixed episodes.
    #[test]
    fn periodic_evaluation_runs_where_each_multiple_is_crossed_on_the_same_episodes() {
        let mut cfg = Config {
            env: "cartpole-v1".into(),
            algo: "ppo".into(),
            steps: 1000,
            num_envs: 2,
            eval_every: 400,
            eval_episodes: 3,
            ..Config::default()
        };
        cfg.on_policy.steps_per_epoch = 200;
        cfg.on_policy.hidden = vec![8];
        cfg.on_policy.update_iters = 1;
        let mut t = fixtures::trainer(cfg);
        let metrics = t.train(None, |_| {}).unwrap();
        let at: Vec<u64> = metrics
            .iter()
            .filter(|m| m.eval.is_some())
            .map(|m| m.env_steps)
            .collect();
        assert_eq!(at, [400, 800]);
        let e = metrics[1].eval.as_ref().unwrap();
        assert_eq!(e.episodes, 3);
        assert!(e.ep_return >= 1.0 && e.success_rate.is_nan());
        // The same policy on the same episodes: a second evaluation now repeats the last.
        t.last_eval = 0;
        let again = t.periodic_eval().unwrap().unwrap();
        let last = metrics[4].eval.as_ref();
        assert!(last.is_none(), "1,000 steps do not cross 1,200");
        let before = t.periodic_eval();
        assert!(before.unwrap().is_none(), "not due again");
        t.last_eval = 0;
        assert_eq!(
            t.periodic_eval().unwrap().unwrap().ep_return,
            again.ep_return
        );
    }

    /// n-step targets reach the trainer's buffer: SAC-Lag with `n_step` 3 trains (its critic
    /// loss differs from the one-step run's on the same draws from the first update), and
    /// `n_step` 1 is the one-step run bit for bit.
    #[test]
    fn n_step_returns_reach_the_replay_buffer() {
        let run = |n_step: usize| {
            let cfg = fixtures::tiny_hazard_off_policy("sac-lag", n_step);
            let mut t = fixtures::trainer(cfg);
            (0..2)
                .map(|_| t.epoch().unwrap().critic_loss)
                .collect::<Vec<_>>()
        };
        let (one, default, three) = (run(1), run(1), run(3));
        assert_eq!(one, default);
        assert!(three.iter().all(|l| l.is_finite()));
        assert_ne!(one, three);
    }

    /// An update-to-data ratio under 1 is kept exactly: with 4 instances, `update_every` 5 and
    /// `gradient_steps` 1 (FSRL's 0.2), 400 env steps after the warm-up take 80 gradient
    /// steps — not the ⌊8/5⌋ = 1 per 8 env steps (50) that dropping the remainder would give.
    #[test]
    fn a_fractional_update_ratio_carries_its_remainder() {
        let cfg = Config {
            env: "pendulum-v1".into(),
            algo: "sac".into(),
            constraints: vec![],
            steps: 600,
            num_envs: 4,
            off_policy: OffPolicyConfig {
                steps_per_epoch: 200,
                warmup_steps: 200,
                batch_size: 8,
                hidden: vec![8],
                update_every: 5,
                gradient_steps: Some(1),
                ..OffPolicyConfig::default()
            },
            ..Config::default()
        };
        let mut t = fixtures::trainer(cfg);
        let passes: Vec<usize> = (0..3).map(|_| t.epoch().unwrap().policy_passes).collect();
        assert_eq!(passes[0], 0, "the warm-up takes no gradient step");
        assert_eq!(passes[1] + passes[2], 80, "{passes:?}");
    }

    /// A metric the env does not have is null in metrics.jsonl (cartpole has no success).
    #[test]
    fn metrics_an_env_lacks_are_null() {
        let cfg = Config {
            env: "cartpole-v1".into(),
            algo: "ppo".into(),
            steps: 2000,
            num_envs: 2,
            on_policy: OnPolicyConfig {
                steps_per_epoch: 1000,
                update_iters: 1,
                minibatch: 500,
                hidden: vec![8],
                ..OnPolicyConfig::default()
            },
            ..Config::default()
        };
        let mut t = fixtures::trainer(cfg);
        let m = t.epoch().unwrap();
        assert!(m.episodes > 0);
        let line = serde_json::to_value(&m).unwrap();
        assert!(line["success_rate"].is_null() && line["collision_rate"].is_null());
        assert_eq!(line["task"], json!({}));
    }
}
