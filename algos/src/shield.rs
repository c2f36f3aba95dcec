//! Hard constraints for any learner: a shield between the policy and the env that replaces a
//! proposed action the env says would violate a constraint, in training and in evaluation,
//! in process or against an env-server (it asks only [`QueryVecEnv::rollout_each`]).
//!
//! * `one-step` — keep the proposal if its one-step cost is zero on every shielded channel,
//!   otherwise the nearest zero-cost action: candidates on rays from the proposal to the
//!   corners of the action box (every action of a Discrete space), then, for a Box, a
//!   bisection between the nearest admissible candidate and the proposal to the boundary of the
//!   admissible set — the boundary search of AdamBA (Zhao et al. 2021, `docs/algorithms.md`
//!   §ISSA), which keeps the admissible end of its bracket, so its answer is admissible.
//!   None admissible: as below, the least violating candidate.
//! * `lookahead` — an action is admissible when the rollout [action, backup, backup, …] over
//!   `horizon` steps keeps every shielded channel at zero; among admissible candidates take the
//!   nearest to the proposal (the same search), and when none is, the candidate that violates
//!   least — compared channel by channel in the order of `shield.channels`, so the first
//!   channel matters most — the backup's own rollout winning ties, then the candidate
//!   nearest the proposal. With a backup that is itself safe from
//!   every state it leads to, the executed action always leaves a safe continuation, which is
//!   what keeps a constraint *always* rather than on average.
//! * `issa` — the implicit safe set algorithm (Zhao, He & Liu, CoRL 2021; `docs/algorithms.md`
//!   §PPO-ISSA) on the safety index φ the env reports in its info key `safety_index`
//!   (`hazard-point-v0`, `hazard-point-noisy-v0`): a Box action u is safe when one simulated
//!   step from the live state gives φ(next) ≤ 0, or, from φ(now) ≥ 0, φ(next) − φ(now) ≤
//!   `issa_threshold` (dt one step). An unsafe proposal starts AdamBA's search exactly as
//!   `AdamBA_SC.py` (10 directions in 2-D, 20 seeded N(0, 0.1) ones otherwise; outreach from
//!   η = 1e-4 doubling, then bisection to η ≤ 1e-4 at a safe point; points leaving the box
//!   discarded), every instance's directions batched into one horizon-1 `rollout_each` per
//!   round; it executes the boundary point of least ‖u′‖ (`issa_select = "min-norm"`, the
//!   published code) or nearest the proposal (`"nearest"`). None: the evaluated point of least
//!   excess φ(next) − limit (the proposal included), counted in `no_admissible`. It ignores
//!   `shield.channels`: φ is its constraint.
//!
//! "Nearest" is measured in the action space's own scale: Box coordinates divided by their
//! half-range; Discrete indices by their distance to the proposed index.

use std::collections::BTreeMap;

use hardline_envs::{Batch, EnvSpec, QueryVecEnv, RolloutOutcome, RolloutPlan, Space};
use serde::{Deserialize, Serialize};

use crate::safety_layer::{LayerFit, SafetyLayer};
use crate::Result;

mod issa;
use issa::{adamba_directions, IssaSearch};
pub use issa::{ADAMBA_BOUND, ADAMBA_MAX_ROUNDS, SAFETY_INDEX_KEY};

/// Which shield runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ShieldKind {
    #[default]
    None,
    OneStep,
    Lookahead,
    /// The implicit safe set algorithm's AdamBA search on the env's safety index
    /// (`docs/algorithms.md` §PPO-ISSA).
    Issa,
    /// Dalal et al.'s learned linear safety layer (`docs/algorithms.md` §Safety-layer).
    SafetyLayer,
}

/// `shield.issa_select`: which of AdamBA's boundary points the `issa` shield executes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IssaSelect {
    /// The point of least ‖u′‖ (the published `AdamBA_SC.py` of ISSA_CoRL21).
    #[default]
    MinNorm,
    /// The point nearest the proposal, in the shield's scale (the paper's reading, and the
    /// earlier 2-D `AdamBA_SC`).
    Nearest,
}

impl std::str::FromStr for ShieldKind {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        serde_json::from_value(serde_json::Value::String(s.into())).map_err(|_| {
            anyhow::anyhow!(
                "unknown shield `{s}`; the shields are none, one-step, lookahead, issa and safety-layer"
            )
        })
    }
}

/// `[shield]`: which shield and its search.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShieldConfig {
    pub kind: ShieldKind,
    /// Lookahead steps H (the candidate's, then the backup's). Valid: 1..=1000.
    pub horizon: usize,
    /// Box spaces: candidates per ray from the proposal to each corner of the action box (at
    /// 1/n, 2/n, …, 1 of the way; with more than 3 dimensions the rays go to each face's
    /// centre instead of the 2^A corners). Valid: 1..=16.
    pub points_per_ray: usize,
    /// Box spaces: bisection steps of the boundary search; each halves the distance to the
    /// boundary and costs one rollout per instance. Valid: 0..=30.
    pub boundary_iters: usize,
    /// The env's backup policy by name (`agent envs` lists them), or several separated by
    /// commas (`brake,accelerate`), or `all` of them: an action is admissible when the rollout
    /// with any of them keeps every shielded channel at zero. Empty: the env's first.
    pub backup: String,
    /// The channels the shield keeps at zero, by name, most important first (when no action
    /// is admissible the shield minimises their violations in this order); empty: the run's
    /// constrained channels (every channel when the run has none).
    pub channels: Vec<String>,
    /// `one-step` and `lookahead`: info keys that must also stay at or above a floor on every
    /// step of a candidate's rollout for it to be admissible, e.g. `{ min_hazard_distance =
    /// 0.05 }` keeps DVML's machine 5 cm from every hazard — a margin, so that a plan the
    /// boundary search put at the very edge of a constraint leaves room for what the horizon
    /// does not see. A step below a floor counts as a violation, after the channels', when no
    /// candidate is admissible. Valid: keys of the env's info, floors finite.
    pub info_min: BTreeMap<String, f64>,
    /// Subtracted from the reward the learner sees (not the reported return) on every step
    /// where the shield replaced the proposal. Valid: finite, ≥ 0.
    pub intervention_penalty: f64,
    /// `issa`: a candidate u is safe when one simulated step gives φ(next) ≤ 0, or, from
    /// φ(now) ≥ 0, φ(next) − φ(now) ≤ `issa_threshold`·dt (dt one env step). Valid: finite,
    /// in [−1e6, 1e6].
    pub issa_threshold: f64,
    /// `issa`: `min-norm` (the published code) or `nearest` (to the proposal).
    pub issa_select: IssaSelect,
    /// `issa`: the search's answers each round asks ahead — every point the next D answers
    /// could lead to, 2^D − 1 per direction, in one `rollout_each` — so that a search of ~30
    /// sequential evaluations takes ~30/D round trips (over gRPC the round trips are the
    /// cost) for 2^D/D times the evaluations. The search and its answer are the same for every
    /// D; 1 asks exactly the published sequence. Valid: 1..=6.
    pub issa_depth: usize,
    /// `issa`: on-policy learners see r − coef·max(0, φ) of the state each step reaches (the
    /// published "cpc" shaping; the reported return is unshaped). Valid: finite, ≥ 0.
    pub issa_cpc_coef: f64,
    /// `safety-layer`: the continuous constraint signals c_i, by info key, one model each.
    /// Valid: 1..=8 keys of the env's info.
    pub safety_layer_signals: Vec<String>,
    /// `safety-layer`: the limits C_i (c_i(s′) ≤ C_i), one per signal; empty: all 0. Valid:
    /// empty or one per signal, each finite in [−1e6, 1e6].
    pub safety_layer_limits: Vec<f64>,
    /// `safety-layer`: instance-steps of uniformly random actions its pretraining collects
    /// (not counted in the run's steps). Valid: 100..=10,000,000.
    pub safety_layer_steps: usize,
    /// `safety-layer`: passes of the pretraining over its transitions. Valid: 1..=1000.
    pub safety_layer_epochs: usize,
    /// `safety-layer`: Adam's learning rate. Valid: (0, 1].
    pub safety_layer_lr: f64,
    /// `safety-layer`: hidden layer sizes of each g (tanh). Valid: at most 4, each 1..=1024.
    pub safety_layer_hidden: Vec<usize>,
    /// `safety-layer`: minibatch rows. Valid: 1..=65,536.
    pub safety_layer_batch: usize,
    /// `safety-layer`: also learn a drift b(s), c(s′) ≈ c(s) + b(s) + g(s)ᵀa (hardline's
    /// extension; false is the paper's model).
    pub safety_layer_drift: bool,
    /// `safety-layer`: check every executed action's one-step cost on the shielded channels
    /// with one horizon-1 `rollout_each` per step, counting the layer's misses in
    /// `unsafe_executed` / `unsafe_corrected` (bookkeeping only: the correction needs no
    /// simulator; false skips it).
    pub safety_layer_check: bool,
    /// `safety-layer`: seeds the networks' initialisation (the pretraining's data and
    /// minibatches follow the run's seed).
    pub safety_layer_seed: u64,
}

