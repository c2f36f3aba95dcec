//! DDPG (Lillicrap et al. 2016; OmniSafe `off_policy/ddpg.py`): a deterministic actor
//! μ(s) = tanh(·) in the action box, one Q critic, Polyak-averaged targets of both, and
//! Gaussian noise on μ(s) while collecting. Every gradient step samples a minibatch from the
//! replay buffer and takes, in OmniSafe's order:
//!
//! - critic: y = r + γ(1 − terminated)·Q_targ(s', μ_targ(s')), Q descending mean (Q(s, a) − y)²
//!   (a truncated transition bootstraps);
//! - actor: descending −mean Q(s, μ(s)) — with cost critics and multipliers (`ddpg-lag`),
//!   mean[−Q(s, μ(s)) + Σ_c λ_c·Q_c(s, μ(s))]/(1 + Σ_c λ_c);
//! - targets: θ_targ ← (1 − τ)·θ_targ + τ·θ for the actor and every critic.
//!
//! [`DeterministicNets`] is that step with TD3's three changes as options
//! ([`DeterministicOptions`], set by `td3.rs`): twin critics and the min of their targets,
//! target policy smoothing, and actor and target steps only every `policy_delay` critic steps.
//! TD3 is DDPG with those changes (OmniSafe's `TD3(DDPG)`), so `td3` builds a [`Ddpg`] with
//! [`DeterministicOptions::td3`].
//!
//! Cost critics Q_c (one per constrained channel, `ddpg-lag` and `td3-lag`) learn y_c = c +
//! γ_c(1 − terminated)·Q_c,targ(s', ã') at the reward critics' next action ã'. The update
//! rules and defaults, with their sources: `docs/algorithms.md` §TD3 and §DDPG.

use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer};
use hardline_envs::EnvSpec;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{AlgoEntry, Algorithm, Collection, UpdateInput, UpdateReport};
use crate::config::{Config, OffPolicyConfig, Td3Config};
use crate::nets::{Act, Params, DEVICE};
use crate::off_policy::{
    add_cost_critic_losses, lagrangian_actor_loss, replay_collection, td_loss, td_target,
    BatchTensors, DeterministicActor, WithTarget,
};
use crate::on_policy::adam;
use crate::replay::{Minibatch, Sampler};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "ddpg",
    summary: "DDPG: a deterministic actor and one critic from a replay buffer, unconstrained (costs logged); TD3 is usually the better choice",
    constrained: false,
    tables: &["off_policy", "ddpg"],
    build: |b| {
        Ok(Box::new(Ddpg::new(
            ENTRY.name,
            b.cfg,
            b.spec,
            DeterministicOptions::ddpg(),
        )?))
    },
};

/// What TD3 changes in DDPG's gradient step (Fujimoto et al. 2018);
/// [`DeterministicOptions::ddpg`] changes nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeterministicOptions {
    /// Reward critics: 1 (DDPG), or 2 whose target takes the min (TD3's clipped double Q).
    pub critics: usize,
    /// Target policy smoothing (σ, clip) in `[−1, 1]` units: ã' = clip(μ_targ(s') + clip(σ·ε,
    /// −clip, clip), −1, 1). `None`: ã' = μ_targ(s').
    pub target_noise: Option<(f64, f64)>,
    /// Critic steps per actor step; the targets move with the actor.
    pub policy_delay: usize,
}

impl DeterministicOptions {
    /// DDPG as Lillicrap et al. wrote it.
    pub fn ddpg() -> Self {
        Self {
            critics: 1,
            target_noise: None,
            policy_delay: 1,
        }
    }

    /// TD3 with `[td3]`'s constants.
    pub fn td3(cfg: &Td3Config) -> Self {
        Self {
            critics: 2,
            target_noise: Some((cfg.policy_noise, cfg.noise_clip)),
            policy_delay: cfg.policy_delay,
        }
    }
}

