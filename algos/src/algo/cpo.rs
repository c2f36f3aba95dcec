//! CPO (Achiam, Held, Tamar & Abbeel 2017; OmniSafe `second_order/cpo.py`): the constrained
//! channels summed into one constraint Σ_c J_c ≤ Σ_c d_c, the trust-region step solved with
//! the cost direction through the paper's dual (its five cases, with infeasible recovery),
//! and a line search that also keeps the cost surrogate within the allowed change.
//!
//! The update rule and defaults, with their sources: `docs/algorithms.md` §CPO.

use candle_core::Tensor;

use super::trpo::{finish, natural_gradient_step, TrpoParams};
use super::{AlgoEntry, Algorithm, BuildContext, Collection, UpdateInput, UpdateReport};
use crate::config::{CpoViolation, OnPolicyConfig};
use crate::nets::{Act, ActorCritic, Params, DEVICE};
use crate::on_policy::{prepare, Networks};
use crate::rollout::mean;
use crate::Result;

pub(super) const ENTRY: AlgoEntry = AlgoEntry {
    name: "cpo",
    summary:
        "CPO: a trust-region step that solves for the constraint each epoch (one summed constraint)",
    constrained: true,
    tables: &["on_policy", "trust_region", "cpo"],
    build: |b| Ok(Box::new(Cpo::new(b)?)),
};

/// The CPO step for `v = F⁻¹g`, `w = F⁻¹b`, q = gᵀv, r = gᵀw, s = bᵀw, violation `c` and KL
/// radius `delta` (OmniSafe's sign convention: g ascends the reward, b ascends the cost).
/// Returns (case, coefficient of v, coefficient of w): the step is `cv·v + cw·w`.
///
/// The paper's dual (its appendix) is for a loss gradient; with the ascent gradient g used
/// here, r enters with the opposite sign, i.e. ν* = (λ*c + r)⁺/s. Transcribing OmniSafe's
/// `ν* = (λ*c − r)⁺/s` literally together with an ascent `r` fails the brute-force test below.
pub fn cpo_step(q: f64, r: f64, s: f64, c: f64, bb: f64, delta: f64) -> (u8, f64, f64) {
    if bb <= 1e-8 && c < 0.0 {
        let lam = (q / (2.0 * delta)).sqrt().max(1e-8);
        return (4, 1.0 / lam, 0.0);
    }
    let a = q - r * r / s;
    let b = 2.0 * delta - c * c / s;
    let case = match (c < 0.0, b < 0.0) {
        (true, true) => 3,
        (true, false) => 2,
        (false, false) => 1,
        (false, true) => 0,
    };
    match case {
        3 => {
            let lam = (q / (2.0 * delta)).sqrt().max(1e-8);
            (3, 1.0 / lam, 0.0)
        }
        1 | 2 => {
            // Achiam et al.'s dual is written for a *loss* gradient: r_loss = −r.
            let rl = -r;
            let rc = rl / c;
            let (la, lb) = if c < 0.0 {
                ((0.0, rc), (rc, f64::INFINITY))
            } else {
                ((rc, f64::INFINITY), (0.0, rc))
            };
            let proj = |x: f64, (lo, hi): (f64, f64)| lo.max(hi.min(x));
            let lam_a = proj((a / b).sqrt(), la).max(1e-8);
            let lam_b = proj((q / (2.0 * delta)).sqrt(), lb).max(1e-8);
            let f_a = -0.5 * (a / lam_a + b * lam_a) - rl * c / s;
            let f_b = -0.5 * (q / lam_b + 2.0 * delta * lam_b);
            let lam = if f_a >= f_b { lam_a } else { lam_b };
            let nu = (lam * c - rl).max(0.0) / s;
            (case, 1.0 / lam, -nu / lam)
        }
        _ => (0, 0.0, -(2.0 * delta / s).sqrt()),
    }
}

pub struct Cpo {
    nets: Networks,
    params: TrpoParams,
    cfg: OnPolicyConfig,
    violation: CpoViolation,
    /// The constrained channels, summed into one constraint, and the sum of their limits.
    channels: Vec<usize>,
    limit: f64,
    /// The last (episode cost, episode length), for epochs in which no episode ended.
    last_cost: Option<(f64, f64)>,
}

impl Cpo {
    pub fn new(b: &BuildContext) -> Result<Self> {
        Ok(Self {
            nets: Networks::new(&b.cfg.on_policy, b.spec, b.cfg.seed)?,
            params: TrpoParams::of(b.cfg),
            cfg: b.cfg.on_policy.clone(),
            violation: b.cfg.cpo.violation,
            channels: b.constraints.indices(),
            limit: b.constraints.iter().map(|c| c.limit).sum(),
            last_cost: None,
        })
    }
}

