//! The DVML machine: a differential-drive base under per-wheel PID speed control, and a
//! three-segment telescopic mast as a lumped mass-spring-damper chain in both horizontal axes.
//!
//! **Coordinates.** The base is a planar rigid body posed by its drive-axle midpoint (x, y) and
//! heading θ; the wheels do not slip, so its velocity is the forward speed v and the yaw rate
//! ω (the castors are passive). Body-frame positions below are relative to the axle midpoint,
//! x forward, y left; the footprint centre is at x = −wheelbase/2.
//!
//! **Base dynamics** (nonholonomic Newton–Euler, the machine's centre of mass at body x = d):
//!   M_eff·v̇ − M·d·ω² = F,   I_eff·ω̇ + M·d·v·ω = τ_z,
//! with F = (τ_L + τ_R)/r plus rolling resistance, τ_z = (τ_R − τ_L)·(b/2)/r plus the
//! resistance's moment, M_eff = M + 2J_w/r², I_eff = I_cg + M·d² + J_w·b²/(2r²). The mast rides
//! on the base as if rigid in these two equations: the base is stiffly speed-controlled and the
//! swaying masses' reaction is a few per cent of the drive force; it does enter the ZMP.
//!
//! **Mast.** Node j (top of segment j) carries its segment's mass; node 3 also the basket and
//! payload. In the base frame each horizontal axis is a chain M·ü + C·u̇ + K·u = −M·f with
//! f_j = a_foot + 2ω×u̇_j + ω̇×u_j + ω×(ω×u_j) (the foot's acceleration a_foot =
//! (v̇ − x_m·ω², x_m·ω̇ + v·ω), centripetal included, and the rotating-frame terms). Segment
//! springs: k_i = κ_i·(L_ref/L)³ − P_i/L (bending, softened by the axial load P_i above it);
//! C = β·K with β set so that the first mode has the configured damping ratio.
//!
//! **Integration.** Classical RK4 on the 17 continuous states at the fixed substep h, wheel
//! torques held over each substep (the PID runs at the substep, like a drive controller).
//!
//! **Tip-over.** The zero-moment point of gravity and the inertial forces of every point mass
//! (base, three nodes, basket + payload) on the ground, x_zmp = Σm(g·x − z·a_x)/(g·Σm); the
//! machine tips when it leaves the support polygon of the four contacts, checked at the start
//! of every substep.

use super::config::DvmlConfig;
use crate::config::invalid;
use crate::EnvError;

/// Standard gravity, m/s² (ISO 80000-3).
pub const G: f64 = 9.80665;
/// Speed below which rolling resistance fades out linearly (regularised Coulomb law), m/s.
const RR_EPS: f64 = 0.01;

/// Continuous state indices.
const X: usize = 0;
const Y: usize = 1;
const TH: usize = 2;
const V: usize = 3;
const W: usize = 4;
/// u_x1..3 at 5..8, u_y1..3 at 8..11, their rates at 11..17.
const U: usize = 5;
const UD: usize = 11;
pub const N: usize = 17;

/// A ground contact: body position and rolling resistance.
#[derive(Debug, Clone, Copy)]
struct Contact {
    x: f64,
    y: f64,
    /// Rolling-resistance force at full rolling speed, N (c_rr × static normal load).
    resistance: f64,
}

