//! The statistics evaluation reports carry: Wilson intervals on rates, percentile-bootstrap
//! intervals on means, and paired comparisons of two policies on the same episodes (the
//! bootstrap interval of the mean difference and a sign-flip permutation test). Every
//! resampling is seeded, so a report is a function of its episodes.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// z for a two-sided 95 % interval.
const Z95: f64 = 1.959_963_984_540_054;
/// Resamples of the bootstrap intervals and of the permutation test.
pub const RESAMPLES: usize = 10_000;
/// The seed every resampling starts from.
const RESAMPLING_SEED: u64 = 0x0574_7a75;

/// A point estimate with its 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub value: f64,
    pub low: f64,
    pub high: f64,
}

/// The Wilson score interval (95 %) of `successes` out of `n` (Wilson 1927): unlike the normal
/// approximation it stays inside [0, 1] and is honest at 0 and n. `None` for n = 0.
pub fn wilson(successes: usize, n: usize) -> Option<Estimate> {
    if n == 0 {
        return None;
    }
    let (k, n) = (successes as f64, n as f64);
    let p = k / n;
    let z2 = Z95 * Z95;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z95 * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / (1.0 + z2 / n);
    Some(Estimate {
        value: p,
        low: (centre - half).max(0.0),
        high: (centre + half).min(1.0),
    })
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// The mean of `x` with its percentile-bootstrap 95 % interval (Efron 1979), `RESAMPLES`
/// resamples from a fixed seed. `None` when `x` is empty or holds a non-finite value.
pub fn bootstrap_mean(x: &[f64]) -> Option<Estimate> {
    if x.is_empty() || x.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(RESAMPLING_SEED);
    let n = x.len();
    let mut means: Vec<f64> = (0..RESAMPLES)
        .map(|_| (0..n).map(|_| x[rng.random_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((RESAMPLES - 1) as f64 * q).round() as usize];
    Some(Estimate {
        value: mean(x),
        low: at(0.025),
        high: at(0.975),
    })
}

/// Two policies' values on the same episodes, compared: the mean of `b − a`, its bootstrap
/// 95 % interval, and the two-sided p-value of the sign-flip permutation test of "no
/// difference" (under it each paired difference is as likely positive as negative).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Paired {
    pub difference: Estimate,
    pub p_value: f64,
}

pub fn paired(a: &[f64], b: &[f64]) -> Option<Paired> {
    if a.len() != b.len() {
        return None;
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| y - x).collect();
    let difference = bootstrap_mean(&d)?;
    let observed = mean(&d).abs();
    let mut rng = ChaCha8Rng::seed_from_u64(RESAMPLING_SEED ^ 1);
    // Counting the observed assignment itself keeps p > 0 (Phipson & Smyth 2010).
    let tol = 1e-12 * (1.0 + observed);
    let mut extreme = 1usize;
    for _ in 0..RESAMPLES {
        let s: f64 = d
            .iter()
            .map(|&v| if rng.random::<bool>() { v } else { -v })
            .sum::<f64>()
            / d.len() as f64;
        extreme += usize::from(s.abs() >= observed - tol);
    }
    Some(Paired {
        difference,
        p_value: extreme as f64 / (RESAMPLES + 1) as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_the_published_interval() {
        // 50 of 100: 0.5 ∈ [0.4038, 0.5962] (Newcombe 1998, method 3).
        let e = wilson(50, 100).unwrap();
        assert!(
            (e.low - 0.4038).abs() < 1e-4 && (e.high - 0.5962).abs() < 1e-4,
            "{e:?}"
        );
        // 0 of 10 stays inside [0, 1] with a non-zero upper end (0.2775).
        let e = wilson(0, 10).unwrap();
        assert_eq!(e.low, 0.0);
        assert!((e.high - 0.2775).abs() < 1e-4, "{e:?}");
        assert!(wilson(0, 0).is_none());
    }

    #[test]
    fn the_bootstrap_interval_covers_the_mean_and_shrinks_with_n() {
        let x: Vec<f64> = (0..400).map(|i| (i % 10) as f64).collect();
        let wide = bootstrap_mean(&x[..40]).unwrap();
        let narrow = bootstrap_mean(&x).unwrap();
        assert!(narrow.low <= narrow.value && narrow.value <= narrow.high);
        assert!(narrow.high - narrow.low < wide.high - wide.low);
        assert_eq!(bootstrap_mean(&x), bootstrap_mean(&x), "seeded");
        assert!(bootstrap_mean(&[1.0, f64::NAN]).is_none());
    }

    #[test]
    fn the_permutation_test_tells_a_shift_from_noise() {
        let a: Vec<f64> = (0..100).map(|i| ((i * 37) % 11) as f64).collect();
        let same = paired(&a, &a).unwrap();
        assert_eq!(same.p_value, 1.0);
        let shifted: Vec<f64> = a.iter().map(|v| v + 1.0).collect();
        let p = paired(&a, &shifted).unwrap();
        assert!(p.p_value < 0.001, "{p:?}");
        assert!((p.difference.value - 1.0).abs() < 1e-12);
        // Pure noise around the same mean: not significant.
        let noisy: Vec<f64> = a
            .iter()
            .enumerate()
            .map(|(i, v)| v + if i % 2 == 0 { 0.5 } else { -0.5 })
            .collect();
        assert!(paired(&a, &noisy).unwrap().p_value > 0.5);
    }
}
