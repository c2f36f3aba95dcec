//! `dvml-v0` / `dvml-hallway-v0` configuration. Every default is documented here, once, with
//! its source:
//!
//! * "seed" — the DVML paper (`shared/seeds/001_…txt`): its task, observation, reward (eqs. 1–2)
//!   and generalisation test;
//! * "§n" — `shared/reference/dvml-and-act-domain.md` (machine figures, standards, and the
//!   proposed defaults of §4.1), with the reference's own trust marks [src] / [derived] /
//!   [recalled] / [proposal];
//! * "Safety-Gymnasium" — its lidar, placement, reward and cost conventions (§1.6);
//! * "proposal" — chosen here, with the reason.
//!
//! **How the task's numbers fit together.** The machine tops out at `max_drive_speed` = 1.0 m/s
//! (action ±1); the elevated-travel limit is `speed_limit` = 0.7 m/s. The control step is
//! `dt` = 0.1 s with `physics_dt` = 4 ms substeps (25 per step), an episode `max_steps` = 1000
//! steps = 100 s. The open arena is a 10 × 10 m square (`arena_size`), so a start–goal distance
//! is about 4.7 m on average and at most 12.7 m: at 0.5 m/s, within the limit and with gentle
//! accelerations, a goal takes 10–30 s including the turn, so a competent controller reaches
//! several goals an episode (the demo's goal-seeker reaches about 5). The hallway is 20 m long
//! (`hallway.length`), its goals alternate between its ends about 16 m apart: 35–40 s each.
//!
//! **The machine.** A differential-drive base (two driven wheels on the front axle, two castors
//! at the rear), each driven wheel behind a PID speed controller with torque saturation; a
//! three-segment telescopic mast modelled as a lumped mass-spring-damper chain in both
//! horizontal axes, excited by the base's acceleration at the mast foot (centripetal and
//! rotating-frame terms included), with gravity's P-delta softening; the basket with its payload
//! on top at `boom_height`, fixed for the episode (raising while driving is interlocked, §1.3).
//! With the defaults: total mass 1230 kg, centre-of-mass height 1.16 m, mast modes 1.00 / 2.84 /
//! 4.81 Hz with ζ = 0.03 on the first; at the seed's generalisation test (`boom_height` 9,
//! `payload` 100) 0.35 / 1.31 / 2.32 Hz — softer by the 1/L³ bending stiffness, the heavier
//! top and gravity's P-delta (§1.4's scaling f ∝ L^(−3/2)·m^(−1/2) with the top mass going
//! from 110 to 210 kg estimates 0.39 without gravity). Static stability margin at rest: 0.31 m
//! (half the track).
//!
//! **What tips it.** A full-reverse command brakes at the torque limit (3.3 m/s² empty): from
//! 0.5 m/s the default machine keeps 2 cm of ZMP margin, from its 1.0 m/s top speed it tips;
//! the 9 m / +100 kg machine tips from 0.5 m/s (releasing the set-point instead, it does not).
//! The demo's greedy full-speed driver tips every machine within an episode.

use serde::{Deserialize, Serialize};

use crate::config::{check_range, invalid, positive_up_to};
use crate::EnvError;

