//! Action types (highway-env `envs/common/action.py`) with highway-env's index meanings.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::config::ActionConfig;
use super::vehicle::{Kind, Vehicle, DEFAULT_TARGET_SPEEDS};
use super::world::{MetaAction, World};
use crate::{BoxSpace, Space};

/// `ContinuousAction.ACCELERATION_RANGE`, m/s².
pub const ACCELERATION_RANGE: [f64; 2] = [-5.0, 5.0];
/// `ContinuousAction.STEERING_RANGE`, rad.
pub const STEERING_RANGE: [f64; 2] = [-std::f64::consts::FRAC_PI_4, std::f64::consts::FRAC_PI_4];

/// `ACTIONS_ALL`: 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT, 3 FASTER, 4 SLOWER.
pub const ACTIONS_ALL: [MetaAction; 5] = [
    MetaAction::LaneLeft,
    MetaAction::Idle,
    MetaAction::LaneRight,
    MetaAction::Faster,
    MetaAction::Slower,
];
/// `ACTIONS_LONGI`: 0 SLOWER, 1 IDLE, 2 FASTER.
pub const ACTIONS_LONGI: [MetaAction; 3] =
    [MetaAction::Slower, MetaAction::Idle, MetaAction::Faster];
/// `ACTIONS_LAT`: 0 LANE_LEFT, 1 IDLE, 2 LANE_RIGHT.
pub const ACTIONS_LAT: [MetaAction; 3] = [
    MetaAction::LaneLeft,
    MetaAction::Idle,
    MetaAction::LaneRight,
];

#[derive(Debug, Clone, PartialEq)]
pub struct Continuous {
    acc: [f64; 2],
    steer: [f64; 2],
    speed_range: Option<[f64; 2]>,
    longitudinal: bool,
    lateral: bool,
    clip: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub enum ActionType {
    DiscreteMeta {
        actions: Vec<MetaAction>,
        target_speeds: Vec<f64>,
    },
    Continuous(Continuous),
    /// `DiscreteAction`: index into the product grid, first axis slowest.
    Discrete {
        cont: Continuous,
        per_axis: usize,
    },
}

impl ActionType {
    /// From a validated config.
    pub fn new(c: &ActionConfig) -> Self {
        match c {
            ActionConfig::DiscreteMetaAction(c) => {
                let actions = match (c.longitudinal, c.lateral) {
                    (true, true) => ACTIONS_ALL.to_vec(),
                    (true, false) => ACTIONS_LONGI.to_vec(),
                    _ => ACTIONS_LAT.to_vec(),
                };
                let target_speeds = c
                    .target_speeds
                    .clone()
                    .unwrap_or_else(|| DEFAULT_TARGET_SPEEDS.to_vec());
                ActionType::DiscreteMeta {
                    actions,
                    target_speeds,
                }
            }
            ActionConfig::ContinuousAction(c) => ActionType::Continuous(Continuous {
                acc: c.acceleration_range.unwrap_or(ACCELERATION_RANGE),
                steer: c.steering_range.unwrap_or(STEERING_RANGE),
                speed_range: c.speed_range,
                longitudinal: c.longitudinal,
                lateral: c.lateral,
                clip: c.clip,
            }),
            ActionConfig::DiscreteAction(c) => ActionType::Discrete {
                cont: Continuous {
                    acc: c.acceleration_range.unwrap_or(ACCELERATION_RANGE),
                    steer: c.steering_range.unwrap_or(STEERING_RANGE),
                    speed_range: None,
                    longitudinal: c.longitudinal,
                    lateral: c.lateral,
                    clip: c.clip,
                },
                per_axis: c.actions_per_axis,
            },
        }
    }

    pub fn space(&self) -> Space {
        match self {
            ActionType::DiscreteMeta { actions, .. } => Space::Discrete {
                n: actions.len() as u32,
            },
            ActionType::Continuous(c) => Space::Box(BoxSpace::uniform(c.size(), -1.0, 1.0)),
            ActionType::Discrete { cont, per_axis } => Space::Discrete {
                n: per_axis.pow(cont.size() as u32) as u32,
            },
        }
    }

