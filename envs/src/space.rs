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
