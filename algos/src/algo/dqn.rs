//! DQN (Mnih et al. 2015) for Discrete action spaces, with Stable-Baselines3's semantics
//! (`stable_baselines3/dqn/dqn.py`) and double-DQN targets (van Hasselt, Guez & Silver 2016)
//! by default. Every `train_freq` env steps, `gradient_steps` times:
//!
//! - sample a minibatch (through HER when `[her]` is on);
//! - y = r + γ·(1 − terminated)·Q_targ(s', a*), a* = argmax_a Q(s', a) (double; `double =
//!   false`: a* = argmax_a Q_targ(s', a), SB3's and Mnih et al.'s); truncation bootstraps;
//! - descend the Huber loss mean(huber₁(Q(s, a) − y)) (SB3 `smooth_l1_loss`) with Adam, the
//!   gradient's global norm clipped to `max_grad_norm`.
//!
//! The target network moves after the env steps, as SB3's `_on_step`: every
//! `target_update_interval / num_envs` batched steps, φ_targ ← (1 − τ)·φ_targ + τ·φ (τ = 1: a
//! copy). Exploration is ε-greedy, ε falling linearly from `exploration_initial_eps` to
//! `exploration_final_eps` over the first `exploration_fraction` of the run (SB3's
//! `get_linear_fn` of the progress), with one draw per instance (SB3 draws one per batch);
//! the first `learning_starts` env steps act uniformly at random. Evaluation is greedy.
//!
//! The gradient steps run on the flat-`f32` path ([`crate::fastnet`]): forward and backward of
//! the Q network's MLP by hand, no autograd graph per step. The candle `Var`s (what
//! checkpoints hold and the collector's forward reads) are written back once per update.
//! The layers start as PyTorch's default (uniform ±1/√fan_in), as SB3's Q network does, not
//! orthogonal as hardline's other networks. Update rule and defaults with their sources:
//! `docs/algorithms.md` §DQN.

use candle_core::Tensor;
use candle_nn::ParamsAdamW;
use hardline_envs::{EnvSpec, Space};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{AlgoEntry, Algorithm, Collection, UpdateInput, UpdateReport};
use crate::config::{Config, DqnConfig};
use crate::fastnet::{Adam, Dense, FlatParams, Tape};
use crate::nets::{Act, Activation, Mlp, Params};
use crate::replay::{Minibatch, NStep, Sampler};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "dqn",
    summary: "Deep Q-learning (double DQN, Huber loss, ε-greedy) for Discrete actions; with [her] on goal envs",
    constrained: false,
    tables: &["dqn", "her"],
    build: |b| Ok(Box::new(Dqn::new(b.cfg, b.spec)?)),
};

/// The Q network acting: greedy, or ε-greedy while collecting.
pub struct EpsilonGreedy {
    q: Mlp,
    actions: usize,
    epsilon: f64,
}

impl EpsilonGreedy {
    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }
}

impl Act for EpsilonGreedy {
    fn act(
        &self,
        obs: &Tensor,
        deterministic: bool,
        rng: &mut ChaCha8Rng,
        actions: &mut Vec<f32>,
    ) -> Result<()> {
        let q: Vec<Vec<f32>> = self.q.forward(obs)?.to_vec2()?;
        actions.clear();
        for row in q {
            if !deterministic && rng.random::<f64>() < self.epsilon {
                actions.push(rng.random_range(0..self.actions) as f32);
            } else {
                actions.push(argmax(&row) as f32);
            }
        }
        Ok(())
    }
}

/// Index of the largest value (the first of equal ones, as `torch.argmax`).
fn argmax(row: &[f32]) -> usize {
    let mut best = 0;
    for (i, v) in row.iter().enumerate() {
        if *v > row[best] {
            best = i;
        }
    }
    best
}

/// PyTorch's default `nn.Linear` initialisation, which SB3's Q network keeps: weights and
/// biases uniform in ±1/√fan_in (`kaiming_uniform_(a = √5)` and the bias rule of
/// `Linear.reset_parameters`).
fn torch_default_init(mlp: &Mlp, rng: &mut ChaCha8Rng) -> Result<()> {
    for (w, b) in mlp.layers() {
        let fan_in = w.dims()[0];
        let bound = 1.0 / (fan_in as f32).sqrt();
        let mut draw =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-bound..bound)).collect() };
        w.set(&Tensor::from_vec(
            draw(w.elem_count()),
            w.shape(),
            w.device(),
        )?)?;
        b.set(&Tensor::from_vec(
            draw(b.elem_count()),
            b.shape(),
            b.device(),
        )?)?;
    }
    Ok(())
}