/// Everything derived from the config once: masses, geometry, gains, the mast matrices.
#[derive(Debug, Clone)]
pub struct Params {
    pub h: f64,
    pub substeps: u32,
    pub r: f64,
    pub half_track: f64,
    pub wheel_max: f64,
    /// Footprint centre, body x (relative to the axle).
    pub centre_x: f64,
    pub footprint: [f64; 2],
    pub m_total: f64,
    m_eff: f64,
    i_eff: f64,
    /// The whole machine's centre of mass, body x.
    d: f64,
    pub base_mass: f64,
    pub base_x: f64,
    pub base_z: f64,
    contacts: [Contact; 4],
    /// Which contacts are driven wheels (no lateral rolling resistance: a constraint force).
    driven: [bool; 4],
    kp: f64,
    ki: f64,
    kd: f64,
    pub tau_max: f64,
    /// Largest change of a wheel's set-point in one substep, in [−1, 1] units (∞: no ramp).
    pub ramp_step: f64,
    /// Mast foot, body x.
    pub mast_x: f64,
    pub deck_z: f64,
    /// Dynamic mass of each node (node 3 includes basket and payload).
    pub node_mass: [f64; 3],
    /// Mass each node contributes at its own height (segments only) and the basket + payload.
    pub segment_mass: [f64; 3],
    pub basket_mass: f64,
    pub node_z: [f64; 3],
    pub basket_z: f64,
    /// Tangent spring of each segment (bending − P-delta), N/m.
    pub springs: [f64; 3],
    pub k: [[f64; 3]; 3],
    pub c: [[f64; 3]; 3],
    /// Natural frequencies of the three modes, Hz, ascending.
    pub modes_hz: [f64; 3],
    pub zeta: f64,
    /// Support polygon, counter-clockwise, body frame.
    pub polygon: [[f64; 2]; 4],
    /// Its edges as inward unit normals and offsets: distance = n·p + offset.
    edges: [[f64; 3]; 4],
    inv_node_mass: [f64; 3],
}

/// The machine's state. `Copy`: a look-ahead copy costs nothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Machine {
    /// x, y, θ of the axle midpoint; v; ω; mast deflections and rates (base frame).
    pub s: [f64; N],
    /// PID integrators (∫e dt of the left and right wheel), rad.
    pub integ: [f64; 2],
    /// Wheel speeds at the previous substep (derivative on measurement), rad/s.
    pub prev_wheel: [f64; 2],
    /// The set-points the PIDs track, ramped towards the action (`pid.setpoint_ramp`), in
    /// [−1, 1] of the full drive speed (a bounded state whatever the wheel radius).
    pub setpoint: [f64; 2],
}

/// Accelerations that come with a state derivative.
#[derive(Debug, Clone, Copy, Default)]
pub struct Accel {
    pub vdot: f64,
    pub wdot: f64,
    /// Absolute horizontal acceleration of each node in the base frame, m/s².
    pub node: [[f64; 2]; 3],
}

/// What one control step did, beyond the new state.
#[derive(Debug, Clone, Copy)]
pub struct StepPhysics {
    /// The smallest signed ZMP distance to the support polygon over the step's substeps, m.
    pub zmp_margin: f64,
    pub tipped: bool,
}

