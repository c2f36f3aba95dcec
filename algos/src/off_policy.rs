//! What the off-policy updates share: SAC's tanh-squashed Gaussian actor with its exact
//! log-prob, DDPG's and TD3's deterministic tanh actor, Q-networks on (observation, action),
//! Polyak-averaged target networks, and the pieces of a gradient step every one of them takes
//! the same way (the minibatch as tensors, TD targets, the cost critics' loss, the Lagrangian
//! actor loss).
//!
//! Actions live in two scales: the env's box `[low, high]` (what is stepped and stored in the
//! replay buffer) and the squashed `[−1, 1]` the actors output and the critics see;
//! [`ActionScale::to_unit`] / [`ActionScale::to_env`] convert (SB3's `scale_action` /
//! `unscale_action`; OmniSafe's `ActionScale` wrapper). Formulas: `docs/algorithms.md` §SAC,
//! §TD3 and §DDPG.

use candle_core::{Tensor, Var, D};
use hardline_envs::Space;
use rand_chacha::ChaCha8Rng;

use crate::algo::Collection;
use crate::config::OffPolicyConfig;
use crate::nets::{randn, Act, Activation, Mlp, Params, DEVICE};
use crate::replay::{bootstrap_weights, Minibatch, Sampler};
use crate::Result;

/// log σ is clamped to this range (SB3 `LOG_STD_MIN/MAX`, OmniSafe's `GaussianSACActor`).
pub const LOG_STD_MIN: f64 = -20.0;
pub const LOG_STD_MAX: f64 = 2.0;
const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_7;

/// softplus(x) = log(1 + eˣ), computed as max(x, 0) + log(1 + e^−|x|).
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    Ok(x.relu()?
        .add(&x.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?)?)
}

/// log π(tanh u | s) of a = tanh(u), u ~ N(mean, e^{log_std}), summed over the action's
/// dimensions: Σ_j [log N(u_j; μ_j, σ_j) − log(1 − tanh² u_j)], with the correction in the
/// stable form log(1 − tanh² u) = 2·(log 2 − u − softplus(−2u)) (Haarnoja et al. 2018,
/// appendix C; Spinning Up and OmniSafe write it so). All `batch × act_dim`; returns `batch`.
pub fn squashed_log_prob(u: &Tensor, mean: &Tensor, log_std: &Tensor) -> Result<Tensor> {
    let z = u.sub(mean)?.div(&log_std.exp()?)?;
    let gauss = z.sqr()?.affine(-0.5, -LOG_SQRT_2PI)?.sub(log_std)?;
    let log_det = softplus(&u.affine(-2.0, 0.0)?)?
        .add(u)?
        .affine(-2.0, 2.0 * std::f64::consts::LN_2)?;
    Ok(gauss.sub(&log_det)?.sum(D::Minus1)?)
}

/// The env's action box, and the map between it and the actors' `[−1, 1]`.
#[derive(Debug, Clone)]
pub struct ActionScale {
    pub act_dim: usize,
    low: Vec<f32>,
    high: Vec<f32>,
}

impl ActionScale {
    /// The box of `space`, which must be bounded: the actors squash into it.
    pub fn of(space: &Space) -> Result<Self> {
        let Space::Box(b) = space else {
            anyhow::bail!("the off-policy actors need a Box action space, got {space:?}");
        };
        anyhow::ensure!(
            b.low.iter().chain(&b.high).all(|x| x.is_finite()),
            "the off-policy actors squash actions into the box, which must be bounded"
        );
        Ok(Self {
            act_dim: b.flat_dim(),
            low: b.low.clone(),
            high: b.high.clone(),
        })
    }

    /// Env-box actions (rows of `act_dim`) → `[−1, 1]`, in place.
    pub fn to_unit(&self, actions: &mut [f32]) {
        for (k, a) in actions.iter_mut().enumerate() {
            let (lo, hi) = (self.low[k % self.act_dim], self.high[k % self.act_dim]);
            *a = (2.0 * (*a - lo) / (hi - lo) - 1.0).clamp(-1.0, 1.0);
        }
    }

