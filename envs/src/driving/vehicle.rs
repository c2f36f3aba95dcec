//! Vehicles and road objects (highway-env `vehicle/kinematics.py`, `controller.py`,
//! `behavior.py`, `objects.py`), with their default parameters.
//!
//! One [`Vehicle`] struct carries every field any of highway-env's classes has; [`Kind`] says
//! which class it behaves as. Vehicles are `Copy` (routes are inline), so a scene copies into a
//! scratch scene without allocating.

use super::road::{LaneIndex, Route};

/// `Vehicle.LENGTH`, m.
pub const LENGTH: f64 = 5.0;
/// `Vehicle.WIDTH`, m.
pub const WIDTH: f64 = 2.0;
/// `Vehicle.MAX_SPEED` / `MIN_SPEED`, m/s.
pub const MAX_SPEED: f64 = 40.0;
pub const MIN_SPEED: f64 = -40.0;

/// `ControlledVehicle` gains.
pub const TAU_ACC: f64 = 0.6;
pub const TAU_HEADING: f64 = 0.2;
pub const TAU_LATERAL: f64 = 0.6;
pub const TAU_PURSUIT: f64 = 0.5 * TAU_HEADING;
pub const KP_A: f64 = 1.0 / TAU_ACC;
pub const KP_HEADING: f64 = 1.0 / TAU_HEADING;
pub const KP_LATERAL: f64 = 1.0 / TAU_LATERAL;
pub const MAX_STEERING_ANGLE: f64 = std::f64::consts::PI / 3.0;
/// `ControlledVehicle.DELTA_SPEED`: FASTER/SLOWER step of a non-MDP controlled vehicle.
pub const DELTA_SPEED: f64 = 5.0;

/// `MDPVehicle.DEFAULT_TARGET_SPEEDS = linspace(20, 30, 3)`.
pub const DEFAULT_TARGET_SPEEDS: [f64; 3] = [20.0, 25.0, 30.0];

/// Which highway-env class a vehicle behaves as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `Vehicle`: holds whatever steering and acceleration it was given (ContinuousAction ego,
    /// parked cars).
    Plain,
    /// `MDPVehicle`: a `ControlledVehicle` with discrete target speeds.
    Mdp,
    /// `ControlledVehicle` (intersection's yielding traffic without IDM is not used; kept for
    /// explicit scenes).
    Controlled,
    /// `IDMVehicle`: IDM longitudinal control with MOBIL lane changes.
    Idm,
}

impl Kind {
    pub fn code(self) -> u8 {
        match self {
            Kind::Plain => 0,
            Kind::Mdp => 1,
            Kind::Controlled => 2,
            Kind::Idm => 3,
        }
    }
    pub fn from_code(c: u8) -> Option<Self> {
        Some(match c {
            0 => Kind::Plain,
            1 => Kind::Mdp,
            2 => Kind::Controlled,
            3 => Kind::Idm,
            _ => return None,
        })
    }
    /// `isinstance(v, ControlledVehicle)`.
    pub fn is_controlled(self) -> bool {
        self != Kind::Plain
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    pub kind: Kind,
    pub position: [f64; 2],
    /// Rad, never wrapped. Change it only through [`Vehicle::set_heading`] or `integrate`,
    /// which keep the cached direction in step.
    pub heading: f64,
    /// `[cos h, sin h]`, computed once per heading change.
    dir: [f64; 2],
    pub speed: f64,
    /// The closest lane, updated after every step.
    pub lane_index: LaneIndex,
    /// Global number of `lane_index` in the network.
    pub lane: usize,
    pub steering: f64,
    pub acceleration: f64,
    pub crashed: bool,
    pub impact: Option<[f64; 2]>,
    pub check_collisions: bool,
    pub length: f64,
    pub width: f64,
    pub min_speed: f64,
    pub max_speed: f64,
    // ControlledVehicle
    pub target_lane_index: LaneIndex,
    pub target_speed: f64,
    pub route: Route,
    /// `route is not None` (a planned route, possibly fully consumed).
    pub routed: bool,
    // MDPVehicle
    pub speed_index: usize,
    // IDMVehicle
    pub delta: f64,
    pub timer: f64,
    pub enable_lane_change: bool,
    // RegulatedRoad
    /// `is_yielding`: stopped by the road's priority rules (target speed 0).
    pub yielding: bool,
    /// `yield_timer`, in regulation ticks.
    pub yield_timer: u32,
}

impl Vehicle {
    /// A plain vehicle at rest on `lane`.
    pub fn new(
        kind: Kind,
        position: [f64; 2],
        heading: f64,
        speed: f64,
        lane_index: LaneIndex,
        lane: usize,
    ) -> Self {
        Self {
            kind,
            position,
            heading,
            dir: [heading.cos(), heading.sin()],
            speed,
            lane_index,
            lane,
            steering: 0.0,
            acceleration: 0.0,
            crashed: false,
            impact: None,
            check_collisions: true,
            length: LENGTH,
            width: WIDTH,
            min_speed: MIN_SPEED,
            max_speed: MAX_SPEED,
            target_lane_index: lane_index,
            target_speed: speed,
            route: Route::default(),
            routed: false,
            speed_index: 0,
            delta: 4.0,
            timer: 0.0,
            enable_lane_change: true,
            yielding: false,
            yield_timer: 0,
        }
    }