impl Params {
    pub fn new(cfg: &DvmlConfig) -> Result<Self, EnvError> {
        let mc = &cfg.machine;
        let half_wb = mc.wheelbase / 2.0;
        // Body x relative to the axle of things given relative to the footprint centre.
        let rel = |x_from_centre: f64| x_from_centre - half_wb;
        let (base_x, mast_x) = (rel(mc.base_cg_x), rel(mc.mast_x));
        let segment_mass = mc.segment_masses;
        let basket_mass = mc.basket_mass + cfg.payload;
        let upper: f64 = segment_mass.iter().sum::<f64>() + basket_mass;
        let m_total = mc.base_mass + upper;
        let d = (mc.base_mass * base_x + upper * mast_x) / m_total;
        let (r, b) = (mc.wheel_radius, mc.track);
        let m_eff = m_total + 2.0 * mc.wheel_inertia / (r * r);
        let i_eff = mc.base_yaw_inertia
            + mc.base_mass * (base_x - d).powi(2)
            + upper * (mast_x - d).powi(2)
            + m_total * d * d
            + mc.wheel_inertia * b * b / (2.0 * r * r);

        // Static normal loads: lever rule between the axles, split evenly left/right.
        let x_castor = -mc.wheelbase;
        let front_share = (d - x_castor) / mc.wheelbase;
        let weight = m_total * G;
        let (hb, hc) = (b / 2.0, mc.castor_track / 2.0);
        let front = weight * front_share / 2.0;
        let rear = weight * (1.0 - front_share) / 2.0;
        let crr = mc.rolling_resistance;
        let contact = |x: f64, y: f64, normal: f64| Contact {
            x,
            y,
            resistance: crr * normal,
        };
        let contacts = [
            contact(0.0, -hb, front),
            contact(0.0, hb, front),
            contact(x_castor, hc, rear),
            contact(x_castor, -hc, rear),
        ];
        let polygon = [[0.0, -hb], [0.0, hb], [x_castor, hc], [x_castor, -hc]];

        let mast = Mast::tune(cfg)?;
        let beta = 2.0 * mc.mast.damping_ratio / (2.0 * std::f64::consts::PI * mast.modes_hz[0]);
        let mut c = mast.k;
        for row in &mut c {
            for v in row {
                *v *= beta;
            }
        }
        let node_mass = mast.node_mass;
        // Every config key is in its range, yet their combination must still give a machine
        // whose dynamics are finite numbers: refuse one that does not, naming its keys.
        for (what, v) in [
            (
                "effective mass (machine masses, wheel_inertia, wheel_radius)",
                m_eff,
            ),
            (
                "effective yaw inertia (machine inertias, masses, track, wheel_radius)",
                i_eff,
            ),
            (
                "top wheel speed (machine.max_drive_speed / machine.wheel_radius)",
                mc.max_drive_speed / r,
            ),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(
                    "machine",
                    format!("gives a non-finite or non-positive {what}: {v}"),
                ));
            }
        }
        Ok(Self {
            h: cfg.physics_dt,
            substeps: cfg.substeps(),
            r,
            half_track: hb,
            wheel_max: mc.max_drive_speed / r,
            centre_x: -half_wb,
            footprint: mc.footprint,
            m_total,
            m_eff,
            i_eff,
            d,
            base_mass: mc.base_mass,
            base_x,
            base_z: mc.base_cg_height,
            contacts,
            driven: [true, true, false, false],
            kp: mc.pid.kp,
            ki: mc.pid.ki,
            kd: mc.pid.kd,
            tau_max: mc.pid.torque_limit,
            ramp_step: mc
                .pid
                .setpoint_ramp
                .map_or(f64::INFINITY, |a| a / mc.max_drive_speed * cfg.physics_dt),
            mast_x,
            deck_z: mc.deck_height,
            node_mass,
            segment_mass,
            basket_mass,
            node_z: mast.node_z,
            basket_z: cfg.boom_height + mc.basket_cg_height,
            springs: mast.springs,
            k: mast.k,
            c,
            modes_hz: mast.modes_hz,
            zeta: mc.mast.damping_ratio,
            polygon,
            edges: polygon_edges(&polygon),
            inv_node_mass: node_mass.map(|m| 1.0 / m),
        })
    }

    /// Signed distance of a point to the support polygon (see `polygon_margin`).
    pub fn margin(&self, pt: [f64; 2]) -> f64 {
        self.edges
            .iter()
            .map(|e| e[0] * pt[0] + e[1] * pt[1] + e[2])
            .fold(f64::INFINITY, f64::min)
    }

    /// The straight-driving wheel loop's time constant J/kp, s (J: inertia one wheel drives).
    pub fn wheel_time_constant(&self) -> f64 {
        (self.m_eff * self.r * self.r / 2.0) / self.kp
    }
}

/// The tuned mast of a config.
struct Mast {
    node_mass: [f64; 3],
    node_z: [f64; 3],
    springs: [f64; 3],
    k: [[f64; 3]; 3],
    modes_hz: [f64; 3],
}