    /// `[−1, 1]` → the env's box, in place.
    pub fn to_env(&self, actions: &mut [f32]) {
        for (k, a) in actions.iter_mut().enumerate() {
            let (lo, hi) = (self.low[k % self.act_dim], self.high[k % self.act_dim]);
            *a = (lo + 0.5 * (*a + 1.0) * (hi - lo)).clamp(lo, hi);
        }
    }
}

/// The replay schedule `[off_policy]` asks for (SAC, TD3, DDPG, their Lagrangians, WC-SAC and
/// CVPO collect the same way): its buffer, warm-up, `gradient_steps` (or `update_every ×
/// updates_per_step`) gradient steps every `update_every` env steps, reward scale and n-step
/// returns.
pub fn replay_collection(cfg: &OffPolicyConfig) -> Collection {
    Collection::Replay {
        capacity: cfg.buffer_size,
        warmup_steps: cfg.warmup_steps,
        update_every: cfg.update_every,
        gradient_steps: cfg
            .gradient_steps
            .unwrap_or(cfg.update_every * cfg.updates_per_step),
        reward_scale: cfg.reward_scale as f32,
        returns: cfg.returns(),
    }
}

/// φ_targ ← (1 − τ)·φ_targ + τ·φ, parameter by parameter (`target` and `online` in the same
/// order, as two builds of one network list them).
pub fn polyak(target: &[Var], online: &[Var], tau: f64) -> Result<()> {
    for (t, o) in target.iter().zip(online) {
        let mixed = t
            .as_tensor()
            .affine(1.0 - tau, 0.0)?
            .add(&o.as_tensor().affine(tau, 0.0)?)?;
        t.set(&mixed)?;
    }
    Ok(())
}

/// SAC's actor: an MLP giving the mean and log-std of a Gaussian over u, the action a = tanh u
/// rescaled to the env's box.
pub struct SquashedGaussian {
    pub net: Mlp,
    pub act_dim: usize,
    pub scale: ActionScale,
}

/// Actions drawn with the reparameterisation trick, and their log-probs (`batch`).
pub struct Sampled {
    /// In `[−1, 1]`, `batch × act_dim`; differentiable in the actor's parameters.
    pub action: Tensor,
    pub logp: Tensor,
}

impl SquashedGaussian {
    pub fn new(
        name: &str,
        obs_dim: usize,
        hidden: &[usize],
        space: &Space,
        rng: &mut ChaCha8Rng,
        params: &mut Params,
    ) -> Result<Self> {
        let scale = ActionScale::of(space)?;
        let act_dim = scale.act_dim;
        let sizes: Vec<usize> = [obs_dim]
            .into_iter()
            .chain(hidden.iter().copied())
            .chain([2 * act_dim])
            .collect();
        let net = Mlp::with_activation(name, &sizes, 0.01, Activation::Relu, rng, params)?;
        Ok(Self {
            net,
            act_dim,
            scale,
        })
    }

    /// (mean, clamped log-std), each `batch × act_dim`.
    pub fn mean_log_std(&self, obs: &Tensor) -> Result<(Tensor, Tensor)> {
        let out = self.net.forward(obs)?;
        let mean = out.narrow(1, 0, self.act_dim)?;
        let log_std = out
            .narrow(1, self.act_dim, self.act_dim)?
            .clamp(LOG_STD_MIN, LOG_STD_MAX)?;
        Ok((mean, log_std))
    }

    /// ã = tanh(μ + σ·ε) with ε ~ N(0, I) drawn from `rng`, and log π(ã|s).
    pub fn rsample(&self, obs: &Tensor, rng: &mut ChaCha8Rng) -> Result<Sampled> {
        let (mean, log_std) = self.mean_log_std(obs)?;
        let b = obs.dim(0)?;
        let eps: Vec<f32> = (0..b * self.act_dim).map(|_| randn(rng) as f32).collect();
        let eps = Tensor::from_vec(eps, (b, self.act_dim), &DEVICE)?;
        let u = mean.add(&eps.mul(&log_std.exp()?)?)?;
        let logp = squashed_log_prob(&u, &mean, &log_std)?;
        Ok(Sampled {
            action: u.tanh()?,
            logp,
        })
    }
}