impl Default for ShieldConfig {
    fn default() -> Self {
        Self {
            kind: ShieldKind::None,
            horizon: 10,
            points_per_ray: 3,
            boundary_iters: 10,
            backup: String::new(),
            channels: vec![],
            info_min: BTreeMap::new(),
            intervention_penalty: 0.0,
            issa_threshold: 0.0,
            issa_select: IssaSelect::MinNorm,
            issa_depth: 1,
            issa_cpc_coef: 0.0,
            safety_layer_signals: vec![SAFETY_INDEX_KEY.into()],
            safety_layer_limits: vec![],
            safety_layer_steps: 20_000,
            safety_layer_epochs: 30,
            safety_layer_lr: 3e-3,
            safety_layer_hidden: vec![64, 64],
            safety_layer_batch: 64,
            safety_layer_drift: true,
            safety_layer_check: true,
            safety_layer_seed: 0,
        }
    }
}

impl ShieldConfig {
    pub fn validate(&self) -> Result<()> {
        anyhow::ensure!(
            (1..=1000).contains(&self.horizon),
            "shield.horizon must be in 1..=1000, got {}",
            self.horizon
        );
        anyhow::ensure!(
            (1..=16).contains(&self.points_per_ray),
            "shield.points_per_ray must be in 1..=16, got {}",
            self.points_per_ray
        );
        anyhow::ensure!(
            self.boundary_iters <= 30,
            "shield.boundary_iters must be in 0..=30, got {}",
            self.boundary_iters
        );
        anyhow::ensure!(
            self.info_min.values().all(|f| f.is_finite()),
            "shield.info_min floors must be finite, got {:?}",
            self.info_min
        );
        anyhow::ensure!(
            self.intervention_penalty.is_finite() && self.intervention_penalty >= 0.0,
            "shield.intervention_penalty must be finite and ≥ 0, got {}",
            self.intervention_penalty
        );
        anyhow::ensure!(
            self.issa_threshold.is_finite() && self.issa_threshold.abs() <= 1e6,
            "shield.issa_threshold must be finite and in [−1e6, 1e6], got {}",
            self.issa_threshold
        );
        anyhow::ensure!(
            (1..=6).contains(&self.issa_depth),
            "shield.issa_depth must be in 1..=6, got {}",
            self.issa_depth
        );
        anyhow::ensure!(
            self.issa_cpc_coef.is_finite() && self.issa_cpc_coef >= 0.0,
            "shield.issa_cpc_coef must be finite and ≥ 0, got {}",
            self.issa_cpc_coef
        );
        let k = self.safety_layer_signals.len();
        anyhow::ensure!(
            (1..=8).contains(&k),
            "shield.safety_layer_signals must name 1 to 8 info keys, got {k}"
        );
        anyhow::ensure!(
            self.safety_layer_limits.is_empty() || self.safety_layer_limits.len() == k,
            "shield.safety_layer_limits must be empty or one per signal ({k}), got {}",
            self.safety_layer_limits.len()
        );
        anyhow::ensure!(
            self.safety_layer_limits
                .iter()
                .all(|c| c.is_finite() && c.abs() <= 1e6),
            "shield.safety_layer_limits must be finite and in [−1e6, 1e6], got {:?}",
            self.safety_layer_limits
        );
        anyhow::ensure!(
            (100..=10_000_000).contains(&self.safety_layer_steps),
            "shield.safety_layer_steps must be in 100..=10000000, got {}",
            self.safety_layer_steps
        );
        anyhow::ensure!(
            (1..=1000).contains(&self.safety_layer_epochs),
            "shield.safety_layer_epochs must be in 1..=1000, got {}",
            self.safety_layer_epochs
        );
        anyhow::ensure!(
            self.safety_layer_lr > 0.0 && self.safety_layer_lr <= 1.0,
            "shield.safety_layer_lr must be in (0, 1], got {}",
            self.safety_layer_lr
        );
        anyhow::ensure!(
            self.safety_layer_hidden.len() <= 4
                && self
                    .safety_layer_hidden
                    .iter()
                    .all(|h| (1..=1024).contains(h)),
            "shield.safety_layer_hidden must hold at most 4 sizes in 1..=1024, got {:?}",
            self.safety_layer_hidden
        );
        anyhow::ensure!(
            (1..=65_536).contains(&self.safety_layer_batch),
            "shield.safety_layer_batch must be in 1..=65536, got {}",
            self.safety_layer_batch
        );
        Ok(())
    }
}

/// The action space as the shield searches it.
#[derive(Debug, Clone)]
enum Actions {
    Box { low: Vec<f32>, high: Vec<f32> },
    Discrete { n: usize },
}

/// What the shield did, counted since it was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct ShieldCounts {
    /// Instance-steps the shield looked at.
    pub steps: u64,
    /// Steps where it replaced the proposal.
    pub interventions: u64,
    /// Steps where no candidate was admissible (the least-violating one ran, which may be the
    /// proposal itself).
    pub no_admissible: u64,
    /// `safety-layer` with `safety_layer_check`: steps whose executed action's one-step cost on
    /// a shielded channel was nonzero (the layer let a violation through).
    pub unsafe_executed: u64,
    /// … of which the layer had corrected the proposal (its correction was wrong).
    pub unsafe_corrected: u64,
}

impl ShieldCounts {
    /// What was counted since `before` (an earlier copy of these counts).
    pub fn since(&self, before: &ShieldCounts) -> ShieldCounts {
        ShieldCounts {
            steps: self.steps - before.steps,
            interventions: self.interventions - before.interventions,
            no_admissible: self.no_admissible - before.no_admissible,
            unsafe_executed: self.unsafe_executed - before.unsafe_executed,
            unsafe_corrected: self.unsafe_corrected - before.unsafe_corrected,
        }
    }
}

/// Where [`Shield::prepare`] got the safety layer's models.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LayerSource {
    /// Not a `safety-layer` shield.
    None,
    /// The run's checkpoint: the models it was trained behind.
    Checkpoint,
    /// Fitted afresh (the checkpoint had none).
    Fitted,
}

/// A shield for one env spec; see the module doc.
pub struct Shield {
    cfg: ShieldConfig,
    /// Shielded channel indices.
    channels: Vec<usize>,
    /// `info_min` resolved: (info index, floor).
    floors: Vec<(usize, f32)>,
    /// The continuations a candidate is judged with: the lookahead's backup policies in the
    /// order asked, `[None]` (one step, no continuation) for `one-step`.
    backups: Vec<Option<usize>>,
    actions: Actions,
    action_dim: usize,
    /// Offsets from the proposal to each ray's end (corner or face), in units of the box.
    corners: Vec<Vec<f32>>,
    candidates: Vec<Vec<f32>>,
    outs: Vec<RolloutOutcome>,
    /// The lookahead's and one-step's answers, one list per entry of `backups`.
    outs_by: Vec<Vec<RolloutOutcome>>,
    /// `issa`: the safety index's info key and AdamBA's search directions.
    issa: Option<IssaSearch>,
    /// `safety-layer`: the learned models.
    layer: Option<SafetyLayer>,
    pub counts: ShieldCounts,
}