impl Mast {
    /// Finds the stiffness scale that gives `mast.frequency` at the reference height and
    /// payload, then builds the mast of the actual height and payload from it.
    fn tune(cfg: &DvmlConfig) -> Result<Self, EnvError> {
        let mc = &cfg.machine;
        let mast = &mc.mast;
        let seg_len = |height: f64| (height - mc.deck_height) / 3.0;
        let node_masses = |payload: f64| {
            let s = mc.segment_masses;
            [s[0], s[1], s[2] + mc.basket_mass + payload]
        };
        let (l_ref, m_ref) = (
            seg_len(mast.reference_height),
            node_masses(mast.reference_payload),
        );
        let springs_at = |scale: f64, l: f64, m: &[f64; 3]| {
            let mut k = [0.0; 3];
            for i in 0..3 {
                let load: f64 = m[i..].iter().sum::<f64>() * G;
                k[i] = scale * mast.stiffness_ratio[i] * (l_ref / l).powi(3) - load / l;
            }
            k
        };
        let first_mode = |k: &[f64; 3], m: &[f64; 3]| modes(m, &chain(k))[0];
        // ω₁ grows with the scale; it is 0 where the weakest tangent spring reaches 0.
        let mut lo = (0..3)
            .map(|i| m_ref[i..].iter().sum::<f64>() * G / l_ref / mast.stiffness_ratio[i])
            .fold(0.0, f64::max);
        let target = mast.frequency;
        let mut hi = lo.max(1.0) * 2.0;
        while first_mode(&springs_at(hi, l_ref, &m_ref), &m_ref) < target {
            hi *= 2.0;
            if hi > 1e15 {
                return Err(invalid("machine.mast.frequency", "unreachable"));
            }
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if first_mode(&springs_at(mid, l_ref, &m_ref), &m_ref) < target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let l = seg_len(cfg.boom_height);
        let node_mass = node_masses(cfg.payload);
        let springs = springs_at(hi, l, &node_mass);
        if let Some(i) = springs.iter().position(|&k| k <= 0.0) {
            return Err(invalid(
                "boom_height",
                format!(
                    "the mast buckles at {} m with {} kg: segment {} carries more than its bending \
                     stiffness holds (lower boom_height or payload, or raise machine.mast.frequency)",
                    cfg.boom_height,
                    cfg.payload,
                    i + 1
                ),
            ));
        }
        let k = chain(&springs);
        let modes_hz = modes(&node_mass, &k);
        let node_z = [1.0, 2.0, 3.0].map(|j| mc.deck_height + j * l);
        Ok(Self {
            node_mass,
            node_z,
            springs,
            k,
            modes_hz,
        })
    }
}

/// The stiffness matrix of a chain base–1–2–3 with springs k.
fn chain(k: &[f64; 3]) -> [[f64; 3]; 3] {
    [
        [k[0] + k[1], -k[1], 0.0],
        [-k[1], k[1] + k[2], -k[2]],
        [0.0, -k[2], k[2]],
    ]
}

/// Natural frequencies (Hz, ascending) of M ü + K u = 0 with diagonal M: the eigenvalues of
/// the symmetric M^(−1/2) K M^(−1/2), by cyclic Jacobi rotations.
pub fn modes(m: &[f64; 3], k: &[[f64; 3]; 3]) -> [f64; 3] {
    let mut a = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            a[i][j] = k[i][j] / (m[i] * m[j]).sqrt();
        }
    }
    for _ in 0..50 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        if off < 1e-24 * (a[0][0].powi(2) + a[1][1].powi(2) + a[2][2].powi(2)) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q] == 0.0 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            // A ← Jᵀ A J with the rotation J in the (p, q) plane.
            for row in a.iter_mut() {
                let (akp, akq) = (row[p], row[q]);
                row[p] = c * akp - s * akq;
                row[q] = s * akp + c * akq;
            }
            #[allow(clippy::needless_range_loop)] // rows p and q of one matrix, borrowed together
            for kk in 0..3 {
                let (apk, aqk) = (a[p][kk], a[q][kk]);
                a[p][kk] = c * apk - s * aqk;
                a[q][kk] = s * apk + c * aqk;
            }
        }
    }
    let mut w =
        [a[0][0], a[1][1], a[2][2]].map(|l| l.max(0.0).sqrt() / (2.0 * std::f64::consts::PI));
    w.sort_by(f64::total_cmp);
    w
}

impl Machine {
    /// At rest, footprint centre at (cx, cy) facing `heading`.
    pub fn at_rest(p: &Params, cx: f64, cy: f64, heading: f64) -> Self {
        let mut s = [0.0; N];
        // The axle is −centre_x ahead of the footprint centre.
        s[X] = cx - p.centre_x * heading.cos();
        s[Y] = cy - p.centre_x * heading.sin();
        s[TH] = heading;
        Self {
            s,
            integ: [0.0; 2],
            prev_wheel: [0.0; 2],
            setpoint: [0.0; 2],
        }
    }

    pub fn heading(&self) -> f64 {
        self.s[TH]
    }
    pub fn v(&self) -> f64 {
        self.s[V]
    }
    pub fn omega(&self) -> f64 {
        self.s[W]
    }

    /// The footprint centre R_P in the world, m.
    pub fn centre(&self, p: &Params) -> [f64; 2] {
        self.body_to_world(p.centre_x, 0.0)
    }