impl Act for SquashedGaussian {
    /// tanh(μ) when deterministic, else tanh(μ + σ·ε), rescaled to the env's box.
    fn act(
        &self,
        obs: &Tensor,
        deterministic: bool,
        rng: &mut ChaCha8Rng,
        actions: &mut Vec<f32>,
    ) -> Result<()> {
        let (mean, log_std) = self.mean_log_std(obs)?;
        let mean: Vec<f32> = mean.flatten_all()?.to_vec1()?;
        let log_std: Vec<f32> = log_std.flatten_all()?.to_vec1()?;
        actions.clear();
        for (m, l) in mean.iter().zip(&log_std) {
            let z = if deterministic { 0.0 } else { randn(rng) };
            actions.push((*m as f64 + z * (*l as f64).exp()).tanh() as f32);
        }
        self.scale.to_env(actions);
        Ok(())
    }
}

/// Q(s, a): an MLP on the concatenated observation and `[−1, 1]` action.
pub struct QNet {
    pub net: Mlp,
}

impl QNet {
    pub fn new(
        name: &str,
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        rng: &mut ChaCha8Rng,
        params: &mut Params,
    ) -> Result<Self> {
        let sizes: Vec<usize> = [obs_dim + act_dim]
            .into_iter()
            .chain(hidden.iter().copied())
            .chain([1])
            .collect();
        Ok(Self {
            net: Mlp::with_activation(name, &sizes, 1.0, Activation::Relu, rng, params)?,
        })
    }

    /// Q of each row, `batch`.
    pub fn q(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[obs, action], 1)?;
        Ok(self.net.forward(&x)?.squeeze(1)?)
    }

    /// The same with the parameters held constant: gradients reach only `action` (the
    /// actor's loss), not this network.
    pub fn q_frozen(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[obs, action], 1)?;
        Ok(self.net.forward_frozen(&x)?.squeeze(1)?)
    }

    pub fn vars(&self) -> Vec<Var> {
        self.net.vars()
    }
}

/// A network and its Polyak-averaged target copy (initialised equal).
pub struct WithTarget {
    pub online: QNet,
    pub target: QNet,
}

impl WithTarget {
    pub fn new(
        name: &str,
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        rng: &mut ChaCha8Rng,
        params: &mut Params,
    ) -> Result<Self> {
        let online = QNet::new(name, obs_dim, act_dim, hidden, rng, params)?;
        let target = QNet::new(
            &format!("{name}_target"),
            obs_dim,
            act_dim,
            hidden,
            rng,
            params,
        )?;
        for (t, o) in target.vars().iter().zip(online.vars()) {
            t.set(o.as_tensor())?;
        }
        Ok(Self { online, target })
    }

    /// φ_targ ← (1 − τ)·φ_targ + τ·φ.
    pub fn polyak(&self, tau: f64) -> Result<()> {
        polyak(&self.target.vars(), &self.online.vars(), tau)
    }
}

/// DDPG's and TD3's actor: a = μ(s) = tanh(net(s)) rescaled to the env's box, with a
/// Polyak-averaged target copy μ_targ. Exploring, it adds Gaussian noise of σ =
/// `exploration_noise` in `[−1, 1]` units, i.e. that fraction of each dimension's half-range
/// (Fujimoto's `max_action · expl_noise`, OmniSafe's `MLPActor`), and clips to the box.
pub struct DeterministicActor {
    pub net: Mlp,
    pub target: Mlp,
    pub scale: ActionScale,
    pub exploration_noise: f64,
}

