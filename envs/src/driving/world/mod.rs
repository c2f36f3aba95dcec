//! The road with its vehicles and objects (highway-env `Road`), split the way highway-env splits
//! behaviour, control and regulation:
//!
//! * this file — [`World`] itself, one frame (`act` → `step`) and small lane helpers;
//! * [`neighbours`] — `neighbour_vehicles` and `close_objects_to`, with the per-frame lane
//!   cache that makes them cheap;
//! * [`control`] — `ControlledVehicle` / `MDPVehicle`: meta-actions, steering, speed control;
//! * [`idm`] — `IDMVehicle`: the car-following model and the act of an IDM vehicle;
//! * [`mobil`] — `IDMVehicle.mobil` and `change_lane_policy`;
//! * [`collide`] — the collision pass (sweep and prune, SAT via `collision.rs`);
//! * [`regulation`] — `RegulatedRoad`: trajectory prediction, conflicts, priorities.
//!
//! Every shortcut in these files (the lane cache, the sweep, the prediction boxes, shared lane
//! projections) returns highway-env's own numbers, and a test in `driving/tests.rs` says so.

mod collide;
mod control;
mod idm;
mod mobil;
mod neighbours;
mod regulation;

pub(crate) use collide::separated_on_object_axes;
pub use control::MetaAction;
pub use idm::MotionState;
use regulation::REGULATION_FREQUENCY;

use super::road::RoadNetwork;
use super::vehicle::{IdmParams, Kind, Object, Vehicle, DEFAULT_TARGET_SPEEDS};
use neighbours::CacheCell;

/// A reference to something on the road: a vehicle or an object (obstacle or landmark).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum RoadEntity {
    Vehicle(usize),
    Object(usize),
}

/// highway-env's `Road`: the lane graph, every vehicle and object on it, the IDM parameters
/// its IDM vehicles share and the frame counter a `RegulatedRoad` keys its rules on.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    pub network: RoadNetwork,
    pub vehicles: Vec<Vehicle>,
    pub objects: Vec<Object>,
    pub idm: IdmParams,
    /// The MDP ego's target speed grid.
    pub target_speeds: Vec<f64>,
    /// Frames simulated on this road (`Road.steps` of a RegulatedRoad).
    pub frames: u64,
    /// A `RegulatedRoad`: priorities enforced at `REGULATION_FREQUENCY` = 2 Hz.
    pub regulated: bool,
    /// Index of the controlled vehicle in `vehicles` (highway-env's road order: 0 everywhere
    /// but intersection-v0, which appends the ego last).
    pub ego: usize,
    /// Scratch for one frame (lane rows, sweep pairs, predictions); no part of the state.
    cache: CacheCell,
}

impl World {
    /// The road `network` with no traffic, default IDM parameters and target speeds.
    pub fn new(network: RoadNetwork) -> Self {
        Self {
            network,
            vehicles: Vec::new(),
            objects: Vec::new(),
            idm: IdmParams::default(),
            target_speeds: DEFAULT_TARGET_SPEEDS.to_vec(),
            frames: 0,
            regulated: false,
            ego: 0,
            cache: CacheCell::default(),
        }
    }

    /// Copies `other` into `self`, reusing allocations (the network is shared config and only
    /// copied when it differs).
    pub fn copy_from(&mut self, other: &World) {
        if self.network != other.network {
            self.network = other.network.clone();
        }
        self.vehicles.clear();
        self.vehicles.extend_from_slice(&other.vehicles);
        self.objects.clear();
        self.objects.extend_from_slice(&other.objects);
        self.idm = other.idm;
        if self.target_speeds != other.target_speeds {
            self.target_speeds.clone_from(&other.target_speeds);
        }
        self.frames = other.frames;
        self.regulated = other.regulated;
        self.ego = other.ego;
        self.prepare();
    }

    pub fn kin(&self, t: RoadEntity) -> MotionState {
        match t {
            RoadEntity::Vehicle(i) => MotionState::of(&self.vehicles[i]),
            RoadEntity::Object(i) => MotionState::of_object(&self.objects[i]),
        }
    }

    /// A vehicle's lane and closest-lane index from its pose (`on_state_update`).
    pub fn update_lane(&self, v: &mut Vehicle) {
        let g = self.network.closest_lane(v.position, v.heading);
        v.lane = g;
        v.lane_index = self.network.index_of(g);
    }

    /// `lane_distance_to(other)` measured on lane `lane` (global number).
    pub fn lane_distance(&self, lane: usize, from: [f64; 2], to: [f64; 2]) -> f64 {
        let l = &self.network.lanes()[lane];
        l.local_coordinates(to).0 - l.local_coordinates(from).0
    }

    /// `Road.act()`: every vehicle decides, in order; plain vehicles keep their commands.
    pub fn act(&mut self) {
        self.begin_cache();
        for i in 0..self.vehicles.len() {
            match self.vehicles[i].kind {
                Kind::Plain => {}
                Kind::Mdp | Kind::Controlled => {
                    let mut v = self.vehicles[i];
                    self.controlled_act(&mut v, None);
                    self.vehicles[i] = v;
                }
                Kind::Idm => {
                    // Decided from the vehicle in place (no copy of the whole vehicle).
                    if let Some(d) = self.idm_decide(i, &self.vehicles[i]) {
                        d.apply(&mut self.vehicles[i]);
                    }
                }
            }
        }
        self.end_cache();
    }

    /// `Road.step(dt)`: integrate every vehicle, update its lane, then handle collisions for
    /// pairs i < j and vehicle–object pairs.
    pub fn step(&mut self, dt: f64) {
        if self.regulated {
            // RegulatedRoad.step: count the frame, enforce the rules every int(1/dt/2) frames,
            // then the plain step.
            self.frames += 1;
            let period = (1.0 / dt / REGULATION_FREQUENCY) as u64;
            if period > 0 && self.frames % period == 0 {
                self.enforce_road_rules();
            }
            self.frames -= 1;
        }
        self.integrate_all(dt);
        self.collide_all(dt);
        self.frames += 1;
    }

    /// Moves every vehicle by `dt` and updates its lane (`Vehicle.step` → `on_state_update`).
    pub(super) fn integrate_all(&mut self, dt: f64) {
        let net = &self.network;
        for v in self.vehicles.iter_mut() {
            v.integrate(dt);
            let g = net.closest_lane_hinted(v.position, v.heading, Some(v.lane));
            v.lane = g;
            v.lane_index = net.index_of(g);
        }
    }
}
