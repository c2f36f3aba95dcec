use serde::Serialize;

use crate::EnvError;

/// A box of `f32` values with per-element bounds (bounds may be infinite).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BoxSpace {
    pub shape: Vec<usize>,
    pub low: Vec<f32>,
    pub high: Vec<f32>,
}

impl BoxSpace {
    /// A flat box of `dim` elements, all with the same bounds.
    pub fn uniform(dim: usize, low: f32, high: f32) -> Self {
        Self {
            shape: vec![dim],
            low: vec![low; dim],
            high: vec![high; dim],
        }
    }

    /// Number of scalars in a flattened element.
    pub fn flat_dim(&self) -> usize {
        self.shape.iter().product()
    }
}

/// An observation or action space, in Gymnasium's terms.
///
/// Every element of every space travels as a flat `f32` slice: a Box as its elements in row-major
/// order, a Discrete as one value holding the index, a Dict as its parts concatenated in the
/// order listed.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Space {
    Box(BoxSpace),
    Discrete { n: u32 },
    Dict { parts: Vec<(String, BoxSpace)> },
}

impl Space {
    /// Number of `f32`s in one flattened element.
    pub fn flat_dim(&self) -> usize {
        match self {
            Space::Box(b) => b.flat_dim(),
            Space::Discrete { .. } => 1,
            Space::Dict { parts } => parts.iter().map(|(_, b)| b.flat_dim()).sum(),
        }
    }

    /// Checks an action against this space: its length, that it is finite, and for Discrete that
    /// it is an integer index in range. Box bounds are not checked: envs clip to them.
    pub fn check_action(&self, action: &[f32]) -> Result<(), EnvError> {
        let want = self.flat_dim();
        if action.len() != want {
            return Err(EnvError::InvalidAction(format!(
                "expected {want} value(s), got {}",
                action.len()
            )));
        }
        if let Some(i) = action.iter().position(|v| !v.is_finite()) {
            return Err(EnvError::InvalidAction(format!(
                "element {i} is {}, actions must be finite",
                action[i]
            )));
        }
        if let Space::Discrete { n } = self {
            let v = action[0];
            if v.fract() != 0.0 || v < 0.0 || v >= *n as f32 {
                return Err(EnvError::InvalidAction(format!(
                    "discrete action must be an integer in 0..{n}, got {v}"
                )));
            }
        }
        Ok(())
    }
}

impl Space {
    /// `rows` valid actions for step `t`, varied over time, rows and elements and the same on
    /// every call: Discrete indices cycle through 0..n, finite Box bounds are covered in 17 steps,
    /// unbounded elements stay in [−1, 1]. For benchmarks and tests that need actions without a
    /// policy.
    pub fn cycled_actions(&self, t: usize, rows: usize) -> Vec<f32> {
        let dim = self.flat_dim();
        (0..rows * dim)
            .map(|k| {
                let (i, j) = (k / dim, k % dim);
                let u = ((t * 7 + i * 13 + j * 5) % 17) as f32 / 16.0;
                match self {
                    Space::Discrete { n } => ((t * 7 + i * 13) % *n as usize) as f32,
                    Space::Box(b) if b.low[j].is_finite() && b.high[j].is_finite() => {
                        b.low[j] + (b.high[j] - b.low[j]) * u
                    }
                    _ => 2.0 * u - 1.0,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_action_refuses_wrong_length_nan_and_bad_index() {
        let b = Space::Box(BoxSpace::uniform(2, -1.0, 1.0));
        assert!(
            b.check_action(&[0.0, 5.0]).is_ok(),
            "box bounds are clipped, not refused"
        );
        assert!(matches!(
            b.check_action(&[0.0]),
            Err(EnvError::InvalidAction(_))
        ));
        assert!(matches!(
            b.check_action(&[0.0, f32::NAN]),
            Err(EnvError::InvalidAction(_))
        ));
        let d = Space::Discrete { n: 5 };
        assert!(d.check_action(&[4.0]).is_ok());
        for bad in [5.0, -1.0, 1.5, f32::INFINITY] {
            assert!(d.check_action(&[bad]).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn cycled_actions_are_valid_and_varied() {
        let d = Space::Discrete { n: 5 };
        let a: Vec<f32> = (0..10).flat_map(|t| d.cycled_actions(t, 3)).collect();
        assert!(a.chunks(1).all(|x| d.check_action(x).is_ok()));
        assert!((0..5).all(|k| a.contains(&(k as f32))));
        let b = Space::Box(BoxSpace::uniform(2, -2.0, 2.0));
        let rows = b.cycled_actions(3, 4);
        assert!(rows.iter().all(|v| (-2.0..=2.0).contains(v)));
        assert_ne!(rows[0], rows[2], "rows differ");
    }

    #[test]
    fn dict_flat_dim_is_the_sum_of_its_parts() {
        let s = Space::Dict {
            parts: vec![
                ("observation".into(), BoxSpace::uniform(6, -1.0, 1.0)),
                ("desired_goal".into(), BoxSpace::uniform(6, -1.0, 1.0)),
            ],
        };
        assert_eq!(s.flat_dim(), 12);
    }
}