/// DDPG's and TD3's networks, optimisers and minibatch buffers; the Lagrangians add cost
/// critics.
pub struct DeterministicNets {
    pub actor: DeterministicActor,
    /// The reward critics, `options.critics` of them.
    pub q: Vec<WithTarget>,
    /// `(channel, critic)` per constrained channel.
    pub cost_q: Vec<(usize, WithTarget)>,
    pub params: Params,
    pub options: DeterministicOptions,
    actor_opt: AdamW,
    critic_opt: AdamW,
    cfg: OffPolicyConfig,
    mb: Minibatch,
    /// Critic steps so far: the actor steps when it is a multiple of `policy_delay`.
    critic_steps: u64,
    /// The latest actor loss, reported by update calls in which the actor did not step.
    last_actor_loss: f64,
}

impl DeterministicNets {
    /// Networks for `spec` with a cost critic for each of `cost_channels`, seeded by the run.
    pub fn new(
        cfg: &Config,
        spec: &EnvSpec,
        options: DeterministicOptions,
        cost_channels: &[usize],
    ) -> Result<Self> {
        anyhow::ensure!(
            options.critics >= 1 && options.policy_delay >= 1,
            "a deterministic actor-critic needs a critic and a policy delay ≥ 1"
        );
        let o = &cfg.off_policy;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let mut params = Params::new();
        let (obs_dim, hidden) = (spec.obs_dim(), &o.hidden);
        let actor = DeterministicActor::new(
            "actor",
            obs_dim,
            hidden,
            &spec.action_space,
            cfg.ddpg.exploration_noise,
            &mut rng,
            &mut params,
        )?;
        let a = actor.act_dim();
        let mut critic =
            |name: &str| WithTarget::new(name, obs_dim, a, hidden, &mut rng, &mut params);
        let q = (0..options.critics)
            .map(|i| critic(&format!("q{i}")))
            .collect::<Result<Vec<_>>>()?;
        let cost_q = cost_channels
            .iter()
            .map(|&c| Ok((c, critic(&format!("cost_q{c}"))?)))
            .collect::<Result<Vec<_>>>()?;
        let mut critic_vars: Vec<_> = q.iter().flat_map(|n| n.online.vars()).collect();
        critic_vars.extend(cost_q.iter().flat_map(|(_, n)| n.online.vars()));
        Ok(Self {
            actor_opt: adam(actor.net.vars(), o.actor_lr)?,
            critic_opt: adam(critic_vars, o.critic_lr)?,
            actor,
            q,
            cost_q,
            params,
            options,
            cfg: o.clone(),
            mb: Minibatch::default(),
            critic_steps: 0,
            last_actor_loss: f64::NAN,
        })
    }

    /// The replay schedule of `[off_policy]`.
    pub fn collection(&self) -> Collection {
        replay_collection(&self.cfg)
    }

    /// ã', the targets' next action (held constant): μ_targ(s'), smoothed when
    /// `options.target_noise` says so (noise drawn from `rng`).
    pub fn target_action(&self, next_obs: &Tensor, rng: &mut ChaCha8Rng) -> Result<Tensor> {
        let mu = self.actor.target_forward(next_obs)?;
        match self.options.target_noise {
            None => Ok(mu),
            Some((sigma, clip)) => super::td3::smoothed(&mu, sigma, clip, rng),
        }
    }

    /// The reward critics' TD target y = r + γ(1 − terminated)·min_i Q_targ,i(s', ã') (one
    /// critic: its own target), held constant.
    pub fn critic_target(&self, b: &BatchTensors, next_action: &Tensor) -> Result<Tensor> {
        let mut q_next = self.q[0].target.q_frozen(&b.next_obs, next_action)?;
        for q in &self.q[1..] {
            q_next = q_next.minimum(&q.target.q_frozen(&b.next_obs, next_action)?)?;
        }
        td_target(&b.rewards, &b.bootstrap(self.cfg.gamma)?, &q_next)
    }