impl DeterministicActor {
    pub fn new(
        name: &str,
        obs_dim: usize,
        hidden: &[usize],
        space: &Space,
        exploration_noise: f64,
        rng: &mut ChaCha8Rng,
        params: &mut Params,
    ) -> Result<Self> {
        let scale = ActionScale::of(space)?;
        let sizes: Vec<usize> = [obs_dim]
            .into_iter()
            .chain(hidden.iter().copied())
            .chain([scale.act_dim])
            .collect();
        // A small output gain starts μ near the box's centre, as DDPG's ±3e-3 final layer does.
        let mut mlp =
            |name: &str| Mlp::with_activation(name, &sizes, 0.01, Activation::Relu, rng, params);
        let net = mlp(name)?;
        let target = mlp(&format!("{name}_target"))?;
        for (t, o) in target.vars().iter().zip(net.vars()) {
            t.set(o.as_tensor())?;
        }
        Ok(Self {
            net,
            target,
            scale,
            exploration_noise,
        })
    }

    pub fn act_dim(&self) -> usize {
        self.scale.act_dim
    }

    /// μ(s) in `[−1, 1]`, `batch × act_dim`, differentiable in the actor's parameters.
    pub fn forward(&self, obs: &Tensor) -> Result<Tensor> {
        Ok(self.net.forward(obs)?.tanh()?)
    }

    /// μ_targ(s), held constant.
    pub fn target_forward(&self, obs: &Tensor) -> Result<Tensor> {
        Ok(self.target.forward_frozen(obs)?.tanh()?)
    }

    /// θ_targ ← (1 − τ)·θ_targ + τ·θ.
    pub fn polyak(&self, tau: f64) -> Result<()> {
        polyak(&self.target.vars(), &self.net.vars(), tau)
    }
}

impl Act for DeterministicActor {
    /// μ(s) when deterministic, else clip(μ(s) + σ·ε, −1, 1) with ε ~ N(0, I) from `rng`,
    /// rescaled to the env's box.
    fn act(
        &self,
        obs: &Tensor,
        deterministic: bool,
        rng: &mut ChaCha8Rng,
        actions: &mut Vec<f32>,
    ) -> Result<()> {
        let mu: Vec<f32> = self
            .net
            .forward_frozen(obs)?
            .tanh()?
            .flatten_all()?
            .to_vec1()?;
        actions.clear();
        for m in mu {
            let noise = if deterministic {
                0.0
            } else {
                self.exploration_noise * randn(rng)
            };
            actions.push((m as f64 + noise).clamp(-1.0, 1.0) as f32);
        }
        self.scale.to_env(actions);
        Ok(())
    }
}

/// A minibatch as tensors, its actions in `[−1, 1]`.
pub struct BatchTensors {
    pub obs: Tensor,
    pub next_obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    /// 1 where the transition terminated, else 0 (truncation bootstraps); with n-step
    /// returns, the flag of the row's last step.
    pub terminated: Tensor,
    /// `batch × num_costs`.
    pub costs: Tensor,
    /// Each row's steps m and end flag, for [`BatchTensors::bootstrap`].
    steps: Vec<u32>,
    terminated_rows: Vec<f32>,
}

impl BatchTensors {
    /// Draws `n` transitions of `replay` from `rng` into `mb` (its buffers reused) and
    /// converts them; `scale` maps the stored env-box actions to `[−1, 1]`.
    pub fn sample(
        replay: &mut Sampler,
        n: usize,
        scale: &ActionScale,
        rng: &mut ChaCha8Rng,
        mb: &mut Minibatch,
    ) -> Result<Self> {
        replay.sample(n, rng, mb)?;
        scale.to_unit(&mut mb.actions);
        let buffer = replay.buffer();
        let (o, a, c) = (buffer.obs_dim, buffer.act_dim, buffer.num_costs);
        Ok(Self {
            obs: Tensor::from_slice(&mb.obs, (n, o), &DEVICE)?,
            next_obs: Tensor::from_slice(&mb.next_obs, (n, o), &DEVICE)?,
            actions: Tensor::from_slice(&mb.actions, (n, a), &DEVICE)?,
            rewards: Tensor::from_slice(&mb.rewards, n, &DEVICE)?,
            terminated: Tensor::from_slice(&mb.terminated, n, &DEVICE)?,
            costs: Tensor::from_slice(&mb.costs, (n, c), &DEVICE)?,
            steps: mb.steps.clone(),
            terminated_rows: mb.terminated.clone(),
        })
    }

