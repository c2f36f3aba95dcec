//! Driving scenarios that behave like highway-env 1.12.1 (Farama-Foundation/HighwayEnv), as
//! specified in `docs/highway-env.md`, stepping orders of magnitude faster.
//!
//! Every scenario is one [`DrivingEnv`] over a [`Scenario`] (as the test envs are one
//! `SimEnv` over a `Model`): `env.rs` owns the world, clock, RNG, frames, what-if scratch, the
//! cost channels and the snapshot header once, and each scenario file adds only what differs
//! from highway-env's `AbstractEnv`:
//!
//! * `highway.rs` — `highway-v0` and `highway-fast-v0`.
//! * `racetrack.rs` — `racetrack-v0` (OccupancyGrid, steering only).
//! * `intersection.rs` — `intersection-v0` (RegulatedRoad priorities, per-step spawning).
//! * `parking.rs` — `parking-v0` (goal-conditioned, Dict observation, `compute_reward` for HER).
//!
//! Underneath them:
//!
//! * `world/` — the road with its traffic ([`World`]), split by concern: `neighbours`,
//!   `control` (controlled / MDP vehicles), `idm`, `mobil`, `collide`, `regulation`.
//! * `road.rs` — lanes (straight, circular, sine) and the lane graph; `vehicle.rs` — vehicle
//!   state, the kinematic bicycle step, default parameters; `collision.rs` — SAT.
//! * `observation.rs`, `action.rs` — highway-env's observation and action types.
//! * `config.rs` — the `observation` / `action` dicts and explicit scenes; `common.rs` —
//!   explicit scenes, the frame loop, TTC costs, world snapshots; `render.rs`.
//!
//! The modules are private: what callers may rely on is the `pub use` list below (the envs,
//! their configs, the scenario trait and the world types tests and tools inspect), so the
//! internals can keep changing without breaking anyone.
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

pub use action::ActionType;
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
