//! What every on-policy update shares: the actor-critic with its optimisers, the combined
//! advantage of the Lagrangian methods, the epoch's tensors, and critic fitting.
//!
//! The minibatch steps run on [`crate::fastnet`]'s flat `f32` copies of the networks (exact
//! gradients, fused Adam); the candle forms of the losses ([`critic_loss`], [`kl_entropy`],
//! [`clip_grad_norm`]) stay as the reference those steps are tested against, and for the
//! trust-region methods' Fisher-vector products.

use candle_core::{backprop::GradStore, Tensor, Var};
use candle_nn::{AdamW, ParamsAdamW};
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::config::OnPolicyConfig;
use crate::fastnet::{Adam, FlatNets, Rows};
use crate::gae::standardize;
use crate::nets::{ActionKind, ActorCritic, DEVICE};
use crate::rollout::{Advantages, Rollout};
use crate::Result;
use hardline_envs::EnvSpec;

/// Adam's parameters: candle's AdamW defaults with weight decay 0 (its default is 0.01).
pub fn adam_params(lr: f64) -> ParamsAdamW {
    ParamsAdamW {
        lr,
        weight_decay: 0.0,
        ..Default::default()
    }
}

/// Adam: candle's AdamW with weight decay 0 (its default is 0.01).
pub fn adam(vars: Vec<Var>, lr: f64) -> Result<AdamW> {
    use candle_nn::Optimizer;
    Ok(AdamW::new(vars, adam_params(lr))?)
}

/// Scales `grads` of `vars` so that their global L2 norm is at most `max_norm`; returns the
/// norm before clipping.
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64> {
    let mut total = 0.0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            total += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
    }
    let norm = total.sqrt();
    if norm > max_norm {
        let scale = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                let scaled = g.affine(scale, 0.0)?;
                grads.insert(v.as_tensor(), scaled);
            }
        }
    }
    Ok(norm)
}

/// The tensors of one epoch's update.
pub struct UpdateData {
    pub obs: Tensor,
    /// `B × act_dim` f32 (Gaussian) or `B` u32 (categorical).
    pub actions: Tensor,
    pub logp_old: Tensor,
    pub dist_old: Tensor,
    pub log_std_old: Option<Tensor>,
    /// The advantage the actor maximises (already combined and standardised).
    pub adv: Tensor,
    pub ret: Tensor,
    /// `B × num_costs`.
    pub cost_ret: Option<Tensor>,
    pub len: usize,
    /// The same data as plain rows, for the flat minibatch steps.
    pub host: HostData,
}

/// [`UpdateData`] as plain row-major `f32` (actions of a categorical head as indices).
pub struct HostData {
    pub obs: Vec<f32>,
    pub obs_dim: usize,
    pub actions: Vec<f32>,
    pub logp_old: Vec<f32>,
    pub dist_old: Vec<f32>,
    pub log_std_old: Option<Vec<f32>>,
    pub adv: Vec<f32>,
    pub ret: Vec<f32>,
    /// `B × num_costs`.
    pub cost_ret: Vec<f32>,
    pub num_costs: usize,
}

impl UpdateData {
    pub fn new(
        ac: &ActorCritic,
        r: &Rollout,
        adv: &[f32],
        ret: &[f32],
        cost_ret: &[Vec<f32>],
    ) -> Result<Self> {
        let b = r.n * r.t;
        let actions = if ac.actor.is_discrete() {
            let idx: Vec<u32> = r.actions.iter().map(|&a| a as u32).collect();
            Tensor::from_vec(idx, b, &DEVICE)?
        } else {
            Tensor::from_slice(&r.actions, (b, r.act_dim), &DEVICE)?
        };
        let nc = cost_ret.len();
        let mut cost_rows = vec![0.0f32; b * nc];
        for (c, col) in cost_ret.iter().enumerate() {
            for (k, v) in col.iter().enumerate() {
                cost_rows[k * nc + c] = *v;
            }
        }
        let cost_ret = if cost_ret.is_empty() {
            None
        } else {
            Some(Tensor::from_slice(&cost_rows, (b, nc), &DEVICE)?)
        };
        let log_std_old = match &ac.actor.head {
            crate::nets::Head::Gaussian { log_std } => Some(log_std.as_tensor().detach().copy()?),
            crate::nets::Head::Categorical { .. } => None,
        };
        let host = HostData {
            obs: r.obs.clone(),
            obs_dim: r.obs_dim,
            actions: r.actions.clone(),
            logp_old: r.logp.clone(),
            dist_old: r.dist.clone(),
            log_std_old: match &log_std_old {
                Some(t) => Some(t.flatten_all()?.to_vec1()?),
                None => None,
            },
            adv: adv.to_vec(),
            ret: ret.to_vec(),
            cost_ret: cost_rows,
            num_costs: nc,
        };
        Ok(Self {
            obs: Tensor::from_slice(&r.obs, (b, r.obs_dim), &DEVICE)?,
            actions,
            logp_old: Tensor::from_slice(&r.logp, b, &DEVICE)?,
            dist_old: Tensor::from_slice(&r.dist, (b, r.dist_width), &DEVICE)?,
            log_std_old,
            adv: Tensor::from_slice(adv, b, &DEVICE)?,
            ret: Tensor::from_slice(ret, b, &DEVICE)?,
            cost_ret,
            len: b,
            host,
        })
    }
}

