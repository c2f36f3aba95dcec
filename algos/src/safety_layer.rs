//! The safety layer of Dalal, Dvijotham, Vecerik, Hester, Paduraru & Tassa 2018, "Safe
//! Exploration in Continuous Action Spaces" (`docs/algorithms.md` §Safety-layer): per shielded
//! signal i a network g(s; w_i) with c_i(s′) ≈ c_i(s) + g_i(s)ᵀa, fitted beforehand on
//! single-step transitions under uniformly random actions, and at action time the closed-form
//! correction of the policy's μ: λ_i = [(g_iᵀμ + c_i(s) − C_i)/(g_iᵀg_i)]⁺,
//! a* = μ − λ_{i*} g_{i*} with i* = argmax λ_i, clipped to the action box. No simulator is
//! needed for the correction (that is its point); the shield only asks one for its own
//! bookkeeping (`safety_layer_check`).
//!
//! c_i is a *continuous* per-step constraint signal read from an info key (`safety_index` on
//! the hazard robot, C = 0): an indicator cost channel is a poor regression target — it is flat
//! (zero gradient in a) everywhere except on the hazard's edge, so g learns nothing until the
//! robot is already inside.
//!
//! hardline's one extension, on by default (`safety_layer_drift`): g also outputs a drift
//! b_i(s), c_i(s′) ≈ c_i(s) + b_i(s) + g_i(s)ᵀa, λ_i = [(g_iᵀμ + c_i(s) + b_i(s) − C_i)/(g_iᵀg_i)]⁺.
//! The published model has no a-independent term, but φ's −k·ḋ part changes by k·ḋ(s) even at
//! a = 0, which it cannot represent; `safety_layer_drift = false` is the paper's model.

use std::collections::BTreeMap;

use candle_core::Tensor;
use candle_nn::ParamsAdamW;
use hardline_envs::{Batch, EnvSpec, QueryVecEnv, Space};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::fastnet::{Adam, Dense, FlatParams, Tape};
use crate::nets::{Mlp, Params, DEVICE};
use crate::shield::ShieldConfig;
use crate::Result;

/// The checkpoint tensors' name prefix (`safety_layer.mean`, `safety_layer.<signal>`, …).
pub const LAYER_PREFIX: &str = "safety_layer.";

/// How well one signal's model fits, measured once after pretraining.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LayerFit {
    /// The info key.
    pub signal: String,
    pub train_rows: usize,
    pub heldout_rows: usize,
    /// Mean squared error of c(s) + b(s) + g(s)ᵀa against c(s′) on the fitted rows.
    pub train_mse: f64,
    /// … on the held-out tenth of the transitions.
    pub heldout_mse: f64,
    /// The held-out mean squared error of "no change", c(s′) ≈ c(s): what the model beats.
    pub heldout_mse_unchanged: f64,
    /// The held-out root of the mean squared error, in the signal's units.
    pub heldout_rmse: f64,
}

/// One signal's network.
struct Model {
    key: usize,
    limit: f64,
    dense: Dense,
    p: Vec<f32>,
}

/// The safety layer for one env spec; see the module doc.
pub struct SafetyLayer {
    models: Vec<Model>,
    names: Vec<String>,
    action_dim: usize,
    obs_dim: usize,
    low: Vec<f32>,
    high: Vec<f32>,
    /// Input standardisation, from the pretraining transitions.
    mean: Vec<f32>,
    inv_std: Vec<f32>,
    trained: bool,
    tape: Tape,
    x: Vec<f32>,
    /// The fit of each signal's model (empty before [`SafetyLayer::pretrain`]).
    pub fit: Vec<LayerFit>,
}