    /// γ^m·(1 − terminated) per row, the weight of the bootstrap value in the TD target
    /// ([`Minibatch::bootstrap`]); γ·(1 − terminated) without n-step returns.
    pub fn bootstrap(&self, gamma: f64) -> Result<Tensor> {
        let w = bootstrap_weights(&self.terminated_rows, &self.steps, gamma);
        Ok(Tensor::from_slice(&w, w.len(), &DEVICE)?)
    }
}

/// The TD target r + `bootstrap`·`next`, held constant, where `bootstrap` is
/// γ^m·(1 − terminated) ([`BatchTensors::bootstrap`]): only termination stops the bootstrap.
pub fn td_target(reward: &Tensor, bootstrap: &Tensor, next: &Tensor) -> Result<Tensor> {
    Ok(bootstrap.mul(next)?.add(reward)?.detach())
}

/// mean (Q(s, a) − y)².
pub fn td_loss(q: &QNet, obs: &Tensor, action: &Tensor, y: &Tensor) -> Result<Tensor> {
    Ok(q.q(obs, action)?.sub(y)?.sqr()?.mean_all()?)
}

/// `loss` plus every cost critic's TD loss against y_c = c + γ_c^m·(1 − terminated)·
/// Q_c,targ(s', a'), where a' (`next_action`) is the next action the reward critics' target
/// used (`cost_q`: `(channel, critic)` pairs).
pub fn add_cost_critic_losses(
    mut loss: Tensor,
    cost_q: &[(usize, WithTarget)],
    b: &BatchTensors,
    next_action: &Tensor,
    cost_gamma: f64,
) -> Result<Tensor> {
    let bootstrap = b.bootstrap(cost_gamma)?;
    for (c, q) in cost_q {
        let cost = b.costs.narrow(1, *c, 1)?.squeeze(1)?;
        let next = q.target.q_frozen(&b.next_obs, next_action)?;
        let y_c = td_target(&cost, &bootstrap, &next)?;
        loss = loss.add(&td_loss(&q.online, &b.obs, &b.actions, &y_c)?)?;
    }
    Ok(loss)
}