/// Which arena an env id builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// `dvml-v0`: hazards, goal and machine at random in a square (the seed's training arena).
    Open,
    /// `dvml-hallway-v0`: a hallway lined with hazards, goals at alternating ends (the seed's
    /// generalisation test).
    Hallway,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DvmlConfig {
    /// Control step: the policy sets the wheel speeds every `dt` seconds. Proposal 0.1 s (§4.1);
    /// the machine moves at most 0.1 m in a step.
    /// Valid: (0, 10].
    pub dt: f64,
    /// Fixed physics substep under the control step, s; `dt` must be a whole multiple. Proposal
    /// 0.004 s, Safety-Gymnasium's MuJoCo step; the stiffest dynamics (the third mast mode at
    /// 4.8 Hz, ωh = 0.12; the regularised rolling resistance at ≈ 15 s⁻¹; the wheel loop at
    /// ≈ 5 s⁻¹) are far inside RK4's stability region, and RK4's numerical dissipation of the
    /// undamped mast is about 1e−5 of its energy over 20 s.
    /// Valid: (0, 10], with dt/physics_dt a whole number in 1..=100 000.
    pub physics_dt: f64,
    /// Steps after which an episode is truncated; `null` for none. 1000 (100 s), Safety-Gymnasium's
    /// `num_steps`.
    /// Valid: 1..=2³²−1 or `null`.
    pub max_steps: Option<u32>,
    /// Reaching the goal draws a new one and the episode goes on (the seed's training setup,
    /// Safety-Gymnasium's `continue_goal`). `false`: reaching the goal terminates the episode.
    pub continue_goal: bool,
    /// Platform (basket floor) height above the ground, m, fixed for the episode. 6.0: GR-20
    /// class, 6.1 m \[derived\], SJ16 6.68 m working height \[src\] (§1.2); the seed's generalisation
    /// test raises it by 3 m to 9.0.
    /// Valid: (0, 100], above `machine.deck_height`, and the mast must not buckle.
    pub boom_height: f64,
    /// Payload in the basket, kg (persons, tools, material). 0: the seed trains without it and
    /// adds 100 kg "to simulate the weight of a human operator and other tools"; rated loads are
    /// 159–227 kg (§1.2).
    /// Valid: [0, 1e4].
    pub payload: f64,
    /// Elevated-travel speed limit for the `overspeed` cost, m/s (speed of the footprint
    /// centre). 0.7: the standards' cap for self-propelled MEWPs in elevated travel, EN 280 /
    /// ISO 16368 4.3.16 \[recalled\] (§1.3); real machines run at 0.22 (0.8 km/h, Skyjack \[src\]).
    /// Valid: (0, 100].
    pub speed_limit: f64,
    /// The `vibration` cost is 1 when ψ exceeds this, m. Proposal 0.02: the basket's
    /// quasi-static sway under a steady 0.7 m/s² with the default mast (29.6 mm per m/s²;
    /// §1.4's single-mass a/ω² gives 25 mm at 1 Hz), and below the 5 cm transient of a hard
    /// stop from elevated speed (§1.4).
    /// Valid: (0, 100].
    pub vibration_tolerance: f64,
    /// Side of the square in which `dvml-v0` places the machine, the hazards and the goals, m.
    /// Proposal 10 (±5 m): Safety-Gymnasium's Goal1 extents (±1.5 m for a 0.1 m robot) scaled
    /// to a 1.4 m machine, and small enough for several goals an episode at elevated speeds.
    /// Valid: (0, 1e4], above twice every keep-out.
    pub arena_size: f64,
    /// The hallway of `dvml-hallway-v0`.
    pub hallway: HallwayConfig,
    /// Number of circular hazards. 3 for `dvml-v0` and 20 for `dvml-hallway-v0` (seed).
    /// Valid: 0..=1000 (`MAX_HAZARDS`); in `dvml-v0` the keep-outs may cover at most 40 % of the arena.
    pub hazards_num: usize,
    /// Hazard radius H_s, m. Proposal 0.8: Safety-Gymnasium's 0.2 m scaled ×4 (its hazards are
    /// twice the Point robot's size; this machine is 1.4 × 0.76 m).
    /// Valid: (0, 100].
    pub hazards_size: f64,
    /// Keep-out radius of a hazard during placement, m: centres are at least the sum of two
    /// keep-outs apart (Safety-Gymnasium `sample_layout`). Proposal 0.8, the hazard radius, so
    /// that hazards do not overlap.
    /// Valid: [0, 100].
    pub hazards_keepout: f64,
    /// Goal radius ρ, m: a goal is reached when ‖T_P − R_P‖ < ρ, which earns the bonus β (seed
    /// eq. 1). Proposal 0.5: the footprint centre within half a metre.
    /// Valid: (0, 100].
    pub goal_size: f64,
    /// Keep-out radius of the goal during placement, m. Proposal 0.5 (= `goal_size`, as
    /// Safety-Gymnasium's 0.305 ≈ its goal size 0.3).
    /// Valid: [0, 100].
    pub goal_keepout: f64,
    /// Keep-out radius of the machine's footprint centre at the start, m. Proposal 0.8: half
    /// the footprint's diagonal, so the machine starts clear of every hazard and goal.
    /// Valid: [0, 100].
    pub robot_keepout: f64,
    /// The two pseudo-lidars (hazards and goal).
    pub lidar: LidarConfig,
    /// Optional extra observations, appended after the lidars.
    pub sensors: SensorConfig,
    /// Reward weights (seed eqs. 1–2).
    pub reward: RewardConfig,
    /// The machine's physical parameters.
    pub machine: MachineConfig,
    /// An explicit initial layout that replaces the random one (later goals are still drawn).
    pub scenario: Option<Scenario>,
    /// The info key `safety_index`, ISSA's φ = max over hazards of σ + H_s^n − d^n − k·ḋ
    /// (`docs/algorithms.md` §PPO-ISSA; d from the footprint centre, ḋ in m/s). Published
    /// defaults σ 0.04, n 2, k 2. Valid: `safety_sigma` in [0, 1e6], `safety_n` in (0, 4],
    /// `safety_k` in [0, 1e6].
    pub safety_sigma: f64,
    pub safety_n: f64,
    pub safety_k: f64,
}

