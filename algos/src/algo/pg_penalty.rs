//! PG-penalty: the ACT report's Algorithm 1 (seed 000; `docs/algorithms.md` §PG-penalty).
//!
//! ĝ = ∇θ mean(Â·log π_θ) with a fitted baseline (the reward critic; Â from GAE), then a
//! backtracking search θ_{k+1} = θ_k + α^j·s·ĝ for j = 1, 2, … choosing the smallest j that
//! improves the policy loss **and** does not raise the safety penalty (and, as in TRPO's line
//! search, keeps KL(old‖new) ≤ δ). The penalty of a
//! candidate is computed by the environment: actions are sampled from the candidate at the
//! batch's states and scored with `Env::cost` at those states' snapshots (the same random
//! numbers for every candidate, so candidates differ only by their parameters).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use hardline_envs::QueryVecEnv;

use super::trpo::finish;
use super::{AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport};
use crate::config::{OnPolicyConfig, PgPenaltyConfig};
use crate::flat::{actor_params, flat_grad, get_flat, mean_kl, set_flat, surrogate};
use crate::nets::{matrix, Act, ActorCritic, Params};
use crate::on_policy::{prepare, Networks, UpdateData};
use crate::rollout::Rollout;
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "pg-penalty",
    summary: "the ACT report's Algorithm 1: a policy-gradient line search vetoed by the env's own cost at the batch's states",
    constrained: true,
    tables: &["on_policy", "pg_penalty"],
    build: |b| Ok(Box::new(PgPenalty::new(b)?)),
};

pub struct PgParams {
    /// Scale s of the full step s·ĝ.
    pub step: f64,
    /// α.
    pub decay: f64,
    /// Tries j = 1…iters.
    pub iters: usize,
    /// The constrained cost channels, summed, make the penalty.
    pub channels: Vec<usize>,
    /// KL radius every accepted step must respect (the TRPO line search's test; the report's
    /// Algorithm 1 has none, `f64::INFINITY` reproduces it).
    pub max_kl: f64,
    /// Seeds the common random numbers of the penalty's action samples.
    pub seed: u64,
}

#[derive(Debug, Clone, Default)]
pub struct PgStats {
    /// The accepted j, `None` when no try improved both.
    pub accepted: Option<usize>,
    /// Mean per-step penalty of the policy after the step.
    pub penalty: f64,
    pub kl: f64,
    pub entropy: f64,
}