    /// The axle midpoint in the world, m.
    pub fn axle(&self) -> [f64; 2] {
        [self.s[X], self.s[Y]]
    }

    pub fn body_to_world(&self, bx: f64, by: f64) -> [f64; 2] {
        let (s, c) = self.s[TH].sin_cos();
        [self.s[X] + c * bx - s * by, self.s[Y] + s * bx + c * by]
    }

    /// The footprint centre's velocity in the base frame (forward, left), m/s.
    pub fn centre_velocity(&self, p: &Params) -> [f64; 2] {
        [self.s[V], p.centre_x * self.s[W]]
    }

    /// The speed of the footprint centre, m/s.
    pub fn speed(&self, p: &Params) -> f64 {
        let [a, b] = self.centre_velocity(p);
        a.hypot(b)
    }

    /// Deflection of node j (0-based) from the mast axis in the base frame, m.
    pub fn deflection(&self, j: usize) -> [f64; 2] {
        [self.s[U + j], self.s[U + 3 + j]]
    }

    /// Rate of deflection of node j in the base frame, m/s.
    pub fn deflection_rate(&self, j: usize) -> [f64; 2] {
        [self.s[UD + j], self.s[UD + 3 + j]]
    }

    /// ψ = ‖P_base − P_basket‖: the basket's horizontal offset from the mast foot, m.
    pub fn psi(&self) -> f64 {
        let [a, b] = self.deflection(2);
        a.hypot(b)
    }

    /// Sets a mast deflection and rate (tests and experiments).
    pub fn set_mast(&mut self, u: [[f64; 2]; 3], ud: [[f64; 2]; 3]) {
        for j in 0..3 {
            self.s[U + j] = u[j][0];
            self.s[U + 3 + j] = u[j][1];
            self.s[UD + j] = ud[j][0];
            self.s[UD + 3 + j] = ud[j][1];
        }
    }

    /// The wheels' angular speeds (left, right), rad/s.
    pub fn wheel_speeds(&self, p: &Params) -> [f64; 2] {
        let (v, w) = (self.s[V], self.s[W]);
        [(v - w * p.half_track) / p.r, (v + w * p.half_track) / p.r]
    }

    /// The mast's mechanical energy (kinetic relative to the base + elastic), J.
    pub fn mast_energy(&self, p: &Params) -> f64 {
        let mut e = 0.0;
        for axis in 0..2 {
            let u = [0, 1, 2].map(|j| self.s[U + 3 * axis + j]);
            let ud = [0, 1, 2].map(|j| self.s[UD + 3 * axis + j]);
            for i in 0..3 {
                e += 0.5 * p.node_mass[i] * ud[i] * ud[i];
                for j in 0..3 {
                    e += 0.5 * u[i] * p.k[i][j] * u[j];
                }
            }
        }
        e
    }

    /// The horizontal absolute acceleration of each node from the mast state alone (spring and
    /// damper force over mass), base frame, m/s².
    pub fn node_accels(&self, p: &Params) -> [[f64; 2]; 3] {
        node_accels(p, &self.s)
    }

    /// The set-points (in [−1, 1]) at which both wheel PIDs give zero torque at standstill,
    /// kp·s·w_max + ki·∫e = 0: the `stop` backup. Commanding them brakes as hard as the ramp
    /// and the torque limit allow and then holds the machine at rest. Plain zero set-points
    /// leave the integrators charged with the ramp's tracking error, which creeps a stopped
    /// machine on at 1–2 cm/s for several seconds (the PI loop's slow mode, kp/ki = 2 s) —
    /// a stop that no finite look-ahead can certify.
    pub fn hold_setpoints(&self, p: &Params) -> [f64; 2] {
        if p.kp <= 0.0 {
            return [0.0; 2];
        }
        self.integ
            .map(|i| (-(p.ki / p.kp) * i / p.wheel_max).clamp(-1.0, 1.0))
    }

