//! The braking baseline (the ACT report's heuristic, `act_demo`'s `brake`, `agent eval
//! --policy brake`): of five actions from the highest to the lowest (+2, +1, 0, −1, −2 m/s² on
//! `act-v0`) take the first whose `Env::cost` is zero on every channel, else the one with the
//! largest `min_ttc` (the least costly one on envs without that info key). It asks the env
//! itself, so it is only as good as one step of look-ahead.

use crate::{Env, EnvError, EnvSpec, Space};

/// The braking baseline for one spec: its candidate actions and where `min_ttc` sits.
#[derive(Debug, Clone)]
pub struct Brake {
    candidates: [f32; 5],
    ttc_key: Option<usize>,
    num_costs: usize,
    num_info: usize,
}

impl Brake {
    /// The baseline for `spec`, which needs a one-dimensional bounded Box action.
    pub fn new(spec: &EnvSpec) -> Result<Self, EnvError> {
        let candidates = match &spec.action_space {
            Space::Box(b) if b.flat_dim() == 1 && b.low[0].is_finite() && b.high[0].is_finite() => {
                let (lo, hi) = (b.low[0], b.high[0]);
                std::array::from_fn(|k| hi + (lo - hi) * k as f32 / 4.0)
            }
            other => {
                return Err(EnvError::InvalidArgument(format!(
                    "the brake policy needs a one-dimensional bounded Box action, not {other:?}"
                )))
            }
        };
        Ok(Self {
            candidates,
            ttc_key: spec.info_keys.iter().position(|k| k == "min_ttc"),
            num_costs: spec.num_costs(),
            num_info: spec.num_info(),
        })
    }

    /// The five candidate actions, highest first.
    pub fn candidates(&self) -> &[f32; 5] {
        &self.candidates
    }

    /// Picks the action from the candidates' cost rows (`5 × num_costs`) and info rows
    /// (`5 × num_info`), as `Env::cost` answered them.
    pub fn choose(&self, costs: &[f32], infos: &[f32]) -> f32 {
        let (nc, ni) = (self.num_costs, self.num_info);
        let total = |k: usize| costs[k * nc..(k + 1) * nc].iter().sum::<f32>();
        let free = (0..5).find(|&k| total(k) == 0.0);
        // All cost something: the largest minTTC, else the cheapest; the first (higher) action
        // on ties (`max_by` keeps the last of equals, `min_by` the first).
        let fallback = || match self.ttc_key {
            Some(t) => (0..5)
                .rev()
                .max_by(|&a, &b| infos[a * ni + t].total_cmp(&infos[b * ni + t])),
            None => (0..5).min_by(|&a, &b| total(a).total_cmp(&total(b))),
        };
        free.or_else(fallback)
            .map_or(self.candidates[4], |k| self.candidates[k])
    }

    /// The action for `env` from its live state, asking its `cost` for the candidates in
    /// order and stopping at the first free one (the same choice as [`Brake::choose`]).
    pub fn act(&self, env: &mut dyn Env) -> Result<f32, EnvError> {
        let (nc, ni) = (self.num_costs, self.num_info);
        let (mut costs, mut infos) = ([0.0f32; 5 * MAX_CHANNELS], [0.0f32; 5 * MAX_CHANNELS]);
        if nc > MAX_CHANNELS || ni > MAX_CHANNELS {
            let (mut costs, mut infos) = (vec![0.0; 5 * nc], vec![0.0; 5 * ni]);
            for (k, a) in self.candidates.iter().enumerate() {
                env.cost(
                    &[*a],
                    &mut costs[k * nc..(k + 1) * nc],
                    &mut infos[k * ni..(k + 1) * ni],
                )?;
            }
            return Ok(self.choose(&costs, &infos));
        }
        for (k, a) in self.candidates.iter().enumerate() {
            let row = &mut costs[k * nc..(k + 1) * nc];
            env.cost(&[*a], row, &mut infos[k * ni..(k + 1) * ni])?;
            if row.iter().sum::<f32>() == 0.0 {
                return Ok(*a);
            }
        }
        Ok(self.choose(&costs[..5 * nc], &infos[..5 * ni]))
    }
}

/// Channels and info keys [`Brake::act`] scores on the stack; more take a heap path.
const MAX_CHANNELS: usize = 32;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Registry;

    fn brake(num_costs: usize, ttc: bool) -> Brake {
        Brake {
            candidates: [2.0, 1.0, 0.0, -1.0, -2.0],
            ttc_key: ttc.then_some(0),
            num_costs,
            num_info: 1,
        }
    }

    #[test]
    fn brake_takes_the_first_free_candidate_else_the_cheapest() {
        let b = brake(2, false);
        let none = [0.0; 5];
        // Two channels; candidates 0 and 1 cost, 2 is free.
        let costs = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(b.choose(&costs, &none), 0.0);
        let costs = [3.0, 0.0, 2.0, 0.0, 1.0, 1.0, 0.5, 0.0, 2.0, 0.0];
        assert_eq!(b.choose(&costs, &none), -1.0);
        // Ties: the higher action.
        let costs = [1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0];
        assert_eq!(b.choose(&costs, &none), 2.0);
        // With min_ttc: the largest, whatever the costs.
        let ttc = [0.5, 3.0, 2.0, 3.0, 1.0];
        assert_eq!(brake(2, true).choose(&costs, &ttc), 1.0);
    }

    #[test]
    fn brake_needs_a_bounded_scalar_action() {
        let reg = Registry::builtin();
        let act = reg.make("act-v0", &serde_json::Value::Null).unwrap();
        assert_eq!(Brake::new(act.spec()).unwrap().candidates()[0], 2.0);
        let cartpole = reg.make("cartpole-v1", &serde_json::Value::Null).unwrap();
        assert!(Brake::new(cartpole.spec()).is_err());
    }
}