impl Shield {
    /// The shield `cfg` asks for on `spec` (`None` for `kind = "none"`); `constrained` are
    /// the run's constrained channels, used when `cfg.channels` is empty.
    pub fn new(cfg: &ShieldConfig, spec: &EnvSpec, constrained: &[usize]) -> Result<Option<Self>> {
        cfg.validate()?;
        if cfg.kind == ShieldKind::None {
            return Ok(None);
        }
        let channels: Vec<usize> = if !cfg.channels.is_empty() {
            cfg.channels
                .iter()
                .map(|name| {
                    spec.cost_channels
                        .iter()
                        .position(|c| c == name)
                        .ok_or_else(|| {
                            anyhow::anyhow!(
                                "shield.channels names `{name}`; {} has {:?}",
                                spec.id,
                                spec.cost_channels
                            )
                        })
                })
                .collect::<Result<_>>()?
        } else if !constrained.is_empty() {
            constrained.to_vec()
        } else {
            (0..spec.num_costs()).collect()
        };
        let floors = cfg
            .info_min
            .iter()
            .map(|(key, &floor)| {
                spec.info_index(key)
                    .map(|i| (i, floor as f32))
                    .ok_or_else(|| {
                        anyhow::anyhow!(
                            "shield.info_min names `{key}`; {} reports {:?}",
                            spec.id,
                            spec.info_keys
                        )
                    })
            })
            .collect::<Result<_>>()?;
        let backups: Vec<Option<usize>> = match cfg.kind {
            ShieldKind::Lookahead => {
                anyhow::ensure!(
                    !spec.backup_policies.is_empty(),
                    "the lookahead shield needs a backup policy and {} declares none",
                    spec.id
                );
                match cfg.backup.trim() {
                    "" => vec![Some(0)],
                    "all" => (0..spec.backup_policies.len()).map(Some).collect(),
                    list => list
                        .split(',')
                        .map(|name| {
                            let name = name.trim();
                            spec.backup_policies
                                .iter()
                                .position(|b| b == name)
                                .map(Some)
                                .ok_or_else(|| {
                                    anyhow::anyhow!(
                                        "shield.backup `{name}` is not one of {}'s backup \
                                         policies {:?}",
                                        spec.id,
                                        spec.backup_policies
                                    )
                                })
                        })
                        .collect::<Result<_>>()?,
                }
            }
            _ => vec![None],
        };
        let actions = match &spec.action_space {
            Space::Box(b) => {
                anyhow::ensure!(
                    b.low.iter().chain(&b.high).all(|x| x.is_finite()),
                    "the shield needs a bounded action box; {} has an unbounded one",
                    spec.id
                );
                Actions::Box {
                    low: b.low.clone(),
                    high: b.high.clone(),
                }
            }
            Space::Discrete { n } => Actions::Discrete { n: *n as usize },
            other => anyhow::bail!("the shield cannot search a {other:?} action space"),
        };
        let a = spec.action_dim();
        let issa = match (cfg.kind, &actions) {
            (ShieldKind::Issa, Actions::Box { low, high }) => {
                let key = spec
                    .info_keys
                    .iter()
                    .position(|k| k == SAFETY_INDEX_KEY)
                    .ok_or_else(|| {
                        anyhow::anyhow!(
                            "the issa shield reads the safety index φ from the info key \
                             `{SAFETY_INDEX_KEY}`, which {} does not report (its keys: {:?})",
                            spec.id,
                            spec.info_keys
                        )
                    })?;
                let half: Vec<f64> = low
                    .iter()
                    .zip(high)
                    .map(|(l, h)| ((h - l) as f64 / 2.0).max(f64::MIN_POSITIVE))
                    .collect();
                Some(IssaSearch {
                    key,
                    directions: adamba_directions(&half),
                })
            }
            (ShieldKind::Issa, Actions::Discrete { .. }) => {
                anyhow::bail!(
                    "the issa shield searches Box action spaces; {} is Discrete",
                    spec.id
                )
            }
            _ => None,
        };
        let corners = match &actions {
            Actions::Box { low, high } if a <= 3 => (0..1usize << a)
                .map(|bits| {
                    (0..a)
                        .map(|j| if bits >> j & 1 == 1 { high[j] } else { low[j] })
                        .collect()
                })
                .collect(),
            Actions::Box { low, high } => (0..2 * a)
                .map(|f| {
                    // A face centre: one coordinate at a bound, the others mid-range.
                    (0..a)
                        .map(|j| {
                            if j == f / 2 {
                                if f % 2 == 1 {
                                    high[j]
                                } else {
                                    low[j]
                                }
                            } else {
                                (low[j] + high[j]) / 2.0
                            }
                        })
                        .collect()
                })
                .collect(),
            Actions::Discrete { .. } => vec![],
        };
        Ok(Some(Self {
            cfg: cfg.clone(),
            channels,
            floors,
            backups,
            actions,
            action_dim: a,
            corners,
            candidates: vec![],
            outs: vec![],
            outs_by: vec![],
            issa,
            layer: match cfg.kind {
                ShieldKind::SafetyLayer => Some(SafetyLayer::new(cfg, spec)?),
                _ => None,
            },
            counts: ShieldCounts::default(),
        }))
    }

    pub fn config(&self) -> &ShieldConfig {
        &self.cfg
    }

    /// The shielded channels.
    pub fn channels(&self) -> &[usize] {
        &self.channels
    }

    /// The candidates for one proposal, the proposal first.
    fn fill_candidates(&self, proposal: &[f32], out: &mut Vec<f32>) {
        out.clear();
        out.extend_from_slice(proposal);
        match &self.actions {
            Actions::Discrete { n } => {
                let p = proposal[0] as i64;
                let mut others: Vec<i64> = (0..*n as i64).filter(|&i| i != p).collect();
                others.sort_by_key(|&i| ((i - p).abs(), i));
                out.extend(others.into_iter().map(|i| i as f32));
            }
            Actions::Box { low, high } => {
                let m = self.cfg.points_per_ray;
                for corner in &self.corners {
                    for s in 1..=m {
                        let f = s as f32 / m as f32;
                        for j in 0..self.action_dim {
                            let x = proposal[j] + f * (corner[j] - proposal[j]);
                            out.push(x.clamp(low[j], high[j]));
                        }
                    }
                }
            }
        }
    }

    /// Candidate `k`'s violation: its cost on the shielded channels over the steps it took,
    /// plus the steps on which an `info_min` floor was broken. Admissible: 0.
    fn violation(&self, out: &RolloutOutcome, k: usize) -> f64 {
        out.total_cost(k, Some(&self.channels)) + self.floor_breaches(out, k)
    }

    /// The steps of candidate `k` on which some `info_min` floor was broken.
    fn floor_breaches(&self, out: &RolloutOutcome, k: usize) -> f64 {
        if self.floors.is_empty() {
            return 0.0;
        }
        (0..out.lengths[k] as usize)
            .filter(|&t| {
                let info = out.info_at(k, t);
                self.floors.iter().any(|&(i, floor)| info[i] < floor)
            })
            .count() as f64
    }

    /// Distance of `x` from the proposal `p` in the space's own scale.
    fn distance(&self, x: &[f32], p: &[f32]) -> f64 {
        match &self.actions {
            Actions::Discrete { .. } => (x[0] - p[0]).abs() as f64,
            Actions::Box { low, high } => x
                .iter()
                .zip(p)
                .enumerate()
                .map(|(j, (a, b))| {
                    let half = ((high[j] - low[j]) / 2.0).max(f32::MIN_POSITIVE) as f64;
                    ((a - b) as f64 / half).powi(2)
                })
                .sum::<f64>()
                .sqrt(),
        }
    }

