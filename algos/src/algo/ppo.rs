//! PPO-clip (Schulman et al. 2017; OmniSafe `base/ppo.py`): `update_iters` shuffled passes
//! of minibatch steps on the clipped surrogate, critics fitted in the same passes, stopped
//! after a pass whose KL exceeds `target_kl`. `ppo-lag` and `pid-lag` run the same passes on
//! their combined advantage.
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §PPO.

use candle_core::Tensor;
use candle_nn::{AdamW, Optimizer};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use super::{AlgoEntry, Algorithm, Collection, UpdateInput, UpdateReport};
use crate::config::Config;
use crate::fastnet::{Adam, FlatNets, Rows};
use crate::nets::{Act, ActorCritic, Params, DEVICE};
use crate::on_policy::{
    clip_grad_norm, critic_loss, critic_step, flat_kl_entropy, prepare, CriticFit, Networks,
    UpdateData,
};
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "ppo",
    summary: "PPO-clip, unconstrained (costs logged, not optimised): the reference return",
    constrained: false,
    tables: &["on_policy", "ppo"],
    build: |b| Ok(Box::new(Ppo::new(b.cfg, b.spec)?)),
};

/// The clipped passes' parameters.
pub struct PpoParams {
    pub clip: f64,
    pub target_kl: f64,
    pub entropy_coef: f64,
    pub critics: CriticFit,
}

impl PpoParams {
    pub fn of(cfg: &Config) -> Self {
        Self {
            clip: cfg.ppo.clip,
            target_kl: cfg.ppo.target_kl,
            entropy_coef: cfg.ppo.entropy_coef,
            critics: CriticFit::of(&cfg.on_policy),
        }
    }
}

/// PPO: the clipped passes on the reward advantage alone.
pub struct Ppo {
    nets: Networks,
    params: PpoParams,
    cfg: crate::config::OnPolicyConfig,
}

impl Ppo {
    pub fn new(cfg: &Config, spec: &hardline_envs::EnvSpec) -> Result<Self> {
        Ok(Self {
            nets: Networks::new(&cfg.on_policy, spec, cfg.seed)?,
            params: PpoParams::of(cfg),
            cfg: cfg.on_policy.clone(),
        })
    }
}

impl Algorithm for Ppo {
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
        clipped_passes(&mut self.nets, &data, &self.params, input.rng)
    }
}

/// PPO-clip: `update_iters` shuffled passes of minibatch steps over the epoch's data for the
/// actor (and the critics, in the same passes as OmniSafe does), stopping after a pass whose
/// KL exceeds `target_kl`. The steps run on the flat networks ([`crate::fastnet`]); the
/// candle form of one step is [`candle_step`], which the tests hold them to.
pub fn clipped_passes(
    nets: &mut Networks,
    d: &UpdateData,
    p: &PpoParams,
    rng: &mut ChaCha8Rng,
) -> Result<UpdateReport> {
    nets.flat.pull_actor()?;
    nets.flat.pull_critics()?;
    let mut order: Vec<u32> = (0..d.len as u32).collect();
    let mut stats = UpdateReport::default();
    for _ in 0..p.critics.passes {
        order.shuffle(rng);
        for chunk in order.chunks(p.critics.minibatch) {
            stats.critic_loss =
                critic_step(&mut nets.flat, &mut nets.critic_opt, d, chunk, &p.critics);
            stats.actor_loss = actor_step(&mut nets.flat, &mut nets.actor_opt, d, chunk, p);
        }
        stats.passes += 1;
        let (kl, _) = flat_kl_entropy(&mut nets.flat, d);
        stats.kl = kl;
        if kl > p.target_kl {
            break;
        }
    }
    let (kl, ent) = flat_kl_entropy(&mut nets.flat, d);
    stats.kl = kl;
    stats.entropy = ent;
    nets.flat.push_actor()?;
    nets.flat.push_critics()?;
    Ok(stats)
}