    /// `direction = [cos h, sin h]`.
    pub fn direction(&self) -> [f64; 2] {
        self.dir
    }

    pub fn set_heading(&mut self, heading: f64) {
        self.heading = heading;
        self.dir = [heading.cos(), heading.sin()];
    }

    /// `velocity = speed · direction` (no slip angle).
    pub fn velocity(&self) -> [f64; 2] {
        let d = self.direction();
        [self.speed * d[0], self.speed * d[1]]
    }

    pub fn diagonal(&self) -> f64 {
        (self.length * self.length + self.width * self.width).sqrt()
    }

    /// `getattr(v, "target_speed", 0)`: plain vehicles have none.
    pub fn idm_target_speed(&self) -> f64 {
        if self.kind.is_controlled() {
            self.target_speed
        } else {
            0.0
        }
    }

    /// `Vehicle.clip_actions` followed by the kinematic bicycle step (`Vehicle.step`), without
    /// the lane update. IDM vehicles advance their lane-change timer first.
    pub fn integrate(&mut self, dt: f64) {
        if self.kind == Kind::Idm {
            self.timer += dt;
        }
        if self.crashed {
            self.steering = 0.0;
            self.acceleration = -self.speed;
        }
        if self.speed > self.max_speed {
            self.acceleration = self.acceleration.min(1.0 * (self.max_speed - self.speed));
        } else if self.speed < self.min_speed {
            self.acceleration = self.acceleration.max(1.0 * (self.min_speed - self.speed));
        }
        let beta = (0.5 * self.steering.tan()).atan();
        let h = self.heading + beta;
        self.position[0] += self.speed * h.cos() * dt;
        self.position[1] += self.speed * h.sin() * dt;
        if let Some(impact) = self.impact.take() {
            self.position[0] += impact[0];
            self.position[1] += impact[1];
            self.crashed = true;
        }
        self.set_heading(self.heading + self.speed * beta.sin() / (self.length / 2.0) * dt);
        self.speed += self.acceleration * dt;
    }
}

/// `speed_to_index`: numpy's half-to-even rounding of the position of `speed` on the target
/// speed grid, clipped to the grid.
pub fn speed_to_index(speed: f64, target_speeds: &[f64]) -> usize {
    let n = target_speeds.len();
    if n < 2 {
        return 0;
    }
    let x = (speed - target_speeds[0]) / (target_speeds[n - 1] - target_speeds[0]);
    let idx = (x * (n - 1) as f64).round_ties_even();
    idx.clamp(0.0, (n - 1) as f64) as usize
}

/// An `Obstacle` (solid) or `Landmark` (not solid): a static rectangle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Object {
    pub position: [f64; 2],
    pub heading: f64,
    pub length: f64,
    pub width: f64,
    pub solid: bool,
    pub crashed: bool,
    pub hit: bool,
    pub lane_index: LaneIndex,
    pub lane: usize,
}

impl Object {
    pub fn diagonal(&self) -> f64 {
        (self.length * self.length + self.width * self.width).sqrt()
    }
}