/// Huber loss with δ = 1 (`smooth_l1_loss`, β = 1) and its derivative.
fn huber(diff: f32) -> (f32, f32) {
    if diff.abs() < 1.0 {
        (0.5 * diff * diff, diff)
    } else {
        (diff.abs() - 0.5, diff.signum())
    }
}

pub struct Dqn {
    cfg: DqnConfig,
    policy: EpsilonGreedy,
    params: Params,
    /// The online and the target network's parameters, flat; the online ones are the truth
    /// during an update and are written back to the `Var`s after it.
    online: FlatParams,
    target: FlatParams,
    dense: Dense,
    adam: Adam,
    /// Forward passes of one step: Q(s), Q_targ(s'), Q(s').
    tapes: [Tape; 3],
    mb: Minibatch,
    d_out: Vec<f32>,
    targets: Vec<f32>,
    num_envs: u64,
    /// Batched env steps whose target update (if due) has been applied.
    steps_seen: u64,
}

impl Dqn {
    pub fn new(cfg: &Config, spec: &EnvSpec) -> Result<Self> {
        let Space::Discrete { n } = spec.action_space else {
            anyhow::bail!(
                "dqn needs a Discrete action space, {} has {:?}; use sac or td3 for continuous actions",
                spec.id,
                spec.action_space
            );
        };
        let d = cfg.dqn.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let mut params = Params::new();
        let mut sizes = vec![spec.obs_dim()];
        sizes.extend(&d.hidden);
        sizes.push(n as usize);
        let net = |name: &str, rng: &mut ChaCha8Rng, params: &mut Params| {
            Mlp::with_activation(name, &sizes, 1.0, Activation::Relu, rng, params)
        };
        let q = net("q", &mut rng, &mut params)?;
        torch_default_init(&q, &mut rng)?;
        let q_target = net("q_target", &mut rng, &mut params)?;
        let online = FlatParams::new(q.vars())?;
        let mut target = FlatParams::new(q_target.vars())?;
        // The target starts as a copy (SB3 loads the online state dict into it).
        target.data.copy_from_slice(&online.data);
        target.push()?;
        let dense = Dense::of(&q, 0);
        Ok(Self {
            adam: Adam::new(
                online.data.len(),
                ParamsAdamW {
                    lr: d.learning_rate,
                    weight_decay: 0.0,
                    ..Default::default()
                },
            ),
            policy: EpsilonGreedy {
                q,
                actions: n as usize,
                epsilon: d.exploration_initial_eps,
            },
            cfg: d,
            params,
            online,
            target,
            dense,
            tapes: Default::default(),
            mb: Minibatch::default(),
            d_out: vec![],
            targets: vec![],
            num_envs: cfg.num_envs as u64,
            steps_seen: 0,
        })
    }

    /// ε after `env_steps` of `total` (SB3 `get_linear_fn`).
    pub fn epsilon_at(cfg: &DqnConfig, env_steps: u64, total: u64) -> f64 {
        let progress = env_steps as f64 / total.max(1) as f64;
        let (start, end) = (cfg.exploration_initial_eps, cfg.exploration_final_eps);
        if progress > cfg.exploration_fraction {
            end
        } else {
            start + progress * (end - start) / cfg.exploration_fraction
        }
    }

    /// Applies the target updates that fell due in the batched steps up to `env_steps`.
    fn catch_up_target(&mut self, env_steps: u64) {
        let every = (self.cfg.target_update_interval / self.num_envs).max(1);
        let tau = self.cfg.tau as f32;
        while self.steps_seen < env_steps / self.num_envs {
            self.steps_seen += 1;
            if self.steps_seen % every == 0 {
                for (t, o) in self.target.data.iter_mut().zip(&self.online.data) {
                    *t = if tau == 1.0 {
                        *o
                    } else {
                        (1.0 - tau) * *t + tau * *o
                    };
                }
            }
        }
    }