/// One Adam step of the actor on the rows `idx`: the clipped surrogate
/// L = −mean min(ρA, clip(ρ, 1 ± ε)A) − c_H·mean H, ρ = exp(log π − log π_old), with its exact
/// gradient. Where the two surrogate terms are equal (ρ inside the clip range) each carries
/// half the gradient, and a clamp at its bound passes none, as candle's `minimum`/`maximum`
/// backward does. Returns the loss.
pub fn actor_step(
    f: &mut FlatNets,
    opt: &mut Adam,
    d: &UpdateData,
    idx: &[u32],
    p: &PpoParams,
) -> f64 {
    let h = &d.host;
    let rows = idx.len();
    let act_width = if f.actor.log_std.is_some() {
        f.actor.act_dim
    } else {
        1
    };
    Rows::gather(&mut f.rows.x, &h.obs, h.obs_dim, idx);
    Rows::gather(&mut f.rows.a, &h.actions, act_width, idx);
    let x = std::mem::take(&mut f.rows.x);
    f.actor_forward(&x);
    let FlatNets {
        actor,
        actor_p,
        tape,
        rows: buf,
        ..
    } = f;
    actor_p.grad.fill(0.0);
    actor.log_prob(&actor_p.data, &buf.out, &buf.a, &mut buf.logp);
    let (lo, hi) = ((1.0 - p.clip) as f32, (1.0 + p.clip) as f32);
    let inv_b = 1.0 / rows as f32;
    let mut surr_sum = 0.0f32;
    // ∂L/∂log π per row, into buf.b.
    buf.b.clear();
    let half = |a: bool, b: bool| f32::from(u8::from(a)) / (f32::from(u8::from(b)) + 1.0);
    for (k, &i) in idx.iter().enumerate() {
        let i = i as usize;
        let adv = h.adv[i];
        let ratio = (buf.logp[k] - h.logp_old[i]).exp();
        let c1 = ratio.max(lo);
        let c = c1.min(hi);
        let (s1, s2) = (ratio * adv, c * adv);
        let s = s1.min(s2);
        surr_sum += s;
        // Gradient shares of min(s1, s2), min(c1, hi) and max(ratio, lo), ties halved.
        let (g1, g2) = (half(s == s1, s == s2), half(s == s2, s == s1));
        let through_clamp = half(c == c1, c == hi) * half(c1 == ratio, c1 == lo);
        let d_ratio = -inv_b * adv * (g1 + g2 * through_clamp);
        buf.b.push(d_ratio * ratio);
    }
    let mut loss = -(surr_sum * inv_b) as f64;
    actor.log_prob_backward(
        &actor_p.data,
        &buf.out,
        &buf.a,
        &buf.b,
        &mut buf.d_out,
        &mut actor_p.grad,
    );
    if p.entropy_coef != 0.0 {
        let ent = actor.entropy(
            &actor_p.data,
            &buf.out,
            -(p.entropy_coef as f32),
            &mut buf.d_out,
            &mut actor_p.grad,
        );
        loss -= p.entropy_coef * ent;
    }
    actor
        .net
        .backward(&actor_p.data, &x, tape, &buf.d_out, &mut actor_p.grad);
    actor_p.clip_grad_norm(p.critics.max_grad_norm);
    opt.step(&mut actor_p.data, &actor_p.grad);
    f.rows.x = x;
    loss
}

/// The candle form of one minibatch step of [`clipped_passes`] (critics, then actor, each
/// clipped and stepped by candle-nn's AdamW): the reference the flat step is tested and
/// benchmarked against. Returns (critic loss, actor loss).
pub fn candle_step(
    ac: &ActorCritic,
    (actor_opt, critic_opt): (&mut AdamW, &mut AdamW),
    d: &UpdateData,
    chunk: &[u32],
    p: &PpoParams,
) -> Result<(f64, f64)> {
    let idx = Tensor::from_slice(chunk, chunk.len(), &DEVICE)?;
    // Critics.
    let closs = critic_loss(ac, d, &idx, p.critics.norm_coef)?;
    let mut grads = closs.backward()?;
    clip_grad_norm(&mut grads, &ac.critic_vars(), p.critics.max_grad_norm)?;
    critic_opt.step(&grads)?;
    // Actor.
    let loss = candle_actor_loss(ac, d, &idx, p)?;
    let mut grads = loss.backward()?;
    clip_grad_norm(&mut grads, &ac.actor.vars(), p.critics.max_grad_norm)?;
    actor_opt.step(&grads)?;
    Ok((
        closs.to_scalar::<f32>()? as f64,
        loss.to_scalar::<f32>()? as f64,
    ))
}

