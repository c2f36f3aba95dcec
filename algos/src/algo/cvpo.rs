//! CVPO, Constrained Variational Policy Optimisation (Liu et al., ICML 2022; FSRL
//! `fsrl/policy/cvpo.py`): safe RL as inference. Every gradient step, on a minibatch of B
//! states from the replay buffer, in FSRL's order:
//!
//! - critics: twin reward critics and one cost critic per constrained channel regress on
//!   y = R + γ^m(1 − terminated)·Q_targ(s', a'), a' ~ π(·|s') (min of the twin targets for the
//!   reward), R an n-step return when `off_policy.n_step` > 1 (FSRL trains on n = 2);
//! - E-step: K actions a_k ~ π_old(·|s) per state, their Q_r and Q_c; one Adam step on the duals
//!   η, λ of L(η, λ) = η·ε + Σ_c λ_c·ε_c + η·mean_s[logsumexp_k((Q_r − Σ_c λ_c·Q_c)/η) − log K],
//!   clamped to [1e-6, estep_dual_max]; the non-parametric policy is the weights
//!   q(a_k|s) = softmax_k((Q_r − Σ_c λ_c·Q_c)/η), the solution of max_q E_q[Q_r] subject to
//!   E_q[Q_c] ≤ ε_c and KL(q‖π_old) ≤ ε;
//! - M-step: weighted maximum likelihood of those actions with MPO's decoupled trust region,
//!   −mean_{s,k} q·[log N(a_k; μ, σ_old) + log N(a_k; μ_old, σ)] + α_μ(KL_μ − ε_μ) +
//!   α_σ(KL_σ − ε_σ), its duals α_μ, α_σ restarted at 0 and moved by one Adam step each
//!   gradient step, clipped to [0, mstep_dual_max]; one Adam step of the actor;
//! - targets: φ_targ ← (1 − τ)·φ_targ + τ·φ; then π_old ← π.
//!
//! ε_c is the per-step cost bound d·(1 − γ_c^T)/(1 − γ_c)/T of a limit d on the episodic cost
//! over an episode of T = `max_episode_steps` steps (FSRL's `qc_thres`).
//!
//! The actor is FSRL's (Tianshou's `ActorProb`, `unbounded = False`, `conditioned_sigma`): a
//! Gaussian over the `[−1, 1]` action scale whose mean is tanh-bounded and whose log σ, a
//! second head, is clamped to [−20, 2]; samples are clipped to the box when executed.
//! Because π_old is copied from π after every gradient step, it *is* π at the start of the
//! next one: the E-step reads the current actor with its gradient cut, and no copy is kept.
//! The update rules, defaults and the deviations from FSRL: `docs/algorithms.md` §CVPO.

use candle_core::{Tensor, D};
use candle_nn::{AdamW, Optimizer};
use hardline_envs::EnvSpec;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::wc_sac::DEFAULT_HORIZON;
use super::{
    per_step_threshold, AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport,
};
use crate::config::{CvpoConfig, OffPolicyConfig};
use crate::nets::{randn, Act, Activation, Mlp, Params, DEVICE};
use crate::off_policy::{
    replay_collection, td_loss, td_target, ActionScale, BatchTensors, WithTarget, LOG_STD_MAX,
    LOG_STD_MIN,
};
use crate::on_policy::adam;
use crate::replay::{Minibatch, Sampler};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "cvpo",
    summary: "Constrained Variational Policy Optimisation: an E-step over sampled actions under the cost bound, a weighted-likelihood M-step in a trust region (off-policy)",
    constrained: true,
    tables: &["off_policy", "cvpo"],
    build: |b| Ok(Box::new(Cvpo::new(b)?)),
};

/// FSRL's `__eps`, the floor of the E-step duals: ten times f32's machine epsilon.
const DUAL_MIN: f64 = f32::EPSILON as f64 * 10.0;
/// log √(2π).
const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_7;
/// The floor of σ² in the KL terms (FSRL's `gaussian_kl`), for numerical stability.
const VAR_MIN: f64 = 1e-6;