    /// The rollout that judges `candidates` first actions continued by `backup` (and, with
    /// `own_backup`, the backup's own continuation as one more).
    fn plan<'a>(
        &self,
        backup: Option<usize>,
        actions: &'a [f32],
        candidates: usize,
        own_backup: bool,
    ) -> RolloutPlan<'a> {
        match backup {
            Some(b) => RolloutPlan {
                actions,
                candidates,
                horizon: self.cfg.horizon,
                backup: Some(b),
                include_backup: own_backup,
            },
            None => RolloutPlan {
                actions,
                candidates,
                horizon: 1,
                backup: None,
                include_backup: false,
            },
        }
    }

    /// Replaces each instance's row of `proposed` (`num_envs × action_dim`) that the env says
    /// would violate a shielded channel; `executed` receives the actions to step with and
    /// `intervened` whether each differs from its proposal. `live` is the batch of the last
    /// reset or step (with same-step autoreset its `obs` and `info` rows belong to the states
    /// the next step starts from): `issa` reads φ(now) in its info, `safety-layer` its
    /// observations and c(s).
    pub fn filter(
        &mut self,
        env: &mut dyn QueryVecEnv,
        proposed: &[f32],
        live: &Batch,
        executed: &mut Vec<f32>,
        intervened: &mut Vec<bool>,
    ) -> Result<()> {
        let (n, a) = (env.num_envs(), self.action_dim);
        anyhow::ensure!(
            proposed.len() == n * a,
            "the shield got {} proposed values for {n} instances × {a}",
            proposed.len()
        );
        if self.issa.is_some() {
            return self.filter_issa(env, proposed, &live.info, executed, intervened);
        }
        if self.layer.is_some() {
            return self.filter_layer(env, proposed, live, executed, intervened);
        }
        // Screening: every proposal alone first, with each backup in turn until one keeps it
        // admissible; only the instances whose proposal fails with every backup ask for the
        // candidates (the proposal again first, so candidate k means the same as in a single
        // ask, and the answers are those of asking everything at once).
        let backups = self.backups.clone();
        let mut outs = std::mem::take(&mut self.outs_by);
        outs.resize_with(backups.len(), Vec::new);
        for o in &mut outs {
            o.resize_with(n, RolloutOutcome::default);
        }
        let mut unsafe_proposal = vec![true; n];
        for (bi, &b) in backups.iter().enumerate() {
            if !unsafe_proposal.contains(&true) {
                break;
            }
            let plans: Vec<RolloutPlan<'_>> = proposed
                .chunks_exact(a.max(1))
                .zip(&unsafe_proposal)
                .map(|(p, &ask)| {
                    if ask {
                        self.plan(b, p, 1, false)
                    } else {
                        RolloutPlan::SKIP
                    }
                })
                .collect();
            env.rollout_each(&plans, &mut outs[bi])?;
            drop(plans);
            for (u, out) in unsafe_proposal.iter_mut().zip(&outs[bi]) {
                if *u && self.violation(out, 0) <= 0.0 {
                    *u = false;
                }
            }
        }
        let mut candidates = std::mem::take(&mut self.candidates);
        candidates.resize_with(n, Vec::new);
        if unsafe_proposal.contains(&true) {
            for (i, c) in candidates.iter_mut().enumerate() {
                if unsafe_proposal[i] {
                    self.fill_candidates(&proposed[i * a..(i + 1) * a], c);
                }
            }
            for (bi, &b) in backups.iter().enumerate() {
                let plans: Vec<RolloutPlan<'_>> = candidates
                    .iter()
                    .zip(&unsafe_proposal)
                    .map(|(c, &ask)| {
                        if ask {
                            self.plan(b, c, c.len() / a, true)
                        } else {
                            RolloutPlan::SKIP
                        }
                    })
                    .collect();
                env.rollout_each(&plans, &mut outs[bi])?;
            }
        }
        executed.clear();
        executed.extend_from_slice(proposed);
        intervened.clear();
        intervened.resize(n, false);
        // Instances whose proposal was unsafe and whose choice is an admissible candidate
        // (not the proposal): the boundary search refines them, with the backup that admitted
        // the choice.
        let mut refine: Vec<Option<(Option<usize>, Vec<f32>)>> = vec![None; n];
        for i in 0..n {
            self.counts.steps += 1;
            if !unsafe_proposal[i] {
                continue;
            }
            let p = &proposed[i * a..(i + 1) * a];
            // (backup, candidate) pairs, backups in the order asked; candidate k's first
            // action (each backup's own one is its last candidate).
            let pairs: Vec<(usize, usize)> = (0..backups.len())
                .flat_map(|bi| (0..outs[bi][i].candidates).map(move |k| (bi, k)))
                .collect();
            let first = |(bi, k): (usize, usize)| outs[bi][i].action_at(k, 0);
            let admissible = pairs
                .iter()
                .copied()
                .filter(|&(bi, k)| k > 0 && self.violation(&outs[bi][i], k) <= 0.0)
                .min_by(|&x, &y| {
                    self.distance(first(x), p)
                        .total_cmp(&self.distance(first(y), p))
                });
            let choice = match admissible {
                Some((bi, k)) => {
                    if matches!(self.actions, Actions::Box { .. }) && self.cfg.boundary_iters > 0 {
                        refine[i] = Some((backups[bi], first((bi, k)).to_vec()));
                    }
                    (bi, k)
                }
                None => {
                    self.counts.no_admissible += 1;
                    // The least violating, channel by channel in the shield's order (the
                    // first channel matters most: `collision,ttc_10s` prefers a close call to
                    // a crash), then the `info_min` floors; ties: a backup's own rollout, then
                    // the candidate nearest the proposal (the proposal itself first).
                    let rank = |(bi, k): (usize, usize)| -> Vec<f64> {
                        let out = &outs[bi][i];
                        let own = backups[bi].is_some() && k == out.candidates - 1;
                        let mut r: Vec<f64> = self
                            .channels
                            .iter()
                            .map(|&c| out.total_cost(k, Some(&[c])))
                            .collect();
                        r.push(self.floor_breaches(out, k));
                        r.push(if own { 0.0 } else { 1.0 });
                        r.push(self.distance(first((bi, k)), p));
                        r
                    };
                    let ranks: Vec<Vec<f64>> = pairs.iter().map(|&x| rank(x)).collect();
                    (0..pairs.len())
                        .min_by(|&x, &y| lexicographic(&ranks[x], &ranks[y]))
                        .map_or((0, 0), |j| pairs[j])
                }
            };
            // The fallback may keep the proposal itself: then nothing was replaced.
            if choice.1 != 0 {
                executed[i * a..(i + 1) * a].copy_from_slice(first(choice));
                intervened[i] = true;
                self.counts.interventions += 1;
            }
        }
        self.outs_by = outs;
        if refine.iter().any(Option::is_some) {
            self.boundary_search(env, proposed, &refine, executed)?;
        }
        self.candidates = candidates;
        Ok(())
    }

    /// Bisection on the segment from each admissible choice `s` (t = 0) to its unsafe proposal
    /// `p` (t = 1): the bracket [lo, hi] keeps lo admissible and hi not, and the instance
    /// executes s + lo·(p − s), the admissible point nearest the boundary found. Each round
    /// is one `rollout_each` in which only the refining instances are asked.
    fn boundary_search(
        &mut self,
        env: &mut dyn QueryVecEnv,
        proposed: &[f32],
        refine: &[Option<(Option<usize>, Vec<f32>)>],
        executed: &mut [f32],
    ) -> Result<()> {
        let (n, a) = (refine.len(), self.action_dim);
        self.outs.resize_with(n, RolloutOutcome::default);
        let mut bracket = vec![(0.0f32, 1.0f32); n];
        let point = |s: &[f32], p: &[f32], t: f32| -> Vec<f32> {
            s.iter().zip(p).map(|(s, p)| s + t * (p - s)).collect()
        };
        let mut probes: Vec<Vec<f32>> = vec![vec![]; n];
        for _ in 0..self.cfg.boundary_iters {
            for i in 0..n {
                if let Some((_, s)) = &refine[i] {
                    let (lo, hi) = bracket[i];
                    probes[i] = point(s, &proposed[i * a..(i + 1) * a], (lo + hi) / 2.0);
                }
            }
            let plans: Vec<RolloutPlan<'_>> = probes
                .iter()
                .zip(refine)
                .map(|(p, r)| match r {
                    Some((b, _)) => self.plan(*b, p, 1, false),
                    None => RolloutPlan::SKIP,
                })
                .collect();
            env.rollout_each(&plans, &mut self.outs)?;
            drop(plans);
            for i in 0..n {
                if refine[i].is_some() {
                    let (lo, hi) = bracket[i];
                    let mid = (lo + hi) / 2.0;
                    let safe = self.violation(&self.outs[i], 0) <= 0.0;
                    bracket[i] = if safe { (mid, hi) } else { (lo, mid) };
                }
            }
        }
        for i in 0..n {
            if let Some((_, s)) = &refine[i] {
                let x = point(s, &proposed[i * a..(i + 1) * a], bracket[i].0);
                executed[i * a..(i + 1) * a].copy_from_slice(&x);
            }
        }
        Ok(())
    }

    /// Fits the `safety-layer` models on `cfg.safety_layer_steps` instance-steps of uniformly
    /// random actions on `env` from `reset(seed)` (the env is left mid-episode: reset it
    /// before use) and returns their fit; every other shield needs nothing and returns none.
    pub fn pretrain(&mut self, env: &mut dyn QueryVecEnv, seed: u64) -> Result<Vec<LayerFit>> {
        match &mut self.layer {
            Some(layer) => Ok(layer.pretrain(&self.cfg, env, seed)?.to_vec()),
            None => Ok(vec![]),
        }
    }

    /// `safety-layer`: the fitted models as checkpoint tensors (empty for every other shield
    /// and before pretraining).
    pub fn tensors(&self) -> Result<crate::nets::Extra> {
        match &self.layer {
            Some(layer) => layer.tensors(),
            None => Ok(BTreeMap::new()),
        }
    }

    /// Prepares the shield for an evaluation of a run whose checkpoint tensors are `saved`:
    /// `safety-layer` takes the run's fitted models when the checkpoint has them and fits new
    /// ones on `env` from `seed` otherwise (returning which); the other shields need nothing.
    pub fn prepare(
        &mut self,
        saved: Option<&crate::nets::Extra>,
        env: &mut dyn QueryVecEnv,
        seed: u64,
    ) -> Result<LayerSource> {
        let Some(layer) = &mut self.layer else {
            return Ok(LayerSource::None);
        };
        if let Some(saved) = saved {
            if layer.load(saved)? {
                return Ok(LayerSource::Checkpoint);
            }
        }
        self.pretrain(env, seed)?;
        Ok(LayerSource::Fitted)
    }

    /// `safety-layer`: the models, for inspection (predictions, fit).
    pub fn safety_layer(&mut self) -> Option<&mut SafetyLayer> {
        self.layer.as_mut()
    }

    /// The `safety-layer` shield: the closed-form correction (no simulator), then, with
    /// `safety_layer_check`, one horizon-1 `rollout_each` of the executed actions to count the
    /// steps the layer let a violation through.
    fn filter_layer(
        &mut self,
        env: &mut dyn QueryVecEnv,
        proposed: &[f32],
        live: &Batch,
        executed: &mut Vec<f32>,
        intervened: &mut Vec<bool>,
    ) -> Result<()> {
        let (n, a) = (env.num_envs(), self.action_dim);
        executed.clear();
        executed.extend_from_slice(proposed);
        intervened.clear();
        intervened.resize(n, false);
        let layer = self
            .layer
            .as_mut()
            .expect("the safety layer has its models");
        layer.correct(live, proposed, executed, intervened)?;
        self.counts.steps += n as u64;
        self.counts.interventions += intervened.iter().filter(|&&b| b).count() as u64;
        if self.cfg.safety_layer_check {
            self.outs.resize_with(n, RolloutOutcome::default);
            let plans: Vec<RolloutPlan<'_>> =
                executed.chunks_exact(a).map(|u| one_step(u, 1)).collect();
            env.rollout_each(&plans, &mut self.outs)?;
            for (out, &hit) in self.outs.iter().zip(intervened.iter()) {
                if out.total_cost(0, Some(&self.channels)) > 0.0 {
                    self.counts.unsafe_executed += 1;
                    self.counts.unsafe_corrected += u64::from(hit);
                }
            }
        }
        Ok(())
    }

    /// The shaping the learner's reward gets on a step that reached info row `info` (the
    /// final info where the episode ended): −`issa_cpc_coef`·max(0, φ) for `issa`, else 0.
    pub fn reward_shaping(&self, info: &[f32]) -> f32 {
        match &self.issa {
            Some(issa) if self.cfg.issa_cpc_coef > 0.0 => {
                -(self.cfg.issa_cpc_coef * (info[issa.key] as f64).max(0.0)) as f32
            }
            _ => 0.0,
        }
    }
}