    /// Length of the MDP ego's target speed grid (0 for continuous actions).
    pub fn target_speed_count(&self) -> usize {
        match self {
            ActionType::DiscreteMeta { target_speeds, .. } => target_speeds.len(),
            _ => 0,
        }
    }

    /// The ego's class under this action type (`vehicle_class`).
    pub fn ego_kind(&self) -> Kind {
        match self {
            ActionType::DiscreteMeta { .. } => Kind::Mdp,
            _ => Kind::Plain,
        }
    }

    /// `action_type.act(action)` on the ego (vehicle `ego` of `world`).
    pub fn act(&self, world: &mut World, ego: usize, action: &[f32]) {
        match self {
            ActionType::DiscreteMeta { actions, .. } => {
                let meta = actions[action[0] as usize];
                let mut v = world.vehicles[ego];
                world.controlled_act(&mut v, Some(meta));
                world.vehicles[ego] = v;
            }
            ActionType::Continuous(c) => c.apply_f32(&mut world.vehicles[ego], action),
            ActionType::Discrete { cont, per_axis } => {
                let (a0, a1) = grid_point(action[0] as usize, *per_axis, cont.size());
                let v = &mut world.vehicles[ego];
                let vals = [a0, a1];
                cont.apply_f64(v, &vals[..cont.size()]);
            }
        }
    }

    /// The `brake` backup policy's action for the ego (vehicle `ego` of `world`) in the
    /// action space's own encoding: the hardest deceleration that does not reverse within
    /// one decision (`policy_hz`), keeping its lane. Meta-actions: `SLOWER` (else `IDLE`,
    /// whose controller keeps the lane); continuous: the deceleration, and the lane-keeping
    /// steering of `ControlledVehicle.steering_control(lane_index)`; a discrete grid: its
    /// point nearest to that.
    pub fn brake(&self, world: &World, ego: usize, policy_hz: u32, action: &mut [f32]) {
        let continuous = |c: &Continuous| -> [f64; 2] {
            let v = &world.vehicles[ego];
            let stop = (-v.speed * policy_hz as f64).clamp(c.acc[0].min(0.0), c.acc[1].max(0.0));
            let acc = stop.clamp(c.acc[0], c.acc[1]);
            let steer = world
                .steering_control(v, v.lane_index)
                .clamp(c.steer[0], c.steer[1]);
            let unmap = |x: f64, r: [f64; 2]| super::road::lmap(x, r, [-1.0, 1.0]).clamp(-1.0, 1.0);
            match (c.longitudinal, c.lateral) {
                (true, true) => [unmap(acc, c.acc), unmap(steer, c.steer)],
                (true, false) => [unmap(acc, c.acc), 0.0],
                _ => [unmap(steer, c.steer), 0.0],
            }
        };
        match self {
            ActionType::DiscreteMeta { actions, .. } => {
                let pick = |m: MetaAction| actions.iter().position(|&a| a == m);
                let k = pick(MetaAction::Slower)
                    .or_else(|| pick(MetaAction::Idle))
                    .unwrap_or(0);
                action[0] = k as f32;
            }
            ActionType::Continuous(c) => {
                let x = continuous(c);
                for (dst, v) in action.iter_mut().zip(x) {
                    *dst = v as f32;
                }
            }
            ActionType::Discrete { cont, per_axis } => {
                let x = continuous(cont);
                let size = cont.size();
                let n = per_axis.pow(size as u32);
                let distance = |k: usize| {
                    let (a0, a1) = grid_point(k, *per_axis, size);
                    (a0 - x[0]).powi(2) + if size == 2 { (a1 - x[1]).powi(2) } else { 0.0 }
                };
                let best = (0..n)
                    .min_by(|&a, &b| distance(a).total_cmp(&distance(b)))
                    .unwrap_or(0);
                action[0] = best as f32;
            }
        }
    }