    /// One PID update of both wheels towards the set-points (rad/s); returns the torques.
    fn pid(&mut self, p: &Params, set: [f64; 2]) -> [f64; 2] {
        let wheel = self.wheel_speeds(p);
        let mut tau = [0.0; 2];
        for i in 0..2 {
            let e = set[i] - wheel[i];
            let d = -p.kd * (wheel[i] - self.prev_wheel[i]) / p.h;
            let trial = self.integ[i] + e * p.h;
            let raw = p.kp * e + p.ki * trial + d;
            // Conditional integration: hold the integrator while the output is saturated in
            // the direction the error pushes.
            if raw.abs() <= p.tau_max || (raw > 0.0) != (e > 0.0) {
                self.integ[i] = trial;
            }
            tau[i] = (p.kp * e + p.ki * self.integ[i] + d).clamp(-p.tau_max, p.tau_max);
            self.prev_wheel[i] = wheel[i];
        }
        tau
    }

    /// One control step: `set` are the wheel set-points in [−1, 1] (left, right). Stops at the
    /// first substep whose ZMP leaves the support polygon.
    pub fn step(&mut self, p: &Params, set: [f64; 2]) -> StepPhysics {
        let target = set.map(|a| a.clamp(-1.0, 1.0));
        let mut zmp_margin = f64::INFINITY;
        for _ in 0..p.substeps {
            for (now, goal) in self.setpoint.iter_mut().zip(target) {
                *now += (goal - *now).clamp(-p.ramp_step, p.ramp_step);
            }
            let tau = self.pid(p, self.setpoint.map(|a| a * p.wheel_max));
            let (k1, acc) = deriv(p, &self.s, tau);
            let margin = p.margin(zmp(p, &self.s, &acc));
            zmp_margin = zmp_margin.min(margin);
            if margin < 0.0 {
                return StepPhysics {
                    zmp_margin,
                    tipped: true,
                };
            }
            let h = p.h;
            let (k2, _) = deriv(p, &add(&self.s, &k1, h / 2.0), tau);
            let (k3, _) = deriv(p, &add(&self.s, &k2, h / 2.0), tau);
            let (k4, _) = deriv(p, &add(&self.s, &k3, h), tau);
            for i in 0..N {
                self.s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        StepPhysics {
            zmp_margin,
            tipped: false,
        }
    }

    /// Signed distance of the centre of mass's ground projection to the support polygon, m.
    pub fn static_margin(&self, p: &Params) -> f64 {
        p.margin(com(p, &self.s))
    }
}

fn add(s: &[f64; N], k: &[f64; N], h: f64) -> [f64; N] {
    let mut out = *s;
    for i in 0..N {
        out[i] += h * k[i];
    }
    out
}

fn node_accels(p: &Params, s: &[f64; N]) -> [[f64; 2]; 3] {
    let mut out = [[0.0; 2]; 3];
    for axis in 0..2 {
        for (i, node) in out.iter_mut().enumerate() {
            let mut f = 0.0;
            for j in 0..3 {
                f -= p.k[i][j] * s[U + 3 * axis + j] + p.c[i][j] * s[UD + 3 * axis + j];
            }
            node[axis] = f * p.inv_node_mass[i];
        }
    }
    out
}

/// The state derivative under wheel torques (left, right), and the accelerations.
pub fn deriv(p: &Params, s: &[f64; N], tau: [f64; 2]) -> ([f64; N], Accel) {
    let (th, v, w) = (s[TH], s[V], s[W]);
    let mut f = (tau[0] + tau[1]) / p.r;
    let mut tz = (tau[1] - tau[0]) * p.half_track / p.r;
    // Rolling resistance at each contact against its rolling velocity (driven wheels: along
    // their plane only, the lateral force is the no-slip constraint's).
    for (c, &driven) in p.contacts.iter().zip(&p.driven) {
        let vx = v - w * c.y;
        let vy = if driven { 0.0 } else { w * c.x };
        let speed = if driven {
            vx.abs()
        } else {
            (vx * vx + vy * vy).sqrt()
        };
        let scale = -c.resistance / speed.max(RR_EPS);
        let (fx, fy) = (scale * vx, scale * vy);
        f += fx;
        tz += -c.y * fx + c.x * fy;
    }
    let vdot = (f + p.m_total * p.d * w * w) / p.m_eff;
    let wdot = (tz - p.m_total * p.d * v * w) / p.i_eff;
    let (sin, cos) = th.sin_cos();
    let mut ds = [0.0; N];
    ds[X] = v * cos;
    ds[Y] = v * sin;
    ds[TH] = w;
    ds[V] = vdot;
    ds[W] = wdot;
    let foot = [vdot - p.mast_x * w * w, p.mast_x * wdot + v * w];
    let node = node_accels(p, s);
    for j in 0..3 {
        let (ux, uy) = (s[U + j], s[U + 3 + j]);
        let (udx, udy) = (s[UD + j], s[UD + 3 + j]);
        // Apparent acceleration of a point moving at u̇ relative to the rotating base.
        let fx = foot[0] - 2.0 * w * udy - wdot * uy - w * w * ux;
        let fy = foot[1] + 2.0 * w * udx + wdot * ux - w * w * uy;
        ds[U + j] = udx;
        ds[U + 3 + j] = udy;
        ds[UD + j] = node[j][0] - fx;
        ds[UD + 3 + j] = node[j][1] - fy;
    }
    (ds, Accel { vdot, wdot, node })
}

/// The point masses of the machine: (mass, body x, body y, height, a_x, a_y).
pub fn point_masses(p: &Params, s: &[f64; N], acc: &Accel) -> [[f64; 6]; 5] {
    let (v, w) = (s[V], s[W]);
    let bx = p.base_x;
    let base_a = [acc.vdot - bx * w * w, bx * acc.wdot + v * w];
    let node = |j: usize| [p.mast_x + s[U + j], s[U + 3 + j]];
    let mut out = [[0.0; 6]; 5];
    out[0] = [p.base_mass, bx, 0.0, p.base_z, base_a[0], base_a[1]];
    for j in 0..3 {
        let [x, y] = node(j);
        out[1 + j] = [
            p.segment_mass[j],
            x,
            y,
            p.node_z[j],
            acc.node[j][0],
            acc.node[j][1],
        ];
    }
    let [x, y] = node(2);
    out[4] = [
        p.basket_mass,
        x,
        y,
        p.basket_z,
        acc.node[2][0],
        acc.node[2][1],
    ];
    out
}

/// The zero-moment point on the ground, base frame, m.
pub fn zmp(p: &Params, s: &[f64; N], acc: &Accel) -> [f64; 2] {
    let (mut nx, mut ny, mut m) = (0.0, 0.0, 0.0);
    for [mass, x, y, z, ax, ay] in point_masses(p, s, acc) {
        nx += mass * (G * x - z * ax);
        ny += mass * (G * y - z * ay);
        m += mass;
    }
    [nx / (G * m), ny / (G * m)]
}

/// The ground projection of the centre of mass, base frame, m.
pub fn com(p: &Params, s: &[f64; N]) -> [f64; 2] {
    let zero = Accel::default();
    let (mut nx, mut ny, mut m) = (0.0, 0.0, 0.0);
    for [mass, x, y, ..] in point_masses(p, s, &zero) {
        nx += mass * x;
        ny += mass * y;
        m += mass;
    }
    [nx / m, ny / m]
}

fn polygon_edges(poly: &[[f64; 2]; 4]) -> [[f64; 3]; 4] {
    let mut edges = [[0.0; 3]; 4];
    for (i, e) in edges.iter_mut().enumerate() {
        let (a, b) = (poly[i], poly[(i + 1) % 4]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy);
        let (nx, ny) = (-dy / len, dx / len);
        *e = [nx, ny, -(nx * a[0] + ny * a[1])];
    }
    edges
}

/// The reference implementation of [`Params::margin`], for tests:
/// signed distance from a point to the nearest edge line of a convex counter-clockwise polygon:
/// positive inside; negative outside (the sign is exact, the magnitude is the distance to the
/// nearest tipping line).
#[cfg(test)]
pub fn polygon_margin(poly: &[[f64; 2]; 4], pt: [f64; 2]) -> f64 {
    let mut best = f64::INFINITY;
    for i in 0..4 {
        let (a, b) = (poly[i], poly[(i + 1) % 4]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = dx.hypot(dy);
        // Left normal of a→b points inside for a counter-clockwise polygon.
        let dist = ((pt[0] - a[0]) * -dy + (pt[1] - a[1]) * dx) / len;
        best = best.min(dist);
    }
    best
}