    /// One gradient step; returns the Huber loss.
    fn step(&mut self, replay: &mut Sampler, rng: &mut ChaCha8Rng) -> Result<f64> {
        let b = self.cfg.batch_size;
        let n = self.policy.actions;
        replay.sample(b, rng, &mut self.mb)?;
        let mb = &self.mb;
        let [tape_q, tape_target, tape_next] = &mut self.tapes;
        let q_next_target = self
            .dense
            .forward(&self.target.data, &mb.next_obs, b, tape_target);
        self.targets.clear();
        if self.cfg.double {
            let q_next = self
                .dense
                .forward(&self.online.data, &mb.next_obs, b, tape_next);
            for (row, target_row) in q_next.chunks_exact(n).zip(q_next_target.chunks_exact(n)) {
                self.targets.push(target_row[argmax(row)]);
            }
        } else {
            for row in q_next_target.chunks_exact(n) {
                self.targets.push(row[argmax(row)]);
            }
        }
        // y = Σ_{j<m} γ^j·r_{t+j} + γ^m·(1 − done)·Q(s_{t+m}); the rewards come summed over
        // each row's window of m = mb.steps steps (1 without n-step returns, where this is
        // SB3's r + γ·(1 − done)·Q, to the bit).
        for (((y, r), done), &m) in self
            .targets
            .iter_mut()
            .zip(&mb.rewards)
            .zip(&mb.terminated)
            .zip(&mb.steps)
        {
            let weight = self.cfg.gamma.powi(m as i32) as f32 * (1.0 - done);
            *y = r + weight * *y;
        }
        let q = self.dense.forward(&self.online.data, &mb.obs, b, tape_q);
        self.d_out.clear();
        self.d_out.resize(b * n, 0.0);
        let mut loss = 0.0f64;
        for row in 0..b {
            let a = mb.actions[row] as usize;
            let (l, d) = huber(q[row * n + a] - self.targets[row]);
            loss += l as f64;
            self.d_out[row * n + a] = d / b as f32;
        }
        self.online.grad.fill(0.0);
        self.dense.backward(
            &self.online.data,
            &mb.obs,
            tape_q,
            &self.d_out,
            &mut self.online.grad,
        );
        self.online.clip_grad_norm(self.cfg.max_grad_norm);
        self.adam.step(&mut self.online.data, &self.online.grad);
        Ok(loss / b as f64)
    }
}

