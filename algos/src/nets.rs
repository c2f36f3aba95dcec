//! Networks: MLPs with orthogonal init, the Gaussian / categorical actor and the critics.
//!
//! Parameters are explicit candle [`Var`]s kept in a name-sorted map, so flattening, saving
//! and loading always see them in the same order (candle's own `VarMap` is a hash map). Weights
//! are drawn from a seeded `rand` generator: candle's CPU RNG cannot be seeded.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var, D};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::Result;

pub const DEVICE: Device = Device::Cpu;

/// Name → parameter, sorted by name.
pub type Params = BTreeMap<String, Var>;

/// A standard normal draw (Box–Muller), so the crate needs no distribution crate.
pub fn randn(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A `rows × cols` matrix (row-major) with orthonormal rows or columns (whichever are fewer),
/// times `gain`: the orthogonal init of Saxe et al., as `torch.nn.init.orthogonal_`.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let (k, n) = (rows.min(cols), rows.max(cols));
    // k vectors of length n, Gram–Schmidt orthonormalised (twice, for stability).
    let mut v: Vec<Vec<f64>> = (0..k)
        .map(|_| (0..n).map(|_| randn(rng)).collect())
        .collect();
    for i in 0..k {
        for _ in 0..2 {
            for j in 0..i {
                let (done, rest) = v.split_at_mut(i);
                let (vi, vj) = (&mut rest[0], &done[j]);
                let dot: f64 = vi.iter().zip(vj).map(|(a, b)| a * b).sum();
                for (a, b) in vi.iter_mut().zip(vj) {
                    *a -= dot * b;
                }
            }
        }
        let norm = v[i].iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
        v[i].iter_mut().for_each(|x| *x /= norm);
    }
    let mut m = vec![0.0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let x = if rows <= cols { v[r][c] } else { v[c][r] };
            m[r * cols + c] = (gain * x) as f32;
        }
    }
    m
}

/// The nonlinearity between an [`Mlp`]'s layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// The on-policy family's (OmniSafe's on-policy `activation: tanh`).
    Tanh,
    /// The off-policy family's (OmniSafe's off-policy `activation: relu`, SB3's SAC).
    Relu,
}

/// Fully connected layers with an activation between them (none after the last).
#[derive(Clone)]
pub struct Mlp {
    layers: Vec<(Var, Var)>,
    activation: Activation,
}

impl Mlp {
    /// `sizes` = [input, hidden…, output], tanh between layers. Hidden layers get gain √2, the
    /// output `out_gain`.
    pub fn new(
        name: &str,
        sizes: &[usize],
        out_gain: f64,
        rng: &mut ChaCha8Rng,
        params: &mut Params,
    ) -> Result<Self> {
        Self::with_activation(name, sizes, out_gain, Activation::Tanh, rng, params)
    }

    /// [`new`](Self::new) with another activation.
    pub fn with_activation(
        name: &str,
        sizes: &[usize],
        out_gain: f64,
        activation: Activation,
        rng: &mut ChaCha8Rng,
        params: &mut Params,
    ) -> Result<Self> {
        let mut layers = vec![];
        for (i, w) in sizes.windows(2).enumerate() {
            let last = i + 2 == sizes.len();
            let gain = if last { out_gain } else { 2f64.sqrt() };
            let data = orthogonal(w[0], w[1], gain, rng);
            let weight = Var::from_tensor(&Tensor::from_vec(data, (w[0], w[1]), &DEVICE)?)?;
            let bias = Var::zeros(w[1], DType::F32, &DEVICE)?;
            params.insert(format!("{name}.{i}.weight"), weight.clone());
            params.insert(format!("{name}.{i}.bias"), bias.clone());
            layers.push((weight, bias));
        }
        Ok(Self { layers, activation })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h.matmul(w.as_tensor())?.broadcast_add(b.as_tensor())?;
            if i + 1 < self.layers.len() {
                h = match self.activation {
                    Activation::Tanh => h.tanh()?,
                    Activation::Relu => h.relu()?,
                };
            }
        }
        Ok(h)
    }

    /// [`forward`](Self::forward) with the parameters detached: gradients flow to `x` only.
    pub fn forward_frozen(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = h
                .matmul(&w.as_tensor().detach())?
                .broadcast_add(&b.as_tensor().detach())?;
            if i + 1 < self.layers.len() {
                h = match self.activation {
                    Activation::Tanh => h.tanh()?,
                    Activation::Relu => h.relu()?,
                };
            }
        }
        Ok(h)
    }

    /// (weight, bias) of each layer; weights are `in × out`.
    pub fn layers(&self) -> &[(Var, Var)] {
        &self.layers
    }

    /// The nonlinearity between its layers.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    pub fn vars(&self) -> Vec<Var> {
        self.layers
            .iter()
            .flat_map(|(w, b)| [w.clone(), b.clone()])
            .collect()
    }
}