/// Mean KL(old‖π) and entropy of the current policy over all of `d`.
pub fn kl_entropy(ac: &ActorCritic, d: &UpdateData) -> Result<(f64, f64)> {
    let dist = ac.actor.dist(&d.obs)?;
    let kl = dist
        .kl_from(&d.dist_old, d.log_std_old.as_ref())?
        .mean_all()?
        .to_scalar::<f32>()? as f64;
    let ent = dist.entropy()?.mean_all()?.to_scalar::<f32>()? as f64;
    Ok((kl, ent))
}

/// [`kl_entropy`] on the flat actor: mean KL(old‖π) and entropy over all of `d`.
pub fn flat_kl_entropy(f: &mut FlatNets, d: &UpdateData) -> (f64, f64) {
    let h = &d.host;
    f.actor_forward(&h.obs);
    let (p, out) = (&f.actor_p.data, &f.rows.out);
    let kl = f
        .actor
        .kl_from(p, out, &h.dist_old, h.log_std_old.as_deref());
    let ent = f.actor.entropy(p, out, 0.0, &mut [], &mut []);
    (kl, ent)
}

/// One Adam step of the critics on the rows `idx` of `d`: [`critic_loss`]'s loss (each
/// critic's MSE plus `norm_coef` × the squared L2 norm of their weights), its exact gradient on
/// the flat critics, clipped to `max_grad_norm`. Returns the loss.
pub fn critic_step(
    f: &mut FlatNets,
    opt: &mut Adam,
    d: &UpdateData,
    idx: &[u32],
    p: &CriticFit,
) -> f64 {
    let h = &d.host;
    let rows = idx.len();
    let FlatNets {
        critics,
        critic_p,
        tape,
        rows: buf,
        ..
    } = f;
    Rows::gather(&mut buf.x, &h.obs, h.obs_dim, idx);
    critic_p.grad.fill(0.0);
    let mut loss = 0.0f64;
    for (c, net) in critics.iter().enumerate() {
        // Targets: the return, then cost channel c − 1.
        buf.a.clear();
        if c == 0 {
            buf.a.extend(idx.iter().map(|&i| h.ret[i as usize]));
        } else {
            let nc = h.num_costs;
            buf.a
                .extend(idx.iter().map(|&i| h.cost_ret[i as usize * nc + c - 1]));
        }
        let v = net.forward(&critic_p.data, &buf.x, rows, tape);
        // L_c = mean (v − y)²; ∂L_c/∂v = 2(v − y)/B.
        buf.d_out.clear();
        let mut sq = 0.0f32;
        for (v, y) in v.iter().zip(&buf.a) {
            let e = v - y;
            sq += e * e;
            buf.d_out.push(2.0 * e / rows as f32);
        }
        loss += (sq / rows as f32) as f64;
        net.backward(&critic_p.data, &buf.x, tape, &buf.d_out, &mut critic_p.grad);
    }
    if p.norm_coef > 0.0 {
        let coef = p.norm_coef as f32;
        for net in critics.iter() {
            for w in net.weights() {
                let mut sq = 0.0f32;
                for (g, x) in critic_p.grad[w.clone()].iter_mut().zip(&critic_p.data[w]) {
                    sq += x * x;
                    *g += 2.0 * coef * x;
                }
                loss += (coef * sq) as f64;
            }
        }
    }
    critic_p.clip_grad_norm(p.max_grad_norm);
    opt.step(&mut critic_p.data, &critic_p.grad);
    loss
}

/// Critic loss on the rows `idx`: MSE of the reward critic and every cost critic, plus the
/// L2 norm of their parameters times `critic_norm_coef`.
pub fn critic_loss(ac: &ActorCritic, d: &UpdateData, idx: &Tensor, coef: f64) -> Result<Tensor> {
    let obs = d.obs.index_select(idx, 0)?;
    let v = ac.value.forward(&obs)?.squeeze(1)?;
    let mut loss = v.sub(&d.ret.index_select(idx, 0)?)?.sqr()?.mean_all()?;
    if let Some(cr) = &d.cost_ret {
        let cr = cr.index_select(idx, 0)?;
        for (c, net) in ac.cost_values.iter().enumerate() {
            let vc = net.forward(&obs)?.squeeze(1)?;
            let target = cr.narrow(1, c, 1)?.squeeze(1)?;
            loss = loss.add(&vc.sub(&target)?.sqr()?.mean_all()?)?;
        }
    }
    if coef > 0.0 {
        for var in ac.critic_vars() {
            if var.dims().len() == 2 {
                loss = loss.add(&var.as_tensor().sqr()?.sum_all()?.affine(coef, 0.0)?)?;
            }
        }
    }
    Ok(loss)
}

