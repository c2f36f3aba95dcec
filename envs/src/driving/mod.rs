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

pub mod action;
pub mod collision;
pub mod common;
pub mod config;
pub mod env;
pub mod highway;
pub mod intersection;
pub mod observation;
pub mod parking;
pub mod racetrack;
mod render;
pub mod road;
pub mod vehicle;
pub mod world;

#[cfg(test)]
mod tests;