/// A Gaussian actor over `[−1, 1]` actions: mean tanh(μ̃(s)), log σ(s) clamped to [−20, 2].
pub struct GaussianActor {
    pub net: Mlp,
    pub act_dim: usize,
    pub scale: ActionScale,
}

impl GaussianActor {
    fn new(
        obs_dim: usize,
        hidden: &[usize],
        scale: ActionScale,
        rng: &mut ChaCha8Rng,
        params: &mut Params,
    ) -> Result<Self> {
        let act_dim = scale.act_dim;
        let sizes: Vec<usize> = [obs_dim]
            .into_iter()
            .chain(hidden.iter().copied())
            .chain([2 * act_dim])
            .collect();
        let net = Mlp::with_activation("actor", &sizes, 0.01, Activation::Relu, rng, params)?;
        Ok(Self {
            net,
            act_dim,
            scale,
        })
    }

    /// (mean, σ), each `batch × act_dim`, differentiable in the actor's parameters.
    fn mean_std(&self, out: &Tensor) -> Result<(Tensor, Tensor)> {
        let a = self.act_dim;
        let mean = out.narrow(1, 0, a)?.tanh()?;
        let std = out
            .narrow(1, a, a)?
            .clamp(LOG_STD_MIN, LOG_STD_MAX)?
            .exp()?;
        Ok((mean, std))
    }

    /// Means and σ as plain rows, the gradient cut.
    fn frozen(&self, obs: &Tensor) -> Result<(Vec<f32>, Vec<f32>)> {
        let (mean, std) = self.mean_std(&self.net.forward_frozen(obs)?)?;
        Ok((
            mean.flatten_all()?.to_vec1()?,
            std.flatten_all()?.to_vec1()?,
        ))
    }
}

impl Act for GaussianActor {
    /// The mean when deterministic (Tianshou's `deterministic_eval`), else a sample; clipped
    /// to the box and rescaled to the env's.
    fn act(
        &self,
        obs: &Tensor,
        deterministic: bool,
        rng: &mut ChaCha8Rng,
        actions: &mut Vec<f32>,
    ) -> Result<()> {
        let (mean, std) = self.frozen(obs)?;
        actions.clear();
        for (m, s) in mean.iter().zip(&std) {
            let z = if deterministic { 0.0 } else { randn(rng) };
            actions.push((*m as f64 + z * *s as f64).clamp(-1.0, 1.0) as f32);
        }
        self.scale.to_env(actions);
        Ok(())
    }
}

/// Adam on plain scalars (PyTorch's defaults β = (0.9, 0.999), eps 1e-8): the duals are a
/// handful of numbers whose gradients are written out below, so no autograd is needed.
#[derive(Debug, Clone)]
struct ScalarAdam {
    lr: f64,
    m: Vec<f64>,
    v: Vec<f64>,
    t: i32,
}