/// The actor's loss from its per-row reward objective `objective` (what it descends without
/// constraints) at its own `action`: mean[objective + Σ_k λ_k·Q_c,k(s, a)] / (1 + Σ_k λ_k),
/// cost critic k weighed by `lambdas[k]` and held constant (OmniSafe's `_loss_pi` of SAC-Lag,
/// DDPG-Lag and TD3-Lag). With no λ it is mean(objective).
pub fn lagrangian_actor_loss(
    mut objective: Tensor,
    cost_q: &[(usize, WithTarget)],
    obs: &Tensor,
    action: &Tensor,
    lambdas: &[f64],
) -> Result<Tensor> {
    let total: f64 = lambdas.iter().sum();
    for ((_, q), &l) in cost_q.iter().zip(lambdas) {
        let q_c = q.online.q_frozen(obs, action)?;
        objective = objective.add(&q_c.affine(l, 0.0)?)?;
    }
    Ok(objective.mean_all()?.affine(1.0 / (1.0 + total), 0.0)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hardline_envs::BoxSpace;
    use rand::SeedableRng;

    /// The density of a = tanh(u) by change of variables, checked against a numeric
    /// derivative: p_A(a) = p_U(atanh a) / |da/du|, with da/du from a central difference.
    #[test]
    fn squashed_log_prob_matches_a_numeric_change_of_variables() {
        let (mu, ls) = ([0.3f64, -1.2], [-0.4f64, 0.5]);
        for u in [[0.1f64, -0.7], [2.5, 1.0], [-4.0, 0.0], [9.0, -9.0]] {
            let t = |v: [f64; 2]| Tensor::new(&[[v[0] as f32, v[1] as f32]], &DEVICE).unwrap();
            let got = squashed_log_prob(&t(u), &t(mu), &t(ls))
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()[0] as f64;
            let mut want = 0.0;
            for j in 0..2 {
                let s = ls[j].exp();
                let gauss = -0.5 * ((u[j] - mu[j]) / s).powi(2) - ls[j] - LOG_SQRT_2PI;
                let h = 1e-5;
                let deriv = ((u[j] + h).tanh() - (u[j] - h).tanh()) / (2.0 * h);
                want += gauss - deriv.ln();
            }
            // At |u| = 9, 1 − tanh² u ≈ 6e-8: the naive f32 form would give log 0.
            assert!(
                (got - want).abs() < 2e-3 * want.abs().max(1.0),
                "{u:?}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn actions_rescale_to_the_box_and_back_and_sampling_is_seeded() {
        let space = Space::Box(BoxSpace {
            shape: vec![2],
            low: vec![-2.0, 0.0],
            high: vec![2.0, 1.0],
        });
        let mut params = Params::new();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let pi = SquashedGaussian::new("actor", 3, &[8], &space, &mut rng, &mut params).unwrap();
        let mut a = vec![-1.0, 0.0, 1.0, 0.5];
        pi.scale.to_env(&mut a);
        assert_eq!(a, [-2.0, 0.5, 2.0, 0.75]);
        pi.scale.to_unit(&mut a);
        assert_eq!(a, [-1.0, 0.0, 1.0, 0.5]);
        let obs = Tensor::new(&[[0.1f32, 0.2, 0.3], [1.0, -1.0, 0.0]], &DEVICE).unwrap();
        let (mut x, mut y) = (vec![], vec![]);
        pi.act(&obs, false, &mut ChaCha8Rng::seed_from_u64(5), &mut x)
            .unwrap();
        pi.act(&obs, false, &mut ChaCha8Rng::seed_from_u64(5), &mut y)
            .unwrap();
        assert_eq!(x, y);
        assert!(x
            .chunks(2)
            .all(|r| (-2.0..=2.0).contains(&r[0]) && (0.0..=1.0).contains(&r[1])));
        // The reparameterised sample's log-prob is the squashed density of its own u.
        let s = pi.rsample(&obs, &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
        let mut act: Vec<f32> = s.action.flatten_all().unwrap().to_vec1().unwrap();
        pi.scale.to_env(&mut act);
        for (p, q) in act.iter().zip(&x) {
            assert!((p - q).abs() < 1e-5);
        }
        assert!(s
            .logp
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .all(|l| l.is_finite()));
    }

    #[test]
    fn the_deterministic_actor_starts_equal_to_its_target_and_polyak_moves_it_by_tau() {
        let space = Space::Box(BoxSpace::uniform(2, -2.0, 2.0));
        let mut params = Params::new();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let pi =
            DeterministicActor::new("actor", 3, &[4], &space, 0.1, &mut rng, &mut params).unwrap();
        let flat = |m: &Mlp| -> Vec<f32> {
            m.vars()
                .iter()
                .flat_map(|v| {
                    v.as_tensor()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap()
                })
                .collect()
        };
        assert_eq!(flat(&pi.net), flat(&pi.target));
        assert!(params.contains_key("actor_target.1.bias"));
        let before = flat(&pi.target);
        for v in pi.net.vars() {
            v.set(&v.as_tensor().affine(1.0, 2.0).unwrap()).unwrap();
        }
        pi.polyak(0.005).unwrap();
        for (t, b) in flat(&pi.target).iter().zip(&before) {
            assert!((t - (b + 0.01)).abs() < 1e-6, "{t} vs {b} + 0.005·2");
        }
    }

    #[test]
    fn polyak_moves_targets_by_tau() {
        let mut params = Params::new();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let q = WithTarget::new("q", 2, 1, &[4], &mut rng, &mut params).unwrap();
        let w = |n: &QNet| -> Vec<f32> {
            n.vars()[0]
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        assert_eq!(w(&q.online), w(&q.target));
        let before = w(&q.target);
        let v = &q.online.vars()[0];
        v.set(&v.as_tensor().affine(1.0, 1.0).unwrap()).unwrap();
        q.polyak(0.25).unwrap();
        for (t, b) in w(&q.target).iter().zip(&before) {
            assert!((t - (b + 0.25)).abs() < 1e-6);
        }
    }
}
