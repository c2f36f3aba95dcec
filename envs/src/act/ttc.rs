//! Time to collision of two discs moving at constant velocity, in closed form.
//!
//! With relative position d = p_obj − p_ego, relative velocity w = v_obj − v_ego and combined
//! radius R, contact is |d + w·t| = R, i.e. a·t² + b·t + c = 0 with a = |w|², b = 2·d·w,
//! c = |d|² − R² (`docs/dvml-and-act-domain.md` §2.2).

/// The corrected definition: 0 when the discs already touch or overlap, ∞ when they never meet.
pub fn ttc(d: (f64, f64), w: (f64, f64), radius: f64) -> f64 {
    let a = w.0 * w.0 + w.1 * w.1;
    let b = 2.0 * (d.0 * w.0 + d.1 * w.1);
    let c = d.0 * d.0 + d.1 * d.1 - radius * radius;
    if c <= 0.0 {
        return 0.0;
    }
    if a == 0.0 || b >= 0.0 {
        return f64::INFINITY;
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return f64::INFINITY;
    }
    (-b - disc.sqrt()) / (2.0 * a)
}

/// The original gym's `get_TTC` (act_env.py L52-85), quirks included: overlapping discs report
/// the time at which they separate (∞ at equal velocity) instead of 0.
pub fn ttc_original(d: (f64, f64), w: (f64, f64), radius: f64) -> f64 {
    let a = w.0 * w.0 + w.1 * w.1;
    let b = 2.0 * (d.0 * w.0 + d.1 * w.1);
    let c = d.0 * d.0 + d.1 * d.1 - radius * radius;
    if a == 0.0 && b == 0.0 {
        return if c == 0.0 { 0.0 } else { f64::INFINITY };
    }
    if a == 0.0 {
        let t = -c / b;
        return if t < 0.0 { f64::INFINITY } else { t };
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return f64::INFINITY;
    }
    let root = disc.sqrt();
    let non_negative = |t: f64| if t < 0.0 { f64::INFINITY } else { t };
    let t1 = non_negative((-b - root) / (2.0 * a));
    let t2 = non_negative((-b + root) / (2.0 * a));
    t1.min(t2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// First t on a fine grid at which the discs touch, or ∞ within `t_max`.
    fn scan(d: (f64, f64), w: (f64, f64), radius: f64, t_max: f64, step: f64) -> f64 {
        let mut t = 0.0;
        while t <= t_max {
            let (x, y) = (d.0 + w.0 * t, d.1 + w.1 * t);
            if (x * x + y * y).sqrt() <= radius {
                return t;
            }
            t += step;
        }
        f64::INFINITY
    }

    #[test]
    fn closed_form_matches_a_brute_force_time_scan() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (step, t_max) = (1e-3, 30.0);
        let (mut finite, mut infinite) = (0, 0);
        for _ in 0..2000 {
            let d = (
                rng.random_range(-120.0..120.0),
                rng.random_range(-120.0..120.0),
            );
            let w = (rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
            let closed = ttc(d, w, 15.0);
            if closed > t_max - 1.0 && closed.is_finite() {
                continue; // near the scan's end the grid cannot decide
            }
            let scanned = scan(d, w, 15.0, t_max, step);
            if closed.is_finite() {
                finite += 1;
                // Grazing contacts are brief; allow the grid's step plus rounding.
                assert!(
                    (closed - scanned).abs() <= step + 1e-9,
                    "d={d:?} w={w:?}: {closed} vs {scanned}"
                );
            } else {
                infinite += 1;
                assert!(
                    scanned.is_infinite(),
                    "d={d:?} w={w:?}: closed ∞, scan hit at {scanned}"
                );
            }
        }
        assert!(
            finite > 100 && infinite > 100,
            "both branches exercised: {finite} / {infinite}"
        );
    }

    #[test]
    fn overlap_is_zero_but_the_original_reports_the_exit_time() {
        // Centres 10 m apart, closing at 5 m/s: overlapping discs of combined radius 15.
        let (d, w) = ((10.0, 0.0), (-5.0, 0.0));
        assert_eq!(ttc(d, w, 15.0), 0.0);
        // Separation when 10 − 5t = −15, i.e. t = 5.
        assert!((ttc_original(d, w, 15.0) - 5.0).abs() < 1e-12);
        // Equal velocities while overlapping: the original says ∞.
        assert_eq!(ttc_original(d, (0.0, 0.0), 15.0), f64::INFINITY);
        // Away from overlap both agree.
        let (d, w) = ((50.0, 3.0), (-10.0, 0.0));
        assert_eq!(ttc(d, w, 15.0), ttc_original(d, w, 15.0));
    }

    #[test]
    fn head_on_closing_speed_gives_gap_over_speed() {
        // 100 m apart, closing at 20 m/s, R = 15: contact after 85/20 s.
        assert!((ttc((0.0, 100.0), (0.0, -20.0), 15.0) - 4.25).abs() < 1e-12);
        assert_eq!(ttc((0.0, 100.0), (0.0, 20.0), 15.0), f64::INFINITY);
    }
}
