//! WC-SAC, Worst-Case Soft Actor-Critic (Yang, Simão, Tindemans & Spaan, AAAI 2021; the
//! authors' `wc_sac/sac/wcsac.py`): SAC whose cost critic is Gaussian — a mean head Q_c and a
//! variance head V_c per constrained channel — so that the actor can be held to the upper tail
//! of the cost-to-go, CVaR_α = Q_c + (φ(Φ⁻¹(α))/α)·√V_c, instead of its mean. Each gradient
//! step is SAC's (`sac.rs`) plus, per channel and on the same minibatch:
//!
//! - targets, at the reward critics' next action ã' ~ π(·|s'), held constant:
//!   Q̂_c = c + γ(1 − terminated)·Q_c'(s', ã'), V̂_c = c² + (1 − terminated)·(2γc·Q_c'(s', ã') +
//!   γ²·V_c'(s', ã') + γ²·Q_c'(s', ã')²) − Q_c(s, a)², clipped to [1e-8, 1e8];
//! - losses: ½·mean (Q_c − Q̂_c)² and the 2-Wasserstein form ½·mean(V_c + V̂_c − 2√(V_c·V̂_c));
//! - actor: SAC's objective plus (β − damp)·CVaR_α(s, ã), damp = damp_scale·mean(d_step −
//!   CVaR_α(s, a));
//! - safety weight β = softplus(ρ): ρ descends β·(d_step − mean CVaR_α(s, a)) with Adam at
//!   `actor_lr × lr_scale`, d_step = d·(1 − γ^T)/(1 − γ)/T the per-step threshold of the
//!   episode limit d over the horizon T.
//!
//! The update, its defaults and the one deliberate deviation (the (1 − terminated) in V̂_c):
//! `docs/algorithms.md` §WC-SAC.

use candle_core::{Tensor, Var};
use candle_nn::{AdamW, Optimizer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::sac::{SacExtension, SacNets};
use super::{AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport};
use crate::config::WcSacConfig;
use crate::nets::{Act, Params, DEVICE};
use crate::off_policy::{softplus, td_target, BatchTensors, QNet, WithTarget};
use crate::on_policy::adam;
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "wc-sac",
    summary: "Worst-case SAC: a Gaussian cost critic and a safety weight on the CVaR of the cost, for limits on the cost's tail",
    constrained: true,
    tables: &["off_policy", "sac", "wc_sac"],
    build: |b| Ok(Box::new(WcSac::new(b)?)),
};

/// The horizon of d_step when the env declares none: the original's `max_ep_len` default.
pub(super) const DEFAULT_HORIZON: u32 = 1000;
/// V_c and V̂_c are clipped to this range (the original's `tf.clip_by_value(…, 1e-8, 1e8)`).
const VAR_MIN: f64 = 1e-8;
const VAR_MAX: f64 = 1e8;

/// Φ⁻¹(p), the standard normal quantile, for p in (0, 1) (±∞ at 0 and 1, NaN outside):
/// Acklam's rational approximations (P. J. Acklam, "An algorithm for computing the inverse
/// normal cumulative distribution function", 2003), relative error below 1.15e-9 — ample
/// for a risk level's constant.
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    const P_LOW: f64 = 0.02425;
    // The tails: x = ±C(q)/D(q) in q = √(−2 ln p'), p' the nearer tail's probability.
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p.is_nan() || !(0.0..=1.0).contains(&p) {
        f64::NAN
    } else if p == 0.0 {
        f64::NEG_INFINITY
    } else if p == 1.0 {
        f64::INFINITY
    } else if p < P_LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p <= 1.0 - P_LOW {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    }
}