    /// `action_space.sample()` (the random action highway-env puts in reset's info), as the
    /// value the info row carries for the first action element.
    pub fn sample(&self, rng: &mut ChaCha8Rng) -> f32 {
        match self.space() {
            Space::Discrete { n } => rng.random_range(0..n) as f32,
            _ => rng.random_range(-1.0f32..=1.0),
        }
    }
}

/// The `k`-th point of `product(linspace(−1, 1, n), repeat=size)`.
fn grid_point(k: usize, n: usize, size: usize) -> (f64, f64) {
    let lin = |i: usize| -> f64 {
        // numpy linspace: start + i·step, with the last point exactly `stop`.
        if i == n - 1 {
            1.0
        } else {
            -1.0 + i as f64 * (2.0 / (n - 1) as f64)
        }
    };
    if size == 2 {
        (lin(k / n), lin(k % n))
    } else {
        (lin(k), 0.0)
    }
}

impl Continuous {
    pub fn size(&self) -> usize {
        if self.longitudinal && self.lateral {
            2
        } else {
            1
        }
    }

    /// `get_action` on a float32 action: numpy keeps float32 through `clip` and `lmap` (NEP 50
    /// weak Python scalars), so this computes in `f32` like highway-env does.
    fn apply_f32(&self, v: &mut Vehicle, a: &[f32]) {
        let clip = |x: f32| if self.clip { x.clamp(-1.0, 1.0) } else { x };
        let lmap32 = |x: f32, [y0, y1]: [f64; 2]| -> f64 {
            let span = (y1 - y0) as f32;
            ((y0 as f32) + (x - -1.0f32) * span / 2.0f32) as f64
        };
        let (acc, steer) = match (self.longitudinal, self.lateral) {
            (true, true) => (lmap32(clip(a[0]), self.acc), lmap32(clip(a[1]), self.steer)),
            (true, false) => (lmap32(clip(a[0]), self.acc), 0.0),
            _ => (0.0, lmap32(clip(a[0]), self.steer)),
        };
        self.set(v, acc, steer);
    }

    /// `get_action` on Python floats (DiscreteAction's grid).
    fn apply_f64(&self, v: &mut Vehicle, a: &[f64]) {
        let clip = |x: f64| if self.clip { x.clamp(-1.0, 1.0) } else { x };
        let lmap = |x: f64, r: [f64; 2]| super::road::lmap(x, [-1.0, 1.0], r);
        let (acc, steer) = match (self.longitudinal, self.lateral) {
            (true, true) => (lmap(clip(a[0]), self.acc), lmap(clip(a[1]), self.steer)),
            (true, false) => (lmap(clip(a[0]), self.acc), 0.0),
            _ => (0.0, lmap(clip(a[0]), self.steer)),
        };
        self.set(v, acc, steer);
    }

    fn set(&self, v: &mut Vehicle, acc: f64, steer: f64) {
        if let Some([lo, hi]) = self.speed_range {
            v.min_speed = lo;
            v.max_speed = hi;
        }
        v.acceleration = acc;
        v.steering = steer;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discrete_grid_follows_itertools_product_order() {
        // n = 3: index 0 → (−1, −1), 1 → (−1, 0), 5 → (0, 1), 8 → (1, 1).
        assert_eq!(grid_point(0, 3, 2), (-1.0, -1.0));
        assert_eq!(grid_point(1, 3, 2), (-1.0, 0.0));
        assert_eq!(grid_point(5, 3, 2), (0.0, 1.0));
        assert_eq!(grid_point(8, 3, 2), (1.0, 1.0));
        assert_eq!(grid_point(2, 3, 1), (1.0, 0.0));
    }

    #[test]
    fn continuous_lmap_to_ranges() {
        let t = ActionType::new(&ActionConfig::ContinuousAction(Default::default()));
        let mut v = Vehicle::new(Kind::Plain, [0.0; 2], 0.0, 0.0, Default::default(), 0);
        if let ActionType::Continuous(c) = &t {
            c.apply_f32(&mut v, &[0.5, -2.0]);
        }
        assert_eq!(v.acceleration, 2.5);
        assert!((v.steering + std::f64::consts::FRAC_PI_4).abs() < 1e-6);
        assert_eq!(t.space(), Space::Box(BoxSpace::uniform(2, -1.0, 1.0)));
    }
}