/// How the critics are fitted: `passes` shuffled passes of `minibatch`-row Adam steps, their
/// gradient clipped to `max_grad_norm`, their weights' L2 norm weighted by `norm_coef`.
#[derive(Debug, Clone, Copy)]
pub struct CriticFit {
    pub passes: usize,
    pub minibatch: usize,
    pub max_grad_norm: f64,
    pub norm_coef: f64,
}

impl CriticFit {
    pub fn of(cfg: &OnPolicyConfig) -> Self {
        Self {
            passes: cfg.update_iters,
            minibatch: cfg.minibatch,
            max_grad_norm: cfg.max_grad_norm,
            norm_coef: cfg.critic_norm_coef,
        }
    }
}

/// Fits the critics: `passes` shuffled passes of minibatch Adam steps ([`critic_step`]).
pub fn fit_critics(
    nets: &mut Networks,
    d: &UpdateData,
    p: &CriticFit,
    rng: &mut ChaCha8Rng,
) -> Result<f64> {
    nets.flat.pull_critics()?;
    let mut order: Vec<u32> = (0..d.len as u32).collect();
    let mut last = 0.0;
    for _ in 0..p.passes {
        order.shuffle(rng);
        for chunk in order.chunks(p.minibatch) {
            last = critic_step(&mut nets.flat, &mut nets.critic_opt, d, chunk, p);
        }
    }
    nets.flat.push_critics()?;
    Ok(last)
}

/// The actor-critic of an on-policy algorithm, its flat copy the minibatch steps train, and
/// the Adam optimisers of its two parts (over the flat parameters).
pub struct Networks {
    pub ac: ActorCritic,
    pub flat: FlatNets,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    actor_lr: f64,
    lr_decay: bool,
}

impl Networks {
    /// Networks for `spec` (a critic per cost channel), seeded by the run's seed.
    pub fn new(cfg: &OnPolicyConfig, spec: &EnvSpec, seed: u64) -> Result<Self> {
        let ac = ActorCritic::new(
            spec.obs_dim(),
            ActionKind::of(&spec.action_space)?,
            spec.num_costs(),
            &cfg.hidden,
            cfg.log_std_init,
            seed,
        )?;
        let flat = FlatNets::of(&ac)?;
        let actor_opt = Adam::new(flat.actor_p.data.len(), adam_params(cfg.actor_lr));
        let critic_opt = Adam::new(flat.critic_p.data.len(), adam_params(cfg.critic_lr));
        Ok(Self {
            ac,
            flat,
            actor_opt,
            critic_opt,
            actor_lr: cfg.actor_lr,
            lr_decay: cfg.lr_decay,
        })
    }

    /// With `lr_decay`, the actor's learning rate falls linearly to 0 over the run.
    pub fn begin_epoch(&mut self, epoch: usize, epochs: usize) {
        if self.lr_decay {
            let frac = 1.0 - epoch as f64 / epochs.max(1) as f64;
            self.actor_opt
                .set_learning_rate(self.actor_lr * frac.max(0.0));
        }
    }
}

/// The advantage the actor maximises: A = (A_r − Σ_c λ_c·A_c)/(1 + Σ_c λ_c) over the
/// `(channel, λ)` pairs (OmniSafe's `_compute_adv_surrogate` for the Lagrangian methods;
/// unchanged without pairs), then standardised when `standardize`.
pub fn combined_advantage(
    a: &Advantages,
    lambdas: &[(usize, f64)],
    standardize_adv: bool,
) -> Vec<f32> {
    let total: f64 = lambdas.iter().map(|(_, l)| l).sum();
    let mut adv: Vec<f32> = a.adv.clone();
    if !lambdas.is_empty() {
        for (k, v) in adv.iter_mut().enumerate() {
            let penalty: f64 = lambdas
                .iter()
                .map(|&(c, l)| l * a.cost_adv[c][k] as f64)
                .sum();
            *v = ((*v as f64 - penalty) / (1.0 + total)) as f32;
        }
    }
    if standardize_adv {
        standardize(&mut adv);
    }
    adv
}

/// The advantages of `r` under `cfg`'s discounts and GAE λs, and the update tensors for the
/// actor's advantage `lambdas` combines (see [`combined_advantage`]).
pub fn prepare(
    ac: &ActorCritic,
    r: &Rollout,
    cfg: &OnPolicyConfig,
    lambdas: &[(usize, f64)],
) -> Result<(Advantages, UpdateData)> {
    let a = r.advantages(
        cfg.gamma as f32,
        cfg.lam as f32,
        cfg.cost_gamma as f32,
        cfg.lam_c as f32,
    );
    let adv = combined_advantage(&a, lambdas, cfg.standardize_adv);
    let data = UpdateData::new(ac, r, &adv, &a.ret, &a.cost_ret)?;
    Ok((a, data))
}