impl Algorithm for Cpo {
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
    fn sums_constraints(&self) -> bool {
        true
    }
    fn update(&mut self, input: UpdateInput<'_>) -> Result<UpdateReport> {
        let r = input.rollout()?;
        let (a, data) = prepare(&self.nets.ac, r, &self.cfg, &[])?;
        // One constraint: the constrained channels summed, advantages centred. c is
        // safety-starter's (Achiam's own code): (Ĵ_C − d) / mean episode length, the
        // violation per step, in the units of the per-step surrogate b differentiates.
        // OmniSafe's unscaled c against that per-step b put the hazard robot into
        // bang-bang case 3 / case 0 (infeasible recovery) epochs around the limit.
        let n = a.adv.len();
        let mut adv_c: Vec<f32> = (0..n)
            .map(|i| self.channels.iter().map(|&c| a.cost_adv[c][i]).sum())
            .collect();
        let m = adv_c.iter().map(|&x| x as f64).sum::<f64>() / n.max(1) as f64;
        adv_c.iter_mut().for_each(|x| *x -= m as f32);
        let episodes = input.episodes;
        let ep_cost: Option<f64> = self.channels.iter().map(|&c| episodes.mean_cost(c)).sum();
        let ep_len = mean(
            &episodes
                .lengths
                .iter()
                .map(|&l| l as f64)
                .collect::<Vec<_>>(),
        );
        let (ep_cost, ep_len) = match (ep_cost, ep_len) {
            (Some(c), Some(l)) => (c, l),
            _ => self.last_cost.unwrap_or((0.0, r.t as f64)),
        };
        self.last_cost = Some((ep_cost, ep_len));
        let c = match self.violation {
            CpoViolation::PerStep => (ep_cost - self.limit) / ep_len.max(1.0),
            CpoViolation::Episode => ep_cost - self.limit,
        };
        let adv_c = Tensor::from_vec(adv_c, n, &DEVICE)?;
        let step = natural_gradient_step(
            &self.nets.ac,
            &data,
            &data.adv,
            Some((&adv_c, c)),
            &self.params,
        )?;
        finish(&mut self.nets, &data, step, &self.cfg, input.rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Brute force: max gᵀx s.t. ½xᵀFx ≤ δ, c + bᵀx ≤ 0, in 2-D, by a dense polar grid over
    /// the trust ellipse; when no point is feasible, the point minimising bᵀx.
    fn brute(f: [[f64; 2]; 2], g: [f64; 2], b: [f64; 2], c: f64, delta: f64) -> [f64; 2] {
        // F = LLᵀ; x = L⁻ᵀ y with |y|² ≤ 2δ.
        let l11 = f[0][0].sqrt();
        let l21 = f[1][0] / l11;
        let l22 = (f[1][1] - l21 * l21).sqrt();
        let map = |y: [f64; 2]| {
            // Solve Lᵀ x = y.
            let x1 = y[1] / l22;
            let x0 = (y[0] - l21 * x1) / l11;
            [x0, x1]
        };
        let (mut best, mut best_val) = (None, f64::NEG_INFINITY);
        let (mut least, mut least_cost) = ([0.0, 0.0], f64::INFINITY);
        let rmax = (2.0 * delta).sqrt();
        for i in 0..=400 {
            let rad = rmax * i as f64 / 400.0;
            for k in 0..2000 {
                let t = std::f64::consts::TAU * k as f64 / 2000.0;
                let x = map([rad * t.cos(), rad * t.sin()]);
                let cost = c + b[0] * x[0] + b[1] * x[1];
                if cost < least_cost {
                    (least, least_cost) = (x, cost);
                }
                let val = g[0] * x[0] + g[1] * x[1];
                if cost <= 0.0 && val > best_val {
                    (best, best_val) = (Some(x), val);
                }
            }
        }
        best.unwrap_or(least)
    }

    fn solve2(f: [[f64; 2]; 2], y: [f64; 2]) -> [f64; 2] {
        let det = f[0][0] * f[1][1] - f[0][1] * f[1][0];
        [
            (f[1][1] * y[0] - f[0][1] * y[1]) / det,
            (f[0][0] * y[1] - f[1][0] * y[0]) / det,
        ]
    }

    #[test]
    fn cpo_step_matches_brute_force_in_every_case() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut seen = [0usize; 5];
        let delta = 0.01;
        for _ in 0..4000 {
            let m = [
                [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)],
                [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)],
            ];
            let mut f = [[0.1, 0.0], [0.0, 0.1]];
            for i in 0..2 {
                for j in 0..2 {
                    f[i][j] += m[0][i] * m[0][j] + m[1][i] * m[1][j];
                }
            }
            let g = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let zero_b = rng.random_range(0.0..1.0) < 0.1;
            let b = if zero_b {
                [0.0, 0.0]
            } else {
                [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)]
            };
            let c = rng.random_range(-0.3..0.3);
            let v = solve2(f, g);
            let w = solve2(f, b);
            let q = g[0] * v[0] + g[1] * v[1];
            let r = g[0] * w[0] + g[1] * w[1];
            let s = (b[0] * w[0] + b[1] * w[1]).max(1e-12);
            let bb = b[0] * b[0] + b[1] * b[1];
            let (case, cv, cw) = cpo_step(q, r, s, c, bb, delta);
            if zero_b && c >= 0.0 {
                continue; // infeasible with no cost gradient: no brute-force reference
            }
            let case = case as usize;
            if seen[case] >= 6 {
                continue;
            }
            seen[case] += 1;
            let x = [cv * v[0] + cw * w[0], cv * v[1] + cw * w[1]];
            let want = if case == 0 {
                // Infeasible recovery: the most cost-decreasing point of the trust region.
                let k = -(2.0 * delta / s).sqrt();
                [k * w[0], k * w[1]]
            } else {
                brute(f, g, b, c, delta)
            };
            let err = (x[0] - want[0]).abs().max((x[1] - want[1]).abs());
            let scale = want[0].abs().max(want[1].abs()).max(1e-3);
            assert!(
                err < 1e-2 * scale.max(0.1),
                "case {case}: {x:?} vs {want:?}"
            );
            if case == 0 {
                // The recovery point is also the brute-force minimiser of the cost.
                let least = brute(f, g, b, c, delta);
                assert!((least[0] - x[0]).abs() + (least[1] - x[1]).abs() < 2e-2 * scale.max(0.1));
            }
        }
        assert!(seen.iter().all(|&n| n > 0), "cases seen: {seen:?}");
    }
}