/// The clipped surrogate of [`actor_step`] as a candle graph on the rows `idx`.
pub fn candle_actor_loss(
    ac: &ActorCritic,
    d: &UpdateData,
    idx: &Tensor,
    p: &PpoParams,
) -> Result<Tensor> {
    let idx = idx.clone();
    let obs = d.obs.index_select(&idx, 0)?;
    let dist = ac.actor.dist(&obs)?;
    let logp = dist.log_prob(&d.actions.index_select(&idx, 0)?)?;
    let ratio = logp.sub(&d.logp_old.index_select(&idx, 0)?)?.exp()?;
    let adv = d.adv.index_select(&idx, 0)?;
    let surr1 = ratio.mul(&adv)?;
    let surr2 = ratio.clamp(1.0 - p.clip, 1.0 + p.clip)?.mul(&adv)?;
    let mut loss = surr1.minimum(&surr2)?.mean_all()?.neg()?;
    if p.entropy_coef != 0.0 {
        let ent = dist.entropy()?.mean_all()?;
        loss = loss.sub(&ent.affine(p.entropy_coef, 0.0)?)?;
    }
    Ok(loss)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::ActionKind;
    use crate::rollout::Rollout;
    use rand::{Rng, SeedableRng};

    /// A synthetic epoch of `b` rows for `ac`, with old log-probs shifted so that the ratios
    /// fall inside and outside the clip range.
    fn epoch(ac: &ActorCritic, b: usize, seed: u64) -> UpdateData {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let obs_dim = ac.value.layers()[0].0.dims()[0];
        let nc = ac.cost_values.len();
        let obs: Vec<f32> = (0..b * obs_dim)
            .map(|_| rng.random::<f32>() * 2.0 - 1.0)
            .collect();
        let mut actions = vec![];
        let x = crate::nets::matrix(&obs, obs_dim).unwrap();
        let (logp, dist) = ac.actor.sample(&x, false, &mut rng, &mut actions).unwrap();
        let logp: Vec<f32> = logp
            .iter()
            .map(|l| l + (rng.random::<f32>() - 0.5) * 0.8)
            .collect();
        let act_dim = actions.len() / b;
        let r = Rollout {
            n: b,
            t: 1,
            obs_dim,
            act_dim,
            num_costs: nc,
            obs,
            actions,
            logp,
            dist_width: dist.len() / b,
            dist,
            rewards: vec![0.0; b],
            costs: vec![0.0; b * nc],
            values: vec![0.0; b],
            cost_values: vec![0.0; b * nc],
            terminated: vec![false; b],
            truncated: vec![false; b],
            final_values: vec![0.0; b],
            final_cost_values: vec![0.0; b * nc],
            snapshots: vec![],
            last_values: vec![0.0; b],
            last_cost_values: vec![0.0; b * nc],
        };
        let adv: Vec<f32> = (0..b).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect();
        let ret: Vec<f32> = (0..b).map(|_| rng.random::<f32>() * 4.0).collect();
        let cost_ret: Vec<Vec<f32>> = (0..nc)
            .map(|_| (0..b).map(|_| rng.random::<f32>()).collect())
            .collect();
        UpdateData::new(ac, &r, &adv, &ret, &cost_ret).unwrap()
    }

    fn flat_grads(grads: &candle_core::backprop::GradStore, vars: &[candle_core::Var]) -> Vec<f32> {
        vars.iter()
            .flat_map(|v| {
                grads
                    .get(v.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            })
            .collect()
    }

    fn close(what: &str, ours: &[f32], theirs: &[f32]) {
        assert_eq!(ours.len(), theirs.len());
        let scale = theirs.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
            assert!(
                (a - b).abs() <= 1e-5 * scale + 1e-4 * b.abs(),
                "{what}[{i}]: {a} vs {b} (scale {scale})"
            );
        }
    }

    /// The flat minibatch step's losses and clipped gradients equal candle's autograd of the
    /// same losses, for both heads, with and without clipping, entropy bonus and weight norm.
    #[test]
    fn flat_steps_match_candle_gradients() {
        for (kind, max_norm, ent, norm) in [
            (ActionKind::Continuous { dim: 2 }, 1e6, 0.0, 0.0),
            (ActionKind::Continuous { dim: 3 }, 0.05, 0.01, 1e-3),
            (ActionKind::Discrete { n: 3 }, 1e6, 0.02, 0.0),
            (ActionKind::Discrete { n: 2 }, 0.05, 0.0, 1e-3),
        ] {
            let ac = ActorCritic::new(6, kind, 2, &[32, 32], -0.5, 11).unwrap();
            let d = epoch(&ac, 100, 2);
            let p = PpoParams {
                clip: 0.2,
                target_kl: 0.02,
                entropy_coef: ent,
                critics: CriticFit {
                    passes: 1,
                    minibatch: 64,
                    max_grad_norm: max_norm,
                    norm_coef: norm,
                },
            };
            let chunk: Vec<u32> = (0..64).map(|i| (i * 37 % 100) as u32).collect();
            let idx = Tensor::from_slice(&chunk, 64, &DEVICE).unwrap();
            // lr 0: the flat steps leave their (clipped) gradients and change nothing.
            let mut f = FlatNets::of(&ac).unwrap();
            let mut opt = Adam::new(f.critic_p.data.len(), crate::on_policy::adam_params(0.0));
            let closs = critic_step(&mut f, &mut opt, &d, &chunk, &p.critics);
            let mut opt = Adam::new(f.actor_p.data.len(), crate::on_policy::adam_params(0.0));
            let aloss = actor_step(&mut f, &mut opt, &d, &chunk, &p);
            let c = critic_loss(&ac, &d, &idx, norm).unwrap();
            let mut cg = c.backward().unwrap();
            clip_grad_norm(&mut cg, &ac.critic_vars(), max_norm).unwrap();
            let a = candle_actor_loss(&ac, &d, &idx, &p).unwrap();
            let mut ag = a.backward().unwrap();
            clip_grad_norm(&mut ag, &ac.actor.vars(), max_norm).unwrap();
            let what = format!("{kind:?} clip {max_norm}");
            assert!(
                (closs - c.to_scalar::<f32>().unwrap() as f64).abs() < 1e-4 * (1.0 + closs.abs())
            );
            assert!(
                (aloss - a.to_scalar::<f32>().unwrap() as f64).abs() < 1e-5,
                "{what}"
            );
            close(
                &format!("{what} critic"),
                &f.critic_p.grad,
                &flat_grads(&cg, &ac.critic_vars()),
            );
            close(
                &format!("{what} actor"),
                &f.actor_p.grad,
                &flat_grads(&ag, &ac.actor.vars()),
            );
            // And the KL / entropy the passes stop on.
            let (kl, h) = crate::on_policy::kl_entropy(&ac, &d).unwrap();
            let (kl2, h2) = flat_kl_entropy(&mut f, &d);
            assert!(
                (kl - kl2).abs() < 1e-6 + 1e-4 * kl.abs() && (h - h2).abs() < 1e-5,
                "{what}"
            );
        }
    }

    /// Whole passes: the flat update and the candle update from the same start stay together
    /// to float tolerance over a pass of Adam steps.
    #[test]
    fn flat_passes_track_the_candle_passes() {
        let env = hardline_envs::Registry::builtin()
            .make("hazard-point-v0", &serde_json::Value::Null)
            .unwrap();
        let cfg = crate::config::OnPolicyConfig {
            hidden: vec![32, 32],
            ..Default::default()
        };
        let mut nets = Networks::new(&cfg, env.spec(), 3).unwrap();
        // The same networks (same seed), trained by candle.
        let reference = Networks::new(&cfg, env.spec(), 3).unwrap().ac;
        let d = epoch(&reference, 256, 4);
        let p = PpoParams {
            clip: 0.2,
            target_kl: 1e9,
            entropy_coef: 0.0,
            critics: CriticFit {
                passes: 1,
                minibatch: 64,
                max_grad_norm: 40.0,
                norm_coef: 0.0,
            },
        };
        let mut a_opt =
            crate::on_policy::adam(reference.actor.vars(), nets.actor_opt.params.lr).unwrap();
        let mut c_opt =
            crate::on_policy::adam(reference.critic_vars(), nets.critic_opt.params.lr).unwrap();
        let mut order: Vec<u32> = (0..256).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(0));
        for chunk in order.chunks(64) {
            candle_step(&reference, (&mut a_opt, &mut c_opt), &d, chunk, &p).unwrap();
        }
        clipped_passes(&mut nets, &d, &p, &mut ChaCha8Rng::seed_from_u64(0)).unwrap();
        for (name, var) in &nets.ac.params {
            let ours: Vec<f32> = var.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            let theirs: Vec<f32> = reference.params[name]
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            // Four Adam steps of lr ≤ 1e-3 move a weight by at most ~4e-3; agreement to a few
            // percent of that (a near-zero gradient may differ in sign) is float tolerance.
            for (a, b) in ours.iter().zip(&theirs) {
                assert!((a - b).abs() < 2e-4, "{name}: {a} vs {b}");
            }
        }
    }
}