impl Algorithm for Dqn {
    fn name(&self) -> &'static str {
        ENTRY.name
    }
    fn collection(&self) -> Collection {
        Collection::Replay {
            capacity: self.cfg.buffer_size,
            warmup_steps: self.cfg.learning_starts,
            update_every: self.cfg.train_freq,
            gradient_steps: self.cfg.gradient_steps,
            reward_scale: 1.0,
            returns: NStep {
                n: self.cfg.n_step,
                gamma: self.cfg.gamma,
                cost_gamma: self.cfg.gamma,
            },
        }
    }
    fn policy(&self) -> &dyn Act {
        &self.policy
    }
    fn params(&self) -> &Params {
        &self.params
    }
    fn before_step(&mut self, env_steps: u64, total_steps: u64) {
        self.catch_up_target(env_steps);
        self.policy.epsilon = Self::epsilon_at(&self.cfg, env_steps, total_steps);
    }
    fn update(&mut self, mut input: UpdateInput<'_>) -> Result<UpdateReport> {
        self.catch_up_target(input.env_steps);
        let (mut replay, updates, rng) = input.replay()?;
        let mut loss = 0.0;
        for _ in 0..updates {
            loss += self.step(&mut replay, rng)? / updates as f64;
        }
        self.online.push()?;
        self.target.push()?;
        Ok(UpdateReport {
            kl: f64::NAN,
            entropy: f64::NAN,
            passes: updates,
            actor_loss: f64::NAN,
            critic_loss: loss,
            ..UpdateReport::default()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ReplayBuffer;

    fn cartpole() -> (Config, EnvSpec) {
        let env = hardline_envs::Registry::builtin()
            .make("cartpole-v1", &serde_json::Value::Null)
            .unwrap();
        let mut cfg = Config {
            algo: "dqn".into(),
            num_envs: 1,
            ..Config::default()
        };
        cfg.dqn.hidden = vec![8];
        (cfg, env.spec().clone())
    }

    #[test]
    fn epsilon_falls_linearly_then_stays_as_sb3s_linear_fn() {
        let cfg = DqnConfig::default();
        let eps = |t| Dqn::epsilon_at(&cfg, t, 1000);
        assert_eq!(eps(0), 1.0);
        assert!((eps(50) - (1.0 - 0.5 * 0.95)).abs() < 1e-12);
        assert!((eps(100) - 0.05).abs() < 1e-12);
        assert_eq!(eps(101), 0.05);
        assert_eq!(eps(1000), 0.05);
    }

    #[test]
    fn huber_is_quadratic_inside_one_and_linear_outside() {
        assert_eq!(huber(0.5), (0.125, 0.5));
        assert_eq!(huber(-3.0), (2.5, -1.0));
        assert_eq!(argmax(&[1.0, 3.0, 3.0, -1.0]), 1);
    }

    #[test]
    fn box_actions_are_refused_with_the_reason() {
        let env = hardline_envs::Registry::builtin()
            .make("pendulum-v1", &serde_json::Value::Null)
            .unwrap();
        let cfg = Config {
            algo: "dqn".into(),
            ..Config::default()
        };
        let e = Dqn::new(&cfg, env.spec()).err().unwrap().to_string();
        assert!(e.contains("Discrete"), "{e}");
    }

    /// The flat gradient step equals the loss's gradient by finite differences, and a
    /// terminated transition does not bootstrap.
    #[test]
    fn the_gradient_step_follows_the_huber_td_loss() {
        let (mut cfg, spec) = cartpole();
        cfg.dqn.batch_size = 4;
        cfg.dqn.max_grad_norm = 1e9;
        let mut dqn = Dqn::new(&cfg, &spec).unwrap();
        let mut buf = ReplayBuffer::for_spec(4, &spec);
        for k in 0..4 {
            let x = k as f32 * 0.1;
            buf.push(
                &[x, -x, 0.5 * x, 0.2],
                &[(k % 2) as f32],
                1.0,
                &[],
                &[x + 0.01, -x, 0.5 * x, 0.3],
                k == 3,
                false,
            );
        }
        // The loss of the online parameters θ on the minibatch the step will draw.
        let loss_at = |dqn: &mut Dqn, theta: &[f32], seed: u64| {
            let mut mb = Minibatch::default();
            buf.sample(4, &mut ChaCha8Rng::seed_from_u64(seed), &mut mb);
            let mut tape = Tape::default();
            let qt: Vec<f32> = dqn
                .dense
                .forward(&dqn.target.data, &mb.next_obs, 4, &mut tape)
                .to_vec();
            let qn: Vec<f32> = dqn
                .dense
                .forward(theta, &mb.next_obs, 4, &mut tape)
                .to_vec();
            let q: Vec<f32> = dqn.dense.forward(theta, &mb.obs, 4, &mut tape).to_vec();
            let mut loss = 0.0f64;
            for row in 0..4 {
                let a_star = argmax(&qn[row * 2..row * 2 + 2]);
                let y = mb.rewards[row] + 0.99 * (1.0 - mb.terminated[row]) * qt[row * 2 + a_star];
                let a = mb.actions[row] as usize;
                loss += huber(q[row * 2 + a] - y).0 as f64 / 4.0;
            }
            loss
        };
        let theta = dqn.online.data.clone();
        // Gradient by central differences on a few parameters.
        let mut numeric = vec![];
        for &i in &[0usize, 3, 17, theta.len() - 1] {
            let (mut up, mut down) = (theta.clone(), theta.clone());
            up[i] += 1e-3;
            down[i] -= 1e-3;
            numeric.push((loss_at(&mut dqn, &up, 5) - loss_at(&mut dqn, &down, 5)) / 2e-3);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        dqn.step(&mut Sampler::Plain(&buf), &mut rng).unwrap();
        for (k, &i) in [0usize, 3, 17, theta.len() - 1].iter().enumerate() {
            let g = dqn.online.grad[i] as f64;
            assert!(
                (g - numeric[k]).abs() < 2e-3 + 0.02 * numeric[k].abs(),
                "parameter {i}: analytic {g}, numeric {}",
                numeric[k]
            );
        }
        assert_ne!(dqn.online.data, theta, "Adam moved the parameters");
    }

    /// `dqn.n_step = 3`: the step's gradient is that of the Huber loss against the window
    /// targets, Σ_{j<m} γ^j·r + γ^m·(1 − done)·Q_targ(s_{t+m}, a*), by central differences; the
    /// windows stop at the episode's end.
    #[test]
    fn n_step_targets_sum_their_window_and_bootstrap_with_gamma_to_the_m() {
        let (mut cfg, spec) = cartpole();
        cfg.dqn.batch_size = 8;
        cfg.dqn.max_grad_norm = 1e9;
        cfg.dqn.n_step = 3;
        cfg.validate().unwrap();
        let mut dqn = Dqn::new(&cfg, &spec).unwrap();
        let mut buf = ReplayBuffer::for_spec(16, &spec);
        let Collection::Replay { returns, .. } = dqn.collection() else {
            panic!("DQN collects a replay");
        };
        assert_eq!(returns.n, 3);
        buf.returns = returns;
        let mut batch = hardline_envs::Batch::new(&spec, 1);
        for t in 0..10 {
            let x = t as f32 * 0.05;
            batch.obs = vec![x + 0.05, -x, 0.3 * x, 0.1];
            batch.rewards = vec![1.0 + 0.1 * t as f32];
            // An episode of 6 steps that terminates, then one running.
            batch.terminated = vec![t == 5];
            batch.has_final = vec![t == 5];
            batch.final_obs = batch.obs.clone();
            buf.push_step(&[x, -x, 0.3 * x, 0.0], &[(t % 2) as f32], &batch);
        }
        let loss_at = |dqn: &mut Dqn, theta: &[f32], seed: u64| {
            let mut mb = Minibatch::default();
            buf.sample(8, &mut ChaCha8Rng::seed_from_u64(seed), &mut mb);
            assert!(mb.steps.contains(&3) && mb.steps.iter().any(|&m| m < 3));
            let mut tape = Tape::default();
            let qt: Vec<f32> = dqn
                .dense
                .forward(&dqn.target.data, &mb.next_obs, 8, &mut tape)
                .to_vec();
            let qn: Vec<f32> = dqn
                .dense
                .forward(theta, &mb.next_obs, 8, &mut tape)
                .to_vec();
            let q: Vec<f32> = dqn.dense.forward(theta, &mb.obs, 8, &mut tape).to_vec();
            let bootstrap = mb.bootstrap(0.99);
            let mut loss = 0.0f64;
            for row in 0..8 {
                let a_star = argmax(&qn[row * 2..row * 2 + 2]);
                let y = mb.rewards[row] + bootstrap[row] * qt[row * 2 + a_star];
                let a = mb.actions[row] as usize;
                loss += huber(q[row * 2 + a] - y).0 as f64 / 8.0;
            }
            loss
        };
        let theta = dqn.online.data.clone();
        let probe = [0usize, 5, 11, theta.len() - 1];
        let numeric: Vec<f64> = probe
            .iter()
            .map(|&i| {
                let (mut up, mut down) = (theta.clone(), theta.clone());
                up[i] += 1e-3;
                down[i] -= 1e-3;
                (loss_at(&mut dqn, &up, 9) - loss_at(&mut dqn, &down, 9)) / 2e-3
            })
            .collect();
        dqn.step(&mut Sampler::Plain(&buf), &mut ChaCha8Rng::seed_from_u64(9))
            .unwrap();
        for (k, &i) in probe.iter().enumerate() {
            let g = dqn.online.grad[i] as f64;
            assert!(
                (g - numeric[k]).abs() < 2e-3 + 0.02 * numeric[k].abs(),
                "parameter {i}: analytic {g}, numeric {}",
                numeric[k]
            );
        }
        // Refused where a window's reward cannot be relabelled.
        let mut with_her = cfg.clone();
        with_her.her.strategy = crate::replay::HerStrategy::Future;
        let e = with_her.validate().unwrap_err().to_string();
        assert!(e.contains("dqn.n_step"), "{e}");
    }

    #[test]
    fn the_target_follows_the_online_network_every_interval() {
        let (mut cfg, spec) = cartpole();
        cfg.dqn.target_update_interval = 10;
        let mut dqn = Dqn::new(&cfg, &spec).unwrap();
        dqn.online.data.iter_mut().for_each(|p| *p += 1.0);
        dqn.before_step(9, 100);
        assert_ne!(dqn.target.data, dqn.online.data, "not due before step 10");
        dqn.before_step(10, 100);
        assert_eq!(
            dqn.target.data, dqn.online.data,
            "copied at step 10 (τ = 1)"
        );
        // τ < 1 moves part of the way, once per due step.
        cfg.dqn.tau = 0.5;
        let mut dqn = Dqn::new(&cfg, &spec).unwrap();
        let before = dqn.target.data[0];
        dqn.online.data[0] = before + 2.0;
        dqn.before_step(25, 100);
        assert!((dqn.target.data[0] - (before + 1.5)).abs() < 1e-5);
    }
}