    /// The actor's loss at a = μ(s): mean[−Q_0(s, a) + Σ_c λ_c·Q_c(s, a)]/(1 + Σ_c λ_c), the
    /// critics held constant. TD3's actor follows its first critic only (Fujimoto et al.,
    /// OmniSafe `reward_critic(obs, action)[0]`).
    pub fn actor_loss(&self, obs: &Tensor, lambdas: &[f64]) -> Result<Tensor> {
        let a = self.actor.forward(obs)?;
        let objective = self.q[0].online.q_frozen(obs, &a)?.neg()?;
        lagrangian_actor_loss(objective, &self.cost_q, obs, &a, lambdas)
    }

    /// `updates` gradient steps on minibatches of `replay`; `lambdas[k]` weighs cost critic
    /// `k` in the actor's loss (empty: no constraint).
    pub fn steps(
        &mut self,
        replay: &mut Sampler,
        updates: usize,
        lambdas: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<UpdateReport> {
        let (mut critic_loss, mut actor_loss, mut actor_steps) = (0.0, 0.0, 0usize);
        for _ in 0..updates {
            let (a, c) = self.step(replay, lambdas, rng)?;
            critic_loss += c / updates as f64;
            if let Some(a) = a {
                actor_loss += a;
                actor_steps += 1;
            }
        }
        if actor_steps > 0 {
            self.last_actor_loss = actor_loss / actor_steps as f64;
        }
        Ok(UpdateReport {
            kl: f64::NAN,
            // A deterministic actor has no entropy to report.
            entropy: f64::NAN,
            passes: updates,
            actor_loss: self.last_actor_loss,
            critic_loss,
            ..UpdateReport::default()
        })
    }

    /// One gradient step of the critics, and of the actor and the targets when the policy
    /// delay has passed; returns (actor loss if the actor stepped, critic loss).
    fn step(
        &mut self,
        replay: &mut Sampler,
        lambdas: &[f64],
        rng: &mut ChaCha8Rng,
    ) -> Result<(Option<f64>, f64)> {
        let b = BatchTensors::sample(
            replay,
            self.cfg.batch_size,
            &self.actor.scale,
            rng,
            &mut self.mb,
        )?;
        let next_a = self.target_action(&b.next_obs, rng)?;
        let y = self.critic_target(&b, &next_a)?;
        let mut critic_loss = Tensor::new(0f32, &DEVICE)?;
        for q in &self.q {
            critic_loss = critic_loss.add(&td_loss(&q.online, &b.obs, &b.actions, &y)?)?;
        }
        let critic_loss =
            add_cost_critic_losses(critic_loss, &self.cost_q, &b, &next_a, self.cfg.cost_gamma)?;
        self.critic_opt.step(&critic_loss.backward()?)?;
        let critic_loss = critic_loss.to_scalar::<f32>()? as f64;
        self.critic_steps += 1;
        if self.critic_steps % self.options.policy_delay as u64 != 0 {
            return Ok((None, critic_loss));
        }

        let actor_loss = self.actor_loss(&b.obs, lambdas)?;
        self.actor_opt.step(&actor_loss.backward()?)?;
        self.actor.polyak(self.cfg.tau)?;
        for q in self.q.iter().chain(self.cost_q.iter().map(|(_, q)| q)) {
            q.polyak(self.cfg.tau)?;
        }
        Ok((Some(actor_loss.to_scalar::<f32>()? as f64), critic_loss))
    }
}

/// DDPG, or TD3 (the same struct with [`DeterministicOptions::td3`]), unconstrained.
pub struct Ddpg {
    name: &'static str,
    nets: DeterministicNets,
}

impl Ddpg {
    /// Registered as `name`, its step as `options` say.
    pub fn new(
        name: &'static str,
        cfg: &Config,
        spec: &EnvSpec,
        options: DeterministicOptions,
    ) -> Result<Self> {
        Ok(Self {
            name,
            nets: DeterministicNets::new(cfg, spec, options, &[])?,
        })
    }
}

impl Algorithm for Ddpg {
    fn name(&self) -> &'static str {
        self.name
    }
    fn collection(&self) -> Collection {
        self.nets.collection()
    }
    fn policy(&self) -> &dyn Act {
        &self.nets.actor
    }
    fn params(&self) -> &Params {
        &self.nets.params
    }
    fn update(&mut self, mut input: UpdateInput<'_>) -> Result<UpdateReport> {
        let (mut replay, updates, rng) = input.replay()?;
        self.nets.steps(&mut replay, updates, &[], rng)
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::off_policy::QNet;
    use crate::replay::ReplayBuffer;

    /// A config with small networks for `pendulum-v1`-sized tests.
    pub fn small_config(hidden: Vec<usize>) -> Config {
        let mut cfg = Config {
            env: "pendulum-v1".into(),
            ..Config::default()
        };
        cfg.off_policy.hidden = hidden;
        cfg.off_policy.batch_size = 8;
        cfg
    }

    pub fn pendulum_spec() -> EnvSpec {
        hardline_envs::Registry::builtin()
            .make("pendulum-v1", &serde_json::Value::Null)
            .unwrap()
            .spec()
            .clone()
    }

    /// A buffer of `n` made-up pendulum transitions.
    pub fn filled_buffer(spec: &EnvSpec, n: usize) -> ReplayBuffer {
        let mut buf = ReplayBuffer::for_spec(n, spec);
        for k in 0..n {
            let x = k as f32 / n as f32;
            let costs = vec![x; spec.num_costs()];
            buf.push(
                &[x, 1.0 - x, 0.5],
                &[2.0 * x - 1.0],
                -x,
                &costs,
                &[x, x, x],
                k % 7 == 0,
                false,
            );
        }
        buf
    }

    /// Makes `q` (one hidden layer or more) compute `slope`·(a + 10) + `offset` whatever the
    /// observation, for a one-dimensional action: the first layer's unit 0 carries a + 10 > 0,
    /// which the ReLUs pass unchanged.
    pub fn set_linear_in_action(q: &QNet, obs_dim: usize, slope: f32, offset: f32) {
        let layers = q.net.layers();
        for (i, (w, b)) in layers.iter().enumerate() {
            let (rows, cols) = w.dims2().unwrap();
            let last = i + 1 == layers.len();
            let (mut wv, mut bv) = (vec![0f32; rows * cols], vec![0f32; cols]);
            if i == 0 {
                // Weights are `in × out`: input row `obs_dim` is the action.
                wv[obs_dim * cols] = 1.0;
                bv[0] = 10.0;
            } else {
                wv[0] = if last { slope } else { 1.0 };
            }
            if last {
                bv[0] = offset;
            }
            w.set(&Tensor::from_vec(wv, (rows, cols), &DEVICE).unwrap())
                .unwrap();
            b.set(&Tensor::from_vec(bv, cols, &DEVICE).unwrap())
                .unwrap();
        }
    }

    fn flat(vars: &[candle_core::Var]) -> Vec<f32> {
        vars.iter()
            .flat_map(|v| {
                v.as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            })
            .collect()
    }

    #[test]
    fn ddpg_targets_use_the_target_actor_and_its_one_critic() {
        let spec = pendulum_spec();
        let cfg = small_config(vec![4]);
        let nets = DeterministicNets::new(&cfg, &spec, DeterministicOptions::ddpg(), &[]).unwrap();
        assert_eq!(nets.q.len(), 1);
        // Q_targ(s', a') = 3·(a' + 10) and μ_targ ≡ tanh(0.5): y = r + γ(1 − d)·3·(tanh 0.5 + 10).
        set_linear_in_action(&nets.q[0].target, spec.obs_dim(), 3.0, 0.0);
        let (_, last_bias) = nets.actor.target.layers().last().unwrap();
        last_bias
            .set(&Tensor::new(&[0.5f32], &DEVICE).unwrap())
            .unwrap();
        let (w, _) = nets.actor.target.layers().last().unwrap();
        w.set(&w.as_tensor().zeros_like().unwrap()).unwrap();
        let buf = filled_buffer(&spec, 16);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut mb = Minibatch::default();
        let b = BatchTensors::sample(
            &mut Sampler::Plain(&buf),
            8,
            &nets.actor.scale,
            &mut rng,
            &mut mb,
        )
        .unwrap();
        let next = nets.target_action(&b.next_obs, &mut rng).unwrap();
        let y: Vec<f32> = nets.critic_target(&b, &next).unwrap().to_vec1().unwrap();
        let q_next = 3.0 * (0.5f64.tanh() + 10.0);
        for (k, y) in y.iter().enumerate() {
            let want = mb.rewards[k] as f64 + 0.99 * (1.0 - mb.terminated[k] as f64) * q_next;
            assert!((*y as f64 - want).abs() < 1e-4, "{k}: {y} vs {want}");
        }
    }

    #[test]
    fn exploration_adds_clipped_noise_of_the_configured_scale_and_deterministic_adds_none() {
        let spec = pendulum_spec();
        let mut cfg = small_config(vec![8]);
        cfg.ddpg.exploration_noise = 0.1;
        let nets = DeterministicNets::new(&cfg, &spec, DeterministicOptions::ddpg(), &[]).unwrap();
        let obs = crate::nets::matrix(&[0.3f32, -0.2, 0.1].repeat(4000), 3).unwrap();
        let (mut det, mut noisy) = (vec![], vec![]);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        nets.actor.act(&obs, true, &mut rng, &mut det).unwrap();
        nets.actor.act(&obs, false, &mut rng, &mut noisy).unwrap();
        assert!(det.windows(2).all(|w| w[0] == w[1]));
        // pendulum's torque box is [−2, 2]: σ 0.1 of the half-range is 0.2 N·m.
        let diffs: Vec<f64> = noisy
            .iter()
            .zip(&det)
            .map(|(n, d)| (n - d) as f64)
            .collect();
        let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
        let sd =
            (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / diffs.len() as f64).sqrt();
        assert!(
            mean.abs() < 0.02 && (sd - 0.2).abs() < 0.01,
            "mean {mean} sd {sd}"
        );
        assert!(noisy.iter().all(|a| (-2.0..=2.0).contains(a)));
    }

    #[test]
    fn ddpg_steps_its_actor_and_targets_at_every_critic_step() {
        let spec = pendulum_spec();
        let cfg = small_config(vec![8]);
        let mut nets =
            DeterministicNets::new(&cfg, &spec, DeterministicOptions::ddpg(), &[]).unwrap();
        let buf = filled_buffer(&spec, 32);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..3 {
            let (actor, target) = (
                flat(&nets.actor.net.vars()),
                flat(&nets.actor.target.vars()),
            );
            let r = nets
                .steps(&mut Sampler::Plain(&buf), 1, &[], &mut rng)
                .unwrap();
            assert!(r.actor_loss.is_finite() && r.critic_loss.is_finite());
            assert_ne!(flat(&nets.actor.net.vars()), actor);
            assert_ne!(flat(&nets.actor.target.vars()), target);
        }
    }

    #[test]
    fn the_actor_loss_is_minus_q_of_its_own_action() {
        let spec = pendulum_spec();
        let cfg = small_config(vec![1]);
        let nets = DeterministicNets::new(&cfg, &spec, DeterministicOptions::ddpg(), &[]).unwrap();
        set_linear_in_action(&nets.q[0].online, spec.obs_dim(), 2.0, 0.0);
        let obs = crate::nets::matrix(&[0.3f32, -0.2, 0.1, 1.0, 0.0, -1.0], 3).unwrap();
        let a: Vec<f32> = nets
            .actor
            .forward(&obs)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let want = -a.iter().map(|a| 2.0 * (*a as f64 + 10.0)).sum::<f64>() / 2.0;
        let got = nets
            .actor_loss(&obs, &[])
            .unwrap()
            .to_scalar::<f32>()
            .unwrap() as f64;
        assert!((got - want).abs() < 1e-4, "{got} vs {want}");
    }
}
