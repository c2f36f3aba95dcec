//! Generalised advantage estimation with truncation handled by bootstrapping.

/// GAE(λ) over one instance's trajectory slice, `t = 0..T`.
///
/// * `values[t]` = V(s_t).
/// * `next_values[t]` = the value the transition bootstraps from: 0 when it **terminated**,
///   V(final observation) when it was **truncated** (the autoreset step's `final_obs`), else
///   V(s_{t+1}) (for the last step of a rollout, the value of the observation it ends on).
/// * `ended[t]` = the episode ended at t (terminated or truncated): advantages do not flow
///   across it.
///
/// Returns (advantages, returns = advantages + values).
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    next_values: &[f32],
    ended: &[bool],
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    let mut adv = vec![0.0f32; n];
    let mut next_adv = 0.0f32;
    for t in (0..n).rev() {
        if ended[t] {
            next_adv = 0.0;
        }
        let delta = rewards[t] + gamma * next_values[t] - values[t];
        next_adv = delta + gamma * lambda * next_adv;
        adv[t] = next_adv;
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// Standardises in place to zero mean and unit standard deviation.
pub fn standardize(x: &mut [f32]) {
    let n = x.len().max(1) as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let std = var.sqrt() + 1e-8;
    for v in x {
        *v = ((*v as f64 - mean) / std) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_example_with_truncation_and_termination() {
        // Steps 0-1: an episode truncated at t=1 (bootstrap from V(final)=10);
        // steps 2-3: a new episode that terminates at t=3; step 4: a running episode cut by the
        // end of the rollout (bootstrap from V(s_5)=4).
        let r = [1.0, 2.0, 0.5, -1.0, 3.0];
        let v = [0.5, 1.0, 2.0, 1.5, 2.5];
        let next_v = [1.0, 10.0, 1.5, 0.0, 4.0];
        let ended = [false, true, false, true, false];
        let (g, l) = (0.9, 0.5);
        let (adv, ret) = gae(&r, &v, &next_v, &ended, g, l);
        // δ = r + γ·next_v − v
        let d: Vec<f32> = (0..5).map(|t| r[t] + g * next_v[t] - v[t]).collect();
        assert!((d[1] - 10.0).abs() < 1e-6); // 2 + 9 - 1
        assert!((d[3] + 2.5).abs() < 1e-6); // -1 + 0 - 1.5
        let want = [
            d[0] + g * l * d[1], // 1.4 + 0.45·10 = 5.9
            d[1],
            d[2] + g * l * d[3], // -0.15 + 0.45·(-2.5) = -1.275
            d[3],
            d[4], // 3 + 3.6 - 2.5 = 4.1
        ];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-5, "{adv:?} vs {want:?}");
        }
        assert!((adv[0] - 5.9).abs() < 1e-5);
        assert!((adv[2] + 1.275).abs() < 1e-5);
        assert!((adv[4] - 4.1).abs() < 1e-5);
        assert!((ret[0] - 6.4).abs() < 1e-5);
    }

    #[test]
    fn lambda_one_gives_discounted_returns_minus_values() {
        let r = [1.0, 1.0, 1.0];
        let v = [0.0; 3];
        let (adv, _) = gae(&r, &v, &[0.0, 0.0, 0.0], &[false, false, true], 0.5, 1.0);
        assert_eq!(adv, [1.75, 1.5, 1.0]);
    }

    #[test]
    fn standardize_gives_zero_mean_unit_std() {
        let mut x = [1.0, 2.0, 3.0, 4.0];
        standardize(&mut x);
        let m: f32 = x.iter().sum::<f32>() / 4.0;
        let s: f32 = (x.iter().map(|v| v * v).sum::<f32>() / 4.0).sqrt();
        assert!(m.abs() < 1e-6 && (s - 1.0).abs() < 1e-5);
    }
}