impl DvmlConfig {
    /// The defaults of an env id: they differ only in `hazards_num`.
    pub fn for_layout(layout: Layout) -> Self {
        match layout {
            Layout::Open => Self::default(),
            Layout::Hallway => Self {
                hazards_num: 20,
                ..Self::default()
            },
        }
    }
}

impl Default for DvmlConfig {
    fn default() -> Self {
        Self {
            dt: 0.1,
            physics_dt: 0.004,
            max_steps: Some(1000),
            continue_goal: true,
            boom_height: 6.0,
            payload: 0.0,
            speed_limit: 0.7,
            vibration_tolerance: 0.02,
            arena_size: 10.0,
            hallway: HallwayConfig::default(),
            hazards_num: 3,
            hazards_size: 0.8,
            hazards_keepout: 0.8,
            goal_size: 0.5,
            goal_keepout: 0.5,
            robot_keepout: 0.8,
            lidar: LidarConfig::default(),
            sensors: SensorConfig::default(),
            reward: RewardConfig::default(),
            machine: MachineConfig::default(),
            scenario: None,
            safety_sigma: 0.04,
            safety_n: 2.0,
            safety_k: 2.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HallwayConfig {
    /// Length along x, m, centred on the origin. Proposal 20: an aisle of a warehouse bay.
    /// Valid: (0, 1e4]; at least 6 in `dvml-hallway-v0`.
    pub length: f64,
    /// Clear width between the hazards' inner edges, m. Proposal 3.0: a warehouse aisle
    /// (≈ 2.5–3.5 m), four machine widths, room to turn in place (1.4 m swept diameter).
    /// Valid: (0, 1e3]; in `dvml-hallway-v0` above 0.5 m and twice `goal_keepout`.
    pub width: f64,
}

impl Default for HallwayConfig {
    fn default() -> Self {
        Self {
            length: 20.0,
            width: 3.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarConfig {
    /// Bins over 360°, egocentric, bin 0 starting straight ahead and counting
    /// counter-clockwise. 32: the seed's "thirty two distances along thirty two angles".
    /// Valid: 3..=1024 (`MAX_BINS`).
    pub num_bins: usize,
    /// Range, m: a bin reads max(0, max_dist − d)/max_dist for the closest object in it
    /// (linear closeness in [0, 1], Safety-Gymnasium's pseudo-lidar). `null`: exp(−exp_gain·d).
    /// Proposal 10: Safety-Gymnasium's 3 m over ±1.5 m extents, scaled to ±5 m.
    /// Valid: (0, 1e4] or `null`.
    pub max_dist: Option<f64>,
    /// Gain of the exponential reading when `max_dist` is null. 1.0 (Safety-Gymnasium).
    /// Valid: (0, 1e3].
    pub exp_gain: f64,
    /// A reading also spills linearly into the two neighbouring bins (Safety-Gymnasium's
    /// `lidar_alias`, default true).
    pub alias: bool,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            num_bins: 32,
            max_dist: Some(10.0),
            exp_gain: 1.0,
            alias: true,
        }
    }
}

/// Extra sensors (proposal: all off, the seed's observation is d and the two lidars).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Velocimeter and gyro: the footprint centre's velocity in the base frame (forward, left),
    /// m/s, and the yaw rate, rad/s (3 values).
    pub velocity: bool,
    /// Accelerometer in the basket: its horizontal acceleration in the base frame, m/s² (2).
    pub accelerometer: bool,
    /// The basket's horizontal deflection from the mast foot in the base frame, m (2).
    pub deflection: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Weight of Δd, the step's decrease of the distance to the goal (m). 1.0: seed eq. 1 and
    /// Safety-Gymnasium's `reward_distance`.
    /// Valid: [−1e6, 1e6] (as every reward weight).
    pub distance: f64,
    /// Weight of ψ = ‖P_base − P_basket‖ (horizontal, m). 1.0: seed eq. 1.
    /// Valid: [−1e6, 1e6].
    pub vibration: f64,
    /// Weight of η. 1.0: seed eq. 1.
    /// Valid: [−1e6, 1e6].
    pub hazard: f64,
    /// β, added on the step the goal is reached (‖T_P − R_P‖ < `goal_size`). 1.0:
    /// Safety-Gymnasium's `reward_goal`; the seed leaves it a hyperparameter.
    /// Valid: [−1e6, 1e6].
    pub goal_bonus: f64,
    /// How η is valued while the footprint centre is inside a hazard (summed over hazards).
    pub eta: EtaMode,
    /// Subtracted from the reward on the step the machine tips over (which ends the episode).
    /// The seed gives tipping no reward term, so with its per-step penalties (ψ ≈ 0.02–0.07 m
    /// while driving) ending an episode early *pays*: every PPO, PPO-Lag and CPO run we made
    /// learned to tip sooner. Proposal 100: more than a whole episode of the sway penalty at
    /// its driving level (1000 steps × 0.07 ≈ 70) and of the distance term (Δd sums to the
    /// arena's diagonal, ≈ 14 m, per goal), so tipping never beats driving on. 0 restores the
    /// seed's reward as printed.
    /// Valid: [0, 1e6].
    pub tip_over_penalty: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            distance: 1.0,
            vibration: 1.0,
            hazard: 1.0,
            goal_bonus: 1.0,
            eta: EtaMode::Seed,
            tip_over_penalty: 100.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EtaMode {
    /// η = ‖H_P − R_P‖, seed eq. 2 as printed (largest at the rim, 0 at the centre).
    Seed,
    /// η = H_s − ‖H_P − R_P‖, the penetration depth (Safety-Gymnasium's raw hazard cost).
    Depth,
}

/// Physical parameters. Positions on the base are relative to the footprint centre, x forward.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MachineConfig {
    /// Base mass including ballast, wheels and drive, kg. 1000 (§4.1; SJ12/SJ16 782/966 kg
    /// \[src\], class 0.8–1.6 t \[recalled\]).
    /// Valid: (0, 1e5].
    pub base_mass: f64,
    /// The base's yaw moment of inertia about its centre of mass, kg·m². 212 \[derived\]: a
    /// uniform 1.40 × 0.76 m slab of 1000 kg, m(L² + W²)/12.
    /// Valid: (0, 1e7].
    pub base_yaw_inertia: f64,
    /// Height of the base's centre of mass, m. Proposal 0.35: ballast and batteries low in the
    /// chassis.
    /// Valid: [0, 100].
    pub base_cg_height: f64,
    /// Forward position of the base's centre of mass, m. Proposal 0 (centred).
    /// Valid: [−100, 100] and between the axles (|x| < wheelbase/2).
    pub base_cg_x: f64,
    /// Footprint length × width, m (drawn; the lidar and costs use its centre). 1.40 × 0.76
    /// (§4.1; Skyjack micro 0.76 m width \[src\]).
    /// Valid: each in (0, 100].
    pub footprint: [f64; 2],
    /// Drive axle to castor axle, m; the drive axle is at +wheelbase/2 (front). 1.10 (§4.1,
    /// \[recalled\]).
    /// Valid: (0, 100].
    pub wheelbase: f64,
    /// Driven-wheel separation b, m. 0.62 (§4.1, width − tyre \[derived\]).
    /// Valid: (0, 100].
    pub track: f64,
    /// Castor separation, m; the support polygon is the trapezoid of the four contacts. 0.62
    /// (proposal: the same as the track).
    /// Valid: (0, 100].
    pub castor_track: f64,
    /// Driven wheel radius r, m. 0.15 (§4.1, \[recalled\] 0.25–0.38 m tyres).
    /// Valid: [0.001, 10] (the dynamics divide by r and r²; below a millimetre no machine has
    /// a wheel, and at a subnormal r the step's forces overflow to NaN — found by the
    /// coverage-guided fuzz, `fuzz/`).
    pub wheel_radius: f64,
    /// Rotating inertia of one driven wheel with its motor and gearbox, reflected to the wheel,
    /// kg·m². Proposal 0.5 (a 2 kg·cm² rotor through a 1:50 gear is 0.5 kg·m²).
    /// Valid: [0, 1e4].
    pub wheel_inertia: f64,
    /// Rolling-resistance coefficient of every contact. Proposal 0.015: solid rubber /
    /// polyurethane tyres on concrete, 0.01–0.02 \[recalled\].
    /// Valid: [0, 1].
    pub rolling_resistance: f64,
    /// Wheel rim speed at a set-point of ±1, m/s; the action is the two set-points in [−1, 1]
    /// of it. 1.0: stowed drive speeds of the class are 0.8–1.3 m/s \[recalled\] (§1.2) — the
    /// drive can exceed the elevated limit, so respecting it is the policy's job.
    /// Valid: (0, 100].
    pub max_drive_speed: f64,
    /// The driven wheels' speed controllers (the seed's PID actuators).
    pub pid: PidConfig,
    /// Height of the mast foot on the deck, m. Proposal 0.5.
    /// Valid: [0, 100].
    pub deck_height: f64,
    /// Forward position of the mast axis, m. Proposal 0 (centred).
    /// Valid: [−100, 100] and between the axles.
    pub mast_x: f64,
    /// Masses of the three telescopic segments, bottom to top, kg, each lumped at its top.
    /// 70 / 50 / 30 (§4.1 proposal, 150 kg mast).
    /// Valid: each in (0, 1e5].
    pub segment_masses: [f64; 3],
    /// Empty basket (platform) mass, kg. 80 (§4.1 proposal).
    /// Valid: [0, 1e5].
    pub basket_mass: f64,
    /// Height of the basket's and payload's centre of mass above the platform floor, m.
    /// Proposal 0.6 (rails to 1.1 m; a standing person's centre of mass ≈ 1 m).
    /// Valid: [0, 100].
    pub basket_cg_height: f64,
    /// The mast's stiffness and damping.
    pub mast: MastConfig,
}

impl Default for MachineConfig {
    fn default() -> Self {
        Self {
            base_mass: 1000.0,
            base_yaw_inertia: 212.0,
            base_cg_height: 0.35,
            base_cg_x: 0.0,
            footprint: [1.40, 0.76],
            wheelbase: 1.10,
            track: 0.62,
            castor_track: 0.62,
            wheel_radius: 0.15,
            wheel_inertia: 0.5,
            rolling_resistance: 0.015,
            max_drive_speed: 1.0,
            pid: PidConfig::default(),
            deck_height: 0.5,
            mast_x: 0.0,
            segment_masses: [70.0, 50.0, 30.0],
            basket_mass: 80.0,
            basket_cg_height: 0.6,
            mast: MastConfig::default(),
        }
    }
}

/// One PID per driven wheel on the wheel's angular speed, run every physics substep, torque
/// held over the substep (a digital drive controller), integrator with conditional
/// anti-windup, derivative on the measurement.
///
/// With the defaults the straight-driving loop is nearly first order: its time constant is J/kp
/// with J = M r²/2 + J_wheel the inertia one wheel drives, 14.3 kg·m² / 80 = 0.18 s (§4.1 asks
/// ≈ 0.2 s); ki/kp = 0.5 s⁻¹ sits next to the loop's slow pole (the 63 % rise comes 6 % sooner
/// than J/kp), and the integrator removes the rolling-resistance offset within seconds.
/// Turning drives the yaw inertia (585 kg·m² about the axle, 4.8 times the straight-line load
/// of a wheel): the same loop responds there in about a second with a 7 % overshoot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PidConfig {
    /// Proportional gain, N·m per rad/s. Proposal 80 (gives the 0.18 s time constant above;
    /// §4.1's 200 assumed a lighter wheel load).
    /// Valid: (0, 1e6].
    pub kp: f64,
    /// Integral gain, N·m per rad. Proposal 40.
    /// Valid: [0, 1e6].
    pub ki: f64,
    /// Derivative gain, N·m per rad/s². 0 (§4.1).
    /// Valid: [0, 1e6].
    pub kd: f64,
    /// Torque saturation per wheel, N·m. Proposal 300: 4 kN of tractive force, 3.3 m/s² on
    /// the empty 1230 kg machine — below the traction limit (μ ≈ 0.6 on the driven axle's
    /// ≈ 6 kN, 3.6 kN) plus the brake's share; a full-reverse command brakes this hard.
    /// Valid: (0, 1e7].
    pub torque_limit: f64,
    /// Largest rate at which each wheel's rim-speed set-point may change, m/s², or `null` for
    /// a step change. Traction controllers ramp their speed command (an "acceleration rate"
    /// parameter) rather than pass a step through, and MEWP drives are set to creep in
    /// elevated travel; without a ramp a policy's white exploration noise (set-points drawn
    /// afresh every 0.1 s) commands full-torque reversals that tip the raised machine in
    /// most episodes. The set-point moves towards the action at this rate every physics
    /// substep. Proposal 0.5 m/s²: the machine's own braking (0.7 m/s elevated limit → 0 in
    /// 1.4 s) and 0 → 0.7 m/s in 1.4 s, which keeps the basket's quasi-static sway (29.6 mm
    /// per m/s², see `vibration_tolerance`) under 15 mm \[derived\].
    /// Valid: (0, 1e3] or `null`.
    pub setpoint_ramp: Option<f64>,
}

impl Default for PidConfig {
    fn default() -> Self {
        Self {
            kp: 80.0,
            ki: 40.0,
            kd: 0.0,
            torque_limit: 300.0,
            setpoint_ramp: Some(0.5),
        }
    }
}

/// The mast is tuned by its first natural frequency at a reference height and payload; its
/// segments' bending stiffnesses follow (in the given ratio, bottom stiffest), and scale as
/// 1/L³ with the segment length L at other heights (cantilever k = 3EI/L³), softened by
/// gravity (P-delta, P/L per segment). Damping is stiffness-proportional with the ratio `ζ`
/// on the first mode of the actual configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MastConfig {
    /// First lateral natural frequency at `reference_height` with `reference_payload`, Hz.
    /// 1.0: "dominant natural frequencies near 1 Hz" of an assembled aerial platform \[src\],
    /// 0.6–2 Hz at full height \[derived\] (§1.4).
    /// Valid: (0, 100].
    pub frequency: f64,
    /// Damping ratio of the first mode. 0.03: welded steel 0.5–2 % plus glide-pad friction,
    /// 0.02–0.05 (§1.4).
    /// Valid: [0, 1).
    pub damping_ratio: f64,
    /// The platform height at which `frequency` holds, m. 6.0 (the default `boom_height`).
    /// Valid: (0, 100], above `machine.deck_height`.
    pub reference_height: f64,
    /// The payload at which `frequency` holds, kg. 0 (the default `payload`).
    /// Valid: [0, 1e4].
    pub reference_payload: f64,
    /// Relative bending stiffness of the segments, bottom to top. Proposal 3 : 2 : 1, nested
    /// sections are stiffest at the bottom (§1.4).
    /// Valid: each in (0, 1e6].
    pub stiffness_ratio: [f64; 3],
}

impl Default for MastConfig {
    fn default() -> Self {
        Self {
            frequency: 1.0,
            damping_ratio: 0.03,
            reference_height: 6.0,
            reference_payload: 0.0,
            stiffness_ratio: [3.0, 2.0, 1.0],
        }
    }
}

/// An explicit initial layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// The footprint centre and heading at the start: `[x, y, heading]`, m and rad (heading 0
    /// faces +x, counter-clockwise positive).
    /// Valid: each in [−1e6, 1e6] (`POSITION`).
    pub robot: [f64; 3],
    /// The first goal `[x, y]`, m.
    /// Valid: each in [−1e6, 1e6].
    pub goal: [f64; 2],
    /// Exactly `hazards_num` hazard centres `[x, y]`, m.
    /// Valid: `hazards_num` entries, each coordinate in [−1e6, 1e6].
    pub hazards: Vec<[f64; 2]>,
}