/// IDM and MOBIL parameters (`IDMVehicle` class attributes). They live in the env, not in a
/// class, so intersection's overrides stay in intersection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdmParams {
    /// `ACC_MAX`: the final clip of the command, m/s².
    pub acc_max: f64,
    /// `COMFORT_ACC_MAX`, m/s².
    pub comfort_acc_max: f64,
    /// `COMFORT_ACC_MIN`, m/s².
    pub comfort_acc_min: f64,
    /// `DISTANCE_WANTED = 5 + LENGTH`, m, centre to centre.
    pub distance_wanted: f64,
    /// `TIME_WANTED`, s.
    pub time_wanted: f64,
    /// `POLITENESS`.
    pub politeness: f64,
    /// `LANE_CHANGE_MIN_ACC_GAIN`, m/s².
    pub lane_change_min_acc_gain: f64,
    /// `LANE_CHANGE_MAX_BRAKING_IMPOSED`, m/s².
    pub lane_change_max_braking_imposed: f64,
    /// `LANE_CHANGE_DELAY`, s.
    pub lane_change_delay: f64,
    /// `DELTA_RANGE`: `randomize_behavior` draws δ uniformly here.
    pub delta_range: [f64; 2],
}

impl Default for IdmParams {
    fn default() -> Self {
        Self {
            acc_max: 6.0,
            comfort_acc_max: 3.0,
            comfort_acc_min: -5.0,
            distance_wanted: 5.0 + LENGTH,
            time_wanted: 1.5,
            politeness: 0.0,
            lane_change_min_acc_gain: 0.2,
            lane_change_max_braking_imposed: 2.0,
            lane_change_delay: 1.0,
            delta_range: [3.5, 4.5],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speed_to_index_rounds_half_to_even() {
        let ts = DEFAULT_TARGET_SPEEDS;
        assert_eq!(speed_to_index(22.5, &ts), 0);
        assert_eq!(speed_to_index(27.5, &ts), 2);
        assert_eq!(speed_to_index(22.6, &ts), 1);
        assert_eq!(speed_to_index(25.0, &ts), 1);
        assert_eq!(speed_to_index(5.0, &ts), 0);
        assert_eq!(speed_to_index(45.0, &ts), 2);
        assert_eq!(speed_to_index(6.75, &[0.0, 4.5, 9.0]), 2);
    }

    #[test]
    fn bicycle_step_matches_hand_computation() {
        let mut v = Vehicle::new(Kind::Plain, [0.0, 0.0], 0.1, 20.0, LaneIndex::default(), 0);
        v.steering = 0.2;
        v.acceleration = 1.0;
        let dt = 1.0 / 15.0;
        v.integrate(dt);
        let beta = (0.5 * 0.2f64.tan()).atan();
        assert!((v.position[0] - 20.0 * (0.1 + beta).cos() * dt).abs() < 1e-15);
        assert!((v.position[1] - 20.0 * (0.1 + beta).sin() * dt).abs() < 1e-15);
        // Old speed in the heading update.
        assert!((v.heading - (0.1 + 20.0 * beta.sin() / 2.5 * dt)).abs() < 1e-15);
        assert!((v.speed - (20.0 + dt)).abs() < 1e-15);
    }

    #[test]
    fn crashed_vehicles_brake_and_speed_is_clipped() {
        let mut v = Vehicle::new(Kind::Plain, [0.0, 0.0], 0.0, 10.0, LaneIndex::default(), 0);
        v.crashed = true;
        v.steering = 0.5;
        v.acceleration = 3.0;
        v.integrate(0.1);
        assert_eq!(v.steering, 0.0);
        assert!((v.speed - 9.0).abs() < 1e-12);
        let mut fast = Vehicle::new(Kind::Plain, [0.0, 0.0], 0.0, 42.0, LaneIndex::default(), 0);
        fast.acceleration = 5.0;
        fast.integrate(0.5);
        // acc = min(5, 40 − 42) = −2.
        assert!((fast.speed - 41.0).abs() < 1e-12);
        let mut idm = Vehicle::new(Kind::Idm, [0.0, 0.0], 0.0, 1.0, LaneIndex::default(), 0);
        idm.integrate(0.25);
        assert_eq!(idm.timer, 0.25);
    }
}
