//! TRPO (Schulman et al. 2015; OmniSafe `base/trpo.py`): the natural gradient F⁻¹g by
//! conjugate gradient on the exact Fisher-vector product, scaled to the KL radius δ, then a
//! backtracking line search that keeps KL ≤ δ and the surrogate improving; the critics are
//! fitted with minibatch Adam afterwards. `trpo-lag` takes the same step on its combined
//! advantage; `cpo` adds its cost direction to the same step ([`natural_gradient_step`]).
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §TRPO.

use candle_core::Tensor;

use super::cpo::cpo_step;
use super::{AlgoEntry, Algorithm, Collection, UpdateInput, UpdateReport};
use crate::config::{Config, OnPolicyConfig};
use crate::flat::{
    actor_params, conjugate_gradient, dot, fisher_vector_product, flat_grad, get_flat, mean_kl,
    set_flat, surrogate,
};
use crate::nets::{Act, ActorCritic, Params, DEVICE};
use crate::on_policy::{fit_critics, prepare, CriticFit, Networks, UpdateData};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "trpo",
    summary: "TRPO, unconstrained: monotone small steps, the trust-region reference return",
    constrained: false,
    tables: &["on_policy", "trust_region"],
    build: |b| Ok(Box::new(Trpo::new(b.cfg, b.spec)?)),
};

/// The trust-region step's parameters (`[trust_region]`).
pub struct TrpoParams {
    /// δ, the KL radius (OmniSafe 0.01).
    pub target_kl: f64,
    pub cg_iters: usize,
    pub cg_damping: f64,
    /// Backtracking: `steps` tries of 0.8^j (TRPO 15, CPO 20).
    pub line_search_steps: usize,
    pub line_search_decay: f64,
}

impl TrpoParams {
    pub fn of(cfg: &Config) -> Self {
        let t = &cfg.trust_region;
        Self {
            target_kl: t.delta,
            cg_iters: t.cg_iters,
            cg_damping: t.cg_damping,
            line_search_steps: t.line_search_steps,
            line_search_decay: t.line_search_decay,
        }
    }
}

/// What one natural-gradient step did.
#[derive(Debug, Clone, Default)]
pub struct NaturalGradientStats {
    pub kl: f64,
    /// The accepted backtracking exponent j, or `None` when every try was rejected.
    pub accepted: Option<usize>,
    /// CPO's optimisation case (0–4), `None` for TRPO.
    pub case: Option<u8>,
    pub entropy: f64,
}