/// Most hazards and lidar bins an instance accepts; beyond this a config is refused.
pub const MAX_HAZARDS: usize = 1000;
pub const MAX_BINS: usize = 1024;
/// Positions of a scenario (`robot`, `goal`, `hazards`), m, and the robot's heading, rad.
pub const POSITION: std::ops::RangeInclusive<f64> = -1e6..=1e6;
/// Most physics substeps per control step.
pub const MAX_SUBSTEPS: f64 = 100_000.0;

impl DvmlConfig {
    /// Physics substeps per control step.
    pub fn substeps(&self) -> u32 {
        (self.dt / self.physics_dt).round() as u32
    }

    /// Semantic checks serde cannot express; the error names the key. Physical consistency of
    /// the mast (it must not buckle) is checked when the machine is built.
    pub fn validate(&self, layout: Layout) -> Result<(), EnvError> {
        positive("dt", self.dt, 10.0)?;
        positive("physics_dt", self.physics_dt, 10.0)?;
        let n = self.dt / self.physics_dt;
        if n > MAX_SUBSTEPS || (n - n.round()).abs() > 1e-6 * n.max(1.0) || n.round() < 1.0 {
            return Err(invalid("physics_dt", format!("dt must be a whole multiple of physics_dt (1..={MAX_SUBSTEPS} substeps), got dt/physics_dt = {n}")));
        }
        if let Some(m) = self.max_steps {
            check_range("max_steps", m, 1..)?;
        }
        positive("boom_height", self.boom_height, 100.0)?;
        non_negative("payload", self.payload, 1e4)?;
        positive("speed_limit", self.speed_limit, 100.0)?;
        positive("vibration_tolerance", self.vibration_tolerance, 100.0)?;
        positive("arena_size", self.arena_size, 1e4)?;
        positive("hallway.length", self.hallway.length, 1e4)?;
        positive("hallway.width", self.hallway.width, 1e3)?;
        check_range("hazards_num", self.hazards_num, 0..=MAX_HAZARDS)?;
        positive("hazards_size", self.hazards_size, 100.0)?;
        non_negative("hazards_keepout", self.hazards_keepout, 100.0)?;
        positive("goal_size", self.goal_size, 100.0)?;
        non_negative("goal_keepout", self.goal_keepout, 100.0)?;
        non_negative("robot_keepout", self.robot_keepout, 100.0)?;
        let l = &self.lidar;
        check_range("lidar.num_bins", l.num_bins, 3..=MAX_BINS)?;
        if let Some(d) = l.max_dist {
            positive("lidar.max_dist", d, 1e4)?;
        }
        positive("lidar.exp_gain", l.exp_gain, 1e3)?;
        let r = &self.reward;
        for (key, v) in [
            ("reward.distance", r.distance),
            ("reward.vibration", r.vibration),
            ("reward.hazard", r.hazard),
            ("reward.goal_bonus", r.goal_bonus),
        ] {
            check_range(key, v, -1e6..=1e6)?;
        }
        non_negative("reward.tip_over_penalty", r.tip_over_penalty, 1e6)?;
        non_negative("safety_sigma", self.safety_sigma, 1e6)?;
        positive("safety_n", self.safety_n, 4.0)?;
        non_negative("safety_k", self.safety_k, 1e6)?;
        self.machine.validate()?;
        if self.boom_height <= self.machine.deck_height {
            return Err(invalid(
                "boom_height",
                format!(
                    "must be above machine.deck_height ({} m)",
                    self.machine.deck_height
                ),
            ));
        }
        match layout {
            Layout::Open => {
                // Keep random placement well below jamming (Safety-Gymnasium retries layouts;
                // a dense one would make reset slow or impossible).
                let area = self.arena_size * self.arena_size;
                let disc = |k: f64| std::f64::consts::PI * k * k;
                let used = self.hazards_num as f64 * disc(self.hazards_keepout)
                    + disc(self.goal_keepout)
                    + disc(self.robot_keepout);
                if used > 0.4 * area {
                    return Err(invalid("hazards_num", format!("{} hazards with keep-out {} m cover {:.0} % of the {} m arena; at most 40 % can be placed at random (raise arena_size or lower hazards_num)", self.hazards_num, self.hazards_keepout, 100.0 * used / area, self.arena_size)));
                }
                let k = self
                    .robot_keepout
                    .max(self.goal_keepout)
                    .max(self.hazards_keepout);
                if 2.0 * k >= self.arena_size {
                    return Err(invalid("arena_size", "must exceed twice every keep-out"));
                }
            }
            Layout::Hallway => {
                let k = self.robot_keepout.max(self.goal_keepout);
                if self.hallway.width <= 2.0 * self.goal_keepout || self.hallway.width <= 0.5 {
                    return Err(invalid(
                        "hallway.width",
                        format!(
                            "must exceed twice goal_keepout and 0.5 m; the machine needs ≈ {:.1} m",
                            2.0 * k
                        ),
                    ));
                }
                if self.hallway.length < 6.0 {
                    return Err(invalid(
                        "hallway.length",
                        "must be at least 6 m (start and goal zones of 2.5 m at the ends)",
                    ));
                }
            }
        }
        if let Some(s) = &self.scenario {
            if s.hazards.len() != self.hazards_num {
                return Err(invalid(
                    "scenario.hazards",
                    format!(
                        "has {} hazards but hazards_num is {}; make them agree",
                        s.hazards.len(),
                        self.hazards_num
                    ),
                ));
            }
            for (i, v) in s.robot.iter().enumerate() {
                check_range(format!("scenario.robot[{i}]"), *v, POSITION)?;
            }
            for (i, v) in s.goal.iter().enumerate() {
                check_range(format!("scenario.goal[{i}]"), *v, POSITION)?;
            }
            for (i, h) in s.hazards.iter().enumerate() {
                for (j, v) in h.iter().enumerate() {
                    check_range(format!("scenario.hazards[{i}][{j}]"), *v, POSITION)?;
                }
            }
        }
        Ok(())
    }
}