impl ScalarAdam {
    fn new(lr: f64, n: usize) -> Self {
        Self {
            lr,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    fn step(&mut self, x: &mut [f64], grad: &[f64]) {
        const B1: f64 = 0.9;
        const B2: f64 = 0.999;
        self.t += 1;
        let (c1, c2) = (1.0 - B1.powi(self.t), 1.0 - B2.powi(self.t));
        for (i, (x, g)) in x.iter_mut().zip(grad).enumerate() {
            self.m[i] = B1 * self.m[i] + (1.0 - B1) * g;
            self.v[i] = B2 * self.v[i] + (1.0 - B2) * g * g;
            *x -= self.lr * (self.m[i] / c1) / ((self.v[i] / c2).sqrt() + 1e-8);
        }
    }
}

/// The E-step on Q values laid out `[k][b]` (K sampled actions of B states): one Adam step of
/// the duals `[η, λ_1, …]` on L(η, λ) (see the module docs; its gradient, with
/// z = Q_r − Σ_c λ_c·Q_c and w = softmax_k(z/η), is ∂L/∂η = ε + mean_b[LSE_k(z/η) − log K] −
/// mean_b[Σ_k w·z]/η and ∂L/∂λ_c = ε_c − mean_b[Σ_k w·Q_c]), the clamp, then the weights
/// q(a_k|s_b) at the clamped duals, written `[k][b]` into `weights`. Returns L before the step.
fn e_step(
    q_r: &[f32],
    q_c: &[Vec<f32>],
    thresholds: &[f64],
    cfg: &CvpoConfig,
    duals: &mut [f64],
    opt: &mut ScalarAdam,
    weights: &mut Vec<f64>,
) -> f64 {
    let (kb, k) = (q_r.len(), cfg.sample_act_num);
    let b = kb / k;
    // z/η per state, its log-sum-exp over k, the softmax weights, at the duals `d`.
    let soft = |d: &[f64], w: &mut Vec<f64>, z: &mut Vec<f64>| -> Vec<f64> {
        z.clear();
        z.extend((0..kb).map(|i| {
            q_r[i] as f64
                - q_c
                    .iter()
                    .zip(&d[1..])
                    .map(|(q, l)| l * q[i] as f64)
                    .sum::<f64>()
        }));
        w.clear();
        w.resize(kb, 0.0);
        (0..b)
            .map(|s| {
                let max = (0..k)
                    .map(|j| z[j * b + s] / d[0])
                    .fold(f64::NEG_INFINITY, f64::max);
                let mut sum = 0.0;
                for j in 0..k {
                    w[j * b + s] = (z[j * b + s] / d[0] - max).exp();
                    sum += w[j * b + s];
                }
                for j in 0..k {
                    w[j * b + s] /= sum;
                }
                max + sum.ln()
            })
            .collect()
    };
    let mut z = Vec::with_capacity(kb);
    let lse = soft(duals, weights, &mut z);
    let log_k = (k as f64).ln();
    let eta = duals[0];
    let mean_lse = lse.iter().map(|l| l - log_k).sum::<f64>() / b as f64;
    let loss = eta * cfg.estep_kl
        + duals[1..]
            .iter()
            .zip(thresholds)
            .map(|(l, t)| l * t)
            .sum::<f64>()
        + eta * mean_lse;
    let wz = (0..kb).map(|i| weights[i] * z[i]).sum::<f64>() / b as f64;
    let mut grad = vec![cfg.estep_kl + mean_lse - wz / eta];
    for (q, t) in q_c.iter().zip(thresholds) {
        let wq = (0..kb).map(|i| weights[i] * q[i] as f64).sum::<f64>() / b as f64;
        grad.push(t - wq);
    }
    opt.step(duals, &grad);
    for d in duals.iter_mut() {
        *d = d.clamp(DUAL_MIN, cfg.estep_dual_max);
    }
    soft(duals, weights, &mut z);
    loss
}

/// One Adam step from zero moments on a dual α starting at 0 for the loss α·(ε − KL): FSRL
/// builds the M-step's optimiser afresh each update, so its step is −lr·g/(|g| + 1e-8) with
/// g = ε − KL; then the clip to [0, max].
fn fresh_dual(kl: f64, bound: f64, lr: f64, max: f64) -> f64 {
    let mut x = [0.0];
    ScalarAdam::new(lr, 1).step(&mut x, &[bound - kl]);
    x[0].clamp(0.0, max)
}

pub struct Cvpo {
    actor: GaussianActor,
    q: [WithTarget; 2],
    /// `(channel, critic)` per constrained channel.
    cost_q: Vec<(usize, WithTarget)>,
    params: Params,
    actor_opt: AdamW,
    critic_opt: AdamW,
    /// `[η, λ_1, …]`: the E-step's temperature and one multiplier per constraint.
    duals: Vec<f64>,
    dual_opt: ScalarAdam,
    /// ε_c per constraint.
    thresholds: Vec<f64>,
    cfg: OffPolicyConfig,
    cvpo: CvpoConfig,
    mb: Minibatch,
    weights: Vec<f64>,
}

impl Cvpo {
    pub fn new(b: &BuildContext) -> Result<Self> {
        let (cfg, spec): (_, &EnvSpec) = (b.cfg, b.spec);
        let o = &cfg.off_policy;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let mut params = Params::new();
        let obs_dim = spec.obs_dim();
        let scale = ActionScale::of(&spec.action_space)?;
        let actor = GaussianActor::new(obs_dim, &o.hidden, scale, &mut rng, &mut params)?;
        let a = actor.act_dim;
        let mut q =
            |name: &str| WithTarget::new(name, obs_dim, a, &o.hidden, &mut rng, &mut params);
        let q = [q("q0")?, q("q1")?];
        let mut cost_q = vec![];
        for c in b.constraints.iter() {
            let name = format!("cost_q{}", c.index);
            let net = WithTarget::new(&name, obs_dim, a, &o.hidden, &mut rng, &mut params)?;
            cost_q.push((c.index, net));
        }
        let horizon = spec.max_episode_steps.unwrap_or(DEFAULT_HORIZON);
        let thresholds: Vec<f64> = b
            .constraints
            .iter()
            .map(|c| per_step_threshold(c.limit, o.cost_gamma, horizon))
            .collect();
        let mut critic_vars: Vec<_> = q.iter().flat_map(|n| n.online.vars()).collect();
        critic_vars.extend(cost_q.iter().flat_map(|(_, n)| n.online.vars()));
        // η starts at 1, every λ at 0 (FSRL); λ is floored at DUAL_MIN from the first clamp.
        let mut duals = vec![0.0; 1 + cost_q.len()];
        duals[0] = 1.0;
        Ok(Self {
            actor_opt: adam(actor.net.vars(), o.actor_lr)?,
            critic_opt: adam(critic_vars, o.critic_lr)?,
            dual_opt: ScalarAdam::new(cfg.cvpo.estep_dual_lr, duals.len()),
            duals,
            thresholds,
            actor,
            q,
            cost_q,
            params,
            cfg: o.clone(),
            cvpo: cfg.cvpo.clone(),
            mb: Minibatch::default(),
            weights: vec![],
        })
    }

    /// Reward critics' min, or a cost critic, of the online networks at (obs, action), frozen.
    fn q_values(&self, obs: &Tensor, action: &Tensor) -> Result<(Vec<f32>, Vec<Vec<f32>>)> {
        let q_r = self.q[0]
            .online
            .q_frozen(obs, action)?
            .minimum(&self.q[1].online.q_frozen(obs, action)?)?
            .to_vec1()?;
        let q_c = self
            .cost_q
            .iter()
            .map(|(_, q)| Ok(q.online.q_frozen(obs, action)?.to_vec1()?))
            .collect::<Result<Vec<_>>>()?;
        Ok((q_r, q_c))
    }

    /// One gradient step; returns (actor loss, critic loss, entropy of π).
    fn step(&mut self, replay: &mut Sampler, rng: &mut ChaCha8Rng) -> Result<(f64, f64, f64)> {
        let n = self.cfg.batch_size;
        let b = BatchTensors::sample(replay, n, &self.actor.scale, rng, &mut self.mb)?;
        let a = self.actor.act_dim;

        // Critics, on a' ~ π(·|s') clipped to the box.
        let (mean_next, std_next) = self.actor.frozen(&b.next_obs)?;
        let next: Vec<f32> = mean_next
            .iter()
            .zip(&std_next)
            .map(|(m, s)| (*m as f64 + randn(rng) * *s as f64).clamp(-1.0, 1.0) as f32)
            .collect();
        let next_a = Tensor::from_vec(next, (n, a), &DEVICE)?;
        let q_next = self.q[0]
            .target
            .q_frozen(&b.next_obs, &next_a)?
            .minimum(&self.q[1].target.q_frozen(&b.next_obs, &next_a)?)?;
        let y = td_target(&b.rewards, &b.bootstrap(self.cfg.gamma)?, &q_next)?;
        let mut critic_loss = Tensor::new(0f32, &DEVICE)?;
        for q in &self.q {
            critic_loss = critic_loss.add(&td_loss(&q.online, &b.obs, &b.actions, &y)?)?;
        }
        let cost_bootstrap = b.bootstrap(self.cfg.cost_gamma)?;
        for (c, q) in &self.cost_q {
            let cost = b.costs.narrow(1, *c, 1)?.squeeze(1)?;
            let next = q.target.q_frozen(&b.next_obs, &next_a)?;
            let y_c = td_target(&cost, &cost_bootstrap, &next)?;
            critic_loss = critic_loss.add(&td_loss(&q.online, &b.obs, &b.actions, &y_c)?)?;
        }
        self.critic_opt.step(&critic_loss.backward()?)?;
        let critic_loss = critic_loss.to_scalar::<f32>()? as f64;

        // E-step: K actions per state from π_old (= π before this step), rows [k][b].
        let k = self.cvpo.sample_act_num;
        let (mean_old, std_old) = self.actor.frozen(&b.obs)?;
        let mut sampled = Vec::with_capacity(k * n * a);
        for _ in 0..k {
            for (m, s) in mean_old.iter().zip(&std_old) {
                sampled.push((*m as f64 + randn(rng) * *s as f64) as f32);
            }
        }
        let clipped: Vec<f32> = sampled.iter().map(|x| x.clamp(-1.0, 1.0)).collect();
        let obs_k = Tensor::cat(&vec![b.obs.clone(); k], 0)?;
        let (q_r, q_c) = self.q_values(&obs_k, &Tensor::from_vec(clipped, (k * n, a), &DEVICE)?)?;
        e_step(
            &q_r,
            &q_c,
            &self.thresholds,
            &self.cvpo,
            &mut self.duals,
            &mut self.dual_opt,
            &mut self.weights,
        );

        // M-step: weighted likelihood of the sampled actions, decoupled mean and σ.
        let (mean, std) = self.actor.mean_std(&self.actor.net.forward(&b.obs)?)?;
        let mean_old = Tensor::from_vec(mean_old, (n, a), &DEVICE)?;
        let std_old = Tensor::from_vec(std_old, (n, a), &DEVICE)?;
        let sampled = Tensor::from_vec(sampled, (k, n, a), &DEVICE)?;
        // Σ_dims log N(x; μ, σ) for x `k × n × a`, μ and σ `n × a`: `k × n`.
        let log_normal = |mu: &Tensor, sigma: &Tensor| -> Result<Tensor> {
            let z = sampled.broadcast_sub(mu)?.broadcast_div(sigma)?;
            Ok(z.sqr()?
                .affine(-0.5, -LOG_SQRT_2PI)?
                .broadcast_sub(&sigma.log()?)?
                .sum(D::Minus1)?)
        };
        let likelihood = log_normal(&mean, &std_old)?.add(&log_normal(&mean_old, &std)?)?;
        let weights: Vec<f32> = self.weights.iter().map(|w| *w as f32).collect();
        let weights = Tensor::from_vec(weights, (k, n), &DEVICE)?;
        let loss_mle = weights.mul(&likelihood)?.mean_all()?.neg()?;
        let var_old = std_old.sqr()?.clamp(VAR_MIN, f64::MAX)?;
        let var = std.sqr()?.clamp(VAR_MIN, f64::MAX)?;
        let kl_mu = mean_old
            .sub(&mean)?
            .sqr()?
            .div(&var_old)?
            .affine(0.5, 0.0)?
            .sum(D::Minus1)?
            .mean_all()?;
        let kl_std = var
            .div(&var_old)?
            .log()?
            .add(&var_old.div(&var)?)?
            .affine(0.5, -0.5)?
            .sum(D::Minus1)?
            .mean_all()?;
        let c = &self.cvpo;
        let alpha_mu = fresh_dual(
            kl_mu.to_scalar::<f32>()? as f64,
            c.mstep_kl_mu,
            c.mstep_dual_lr,
            c.mstep_dual_max,
        );
        let alpha_std = fresh_dual(
            kl_std.to_scalar::<f32>()? as f64,
            c.mstep_kl_std,
            c.mstep_dual_lr,
            c.mstep_dual_max,
        );
        let actor_loss = loss_mle
            .add(&kl_mu.affine(alpha_mu, -alpha_mu * c.mstep_kl_mu)?)?
            .add(&kl_std.affine(alpha_std, -alpha_std * c.mstep_kl_std)?)?;
        self.actor_opt.step(&actor_loss.backward()?)?;

        for q in self.q.iter().chain(self.cost_q.iter().map(|(_, q)| q)) {
            q.polyak(self.cfg.tau)?;
        }
        // The Gaussian's entropy, Σ_dims (½·log(2πe) + log σ), at π before this step.
        let entropy = std_old
            .log()?
            .affine(1.0, 0.5 + LOG_SQRT_2PI)?
            .sum(D::Minus1)?
            .mean_all()?
            .to_scalar::<f32>()? as f64;
        Ok((actor_loss.to_scalar::<f32>()? as f64, critic_loss, entropy))
    }
}

impl Algorithm for Cvpo {
    fn name(&self) -> &'static str {
        ENTRY.name
    }
    fn collection(&self) -> Collection {
        replay_collection(&self.cfg)
    }
    fn policy(&self) -> &dyn Act {
        &self.actor
    }
    fn params(&self) -> &Params {
        &self.params
    }
    fn update(&mut self, mut input: UpdateInput<'_>) -> Result<UpdateReport> {
        let (mut replay, updates, rng) = input.replay()?;
        let mut report = UpdateReport::default();
        for _ in 0..updates {
            let (a, c, e) = self.step(&mut replay, rng)?;
            report.actor_loss += a / updates as f64;
            report.critic_loss += c / updates as f64;
            report.entropy += e / updates as f64;
        }
        report.passes = updates;
        report.kl = f64::NAN;
        Ok(report)
    }
    fn multipliers(&self) -> Vec<f64> {
        self.duals[1..].to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(k: usize) -> CvpoConfig {
        CvpoConfig {
            sample_act_num: k,
            ..CvpoConfig::default()
        }
    }

    /// L(η, λ) by its definition, for the finite-difference check.
    fn dual_loss(q_r: &[f32], q_c: &[f32], thr: f64, k: usize, eps: f64, d: [f64; 2]) -> f64 {
        let b = q_r.len() / k;
        let mut mean = 0.0;
        for s in 0..b {
            let z: Vec<f64> = (0..k)
                .map(|j| (q_r[j * b + s] as f64 - d[1] * q_c[j * b + s] as f64) / d[0])
                .collect();
            let max = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let lse = max + z.iter().map(|x| (x - max).exp()).sum::<f64>().ln();
            mean += (lse - (k as f64).ln()) / b as f64;
        }
        d[0] * eps + d[1] * thr + d[0] * mean
    }

    /// The E-step's analytic gradient is the loss's (finite differences), and Adam's first
    /// step moves each dual by −lr·sign(∂L).
    #[test]
    fn the_e_step_descends_its_dual_loss_with_the_right_gradient() {
        let (k, b) = (4, 3);
        let q_r: Vec<f32> = (0..k * b).map(|i| ((i * 7) % 5) as f32 - 1.0).collect();
        let q_c: Vec<f32> = (0..k * b).map(|i| ((i * 3) % 4) as f32 * 0.5).collect();
        let thr = 0.3;
        let c = cfg(k);
        let d0 = [1.3, 0.4];
        let h = 1e-6;
        let num = |i: usize| {
            let (mut up, mut down) = (d0, d0);
            up[i] += h;
            down[i] -= h;
            (dual_loss(&q_r, &q_c, thr, k, c.estep_kl, up)
                - dual_loss(&q_r, &q_c, thr, k, c.estep_kl, down))
                / (2.0 * h)
        };
        let mut duals = d0.to_vec();
        let mut opt = ScalarAdam::new(c.estep_dual_lr, 2);
        let mut w = vec![];
        let loss = e_step(
            &q_r,
            std::slice::from_ref(&q_c),
            &[thr],
            &c,
            &mut duals,
            &mut opt,
            &mut w,
        );
        assert!((loss - dual_loss(&q_r, &q_c, thr, k, c.estep_kl, d0)).abs() < 1e-12);
        for i in 0..2 {
            let g = num(i);
            let moved = duals[i] - d0[i];
            assert!(
                (moved + c.estep_dual_lr * g.signum()).abs() < 1e-6,
                "dual {i}: moved {moved}, ∂L {g}"
            );
        }
        // Weights: a softmax over k for every state, at the new duals.
        for s in 0..b {
            let sum: f64 = (0..k).map(|j| w[j * b + s]).sum();
            assert!((sum - 1.0).abs() < 1e-12);
            let z = |j: usize| q_r[j * b + s] as f64 - duals[1] * q_c[j * b + s] as f64;
            let best = (0..k).max_by(|&x, &y| z(x).total_cmp(&z(y))).unwrap();
            assert!((0..k).all(|j| w[best * b + s] >= w[j * b + s]));
        }
    }

    /// The E-step solves its constrained problem: on one state whose high-reward actions are
    /// costly, many steps drive λ up until the weighted cost meets ε_c, and the weights move
    /// away from the costly actions; with a bound every action meets, λ falls to its floor.
    /// (ε 0.5 makes a weighted cost of 0.2 reachable: at the default 0.02, q stays so near
    /// π_old's uniform weights that its cost cannot fall below ≈ 0.3.)
    #[test]
    fn the_e_step_prices_costly_actions_until_the_weighted_cost_meets_its_bound() {
        let k = 8;
        let q_r: Vec<f32> = (0..k).map(|j| j as f32).collect();
        let q_c: Vec<f32> = (0..k).map(|j| if j >= 4 { 1.0 } else { 0.0 }).collect();
        let c = CvpoConfig {
            estep_dual_lr: 0.05,
            estep_kl: 0.5,
            ..cfg(k)
        };
        let run = |thr: f64| {
            let mut duals = vec![1.0, 0.0];
            let mut opt = ScalarAdam::new(c.estep_dual_lr, 2);
            let mut w = vec![];
            for _ in 0..4000 {
                e_step(
                    &q_r,
                    std::slice::from_ref(&q_c),
                    &[thr],
                    &c,
                    &mut duals,
                    &mut opt,
                    &mut w,
                );
            }
            let cost: f64 = (0..k).map(|j| w[j] * q_c[j] as f64).sum();
            (duals, cost)
        };
        let (duals, cost) = run(0.2);
        assert!(duals[1] > 1.0, "λ {duals:?}");
        assert!((cost - 0.2).abs() < 0.05, "weighted cost {cost}");
        let (duals, _) = run(2.0);
        assert!(duals[1] <= 1e-3, "λ {duals:?}");
    }

    /// CVPO trains end to end on the hazard robot: finite losses, one λ per constraint, never
    /// below its floor, and a run is reproducible from its seed.
    #[test]
    fn cvpo_trains_on_the_hazard_robot_reproducibly() {
        use crate::train::fixtures;
        let run = || {
            let mut t = fixtures::trainer(fixtures::tiny_hazard_off_policy("cvpo", 2));
            (0..2)
                .map(|_| {
                    let m = t.epoch().unwrap();
                    assert!(
                        m.actor_loss.is_finite() && m.critic_loss.is_finite(),
                        "{m:?}"
                    );
                    assert_eq!(m.multipliers.len(), 1);
                    assert!(m.multipliers[0] >= DUAL_MIN, "{:?}", m.multipliers);
                    (m.actor_loss, m.critic_loss, m.multipliers[0])
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(), run());
    }

    #[test]
    fn a_fresh_m_step_dual_is_lr_when_its_kl_is_over_the_bound_and_0_under() {
        assert!((fresh_dual(0.01, 0.005, 0.1, 0.5) - 0.1).abs() < 1e-6);
        assert_eq!(fresh_dual(0.001, 0.005, 0.1, 0.5), 0.0);
        assert_eq!(fresh_dual(0.01, 0.005, 0.1, 0.05), 0.05);
    }
}
