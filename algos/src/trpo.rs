//! TRPO (OmniSafe `base/trpo.py`), used by `trpo` and `trpo-lag`, and CPO (Achiam et al.
//! 2017; OmniSafe `second_order/cpo.py`).

use candle_core::Tensor;

use crate::flat::{
    actor_params, conjugate_gradient, dot, fisher_vector_product, flat_grad, get_flat, mean_kl,
    set_flat, surrogate,
};
use crate::nets::{ActorCritic, DEVICE};
use crate::ppo::UpdateData;
use crate::Result;

pub struct TrpoParams {
    /// δ, the KL radius (OmniSafe 0.01).
    pub target_kl: f64,
    pub cg_iters: usize,
    pub cg_damping: f64,
    /// Backtracking: `steps` tries of 0.8^j (TRPO 15, CPO 20).
    pub line_search_steps: usize,
    pub line_search_decay: f64,
}

#[derive(Debug, Clone, Default)]
pub struct TrpoStats {
    pub kl: f64,
    /// The accepted backtracking exponent j, or `None` when every try was rejected.
    pub accepted: Option<usize>,
    /// CPO's optimisation case (0–4), `None` for TRPO.
    pub case: Option<u8>,
    pub entropy: f64,
}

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

/// One TRPO step on `adv` (already combined and standardised for TRPO-Lag), or — with `cost`
/// = (centred cost advantages, c = Ĵ_C − d) — one CPO step.
pub fn step(
    ac: &ActorCritic,
    d: &UpdateData,
    adv: &Tensor,
    cost: Option<(&Tensor, f64)>,
    p: &TrpoParams,
) -> Result<TrpoStats> {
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
    Ok(TrpoStats {
        kl,
        accepted,
        case,
        entropy,
    })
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