/// One TRPO step on `adv` (already combined and standardised for TRPO-Lag), or — with `cost`
/// = (centred cost advantages, c = Ĵ_C − d) — one CPO step.
pub fn natural_gradient_step(
    ac: &ActorCritic,
    d: &UpdateData,
    adv: &Tensor,
    cost: Option<(&Tensor, f64)>,
    p: &TrpoParams,
) -> Result<NaturalGradientStats> {
    let params = actor_params(ac);
    let theta = get_flat(&params)?;
    let delta = p.target_kl;
    let fvp = |v: &[f32]| fisher_vector_product(ac, &params, &d.obs, v, p.cg_damping);

    let surr = surrogate(ac, d, adv)?;
    let surr_before = surr.to_scalar::<f32>()? as f64;
    let g = flat_grad(&surr, &params)?;
    let v = conjugate_gradient(fvp, &g, p.cg_iters, 1e-10)?;
    let q = dot(
        &v,
        &fisher_vector_product(ac, &params, &d.obs, &v, p.cg_damping)?,
    );
    anyhow::ensure!(q.is_finite() && q >= 0.0, "xᵀFx = {q} is not ≥ 0");

    let (dir, case, c, cost_before) = match cost {
        None => {
            let alpha = (2.0 * delta / (q + 1e-8)).sqrt();
            (
                v.iter()
                    .map(|x| (alpha * *x as f64) as f32)
                    .collect::<Vec<_>>(),
                None,
                0.0,
                0.0,
            )
        }
        Some((adv_c, c)) => {
            let surr_c = surrogate(ac, d, adv_c)?;
            let cost_before = surr_c.to_scalar::<f32>()? as f64;
            let b = flat_grad(&surr_c, &params)?;
            let bb = dot(&b, &b);
            let w = if bb > 1e-8 {
                conjugate_gradient(fvp, &b, p.cg_iters, 1e-10)?
            } else {
                vec![0.0; b.len()]
            };
            let r = dot(&g, &w);
            let s = dot(&b, &w).max(1e-12);
            let (case, cv, cw) = cpo_step(q, r, s, c, bb, delta);
            let dir = v
                .iter()
                .zip(&w)
                .map(|(x, y)| (cv * *x as f64 + cw * *y as f64) as f32)
                .collect();
            (dir, Some(case), c, cost_before)
        }
    };

    let mut accepted = None;
    let mut kl = 0.0;
    let mut frac = 1.0;
    for j in 0..p.line_search_steps {
        let cand: Vec<f32> = theta
            .iter()
            .zip(&dir)
            .map(|(t, x)| t + (frac * *x as f64) as f32)
            .collect();
        set_flat(&params, &cand)?;
        let new_kl = mean_kl(ac, d)?.to_scalar::<f32>()? as f64;
        let improve = surrogate(ac, d, adv)?.to_scalar::<f32>()? as f64 - surr_before;
        let ok = new_kl.is_finite()
            && new_kl <= delta
            && match (case, cost) {
                (None, _) => improve >= 0.0,
                (Some(case), Some((adv_c, _))) => {
                    let cost_diff =
                        surrogate(ac, d, adv_c)?.to_scalar::<f32>()? as f64 - cost_before;
                    (case <= 1 || improve >= 0.0) && cost_diff <= (-c).max(0.0)
                }
                (Some(_), None) => unreachable!(),
            };
        if ok {
            accepted = Some(j);
            kl = new_kl;
            break;
        }
        frac *= p.line_search_decay;
    }
    if accepted.is_none() {
        set_flat(&params, &theta)?;
    }
    let entropy = ac
        .actor
        .dist(&d.obs)?
        .entropy()?
        .mean_all()?
        .to_scalar::<f32>()? as f64;
    let _ = &DEVICE;
    Ok(NaturalGradientStats {
        kl,
        accepted,
        case,
        entropy,
    })
}

/// A trust-region algorithm's update after its step: the critics, and the report.
pub(super) fn finish(
    nets: &mut Networks,
    data: &UpdateData,
    step: NaturalGradientStats,
    cfg: &OnPolicyConfig,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<UpdateReport> {
    let critic_loss = fit_critics(nets, data, &CriticFit::of(cfg), rng)?;
    Ok(UpdateReport {
        kl: step.kl,
        entropy: step.entropy,
        passes: 1,
        actor_loss: 0.0,
        critic_loss,
        line_search_step: step.accepted,
        cpo_case: step.case,
        alpha: None,
    })
}

/// TRPO on the reward advantage alone.
pub struct Trpo {
    nets: Networks,
    params: TrpoParams,
    cfg: OnPolicyConfig,
}

impl Trpo {
    pub fn new(cfg: &Config, spec: &hardline_envs::EnvSpec) -> Result<Self> {
        Ok(Self {
            nets: Networks::new(&cfg.on_policy, spec, cfg.seed)?,
            params: TrpoParams::of(cfg),
            cfg: cfg.on_policy.clone(),
        })
    }
}

impl Algorithm for Trpo {
    fn name(&self) -> &'static str {
        ENTRY.name
    }
    fn collection(&self) -> Collection {
        Collection::Epoch { snapshots: false }
    }
    fn actor_critic(&self) -> Option<&ActorCritic> {
        Some(&self.nets.ac)
    }
    fn policy(&self) -> &dyn Act {
        &self.nets.ac.actor
    }
    fn params(&self) -> &Params {
        &self.nets.ac.params
    }
    fn begin_epoch(&mut self, epoch: usize, epochs: usize) {
        self.nets.begin_epoch(epoch, epochs);
    }
    fn update(&mut self, input: UpdateInput<'_>) -> Result<UpdateReport> {
        let (_, data) = prepare(&self.nets.ac, input.rollout()?, &self.cfg, &[])?;
        let step = natural_gradient_step(&self.nets.ac, &data, &data.adv, None, &self.params)?;
        finish(&mut self.nets, &data, step, &self.cfg, input.rng)
    }
}