/// The distribution head of the actor.
#[derive(Clone)]
pub enum Head {
    /// Diagonal Gaussian with a state-independent learned log-std.
    Gaussian { log_std: Var },
    /// Softmax over `n` actions.
    Categorical { n: usize },
}

/// The policy π(a|s).
#[derive(Clone)]
pub struct Actor {
    pub net: Mlp,
    pub head: Head,
    pub act_dim: usize,
}

/// The parameters of a batch of action distributions: means (Gaussian) or logits
/// (categorical), `batch × width`, plus the Gaussian log-std (`1 × act_dim`).
pub struct Dist {
    pub out: Tensor,
    pub log_std: Option<Tensor>,
}

const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_7;

impl Dist {
    /// log π(a|s), `batch`. `actions` is `batch × act_dim` (Gaussian) or `batch` u32 indices.
    pub fn log_prob(&self, actions: &Tensor) -> Result<Tensor> {
        match &self.log_std {
            Some(log_std) => {
                let z = actions.sub(&self.out)?.broadcast_div(&log_std.exp()?)?;
                let lp = z
                    .sqr()?
                    .affine(-0.5, -LOG_SQRT_2PI)?
                    .broadcast_sub(log_std)?;
                Ok(lp.sum(D::Minus1)?)
            }
            None => {
                let logp = candle_nn::ops::log_softmax(&self.out, D::Minus1)?;
                Ok(logp.gather(&actions.unsqueeze(1)?, 1)?.squeeze(1)?)
            }
        }
    }

    /// Entropy per sample, `batch`.
    pub fn entropy(&self) -> Result<Tensor> {
        match &self.log_std {
            Some(log_std) => {
                let h = log_std.affine(1.0, 0.5 + LOG_SQRT_2PI)?.sum_all()?;
                let b = self.out.dim(0)?;
                Ok(h.broadcast_as(b)?.contiguous()?)
            }
            None => {
                let logp = candle_nn::ops::log_softmax(&self.out, D::Minus1)?;
                Ok(logp.exp()?.mul(&logp)?.sum(D::Minus1)?.neg()?)
            }
        }
    }

    /// KL(old ‖ self) per sample, with `old` given by its raw parameters (`batch × width`) and
    /// log-std: exact for both heads.
    pub fn kl_from(&self, old_out: &Tensor, old_log_std: Option<&Tensor>) -> Result<Tensor> {
        match (&self.log_std, old_log_std) {
            (Some(ls), Some(ols)) => {
                // log σn/σo + (σo² + (μo − μn)²) / (2σn²) − ½
                let var_n = ls.affine(2.0, 0.0)?.exp()?;
                let var_o = ols.affine(2.0, 0.0)?.exp()?;
                let diff2 = old_out.sub(&self.out)?.sqr()?;
                let t = diff2
                    .broadcast_add(&var_o)?
                    .broadcast_div(&var_n.affine(2.0, 0.0)?)?;
                let kl = t.broadcast_add(&ls.sub(ols)?)?.affine(1.0, -0.5)?;
                Ok(kl.sum(D::Minus1)?)
            }
            (None, None) => {
                let lo = candle_nn::ops::log_softmax(old_out, D::Minus1)?;
                let ln = candle_nn::ops::log_softmax(&self.out, D::Minus1)?;
                Ok(lo.exp()?.mul(&lo.sub(&ln)?)?.sum(D::Minus1)?)
            }
            _ => Err(crate::Error::msg("KL between different heads")),
        }
    }
}