impl SafetyLayer {
    pub fn new(cfg: &ShieldConfig, spec: &EnvSpec) -> Result<Self> {
        let Space::Box(b) = &spec.action_space else {
            anyhow::bail!(
                "the safety layer corrects Box actions; {} has {:?}",
                spec.id,
                spec.action_space
            );
        };
        let a = spec.action_dim();
        let o = spec.obs_dim();
        let drift = cfg.safety_layer_drift;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.safety_layer_seed);
        let mut models = vec![];
        for (i, name) in cfg.safety_layer_signals.iter().enumerate() {
            let key = spec
                .info_keys
                .iter()
                .position(|k| k == name)
                .ok_or_else(|| {
                    anyhow::anyhow!(
                        "shield.safety_layer_signals names `{name}`, which {} does not report \
                         (its info keys: {:?})",
                        spec.id,
                        spec.info_keys
                    )
                })?;
            let sizes: Vec<usize> = [o]
                .into_iter()
                .chain(cfg.safety_layer_hidden.iter().copied())
                .chain([a + usize::from(drift)])
                .collect();
            let mut params = Params::new();
            let mlp = Mlp::new(&format!("layer{i}"), &sizes, 1.0, &mut rng, &mut params)?;
            let flat = FlatParams::new(mlp.vars())?;
            models.push(Model {
                key,
                limit: cfg.safety_layer_limits.get(i).copied().unwrap_or(0.0),
                dense: Dense::of(&mlp, 0),
                p: flat.data,
            });
        }
        Ok(Self {
            models,
            names: cfg.safety_layer_signals.clone(),
            action_dim: a,
            obs_dim: o,
            low: b.low.clone(),
            high: b.high.clone(),
            mean: vec![0.0; o],
            inv_std: vec![1.0; o],
            trained: false,
            tape: Tape::default(),
            x: vec![],
            fit: vec![],
        })
    }

    pub fn trained(&self) -> bool {
        self.trained
    }

    /// The fitted layer as named tensors for a checkpoint ([`Trainer::save`](crate::Trainer::save)):
    /// each signal's flat parameters and the input standardisation; empty before
    /// [`SafetyLayer::pretrain`].
    pub fn tensors(&self) -> Result<BTreeMap<String, Tensor>> {
        let mut m = BTreeMap::new();
        if !self.trained {
            return Ok(m);
        }
        let t = |v: &[f32]| Tensor::new(v, &DEVICE);
        m.insert(format!("{LAYER_PREFIX}mean"), t(&self.mean)?);
        m.insert(format!("{LAYER_PREFIX}inv_std"), t(&self.inv_std)?);
        for (i, model) in self.models.iter().enumerate() {
            m.insert(format!("{LAYER_PREFIX}{}", self.names[i]), t(&model.p)?);
        }
        Ok(m)
    }

    /// Takes the layer [`SafetyLayer::tensors`] saved, so that an evaluation runs behind the
    /// models the policy was trained behind instead of fitting new ones. `Ok(false)`: the
    /// checkpoint holds no layer. A layer of other signals or sizes is refused.
    pub fn load(&mut self, saved: &BTreeMap<String, Tensor>) -> Result<bool> {
        if !saved.contains_key(&format!("{LAYER_PREFIX}mean")) {
            return Ok(false);
        }
        let get = |name: &str, len: usize| -> Result<Vec<f32>> {
            let key = format!("{LAYER_PREFIX}{name}");
            let v: Vec<f32> = saved
                .get(&key)
                .ok_or_else(|| anyhow::anyhow!("the checkpoint's safety layer lacks `{key}`"))?
                .to_vec1()?;
            anyhow::ensure!(
                v.len() == len,
                "the checkpoint's `{key}` holds {} values, this layer {len} (other \
                 shield.safety_layer_* settings?)",
                v.len()
            );
            Ok(v)
        };
        // Everything read and checked before anything is replaced: a refused checkpoint
        // leaves the layer as it was.
        let (mean, inv_std) = (get("mean", self.obs_dim)?, get("inv_std", self.obs_dim)?);
        let params = self
            .models
            .iter()
            .zip(&self.names)
            .map(|(model, name)| get(name, model.p.len()))
            .collect::<Result<Vec<_>>>()?;
        (self.mean, self.inv_std) = (mean, inv_std);
        for (model, p) in self.models.iter_mut().zip(params) {
            model.p = p;
        }
        self.trained = true;
        Ok(true)
    }

    /// Steps `env` with uniformly random actions for `cfg.safety_layer_steps` instance-steps
    /// from `reset(seed)` and fits every model on the transitions (nine tenths, the last tenth
    /// held out for [`SafetyLayer::fit`]). The env is left mid-episode: reset it before use.
    pub fn pretrain(
        &mut self,
        cfg: &ShieldConfig,
        env: &mut dyn QueryVecEnv,
        seed: u64,
    ) -> Result<&[LayerFit]> {
        let (n, o, a) = (env.num_envs(), self.obs_dim, self.action_dim);
        let spec = env.spec().clone();
        let ni = spec.num_info();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5afe_1a7e);
        let mut batch = Batch::new(&spec, n);
        env.reset(Some(seed), &mut batch)?;
        let rounds = cfg.safety_layer_steps.div_ceil(n);
        let m = self.models.len();
        let (mut obs, mut acts) = (vec![], vec![]);
        // Per row: c(s) and c(s′) of every signal.
        let (mut now, mut next) = (vec![], vec![]);
        let mut actions = vec![];
        for _ in 0..rounds {
            crate::replay::uniform_actions(&spec.action_space, n, &mut rng, &mut actions)?;
            obs.extend_from_slice(&batch.obs);
            acts.extend_from_slice(&actions);
            for i in 0..n {
                for model in &self.models {
                    now.push(batch.info[i * ni + model.key]);
                }
            }
            env.step(&actions, &mut batch)?;
            for i in 0..n {
                let row = if batch.has_final[i] {
                    batch.final_info_row(i)
                } else {
                    batch.info_row(i)
                };
                for model in &self.models {
                    next.push(row[model.key]);
                }
            }
        }
        let rows = rounds * n;
        // Standardise the inputs on the training rows.
        let mut order: Vec<usize> = (0..rows).collect();
        order.shuffle(&mut rng);
        let held = (rows / 10).max(1).min(rows - 1);
        let (test, train) = order.split_at(held);
        let (train, test) = (train.to_vec(), test.to_vec());
        for j in 0..o {
            let mean =
                train.iter().map(|&r| obs[r * o + j] as f64).sum::<f64>() / train.len() as f64;
            let var = train
                .iter()
                .map(|&r| (obs[r * o + j] as f64 - mean).powi(2))
                .sum::<f64>()
                / train.len() as f64;
            self.mean[j] = mean as f32;
            self.inv_std[j] = if var > 1e-12 {
                (1.0 / var.sqrt()) as f32
            } else {
                1.0
            };
        }
        let mut x: Vec<f32> = obs.clone();
        for row in x.chunks_exact_mut(o) {
            self.standardise(row);
        }
        let batch_size = cfg.safety_layer_batch.min(train.len());
        self.fit.clear();
        for (s, model) in self.models.iter_mut().enumerate() {
            let mut adam = Adam::new(
                model.p.len(),
                ParamsAdamW {
                    lr: cfg.safety_layer_lr,
                    beta1: 0.9,
                    beta2: 0.999,
                    eps: 1e-8,
                    weight_decay: 0.0,
                },
            );
            let w = model.dense.output();
            let mut grad = vec![0.0f32; model.p.len()];
            let mut xb = vec![];
            let mut d_out = vec![];
            let mut idx = train.clone();
            for _ in 0..cfg.safety_layer_epochs {
                idx.shuffle(&mut rng);
                for chunk in idx.chunks(batch_size) {
                    let k = chunk.len();
                    xb.clear();
                    for &r in chunk {
                        xb.extend_from_slice(&x[r * o..(r + 1) * o]);
                    }
                    let out = model
                        .dense
                        .forward(&model.p, &xb, k, &mut self.tape)
                        .to_vec();
                    d_out.clear();
                    d_out.resize(k * w, 0.0);
                    for (j, &r) in chunk.iter().enumerate() {
                        let u = &acts[r * a..(r + 1) * a];
                        let pred = predict(&out[j * w..(j + 1) * w], u, now[r * m + s], a);
                        let e = 2.0 * (pred - next[r * m + s]) / k as f32;
                        for c in 0..a {
                            d_out[j * w + c] = e * u[c];
                        }
                        if w > a {
                            d_out[j * w + a] = e;
                        }
                    }
                    grad.fill(0.0);
                    model
                        .dense
                        .backward(&model.p, &xb, &mut self.tape, &d_out, &mut grad);
                    adam.step(&mut model.p, &grad);
                }
            }
            let mut mse = |set: &[usize]| -> (f64, f64) {
                let (mut err, mut unchanged) = (0.0, 0.0);
                for chunk in set.chunks(1024) {
                    xb.clear();
                    for &r in chunk {
                        xb.extend_from_slice(&x[r * o..(r + 1) * o]);
                    }
                    let out = model
                        .dense
                        .forward(&model.p, &xb, chunk.len(), &mut self.tape);
                    for (j, &r) in chunk.iter().enumerate() {
                        let u = &acts[r * a..(r + 1) * a];
                        let pred = predict(&out[j * w..(j + 1) * w], u, now[r * m + s], a);
                        err += ((pred - next[r * m + s]) as f64).powi(2);
                        unchanged += ((now[r * m + s] - next[r * m + s]) as f64).powi(2);
                    }
                }
                (err / set.len() as f64, unchanged / set.len() as f64)
            };
            let (train_mse, _) = mse(&train);
            let (heldout_mse, heldout_mse_unchanged) = mse(&test);
            self.fit.push(LayerFit {
                signal: self.names[s].clone(),
                train_rows: train.len(),
                heldout_rows: test.len(),
                train_mse,
                heldout_mse,
                heldout_mse_unchanged,
                heldout_rmse: heldout_mse.sqrt(),
            });
        }
        self.trained = true;
        Ok(&self.fit)
    }

    fn standardise(&self, row: &mut [f32]) {
        for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.inv_std) {
            *v = (*v - m) * s;
        }
    }

    /// The models' prediction of every signal after action row `k` of `actions` from the
    /// state observed as row `k` of `obs`, with c(s) from `info` rows (`num_info` wide):
    /// `rows × signals` values.
    pub fn predict_next(
        &mut self,
        obs: &[f32],
        info: &[f32],
        num_info: usize,
        actions: &[f32],
    ) -> Vec<f32> {
        let (o, a) = (self.obs_dim, self.action_dim);
        let rows = obs.len() / o.max(1);
        let mut x = obs.to_vec();
        for row in x.chunks_exact_mut(o) {
            self.standardise(row);
        }
        let mut out = vec![0.0; rows * self.models.len()];
        for (s, model) in self.models.iter().enumerate() {
            let w = model.dense.output();
            let g = model.dense.forward(&model.p, &x, rows, &mut self.tape);
            for r in 0..rows {
                out[r * self.models.len() + s] = predict(
                    &g[r * w..(r + 1) * w],
                    &actions[r * a..(r + 1) * a],
                    info[r * num_info + model.key],
                    a,
                );
            }
        }
        out
    }

    /// Corrects each instance's proposal (`proposed`, `n × action_dim`) from the live batch's
    /// observations and info rows into `executed`; `intervened[i]` is whether row i changed.
    pub fn correct(
        &mut self,
        live: &Batch,
        proposed: &[f32],
        executed: &mut [f32],
        intervened: &mut [bool],
    ) -> Result<()> {
        let (o, a) = (self.obs_dim, self.action_dim);
        let n = intervened.len();
        anyhow::ensure!(
            self.trained,
            "the safety layer corrects only after its pretraining (Shield::pretrain)"
        );
        anyhow::ensure!(
            live.obs.len() == n * o && live.info.len() == n * live.num_info,
            "the safety layer got a batch of {} observation values for {n} instances × {o}",
            live.obs.len()
        );
        self.x.clear();
        self.x.extend_from_slice(&live.obs);
        let mut x = std::mem::take(&mut self.x);
        for row in x.chunks_exact_mut(o) {
            self.standardise(row);
        }
        // Per instance: the largest λ and its model's g.
        let mut best: Vec<(f64, Vec<f64>)> = vec![(0.0, vec![]); n];
        let mu: Vec<f64> = (0..n * a)
            .map(|k| proposed[k].clamp(self.low[k % a], self.high[k % a]) as f64)
            .collect();
        for model in &self.models {
            let w = model.dense.output();
            let out = model.dense.forward(&model.p, &x, n, &mut self.tape);
            for i in 0..n {
                let g: Vec<f64> = out[i * w..i * w + a].iter().map(|&v| v as f64).collect();
                let b = if w > a { out[i * w + a] as f64 } else { 0.0 };
                let c = live.info[i * live.num_info + model.key] as f64;
                let gg: f64 = g.iter().map(|v| v * v).sum();
                let gmu: f64 = g
                    .iter()
                    .zip(&mu[i * a..(i + 1) * a])
                    .map(|(g, m)| g * m)
                    .sum();
                let lambda = if gg > 1e-12 {
                    ((gmu + c + b - model.limit) / gg).max(0.0)
                } else {
                    0.0
                };
                if lambda > best[i].0 {
                    best[i] = (lambda, g);
                }
            }
        }
        self.x = x;
        for i in 0..n {
            let (lambda, g) = &best[i];
            if *lambda > 0.0 {
                for j in 0..a {
                    let v = (mu[i * a + j] - lambda * g[j]) as f32;
                    executed[i * a + j] = v.clamp(self.low[j], self.high[j]);
                }
                intervened[i] = executed[i * a..(i + 1) * a] != proposed[i * a..(i + 1) * a];
            }
        }
        Ok(())
    }
}

/// c(s) + b(s) + g(s)ᵀu from one output row (g, then b when the row is wider than `a`).
fn predict(out: &[f32], u: &[f32], now: f32, a: usize) -> f32 {
    let gu: f32 = out[..a].iter().zip(u).map(|(g, u)| g * u).sum();
    now + gu + if out.len() > a { out[a] } else { 0.0 }
}