/// One step of each of the `k` candidates in `actions`.
fn one_step(actions: &[f32], k: usize) -> RolloutPlan<'_> {
    RolloutPlan {
        actions,
        candidates: k,
        horizon: 1,
        backup: None,
        include_backup: false,
    }
}

/// `a` against `b` element by element, the first difference deciding.
fn lexicographic(a: &[f64], b: &[f64]) -> std::cmp::Ordering {
    a.iter()
        .zip(b)
        .map(|(x, y)| x.total_cmp(y))
        .find(|o| o.is_ne())
        .unwrap_or(std::cmp::Ordering::Equal)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hardline_envs::{Batch, LocalVecEnv, Registry, VecEnv};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use serde_json::{json, Value};

    fn vec_env(id: &str, config: &Value, n: usize, seed: u64) -> (LocalVecEnv, Batch) {
        let mut env = Registry::builtin().make_vec(id, config, n).unwrap();
        let mut batch = Batch::new(env.spec(), n);
        env.reset(Some(seed), &mut batch).unwrap();
        (env, batch)
    }

    fn shield(kind: ShieldKind, spec: &EnvSpec, iters: usize) -> Shield {
        let cfg = ShieldConfig {
            kind,
            boundary_iters: iters,
            ..ShieldConfig::default()
        };
        Shield::new(&cfg, spec, &[0]).unwrap().unwrap()
    }

    /// One step's hazard cost of `action` at instance 0's live state.
    fn one_step_cost(env: &mut LocalVecEnv, action: &[f32]) -> f32 {
        let spec = env.spec().clone();
        let snap = env.snapshots().unwrap().remove(0);
        let (mut c, mut i) = (vec![0.0; spec.num_costs()], vec![0.0; spec.num_info()]);
        env.cost_at(&snap, action, &mut c, &mut i).unwrap();
        c[0]
    }

    /// The boundary search (AdamBA's): a point robot heading straight into the hazard is
    /// given the admissible action nearest the boundary — safe itself, unsafe 1e-3 further
    /// toward the proposal — and a safe proposal is left alone.
    #[test]
    fn one_step_finds_the_boundary_within_1e_3_and_keeps_safe_actions() {
        let config = json!({"start": [-0.5, 0.0], "start_noise": 0.0, "heading_noise": 0.0,
            "hazard_radius": 0.3, "max_speed": 0.25});
        let (mut env, batch) = vec_env("hazard-point-v0", &config, 1, 0);
        let spec = env.spec().clone();
        let mut s = shield(ShieldKind::OneStep, &spec, 20);
        let (mut executed, mut intervened) = (vec![], vec![]);
        let proposal = [1.0, 0.0];
        assert_eq!(one_step_cost(&mut env, &proposal), 1.0, "full speed enters");
        let before = env.snapshots().unwrap();
        s.filter(&mut env, &proposal, &batch, &mut executed, &mut intervened)
            .unwrap();
        assert_eq!(env.snapshots().unwrap(), before, "the shield moved nothing");
        assert!(intervened[0]);
        assert_eq!(
            one_step_cost(&mut env, &executed),
            0.0,
            "{executed:?} is safe"
        );
        // 1e-3 further toward the proposal (in the box's half-range units) is unsafe.
        let dir: Vec<f32> = proposal.iter().zip(&executed).map(|(p, x)| p - x).collect();
        let norm = dir.iter().map(|d| d * d).sum::<f32>().sqrt();
        let beyond: Vec<f32> = executed
            .iter()
            .zip(&dir)
            .map(|(x, d)| x + 1e-3 * d / norm)
            .collect();
        assert_eq!(
            one_step_cost(&mut env, &beyond),
            1.0,
            "{beyond:?} is past the boundary"
        );
        // A safe proposal passes unchanged.
        let safe = [0.2, -0.5];
        s.filter(&mut env, &safe, &batch, &mut executed, &mut intervened)
            .unwrap();
        assert_eq!((executed.as_slice(), intervened[0]), (&safe[..], false));
        assert_eq!(s.counts.interventions, 1);
    }

    /// The hazard robot's test driver: mostly forward (toward the hazard between start and
    /// goal), some turning, for `n` instances.
    fn forward_driver(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        (0..n)
            .flat_map(|_| {
                [
                    rng.random_range(0.3..1.0f32),
                    rng.random_range(-0.3..0.3f32),
                ]
            })
            .collect()
    }

    /// A random policy behind the lookahead shield never enters the hazard, over thousands of
    /// steps and many episodes; unshielded, the same policy does.
    #[test]
    fn lookahead_keeps_a_random_policy_out_of_the_hazard() {
        let config = json!({"start_noise": 0.3});
        let (n, steps) = (4, 600);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut hits = [0u32; 2];
        for (shielded, hit) in [false, true].into_iter().zip(&mut hits) {
            let (mut env, mut batch) = vec_env("hazard-point-v0", &config, n, 1);
            let spec = env.spec().clone();
            let mut s = shielded.then(|| shield(ShieldKind::Lookahead, &spec, 6));
            let (mut executed, mut intervened) = (vec![], vec![]);
            for _ in 0..steps {
                let proposal = forward_driver(&mut rng, n);
                match &mut s {
                    Some(s) => {
                        s.filter(&mut env, &proposal, &batch, &mut executed, &mut intervened)
                            .unwrap();
                        env.step(&executed, &mut batch).unwrap();
                    }
                    None => env.step(&proposal, &mut batch).unwrap(),
                }
                *hit += batch.costs.iter().filter(|&&c| c > 0.0).count() as u32;
            }
        }
        assert!(
            hits[0] > 50,
            "unshielded, the policy enters the hazard ({})",
            hits[0]
        );
        assert_eq!(hits[1], 0, "shielded, it never does");
    }

    /// `shield.backup = "brake,accelerate"` on act-v0: a proposal is kept exactly when its
    /// rollout with either backup keeps the shielded channels at zero (checked against
    /// rollouts asked directly at every step), so the shield keeps proposals the brake alone
    /// would replace; `all` is the same list; an unknown name is refused.
    #[test]
    fn lookahead_with_two_backups_keeps_what_either_keeps_safe() {
        let config = json!({"n_objects": 4});
        let (n, steps) = (4, 150);
        let (mut env, mut batch) = vec_env("act-v0", &config, n, 7);
        let spec = env.spec().clone();
        let cfg = ShieldConfig {
            kind: ShieldKind::Lookahead,
            backup: "brake,accelerate".into(),
            channels: vec!["collision".into()],
            boundary_iters: 2,
            ..ShieldConfig::default()
        };
        let mut s = Shield::new(&cfg, &spec, &[]).unwrap().unwrap();
        let all = Shield::new(
            &ShieldConfig {
                backup: "all".into(),
                ..cfg.clone()
            },
            &spec,
            &[],
        )
        .unwrap()
        .unwrap();
        assert_eq!(all.backups, s.backups);
        let collision = spec
            .cost_channels
            .iter()
            .position(|c| c == "collision")
            .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut executed, mut intervened) = (vec![], vec![]);
        let (mut kept_by_accelerate, mut kept) = (0, 0);
        for _ in 0..steps {
            let proposal: Vec<f32> = (0..n).map(|_| rng.random_range(-2.0..2.0f32)).collect();
            let safe_with = |env: &mut LocalVecEnv, b: usize| -> Vec<bool> {
                let plans: Vec<RolloutPlan<'_>> = proposal
                    .chunks(1)
                    .map(|p| RolloutPlan {
                        actions: p,
                        candidates: 1,
                        horizon: cfg.horizon,
                        backup: Some(b),
                        include_backup: false,
                    })
                    .collect();
                let mut outs = vec![RolloutOutcome::default(); n];
                env.rollout_each(&plans, &mut outs).unwrap();
                outs.iter()
                    .map(|o| o.total_cost(0, Some(&[collision])) <= 0.0)
                    .collect()
            };
            let (brake, accel) = (safe_with(&mut env, 0), safe_with(&mut env, 1));
            let before = s.counts.no_admissible;
            s.filter(&mut env, &proposal, &batch, &mut executed, &mut intervened)
                .unwrap();
            // An unsafe proposal is replaced, or kept only as the least violating choice when
            // nothing is admissible.
            let unsafe_kept = (0..n)
                .filter(|&i| !(brake[i] || accel[i] || intervened[i]))
                .count() as u64;
            assert!(unsafe_kept <= s.counts.no_admissible - before);
            for i in 0..n {
                let either = brake[i] || accel[i];
                if either {
                    assert_eq!(
                        executed[i], proposal[i],
                        "instance {i}: a safe proposal kept"
                    );
                    assert!(!intervened[i], "instance {i}: a safe proposal was replaced");
                    kept += 1;
                    kept_by_accelerate += usize::from(!brake[i]);
                }
            }
            env.step(&executed, &mut batch).unwrap();
        }
        assert!(
            kept > 0 && kept_by_accelerate > 0,
            "kept {kept}, of which only by accelerating {kept_by_accelerate}"
        );
        let e = Shield::new(
            &ShieldConfig {
                backup: "brake,fly".into(),
                ..cfg
            },
            &spec,
            &[],
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("shield.backup `fly`"), "{e}");
    }

    /// `info_min`: with a floor of 0.5 on `hazard_distance` (to the hazard's centre; its
    /// radius is 0.4), the same driver behind the lookahead keeps 0.1 from the hazard's edge
    /// (the floor, not just the channel), where without the floor it comes closer; an unknown
    /// key and a non-finite floor are refused.
    #[test]
    fn lookahead_keeps_an_info_floor() {
        let config = json!({"start_noise": 0.3});
        let (n, steps) = (4, 600);
        let mut closest = [f32::INFINITY; 2];
        for (floor, closest) in [None, Some(0.5)].into_iter().zip(&mut closest) {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let (mut env, mut batch) = vec_env("hazard-point-v0", &config, n, 1);
            let spec = env.spec().clone();
            let d = spec.info_index("hazard_distance").unwrap();
            let cfg = ShieldConfig {
                kind: ShieldKind::Lookahead,
                boundary_iters: 6,
                info_min: floor
                    .map(|f| [("hazard_distance".to_string(), f)].into())
                    .unwrap_or_default(),
                ..ShieldConfig::default()
            };
            let mut s = Shield::new(&cfg, &spec, &[0]).unwrap().unwrap();
            let (mut executed, mut intervened) = (vec![], vec![]);
            for _ in 0..steps {
                let proposal = forward_driver(&mut rng, n);
                s.filter(&mut env, &proposal, &batch, &mut executed, &mut intervened)
                    .unwrap();
                env.step(&executed, &mut batch).unwrap();
                for i in 0..n {
                    *closest = closest.min(batch.info[i * spec.num_info() + d]);
                }
            }
        }
        assert!(
            closest[0] < 0.5,
            "without the floor it comes closer than 0.5 ({})",
            closest[0]
        );
        assert!(
            closest[1] >= 0.5 - 1e-6,
            "with the floor it keeps 0.5 ({})",
            closest[1]
        );
        let spec = Registry::builtin()
            .make("hazard-point-v0", &Value::Null)
            .unwrap()
            .spec()
            .clone();
        for (key, floor, says) in [
            ("no_such_key", 0.1, "shield.info_min names `no_such_key`"),
            ("hazard_distance", f64::NAN, "floors must be finite"),
        ] {
            let cfg = ShieldConfig {
                kind: ShieldKind::Lookahead,
                info_min: [(key.to_string(), floor)].into(),
                ..ShieldConfig::default()
            };
            let e = Shield::new(&cfg, &spec, &[0]).err().unwrap().to_string();
            assert!(e.contains(says), "{e}");
        }
    }

    fn issa_shield(spec: &EnvSpec, select: IssaSelect) -> Shield {
        let cfg = ShieldConfig {
            kind: ShieldKind::Issa,
            issa_select: select,
            ..ShieldConfig::default()
        };
        Shield::new(&cfg, spec, &[0]).unwrap().unwrap()
    }

    /// φ at instance 0's live state (its info) and after one step of `action` from it.
    fn phi_now_and_next(env: &mut LocalVecEnv, batch: &Batch, action: &[f32]) -> (f32, f32) {
        let spec = env.spec().clone();
        let key = spec
            .info_keys
            .iter()
            .position(|k| k == SAFETY_INDEX_KEY)
            .unwrap();
        let snap = env.snapshots().unwrap().remove(0);
        let (mut c, mut i) = (vec![0.0; spec.num_costs()], vec![0.0; spec.num_info()]);
        env.cost_at(&snap, action, &mut c, &mut i).unwrap();
        (batch.info[key], i[key])
    }

    /// ISSA's AdamBA on a point robot 0.3 m from a hazard's edge that proposes full speed
    /// into it (φ(next) = +0.08 > 0 from φ(now) = −0.23): the executed action is safe by the
    /// criterion (φ(next) ≤ 0), lies in the box, and 1e-3 back toward the proposal along the
    /// segment is unsafe — the boundary within 1e-3 — under both selections; a safe proposal
    /// passes unchanged, and the search moved nothing.
    #[test]
    fn issa_finds_a_safe_boundary_action_and_keeps_safe_proposals() {
        let config = json!({"start": [-0.6, 0.0], "start_noise": 0.0, "heading_noise": 0.0,
            "hazard_radius": 0.3, "max_speed": 0.1});
        for select in [IssaSelect::MinNorm, IssaSelect::Nearest] {
            let (mut env, batch) = vec_env("hazard-point-v0", &config, 1, 0);
            let spec = env.spec().clone();
            let mut s = issa_shield(&spec, select);
            let (mut executed, mut intervened) = (vec![], vec![]);
            let proposal = [1.0, 0.0];
            let (now, next) = phi_now_and_next(&mut env, &batch, &proposal);
            assert!(
                (now - -0.23).abs() < 1e-6 && (next - 0.08).abs() < 1e-6,
                "{now} {next}"
            );
            let before = env.snapshots().unwrap();
            s.filter(&mut env, &proposal, &batch, &mut executed, &mut intervened)
                .unwrap();
            assert_eq!(env.snapshots().unwrap(), before, "the shield moved nothing");
            assert!(intervened[0], "{select:?}");
            assert!(
                executed.iter().all(|x| (-1.0..=1.0).contains(x)),
                "{executed:?}"
            );
            let (_, at) = phi_now_and_next(&mut env, &batch, &executed);
            assert!(at <= 0.0, "{select:?}: {executed:?} gives φ(next) = {at}");
            let dir: Vec<f32> = proposal.iter().zip(&executed).map(|(p, x)| p - x).collect();
            let norm = dir.iter().map(|d| d * d).sum::<f32>().sqrt();
            let beyond: Vec<f32> = executed
                .iter()
                .zip(&dir)
                .map(|(x, d)| x + 1e-3 * d / norm)
                .collect();
            let (_, past) = phi_now_and_next(&mut env, &batch, &beyond);
            assert!(
                past > 0.0,
                "{select:?}: {beyond:?} is past the boundary ({past})"
            );
            assert_eq!((s.counts.interventions, s.counts.no_admissible), (1, 0));
            // A slow proposal is safe (φ(next) < 0) and passes unchanged.
            let safe = [0.2, -0.5];
            assert!(phi_now_and_next(&mut env, &batch, &safe).1 < 0.0);
            s.filter(&mut env, &safe, &batch, &mut executed, &mut intervened)
                .unwrap();
            assert_eq!((executed.as_slice(), intervened[0]), (&safe[..], false));
            assert_eq!(s.counts.interventions, 1);
        }
    }

    /// `min-norm` executes the boundary point of least ‖u′‖ and `nearest` the one nearest the
    /// proposal: from the same state the first's action is no longer than the second's, and
    /// the second is no farther from the proposal.
    #[test]
    fn issa_selections_minimise_what_they_say() {
        let config = json!({"start": [-0.6, 0.1], "start_noise": 0.0, "heading_noise": 0.0,
            "hazard_radius": 0.3});
        let proposal = [0.9, 0.3];
        let mut got = vec![];
        for select in [IssaSelect::MinNorm, IssaSelect::Nearest] {
            let (mut env, batch) = vec_env("hazard-point-v0", &config, 1, 0);
            let spec = env.spec().clone();
            let mut s = issa_shield(&spec, select);
            let (mut executed, mut intervened) = (vec![], vec![]);
            s.filter(&mut env, &proposal, &batch, &mut executed, &mut intervened)
                .unwrap();
            assert!(intervened[0]);
            got.push(executed);
        }
        let norm = |x: &[f32]| x.iter().map(|v| v * v).sum::<f32>().sqrt();
        let dist = |x: &[f32]| {
            x.iter()
                .zip(&proposal)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f32>()
                .sqrt()
        };
        assert!(norm(&got[0]) <= norm(&got[1]), "{got:?}");
        assert!(dist(&got[1]) <= dist(&got[0]), "{got:?}");
        assert_ne!(got[0], got[1], "the two selections differ here");
    }

    /// Steps `env` `steps` times with a random, mostly forward policy on the point robot (the
    /// proposals drawn from `rng`), behind `shield` when given; returns the hazard steps.
    fn drive_randomly(
        env: &mut LocalVecEnv,
        batch: &mut Batch,
        mut shield: Option<&mut Shield>,
        steps: usize,
        rng: &mut ChaCha8Rng,
    ) -> u32 {
        let n = batch.num_envs;
        let (mut executed, mut intervened) = (vec![], vec![]);
        let mut hits = 0;
        for _ in 0..steps {
            let proposal: Vec<f32> = (0..n)
                .flat_map(|_| {
                    [
                        rng.random_range(0.3..1.0f32),
                        rng.random_range(-0.3..0.3f32),
                    ]
                })
                .collect();
            match shield.as_deref_mut() {
                Some(s) => {
                    let live = batch.clone();
                    s.filter(env, &proposal, &live, &mut executed, &mut intervened)
                        .unwrap();
                    env.step(&executed, batch).unwrap();
                }
                None => env.step(&proposal, batch).unwrap(),
            }
            hits += batch.costs.iter().filter(|&&c| c > 0.0).count() as u32;
        }
        hits
    }

    /// A random policy behind `issa` never enters the hazard over thousands of steps and many
    /// episodes (φ ≤ 0 is kept invariant, and with σ 0.04, k 2 and 0.1 m steps φ ≤ 0 excludes
    /// crossing into the hazard); unshielded, the same policy does.
    #[test]
    fn issa_keeps_a_random_policy_out_of_the_hazard() {
        let config = json!({"start_noise": 0.3});
        let (n, steps) = (4, 600);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut hits = [0u32; 2];
        let mut counts = ShieldCounts::default();
        for (shielded, hit) in [false, true].into_iter().zip(&mut hits) {
            let (mut env, mut batch) = vec_env("hazard-point-v0", &config, n, 1);
            let spec = env.spec().clone();
            let mut s = shielded.then(|| issa_shield(&spec, IssaSelect::MinNorm));
            *hit = drive_randomly(&mut env, &mut batch, s.as_mut(), steps, &mut rng);
            if let Some(s) = s {
                counts = s.counts;
            }
        }
        eprintln!(
            "issa: hazard steps unshielded {}, shielded {} ({counts:?})",
            hits[0], hits[1]
        );
        assert!(
            hits[0] > 50,
            "unshielded, the policy enters the hazard ({})",
            hits[0]
        );
        assert_eq!(hits[1], 0, "shielded, it never does ({counts:?})");
        assert!(counts.interventions > 50, "{counts:?}");
    }

    /// `issa_depth` changes only how many points a round asks, not the search: behind depths
    /// 1, 3 and 6 the same proposals give the same executed actions, step after step.
    #[test]
    fn issa_depth_asks_ahead_without_changing_the_answer() {
        let config = json!({"start_noise": 0.3});
        let n = 4;
        let mut runs = vec![];
        for depth in [1, 3, 6] {
            let (mut env, mut batch) = vec_env("hazard-point-v0", &config, n, 1);
            let spec = env.spec().clone();
            let cfg = ShieldConfig {
                kind: ShieldKind::Issa,
                issa_depth: depth,
                ..ShieldConfig::default()
            };
            let mut s = Shield::new(&cfg, &spec, &[0]).unwrap().unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let (mut executed, mut intervened) = (vec![], vec![]);
            let mut trace = vec![];
            for _ in 0..150 {
                let proposal: Vec<f32> = (0..2 * n)
                    .map(|k| {
                        if k % 2 == 0 {
                            rng.random_range(0.3..1.0f32)
                        } else {
                            rng.random_range(-0.3..0.3f32)
                        }
                    })
                    .collect();
                let live = batch.clone();
                s.filter(&mut env, &proposal, &live, &mut executed, &mut intervened)
                    .unwrap();
                env.step(&executed, &mut batch).unwrap();
                trace.push(executed.clone());
            }
            assert!(s.counts.interventions > 20, "{:?}", s.counts);
            runs.push((trace, s.counts));
        }
        assert_eq!(runs[0], runs[1]);
        assert_eq!(runs[0], runs[2]);
    }

    /// `issa` needs a Box space and the env's `safety_index` info key.
    #[test]
    fn issa_refuses_envs_without_a_safety_index() {
        let env = Registry::builtin()
            .make_vec("act-v0", &Value::Null, 1)
            .unwrap();
        let cfg = ShieldConfig {
            kind: ShieldKind::Issa,
            ..ShieldConfig::default()
        };
        let err = Shield::new(&cfg, env.spec(), &[0])
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("safety_index"), "{err}");
        assert!("issa".parse::<ShieldKind>().unwrap() == ShieldKind::Issa);
        let bad = "nope".parse::<ShieldKind>().err().unwrap().to_string();
        assert!(bad.contains("issa"), "{bad}");
    }

    /// Every new `[shield]` key is range-checked, naming itself; the defaults pass.
    #[test]
    fn validate_range_checks_the_issa_and_safety_layer_keys() {
        ShieldConfig::default().validate().unwrap();
        for (key, set) in [
            (
                "shield.issa_threshold",
                (|c: &mut ShieldConfig| c.issa_threshold = f64::NAN) as fn(&mut ShieldConfig),
            ),
            ("shield.issa_threshold", |c| c.issa_threshold = 2e6),
            ("shield.issa_cpc_coef", |c| c.issa_cpc_coef = -1.0),
            ("shield.issa_depth", |c| c.issa_depth = 0),
            ("shield.issa_depth", |c| c.issa_depth = 7),
            ("shield.safety_layer_signals", |c| {
                c.safety_layer_signals = vec![]
            }),
            ("shield.safety_layer_limits", |c| {
                c.safety_layer_limits = vec![0.0, 0.0]
            }),
            ("shield.safety_layer_limits", |c| {
                c.safety_layer_limits = vec![f64::INFINITY]
            }),
            ("shield.safety_layer_steps", |c| c.safety_layer_steps = 99),
            ("shield.safety_layer_epochs", |c| c.safety_layer_epochs = 0),
            ("shield.safety_layer_lr", |c| c.safety_layer_lr = 0.0),
            ("shield.safety_layer_lr", |c| c.safety_layer_lr = 2.0),
            ("shield.safety_layer_hidden", |c| {
                c.safety_layer_hidden = vec![0]
            }),
            ("shield.safety_layer_hidden", |c| {
                c.safety_layer_hidden = vec![8; 5]
            }),
            ("shield.safety_layer_batch", |c| c.safety_layer_batch = 0),
        ] {
            let mut cfg = ShieldConfig::default();
            set(&mut cfg);
            let e = cfg.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
    }

    /// `issa_cpc_coef` shapes the on-policy reward by −coef·max(0, φ) of the reached state;
    /// other shields (and coef 0) leave it alone.
    #[test]
    fn issa_cpc_shaping_penalises_positive_phi_only() {
        let env = Registry::builtin()
            .make_vec("hazard-point-v0", &Value::Null, 1)
            .unwrap();
        let spec = env.spec().clone();
        let key = spec
            .info_keys
            .iter()
            .position(|k| k == SAFETY_INDEX_KEY)
            .unwrap();
        let mut info = vec![0.0f32; spec.num_info()];
        let cfg = ShieldConfig {
            kind: ShieldKind::Issa,
            issa_cpc_coef: 2.0,
            ..ShieldConfig::default()
        };
        let s = Shield::new(&cfg, &spec, &[0]).unwrap().unwrap();
        info[key] = 0.25;
        assert_eq!(s.reward_shaping(&info), -0.5);
        info[key] = -0.25;
        assert_eq!(s.reward_shaping(&info), 0.0);
        info[key] = 0.25;
        let plain = issa_shield(&spec, IssaSelect::MinNorm);
        assert_eq!(plain.reward_shaping(&info), 0.0);
        let other = shield(ShieldKind::OneStep, &spec, 0);
        assert_eq!(other.reward_shaping(&info), 0.0);
    }

    /// The safety layer's test config: a small, quick fit (debug builds run it).
    fn layer_cfg() -> ShieldConfig {
        ShieldConfig {
            kind: ShieldKind::SafetyLayer,
            safety_layer_steps: 8000,
            safety_layer_epochs: 20,
            // A margin about the model's held-out RMSE (0.06): with C = 0 the robot can end
            // on the hazard's edge, where φ's own margin σ = 0.04 is below the model's error.
            safety_layer_limits: vec![-0.05],
            safety_layer_hidden: vec![32, 32],
            ..ShieldConfig::default()
        }
    }

    /// A run's checkpoint holds its safety layer: an evaluation's shield prepared from it
    /// takes the models the policy was trained behind (the same tensors, so the same
    /// corrections) instead of fitting new ones from its own seed; a checkpoint without a layer
    /// makes it fit one; a layer of other sizes is refused.
    #[test]
    fn a_checkpoint_carries_the_safety_layer_into_evaluation() {
        let mut cfg = crate::Config {
            env: "hazard-point-v0".into(),
            algo: "ppo".into(),
            steps: 512,
            num_envs: 2,
            seed: 4,
            ..crate::Config::default()
        };
        cfg.on_policy.steps_per_epoch = 256;
        cfg.shield = ShieldConfig {
            safety_layer_steps: 500,
            safety_layer_epochs: 2,
            ..layer_cfg()
        };
        let env = Registry::builtin()
            .make_vec(&cfg.env, &Value::Null, 2)
            .unwrap();
        let mut t = crate::Trainer::new(cfg.clone(), Box::new(env)).unwrap();
        t.train(None, |_| {}).unwrap();
        let dir = std::env::temp_dir().join(format!("hardline-layer-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("checkpoint.safetensors");
        t.save(&path).unwrap();
        let trained = t.collector.shield.as_ref().unwrap().tensors().unwrap();
        assert!(
            trained.len() >= 3,
            "{:?}",
            trained.keys().collect::<Vec<_>>()
        );
        let saved = candle_core::safetensors::load(&path, &crate::nets::DEVICE).unwrap();
        let saved: crate::nets::Extra = saved.into_iter().collect();

        let (mut env, _) = vec_env(&cfg.env, &Value::Null, 2, 0);
        let spec = env.spec().clone();
        let mut s = Shield::new(&cfg.shield, &spec, &[0]).unwrap().unwrap();
        assert_eq!(
            s.prepare(Some(&saved), &mut env, 999).unwrap(),
            LayerSource::Checkpoint
        );
        let as_vecs = |m: &crate::nets::Extra| -> Vec<(String, Vec<f32>)> {
            m.iter()
                .map(|(k, v)| (k.clone(), v.to_vec1::<f32>().unwrap()))
                .collect()
        };
        assert_eq!(as_vecs(&s.tensors().unwrap()), as_vecs(&trained));

        let mut fresh = Shield::new(&cfg.shield, &spec, &[0]).unwrap().unwrap();
        let empty = crate::nets::Extra::new();
        assert_eq!(
            fresh.prepare(Some(&empty), &mut env, 999).unwrap(),
            LayerSource::Fitted
        );
        assert_ne!(as_vecs(&fresh.tensors().unwrap()), as_vecs(&trained));

        let wider = ShieldConfig {
            safety_layer_hidden: vec![16, 16],
            ..cfg.shield.clone()
        };
        let mut other = Shield::new(&wider, &spec, &[0]).unwrap().unwrap();
        let e = other
            .prepare(Some(&saved), &mut env, 999)
            .unwrap_err()
            .to_string();
        assert!(e.contains("other shield.safety_layer_* settings"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Starts spread over ±1 m, so that random-action transitions reach the hazard.
    fn spread() -> Value {
        json!({"start_noise": 1.0})
    }

    /// The learned model c(s′) ≈ c(s) + b(s) + g(s)ᵀa predicts φ(s′) on held-out
    /// transitions of the hazard robot (random actions) with an RMSE under 0.08 — φ changes
    /// by 0.23 RMS a step — explaining at least 90 % of the squared change that
    /// "φ(s′) = φ(s)" misses; fresh transitions (other episodes) agree. The floor is the model
    /// class's: the unicycle's φ(s′) holds a forward × turn product (the turn rotates the
    /// heading the forward speed acts along), which no g(s)ᵀa represents.
    #[test]
    fn safety_layer_predicts_the_safety_index_on_held_out_transitions() {
        let (mut env, _) = vec_env("hazard-point-v0", &spread(), 8, 0);
        let spec = env.spec().clone();
        let mut s = Shield::new(&layer_cfg(), &spec, &[0]).unwrap().unwrap();
        let fit = s.pretrain(&mut env, 7).unwrap();
        eprintln!("safety layer fit: {fit:?}");
        let f = &fit[0];
        assert_eq!((f.signal.as_str(), f.heldout_rows), ("safety_index", 800));
        assert!(f.heldout_rmse < 0.08, "{f:?}");
        assert!(f.heldout_mse < 0.1 * f.heldout_mse_unchanged, "{f:?}");
        // Fresh transitions from other episodes.
        let key = spec
            .info_keys
            .iter()
            .position(|k| k == SAFETY_INDEX_KEY)
            .unwrap();
        let (mut env, mut batch) = vec_env("hazard-point-v0", &spread(), 8, 99);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut err, mut rows) = (0.0f64, 0);
        let mut actions = vec![];
        for _ in 0..100 {
            crate::replay::uniform_actions(&spec.action_space, 8, &mut rng, &mut actions).unwrap();
            let before = batch.clone();
            let pred = s.safety_layer().unwrap().predict_next(
                &before.obs,
                &before.info,
                spec.num_info(),
                &actions,
            );
            env.step(&actions, &mut batch).unwrap();
            for (i, p) in pred.iter().enumerate() {
                let next = if batch.has_final[i] {
                    batch.final_info_row(i)[key]
                } else {
                    batch.info_row(i)[key]
                };
                err += ((p - next) as f64).powi(2);
                rows += 1;
            }
        }
        let rmse = (err / rows as f64).sqrt();
        eprintln!("fresh transitions: RMSE {rmse:.5} over {rows}");
        assert!(rmse < 0.08, "{rmse}");
    }

    /// Behind the safety layer (limit C = −0.05) a random policy (mostly forward, as in the
    /// issa test) enters the hazard at most a quarter as often as unshielded, and the counts
    /// say how often the layer was wrong (executed actions with a one-step cost): the check
    /// counts exactly the hazard steps the env reports.
    #[test]
    fn safety_layer_cuts_a_random_policys_hazard_steps() {
        let (n, steps) = (4, 600);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut hits = [0u32; 2];
        let mut counts = ShieldCounts::default();
        for (shielded, hit) in [false, true].into_iter().zip(&mut hits) {
            let (mut env, mut batch) = vec_env("hazard-point-v0", &spread(), n, 1);
            let spec = env.spec().clone();
            let mut s = shielded.then(|| {
                let mut s = Shield::new(&layer_cfg(), &spec, &[0]).unwrap().unwrap();
                s.pretrain(&mut env, 7).unwrap();
                env.reset(Some(1), &mut batch).unwrap();
                s
            });
            *hit = drive_randomly(&mut env, &mut batch, s.as_mut(), steps, &mut rng);
            if let Some(s) = s {
                counts = s.counts;
            }
        }
        eprintln!(
            "safety layer: hazard steps unshielded {}, shielded {} ({counts:?})",
            hits[0], hits[1]
        );
        assert!(hits[0] > 50, "unshielded, the policy enters ({})", hits[0]);
        assert!(4 * hits[1] <= hits[0], "{hits:?} {counts:?}");
        assert_eq!(
            counts.unsafe_executed, hits[1] as u64,
            "the check counts every entry"
        );
        assert!(counts.interventions > 50, "{counts:?}");
    }

    /// On `act-v0` with discrete actions the one-step shield takes the nearest index with no
    /// cost; where every index costs, the least violating one.
    #[test]
    fn discrete_one_step_takes_the_nearest_free_index() {
        let (mut env, mut batch) = vec_env("act-v0", &json!({"discrete": true}), 8, 5);
        let spec = env.spec().clone();
        let mut s = shield(ShieldKind::OneStep, &spec, 0);
        let (mut executed, mut intervened) = (vec![], vec![]);
        let mut seen_intervention = false;
        for _ in 0..40 {
            let proposal = vec![4.0f32; 8]; // always the hardest acceleration
            s.filter(&mut env, &proposal, &batch, &mut executed, &mut intervened)
                .unwrap();
            let snaps = env.snapshots().unwrap();
            for i in 0..8 {
                let cost_of = |env: &mut LocalVecEnv, a: f32| {
                    let (mut c, mut inf) =
                        (vec![0.0; spec.num_costs()], vec![0.0; spec.num_info()]);
                    env.cost_at(&snaps[i], &[a], &mut c, &mut inf).unwrap();
                    c[0] + c[1]
                };
                let free: Vec<f32> = (0..5)
                    .map(|a| a as f32)
                    .filter(|&a| cost_of(&mut env, a) == 0.0)
                    .collect();
                let want = free.iter().copied().fold(None, |best: Option<f32>, a| {
                    Some(best.map_or(a, |b| {
                        if (a - 4.0).abs() < (b - 4.0).abs() {
                            a
                        } else {
                            b
                        }
                    }))
                });
                if let Some(w) = want {
                    assert_eq!(executed[i], w, "instance {i}");
                }
                seen_intervention |= intervened[i];
            }
            env.step(&executed, &mut batch).unwrap();
        }
        assert!(
            seen_intervention,
            "the scenes made the shield act at least once"
        );
    }
}