impl Actor {
    pub fn new(
        obs_dim: usize,
        hidden: &[usize],
        action: &ActionKind,
        log_std_init: f64,
        rng: &mut ChaCha8Rng,
        params: &mut Params,
    ) -> Result<Self> {
        let (width, head, act_dim) = match *action {
            ActionKind::Continuous { dim } => {
                let log_std =
                    Var::from_tensor(&Tensor::full(log_std_init as f32, (1, dim), &DEVICE)?)?;
                params.insert("actor.log_std".into(), log_std.clone());
                (dim, Head::Gaussian { log_std }, dim)
            }
            ActionKind::Discrete { n } => (n, Head::Categorical { n }, 1),
        };
        let sizes: Vec<usize> = [obs_dim]
            .into_iter()
            .chain(hidden.iter().copied())
            .chain([width])
            .collect();
        let net = Mlp::new("actor", &sizes, 0.01, rng, params)?;
        Ok(Self { net, head, act_dim })
    }

    pub fn dist(&self, obs: &Tensor) -> Result<Dist> {
        let out = self.net.forward(obs)?;
        let log_std = match &self.head {
            Head::Gaussian { log_std } => Some(log_std.as_tensor().clone()),
            Head::Categorical { .. } => None,
        };
        Ok(Dist { out, log_std })
    }

    pub fn is_discrete(&self) -> bool {
        matches!(self.head, Head::Categorical { .. })
    }

    pub fn vars(&self) -> Vec<Var> {
        let mut v = self.net.vars();
        if let Head::Gaussian { log_std } = &self.head {
            v.push(log_std.clone());
        }
        v
    }

    /// Samples (or, when `deterministic`, takes the mode of) one action per row of `obs`
    /// (`batch × obs_dim`). Writes `batch × act_dim` actions and returns their log-probs and
    /// the distributions' raw parameters (`batch × width`).
    pub fn sample(
        &self,
        obs: &Tensor,
        deterministic: bool,
        rng: &mut ChaCha8Rng,
        actions: &mut Vec<f32>,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let dist = self.dist(obs)?;
        let width = dist.out.dim(1)?;
        let out: Vec<f32> = dist.out.flatten_all()?.to_vec1()?;
        let log_std: Option<Vec<f32>> = match &self.head {
            Head::Gaussian { log_std } => Some(log_std.as_tensor().flatten_all()?.to_vec1()?),
            Head::Categorical { .. } => None,
        };
        let logp = crate::fastnet::sample_rows(
            &out,
            width,
            log_std.as_deref(),
            deterministic,
            rng,
            actions,
        );
        Ok((logp, out))
    }
}

/// Anything that chooses actions for a batch of observation rows: what collectors and
/// evaluation act through, whichever family the actor belongs to.
pub trait Act {
    /// Samples (or, when `deterministic`, takes the mode of) one action per row of `obs`
    /// (`batch × obs_dim`, already normalised), written as `batch × act_dim` into `actions`.
    fn act(
        &self,
        obs: &Tensor,
        deterministic: bool,
        rng: &mut ChaCha8Rng,
        actions: &mut Vec<f32>,
    ) -> Result<()>;
}

impl Act for Actor {
    /// [`Actor::sample`] without its log-probs: the same draws from `rng`.
    fn act(
        &self,
        obs: &Tensor,
        deterministic: bool,
        rng: &mut ChaCha8Rng,
        actions: &mut Vec<f32>,
    ) -> Result<()> {
        self.sample(obs, deterministic, rng, actions)?;
        Ok(())
    }
}

/// What the actor outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActionKind {
    Continuous { dim: usize },
    Discrete { n: usize },
}

