//! Driving scenarios that behave like highway-env 1.12.1 (Farama-Foundation/HighwayEnv), as
//! specified in `shared/reference/highway-env.md`, stepping orders of magnitude faster.
//!
//! * [`road`] — lanes (straight, circular, sine) and the lane graph.
//! * [`vehicle`] — vehicle state, the kinematic bicycle step, default parameters.
//! * [`world`] — the road with its traffic: neighbour search, controllers, IDM + MOBIL,
//!   collisions (via [`collision`]), one simulation frame.
//! * [`observation`], [`action`] — highway-env's observation and action types.
//! * [`config`] — the `observation`/`action` dicts and explicit scenes.
//! * [`highway`] — `highway-v0` and `highway-fast-v0`.
//! * [`intersection`] — `intersection-v0` (RegulatedRoad priorities, per-step spawning).
//! * [`racetrack`] — `racetrack-v0` (OccupancyGrid, steering only).
//! * [`parking`] — `parking-v0` (goal-conditioned, Dict observation, `compute_reward` for HER).
//!
//! Randomness: highway-env draws from numpy's PCG64; each instance here owns a `ChaCha8Rng`,
//! so random scenes match in distribution, and pinned scenes (`scene` config) match step by step.

mod action;
mod collision;
mod common;
mod config;
mod env;
mod highway;
mod intersection;
mod observation;
mod parking;
mod racetrack;
mod render;
mod road;
mod vehicle;
mod world;

pub use config::{
    ActionConfig, ContinuousConfig, DiscreteConfig, DiscreteMetaConfig, KinematicsConfig,
    KinematicsGoalConfig, LaneSpec, LidarConfig, ObjectSpec, ObservationConfig,
    OccupancyGridConfig, RouteSpec, SceneSpec, TtcObservationConfig, VehicleSpec,
    KINEMATICS_FEATURES, MAX_ROWS, MAX_VEHICLES,
};
pub use env::{
    steps_until, BaseKeys, DrivingEnv, Outcome, Scenario, SnapshotExtras, COST_CHANNELS,
};
pub use highway::{
    Highway, HighwayConfig, HighwayEnv, FAST_ID as HIGHWAY_FAST_ID, ID as HIGHWAY_ID,
};
pub use intersection::{
    intersection_network, Intersection, IntersectionConfig, IntersectionEnv, ID as INTERSECTION_ID,
};
pub use parking::{
    compute_reward, parking_network, Parking, ParkingConfig, ParkingEnv, ID as PARKING_ID,
};
pub use racetrack::{
    racetrack_network, Racetrack, RacetrackConfig, RacetrackEnv, ID as RACETRACK_ID,
};
pub use road::{Lane, LaneIndex, RoadNetwork};
pub use vehicle::{Kind, Object, Vehicle};
pub use world::{MetaAction, MotionState, RoadEntity, World};

use crate::EnvEntry;

/// The registry entries of the five driving ids.
pub fn entries() -> [EnvEntry; 5] {
    [
        highway::entry(),
        highway::fast_entry(),
        racetrack::entry(),
        intersection::entry(),
        parking::entry(),
    ]
}

#[cfg(test)]
mod tests;