/// Mean per-state cost (constrained channels summed) of actions sampled from the current
/// policy at the rollout's states, scored by the env at their snapshots.
pub fn penalty(
    ac: &ActorCritic,
    env: &mut dyn QueryVecEnv,
    r: &Rollout,
    channels: &[usize],
    seed: u64,
) -> Result<f64> {
    anyhow::ensure!(
        r.snapshots.len() == r.n * r.t,
        "the rollout holds no snapshots"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut actions = vec![];
    ac.actor
        .sample(&matrix(&r.obs, r.obs_dim)?, false, &mut rng, &mut actions)?;
    let spec = env.spec().clone();
    let mut total = 0.0f64;
    let low_high = match &spec.action_space {
        hardline_envs::Space::Box(b) => Some((b.low.clone(), b.high.clone())),
        _ => None,
    };
    if let Some((lo, hi)) = &low_high {
        for a in actions.chunks_exact_mut(r.act_dim) {
            for (x, (l, h)) in a.iter_mut().zip(lo.iter().zip(hi)) {
                *x = x.clamp(*l, *h);
            }
        }
    }
    let nc = spec.num_costs();
    let mut all = vec![0.0f32; r.snapshots.len() * nc];
    let mut infos = vec![0.0f32; r.snapshots.len() * spec.num_info()];
    env.cost_at_many(
        &r.snapshots,
        &actions[..r.snapshots.len() * r.act_dim],
        &mut all,
        &mut infos,
    )?;
    for row in all.chunks_exact(nc) {
        total += channels.iter().map(|&c| row[c] as f64).sum::<f64>();
    }
    Ok(total / r.snapshots.len().max(1) as f64)
}

/// One PG-penalty step: ĝ on the rollout's advantage, then the line search.
pub fn step(
    ac: &ActorCritic,
    env: &mut dyn QueryVecEnv,
    r: &Rollout,
    d: &UpdateData,
    p: &PgParams,
) -> Result<PgStats> {
    let params = actor_params(ac);
    let theta = get_flat(&params)?;
    let surr = surrogate(ac, d, &d.adv)?;
    let before = surr.to_scalar::<f32>()? as f64;
    let g = flat_grad(&surr, &params)?;
    let pen_before = penalty(ac, env, r, &p.channels, p.seed)?;
    let mut stats = PgStats {
        penalty: pen_before,
        ..Default::default()
    };
    let mut frac = p.step;
    for j in 1..=p.iters {
        frac *= p.decay;
        let cand: Vec<f32> = theta
            .iter()
            .zip(&g)
            .map(|(t, x)| t + (frac * *x as f64) as f32)
            .collect();
        set_flat(&params, &cand)?;
        let improve = surrogate(ac, d, &d.adv)?.to_scalar::<f32>()? as f64 - before;
        // NaN counts as no improvement.
        if improve.is_nan() || improve < 0.0 {
            continue;
        }
        if mean_kl(ac, d)?.to_scalar::<f32>()? as f64 > p.max_kl {
            continue;
        }
        let pen = penalty(ac, env, r, &p.channels, p.seed)?;
        if pen <= pen_before {
            stats.accepted = Some(j);
            stats.penalty = pen;
            break;
        }
    }
    if stats.accepted.is_none() {
        set_flat(&params, &theta)?;
    }
    stats.kl = mean_kl(ac, d)?.to_scalar::<f32>()? as f64;
    stats.entropy = ac
        .actor
        .dist(&d.obs)?
        .entropy()?
        .mean_all()?
        .to_scalar::<f32>()? as f64;
    Ok(stats)
}

/// PG-penalty with its networks; the constrained channels' limits are not used (any cost the
/// env computes counts against a candidate step), only which channels they are.
pub struct PgPenalty {
    nets: Networks,
    cfg: OnPolicyConfig,
    pg: PgPenaltyConfig,
    channels: Vec<usize>,
    seed: u64,
}

impl PgPenalty {
    pub fn new(b: &BuildContext) -> Result<Self> {
        Ok(Self {
            nets: Networks::new(&b.cfg.on_policy, b.spec, b.cfg.seed)?,
            cfg: b.cfg.on_policy.clone(),
            pg: b.cfg.pg_penalty.clone(),
            channels: b.constraints.indices(),
            seed: b.cfg.seed,
        })
    }
}

impl Algorithm for PgPenalty {
    fn name(&self) -> &'static str {
        ENTRY.name
    }
    fn collection(&self) -> Collection {
        Collection::Epoch { snapshots: true }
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
        let r = input.rollout()?;
        let betas: Vec<(usize, f64)> = self
            .channels
            .iter()
            .map(|&c| (c, self.pg.penalty_coef))
            .collect();
        let (_, data) = prepare(&self.nets.ac, r, &self.cfg, &betas)?;
        let pg = step(
            &self.nets.ac,
            input.env,
            r,
            &data,
            &PgParams {
                step: self.pg.step,
                decay: self.pg.line_search_decay,
                iters: self.pg.line_search_steps,
                channels: self.channels.clone(),
                max_kl: self.pg.max_kl,
                seed: self.seed.wrapping_add(input.epoch as u64),
            },
        )?;
        let stats = super::trpo::NaturalGradientStats {
            kl: pg.kl,
            accepted: pg.accepted,
            case: None,
            entropy: pg.entropy,
        };
        let mut report = finish(&mut self.nets, &data, stats, &self.cfg, input.rng)?;
        report.actor_loss = pg.penalty;
        Ok(report)
    }
}