impl ActionKind {
    pub fn of(space: &hardline_envs::Space) -> Result<Self> {
        match space {
            hardline_envs::Space::Discrete { n } => Ok(Self::Discrete { n: *n as usize }),
            hardline_envs::Space::Box(b) => Ok(Self::Continuous { dim: b.flat_dim() }),
            hardline_envs::Space::Dict { .. } => {
                Err(crate::Error::msg("Dict action spaces are not supported"))
            }
        }
    }
}

/// Actor, reward critic and one cost critic per cost channel, with all their parameters.
pub struct ActorCritic {
    pub actor: Actor,
    pub value: Mlp,
    pub cost_values: Vec<Mlp>,
    pub params: Params,
}

impl ActorCritic {
    pub fn new(
        obs_dim: usize,
        action: ActionKind,
        num_costs: usize,
        hidden: &[usize],
        log_std_init: f64,
        seed: u64,
    ) -> Result<Self> {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut params = Params::new();
        let actor = Actor::new(
            obs_dim,
            hidden,
            &action,
            log_std_init,
            &mut rng,
            &mut params,
        )?;
        let sizes: Vec<usize> = [obs_dim]
            .into_iter()
            .chain(hidden.iter().copied())
            .chain([1])
            .collect();
        let value = Mlp::new("value", &sizes, 1.0, &mut rng, &mut params)?;
        let cost_values = (0..num_costs)
            .map(|c| {
                Mlp::new(
                    &format!("cost_value{c}"),
                    &sizes,
                    1.0,
                    &mut rng,
                    &mut params,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            actor,
            value,
            cost_values,
            params,
        })
    }

    /// The critics' parameters (reward critic first).
    pub fn critic_vars(&self) -> Vec<Var> {
        let mut v = self.value.vars();
        for c in &self.cost_values {
            v.extend(c.vars());
        }
        v
    }

    /// Writes every parameter, plus `extra` tensors (normaliser state, …), to a safetensors file.
    pub fn save(&self, path: &Path, extra: &BTreeMap<String, Tensor>) -> Result<()> {
        save_params(&self.params, path, extra)
    }

    /// Loads parameters saved by [`save`](Self::save) into this network (same shapes); returns
    /// the tensors that are not parameters.
    pub fn load(&mut self, path: &Path) -> Result<BTreeMap<String, Tensor>> {
        load_params(&self.params, path)
    }
}

/// Writes every parameter of `params`, plus `extra` tensors, to a safetensors file.
/// Named tensors of a checkpoint that are not an algorithm's parameters (the normaliser, a
/// safety layer's models), as [`load_params`] returns them.
pub type Extra = BTreeMap<String, Tensor>;

pub fn save_params(params: &Params, path: &Path, extra: &BTreeMap<String, Tensor>) -> Result<()> {
    let mut all: BTreeMap<String, Tensor> = params
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    all.extend(extra.iter().map(|(k, v)| (k.clone(), v.clone())));
    candle_core::safetensors::save(&all.into_iter().collect(), path)?;
    Ok(())
}

/// Loads a file written by [`save_params`] into `params` (every name, the same shapes);
/// returns the tensors that are not parameters.
pub fn load_params(params: &Params, path: &Path) -> Result<BTreeMap<String, Tensor>> {
    let mut tensors = candle_core::safetensors::load(path, &DEVICE)?;
    for (name, var) in params {
        let t = tensors
            .remove(name)
            .ok_or_else(|| crate::Error::msg(format!("checkpoint lacks `{name}`")))?;
        if t.dims() != var.dims() {
            return Err(crate::Error::msg(format!(
                "`{name}` has shape {:?} in the checkpoint, {:?} here",
                t.dims(),
                var.dims()
            )));
        }
        var.set(&t)?;
    }
    Ok(tensors.into_iter().collect())
}

/// A `batch × dim` tensor from row-major data.
pub fn matrix(data: &[f32], dim: usize) -> Result<Tensor> {
    Ok(Tensor::from_slice(
        data,
        (data.len() / dim.max(1), dim),
        &DEVICE,
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn orthogonal_rows_or_columns_are_orthonormal_times_gain() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        for (r, c) in [(5, 3), (3, 5), (4, 4)] {
            let m = orthogonal(r, c, 2.0, &mut rng);
            let (k, by_rows) = if r <= c { (r, true) } else { (c, false) };
            for i in 0..k {
                for j in 0..k {
                    let dot: f32 = if by_rows {
                        (0..c).map(|t| m[i * c + t] * m[j * c + t]).sum()
                    } else {
                        (0..r).map(|t| m[t * c + i] * m[t * c + j]).sum()
                    };
                    let want = if i == j { 4.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-4, "{r}×{c}: {dot}");
                }
            }
        }
    }

    #[test]
    fn same_seed_same_weights_and_params_are_sorted() {
        let kind = ActionKind::Continuous { dim: 2 };
        let a = ActorCritic::new(3, kind, 1, &[8, 8], -0.5, 7).unwrap();
        let b = ActorCritic::new(3, kind, 1, &[8, 8], -0.5, 7).unwrap();
        let c = ActorCritic::new(3, kind, 1, &[8, 8], -0.5, 8).unwrap();
        let flat = |ac: &ActorCritic| -> Vec<f32> {
            ac.params
                .values()
                .flat_map(|v| {
                    v.as_tensor()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap()
                })
                .collect()
        };
        assert_eq!(flat(&a), flat(&b));
        assert_ne!(flat(&a), flat(&c));
        let names: Vec<&String> = a.params.keys().collect();
        let mut sorted = names.clone();
        sorted.sort();
        assert_eq!(names, sorted);
        assert!(a.params.contains_key("cost_value0.2.weight"));
    }

    #[test]
    fn gaussian_log_prob_entropy_and_kl_match_closed_forms() {
        let out = Tensor::new(&[[0.5f32, -1.0]], &DEVICE).unwrap();
        let log_std = Tensor::new(&[[0.2f32, -0.3]], &DEVICE).unwrap();
        let d = Dist {
            out: out.clone(),
            log_std: Some(log_std.clone()),
        };
        let a = Tensor::new(&[[1.0f32, 0.0]], &DEVICE).unwrap();
        let lp = d.log_prob(&a).unwrap().to_vec1::<f32>().unwrap()[0] as f64;
        let want: f64 = [(1.0f64, 0.5f64, 0.2f64), (0.0, -1.0, -0.3)]
            .iter()
            .map(|&(x, m, l)| {
                let s = l.exp();
                -0.5 * ((x - m) / s).powi(2) - l - 0.5 * (std::f64::consts::TAU).ln()
            })
            .sum();
        assert!((lp - want).abs() < 1e-5);
        let h = d.entropy().unwrap().to_vec1::<f32>().unwrap()[0] as f64;
        let want_h = 2.0 * (0.5 + 0.5 * std::f64::consts::TAU.ln()) + 0.2 - 0.3;
        assert!((h - want_h).abs() < 1e-5);
        // KL(old‖new) of 1-D Gaussians, summed over the two dims.
        let new = Dist {
            out: Tensor::new(&[[0.0f32, 0.0]], &DEVICE).unwrap(),
            log_std: Some(Tensor::new(&[[0.0f32, 0.0]], &DEVICE).unwrap()),
        };
        let kl = new
            .kl_from(&out, Some(&log_std))
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()[0] as f64;
        let want_kl: f64 = [(0.5f64, 0.2f64), (-1.0, -0.3)]
            .iter()
            .map(|&(m, l)| -l + ((2.0 * l).exp() + m * m) / 2.0 - 0.5)
            .sum();
        assert!((kl - want_kl).abs() < 1e-5);
        assert!(
            d.kl_from(&out, Some(&log_std))
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()[0]
                .abs()
                < 1e-6
        );
    }

    #[test]
    fn categorical_log_prob_entropy_and_kl() {
        let logits = Tensor::new(&[[0.0f32, 1.0, 2.0]], &DEVICE).unwrap();
        let d = Dist {
            out: logits.clone(),
            log_std: None,
        };
        let z: f64 = [0.0f64, 1.0, 2.0].iter().map(|x| x.exp()).sum();
        let p: Vec<f64> = [0.0f64, 1.0, 2.0].iter().map(|x| x.exp() / z).collect();
        let a = Tensor::new(&[2u32], &DEVICE).unwrap();
        let lp = d.log_prob(&a).unwrap().to_vec1::<f32>().unwrap()[0] as f64;
        assert!((lp - p[2].ln()).abs() < 1e-5);
        let h = d.entropy().unwrap().to_vec1::<f32>().unwrap()[0] as f64;
        assert!((h + p.iter().map(|q| q * q.ln()).sum::<f64>()).abs() < 1e-5);
        let uniform = Dist {
            out: Tensor::new(&[[0.0f32, 0.0, 0.0]], &DEVICE).unwrap(),
            log_std: None,
        };
        let kl = uniform
            .kl_from(&logits, None)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()[0] as f64;
        let want: f64 = p.iter().map(|q| q * (q.ln() - (1.0f64 / 3.0).ln())).sum();
        assert!((kl - want).abs() < 1e-5);
    }

    #[test]
    fn sampling_is_seeded_and_log_probs_agree_with_the_distribution() {
        let ac = ActorCritic::new(2, ActionKind::Continuous { dim: 2 }, 0, &[8], -0.5, 1).unwrap();
        let obs = Tensor::new(&[[0.1f32, 0.2], [0.3, -0.4]], &DEVICE).unwrap();
        let mut a1 = vec![];
        let mut a2 = vec![];
        let (lp1, _) = ac
            .actor
            .sample(&obs, false, &mut ChaCha8Rng::seed_from_u64(3), &mut a1)
            .unwrap();
        ac.actor
            .sample(&obs, false, &mut ChaCha8Rng::seed_from_u64(3), &mut a2)
            .unwrap();
        assert_eq!(a1, a2);
        let lp = ac
            .actor
            .dist(&obs)
            .unwrap()
            .log_prob(&matrix(&a1, 2).unwrap())
            .unwrap();
        for (x, y) in lp.to_vec1::<f32>().unwrap().iter().zip(&lp1) {
            assert!((x - y).abs() < 1e-4);
        }
        let disc = ActorCritic::new(2, ActionKind::Discrete { n: 3 }, 0, &[8], 0.0, 1).unwrap();
        let mut a = vec![];
        let (lp, _) = disc
            .actor
            .sample(&obs, false, &mut ChaCha8Rng::seed_from_u64(0), &mut a)
            .unwrap();
        let idx = Tensor::new(a.iter().map(|&x| x as u32).collect::<Vec<_>>(), &DEVICE).unwrap();
        let want = disc
            .actor
            .dist(&obs)
            .unwrap()
            .log_prob(&idx)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for (x, y) in want.iter().zip(&lp) {
            assert!((x - y).abs() < 1e-4);
        }
    }

    #[test]
    fn save_and_load_round_trip() {
        let dir = std::env::temp_dir().join(format!("hardline-algos-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ck.safetensors");
        let kind = ActionKind::Discrete { n: 2 };
        let a = ActorCritic::new(4, kind, 2, &[16], 0.0, 1).unwrap();
        let mut extra = BTreeMap::new();
        extra.insert(
            "obs_norm.mean".to_string(),
            Tensor::new(&[1.0f32, 2.0], &DEVICE).unwrap(),
        );
        a.save(&path, &extra).unwrap();
        let mut b = ActorCritic::new(4, kind, 2, &[16], 0.0, 2).unwrap();
        let back = b.load(&path).unwrap();
        for (k, v) in &a.params {
            let x = v
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let y = b.params[k]
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            assert_eq!(x, y, "{k}");
        }
        assert_eq!(back["obs_norm.mean"].to_vec1::<f32>().unwrap(), [1.0, 2.0]);
        let mut wrong = ActorCritic::new(4, kind, 2, &[8], 0.0, 2).unwrap();
        assert!(wrong.load(&path).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