/// φ(x), the standard normal density.
pub fn normal_pdf(x: f64) -> f64 {
    (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// The CVaR constant of a Gaussian at risk level α: φ(Φ⁻¹(α))/α (the original's `pdf_cdf =
/// cl**(-1)*norm.pdf(norm.ppf(cl))`), so that CVaR_α = μ + pdf_cdf(α)·σ. 0.7979 at α = 0.5,
/// 1.755 at 0.1, 0 at 1 (the mean).
pub fn pdf_cdf(alpha: f64) -> f64 {
    if alpha >= 1.0 {
        return 0.0;
    }
    normal_pdf(normal_quantile(alpha)) / alpha
}

/// d_step = d·(1 − γ^T)/(1 − γ)/T (safety-starter's and the original's `cost_constraint`; the
/// reference's "per-step threshold"): the discounted sum over T steps of the episode limit d
/// spread evenly over them, d/T a step — the bound on the discounted cost-to-go Q_c.
pub fn per_step_threshold(limit: f64, gamma: f64, horizon: u32) -> f64 {
    let t = f64::from(horizon);
    if gamma == 1.0 {
        return limit;
    }
    limit * (1.0 - gamma.powf(t)) / (1.0 - gamma) / t
}

/// The Gaussian critic's targets (Q̂_c, V̂_c), held constant, from the step's `cost`, the
/// `terminated` flags, the targets' Q_c' and V_c' at (s', ã') and the online Q_c(s, a).
pub fn gaussian_targets(
    cost: &Tensor,
    terminated: &Tensor,
    gamma: f64,
    q_next: &Tensor,
    v_next: &Tensor,
    q_now: &Tensor,
) -> Result<(Tensor, Tensor)> {
    let q_hat = td_target(cost, &terminated.affine(-gamma, gamma)?, q_next)?;
    let tail = cost
        .mul(q_next)?
        .affine(2.0 * gamma, 0.0)?
        .add(&v_next.affine(gamma * gamma, 0.0)?)?
        .add(&q_next.sqr()?.affine(gamma * gamma, 0.0)?)?;
    let v_hat = terminated
        .affine(-1.0, 1.0)?
        .mul(&tail)?
        .add(&cost.sqr()?)?
        .sub(&q_now.sqr()?)?
        .clamp(VAR_MIN, VAR_MAX)?
        .detach();
    Ok((q_hat, v_hat))
}

/// ½·mean(V + V̂ − 2√(V·V̂)): the squared 2-Wasserstein distance between N(·, V) and N(·, V̂)
/// without its mean term (which the mean head's loss carries), halved as in the original.
pub fn wasserstein_variance_loss(v: &Tensor, v_hat: &Tensor) -> Result<Tensor> {
    let cross = v.mul(v_hat)?.sqrt()?.affine(2.0, 0.0)?;
    Ok(v.add(v_hat)?.sub(&cross)?.mean_all()?.affine(0.5, 0.0)?)
}

/// One channel's Gaussian safety critic: the mean head Q_c (a linear output) and the variance
/// head V_c (softplus of its output, clipped to [1e-8, 1e8]), each with its Polyak target.
struct SafetyCritic {
    channel: usize,
    mean: WithTarget,
    var: WithTarget,
}

/// V_c(s, a) of `net`; `frozen`: gradients reach only `action`.
fn variance(net: &QNet, obs: &Tensor, action: &Tensor, frozen: bool) -> Result<Tensor> {
    let raw = if frozen {
        net.q_frozen(obs, action)?
    } else {
        net.q(obs, action)?
    };
    Ok(softplus(&raw)?.clamp(VAR_MIN, VAR_MAX)?)
}

/// WC-SAC's additions to SAC's step: the safety critics, their optimiser and the safety
/// weights β_k = softplus(ρ_k), one per constrained channel.
struct Safety {
    critics: Vec<SafetyCritic>,
    /// ρ, one entry per channel.
    rho: Var,
    critic_opt: AdamW,
    beta_opt: AdamW,
    /// d_step per channel.
    thresholds: Vec<f64>,
    pdf_cdf: f64,
    damp_scale: f64,
    cost_gamma: f64,
    /// mean CVaR_α(s, a) per channel on this step's minibatch, before the critics' step (what
    /// damp and β's loss read).
    batch_cvar: Vec<f64>,
}

impl Safety {
    fn betas(&self) -> Result<Vec<f64>> {
        Ok(softplus(self.rho.as_tensor())?
            .to_vec1::<f32>()?
            .into_iter()
            .map(f64::from)
            .collect())
    }
}

impl SacExtension for Safety {
    fn critic_step(&mut self, b: &BatchTensors, next_action: &Tensor) -> Result<f64> {
        let mut loss = Tensor::new(0f32, &DEVICE)?;
        for (k, c) in self.critics.iter().enumerate() {
            let cost = b.costs.narrow(1, c.channel, 1)?.squeeze(1)?;
            let q_next = c.mean.target.q_frozen(&b.next_obs, next_action)?;
            let v_next = variance(&c.var.target, &b.next_obs, next_action, true)?;
            let q = c.mean.online.q(&b.obs, &b.actions)?;
            let v = variance(&c.var.online, &b.obs, &b.actions, false)?;
            let (q_hat, v_hat) = gaussian_targets(
                &cost,
                &b.terminated,
                self.cost_gamma,
                &q_next,
                &v_next,
                &q.detach(),
            )?;
            let cvar = q.add(&v.sqrt()?.affine(self.pdf_cdf, 0.0)?)?;
            self.batch_cvar[k] = cvar.mean_all()?.to_scalar::<f32>()? as f64;
            let mean_loss = q.sub(&q_hat)?.sqr()?.mean_all()?.affine(0.5, 0.0)?;
            loss = loss
                .add(&mean_loss)?
                .add(&wasserstein_variance_loss(&v, &v_hat)?)?;
        }
        self.critic_opt.step(&loss.backward()?)?;
        Ok(loss.to_scalar::<f32>()? as f64)
    }

    fn actor_term(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor> {
        let betas = self.betas()?;
        let mut term = Tensor::zeros(obs.dim(0)?, candle_core::DType::F32, &DEVICE)?;
        for (k, c) in self.critics.iter().enumerate() {
            let damp = self.damp_scale * (self.thresholds[k] - self.batch_cvar[k]);
            let q = c.mean.online.q_frozen(obs, action)?;
            let v = variance(&c.var.online, obs, action, true)?;
            let cvar = q.add(&v.sqrt()?.affine(self.pdf_cdf, 0.0)?)?;
            term = term.add(&cvar.affine(betas[k] - damp, 0.0)?)?;
        }
        Ok(term)
    }

    fn finish_step(&mut self, tau: f64) -> Result<()> {
        let slack: Vec<f32> = self
            .thresholds
            .iter()
            .zip(&self.batch_cvar)
            .map(|(d, cvar)| (d - cvar) as f32)
            .collect();
        let slack = Tensor::from_vec(slack, self.thresholds.len(), &DEVICE)?;
        let beta_loss = softplus(self.rho.as_tensor())?.mul(&slack)?.sum_all()?;
        self.beta_opt.step(&beta_loss.backward()?)?;
        for c in &self.critics {
            c.mean.polyak(tau)?;
            c.var.polyak(tau)?;
        }
        Ok(())
    }
}

pub struct WcSac {
    nets: SacNets,
    safety: Safety,
}

impl WcSac {
    pub fn new(b: &BuildContext) -> Result<Self> {
        let (cfg, w): (_, &WcSacConfig) = (b.cfg, &b.cfg.wc_sac);
        let mut nets = SacNets::new(cfg, b.spec, &[])?;
        // The safety critics draw their initial weights from their own stream of the run's
        // seed, so SAC's networks start exactly as `sac`'s.
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5743_5341_4300_0000);
        let (obs_dim, act_dim, hidden) =
            (b.spec.obs_dim(), nets.actor.act_dim, &cfg.off_policy.hidden);
        let mut critics = vec![];
        for c in b.constraints.iter() {
            let mut head = |name: String| {
                WithTarget::new(&name, obs_dim, act_dim, hidden, &mut rng, &mut nets.params)
            };
            critics.push(SafetyCritic {
                channel: c.index,
                mean: head(format!("cost_q{}", c.index))?,
                var: head(format!("cost_var{}", c.index))?,
            });
        }
        // β = softplus(ρ) starts at beta_init: ρ = log(e^β − 1).
        let rho0 = w.beta_init.exp_m1().ln() as f32;
        let n = critics.len();
        let rho = Var::from_tensor(&Tensor::from_vec(vec![rho0; n], n, &DEVICE)?)?;
        nets.params.insert("soft_beta".into(), rho.clone());
        let vars: Vec<Var> = critics
            .iter()
            .flat_map(|c| c.mean.online.vars().into_iter().chain(c.var.online.vars()))
            .collect();
        let o = &cfg.off_policy;
        let horizon = b.spec.max_episode_steps.unwrap_or(DEFAULT_HORIZON);
        let thresholds = b
            .constraints
            .iter()
            .map(|c| per_step_threshold(c.limit, o.cost_gamma, horizon))
            .collect();
        Ok(Self {
            safety: Safety {
                critics,
                critic_opt: adam(vars, o.critic_lr)?,
                beta_opt: adam(vec![rho.clone()], o.actor_lr * w.lr_scale)?,
                rho,
                thresholds,
                pdf_cdf: pdf_cdf(w.risk_level),
                damp_scale: w.damp_scale,
                cost_gamma: o.cost_gamma,
                batch_cvar: vec![0.0; n],
            },
            nets,
        })
    }
}

impl Algorithm for WcSac {
    fn name(&self) -> &'static str {
        ENTRY.name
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
        self.nets
            .steps_with(&mut replay, updates, &[], Some(&mut self.safety), rng)
    }
    /// β per constrained channel.
    fn multipliers(&self) -> Vec<f64> {
        self.safety.betas().unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pdf_cdf_is_the_gaussian_cvar_constant() {
        // φ(0)/0.5 = 2/√(2π) = 0.797 885.
        assert!((pdf_cdf(0.5) - 0.7979).abs() < 1e-4, "{}", pdf_cdf(0.5));
        assert!((pdf_cdf(0.5) - 2.0 / (2.0 * std::f64::consts::PI).sqrt()).abs() < 1e-9);
        // Towards α = 1 the tail is the whole distribution: CVaR → the mean.
        assert!(pdf_cdf(1.0 - 1e-9) < 1e-7, "{}", pdf_cdf(1.0 - 1e-9));
        assert!(pdf_cdf(1.0 - 1e-6) < pdf_cdf(1.0 - 1e-3));
        assert_eq!(pdf_cdf(1.0), 0.0);
        // α = 0.1: φ(−1.281 552)/0.1 = 1.754 983.
        assert!((pdf_cdf(0.1) - 1.754_983).abs() < 1e-5, "{}", pdf_cdf(0.1));
        // Smaller α, more averse.
        assert!(pdf_cdf(0.01) > pdf_cdf(0.1) && pdf_cdf(0.1) > pdf_cdf(0.5));
    }

    #[test]
    fn the_normal_quantile_matches_published_values() {
        // Abramowitz & Stegun table 26.5 / scipy.stats.norm.ppf, to 16 digits.
        for (p, x) in [
            (0.5, 0.0),
            (0.975, 1.959_963_984_540_054),
            (0.025, -1.959_963_984_540_054),
            (0.1, -1.281_551_565_544_600_4),
            (0.9, 1.281_551_565_544_600_4),
            (0.01, -2.326_347_874_040_840_8),
            (0.99, 2.326_347_874_040_840_8),
            (1e-6, -4.753_424_308_822_899),
            (0.3, -0.524_400_512_708_041_2),
        ] {
            let got = normal_quantile(p);
            assert!(
                (got - x).abs() <= 1.2e-9 * x.abs().max(1.0),
                "Φ⁻¹({p}) = {got}, want {x}"
            );
        }
        assert_eq!(normal_quantile(0.0), f64::NEG_INFINITY);
        assert_eq!(normal_quantile(1.0), f64::INFINITY);
        assert!(normal_quantile(1.5).is_nan() && normal_quantile(f64::NAN).is_nan());
    }

    fn t(v: &[f32]) -> Tensor {
        Tensor::new(v, &DEVICE).unwrap()
    }

    #[test]
    fn the_variance_target_matches_a_hand_computed_example() {
        // Row 0: c = 1, γ = 0.9, Q' = 2, V' = 0.5, Q = 2.5:
        //   1 + 2·0.9·1·2 + 0.81·0.5 + 0.81·4 − 6.25 = 1 + 3.6 + 0.405 + 3.24 − 6.25 = 1.995.
        // Row 1, terminated: nothing is bootstrapped, 1 − 0.5² = 0.75 (and Q̂ = c = 1).
        // Row 2: c = 0, Q' = V' = 0, Q = 1: −1, clipped to 1e-8.
        let (q_hat, v_hat) = gaussian_targets(
            &t(&[1.0, 1.0, 0.0]),
            &t(&[0.0, 1.0, 0.0]),
            0.9,
            &t(&[2.0, 2.0, 0.0]),
            &t(&[0.5, 0.5, 0.0]),
            &t(&[2.5, 0.5, 1.0]),
        )
        .unwrap();
        let q_hat = q_hat.to_vec1::<f32>().unwrap();
        let v_hat = v_hat.to_vec1::<f32>().unwrap();
        for (got, want) in q_hat.iter().zip([2.8f32, 1.0, 0.0]) {
            assert!((got - want).abs() < 1e-6, "{q_hat:?}");
        }
        for (got, want) in v_hat.iter().zip([1.995f32, 0.75, 1e-8]) {
            assert!((got - want).abs() < 1e-6, "{v_hat:?}");
        }
        // The variance loss is 0 when V = V̂ and ½(√V − √V̂)² otherwise.
        let l = |v: &[f32], w: &[f32]| {
            wasserstein_variance_loss(&t(v), &t(w))
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        assert!(l(&[2.0, 3.0], &[2.0, 3.0]).abs() < 1e-6);
        assert!((l(&[4.0], &[1.0]) - 0.5).abs() < 1e-6);
    }

    #[test]
    fn the_per_step_threshold_spreads_the_limit_over_the_horizon() {
        // 2·(1 − 0.99¹⁵⁰)/0.01/150 = 2·(1 − 0.221 45)/1.5 = 1.0381.
        let d = per_step_threshold(2.0, 0.99, 150);
        assert!((d - 1.0381).abs() < 1e-4, "{d}");
        assert_eq!(per_step_threshold(2.0, 1.0, 150), 2.0);
    }
}