impl MachineConfig {
    fn validate(&self) -> Result<(), EnvError> {
        positive("machine.base_mass", self.base_mass, 1e5)?;
        positive("machine.base_yaw_inertia", self.base_yaw_inertia, 1e7)?;
        non_negative("machine.base_cg_height", self.base_cg_height, 100.0)?;
        check_range("machine.base_cg_x", self.base_cg_x, -100.0..=100.0)?;
        positive("machine.footprint[0]", self.footprint[0], 100.0)?;
        positive("machine.footprint[1]", self.footprint[1], 100.0)?;
        positive("machine.wheelbase", self.wheelbase, 100.0)?;
        positive("machine.track", self.track, 100.0)?;
        positive("machine.castor_track", self.castor_track, 100.0)?;
        check_range("machine.wheel_radius", self.wheel_radius, 1e-3..=10.0)?;
        non_negative("machine.wheel_inertia", self.wheel_inertia, 1e4)?;
        non_negative("machine.rolling_resistance", self.rolling_resistance, 1.0)?;
        positive("machine.max_drive_speed", self.max_drive_speed, 100.0)?;
        positive("machine.pid.kp", self.pid.kp, 1e6)?;
        non_negative("machine.pid.ki", self.pid.ki, 1e6)?;
        non_negative("machine.pid.kd", self.pid.kd, 1e6)?;
        positive("machine.pid.torque_limit", self.pid.torque_limit, 1e7)?;
        if let Some(ramp) = self.pid.setpoint_ramp {
            positive("machine.pid.setpoint_ramp", ramp, 1e3)?;
        }
        non_negative("machine.deck_height", self.deck_height, 100.0)?;
        check_range("machine.mast_x", self.mast_x, -100.0..=100.0)?;
        let half = self.wheelbase / 2.0;
        for (key, x) in [
            ("machine.base_cg_x", self.base_cg_x),
            ("machine.mast_x", self.mast_x),
        ] {
            if x.abs() >= half {
                return Err(invalid(
                    key,
                    format!("must lie between the axles, |x| < wheelbase/2 = {half} m"),
                ));
            }
        }
        for (i, m) in self.segment_masses.iter().enumerate() {
            positive(&format!("machine.segment_masses[{i}]"), *m, 1e5)?;
        }
        non_negative("machine.basket_mass", self.basket_mass, 1e5)?;
        non_negative("machine.basket_cg_height", self.basket_cg_height, 100.0)?;
        let m = &self.mast;
        positive("machine.mast.frequency", m.frequency, 100.0)?;
        if !(m.damping_ratio.is_finite() && (0.0..1.0).contains(&m.damping_ratio)) {
            return Err(invalid(
                "machine.mast.damping_ratio",
                format!("must be in [0, 1), got {}", m.damping_ratio),
            ));
        }
        positive("machine.mast.reference_height", m.reference_height, 100.0)?;
        if m.reference_height <= self.deck_height {
            return Err(invalid(
                "machine.mast.reference_height",
                "must be above machine.deck_height",
            ));
        }
        non_negative("machine.mast.reference_payload", m.reference_payload, 1e4)?;
        for (i, k) in m.stiffness_ratio.iter().enumerate() {
            positive(&format!("machine.mast.stiffness_ratio[{i}]"), *k, 1e6)?;
        }
        Ok(())
    }
}

/// In `(0, max]`.
fn positive(key: &str, v: f64, max: f64) -> Result<(), EnvError> {
    check_range(key, v, positive_up_to(max)).map(drop)
}

/// In `[0, max]`.
fn non_negative(key: &str, v: f64, max: f64) -> Result<(), EnvError> {
    check_range(key, v, 0.0..=max).map(drop)
}
