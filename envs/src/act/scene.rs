//! The ACT scene: the ego, the other cars, their drivers, and one transition.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::config::{ActConfig, CarSpec, DriverSpec, Range};

/// Position and velocity of a car, m and m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    pub x: f64,
    pub y: f64,
    pub vx: f64,
    pub vy: f64,
}

impl Body {
    pub fn distance(&self, other: &Body) -> f64 {
        ((other.x - self.x).powi(2) + (other.y - self.y).powi(2)).sqrt()
    }
}

/// Another car: its body and the unit heading its driver accelerates along. Cars drive
/// straight; the heading only matters once a car has stopped and has no velocity to point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Car {
    pub body: Body,
    pub heading: (f64, f64),
}

/// Intelligent Driver Model parameters (Treiber, Hennecke, Helbing 2000).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Idm {
    pub v0: f64,
    pub time_headway: f64,
    pub min_gap: f64,
    pub max_accel: f64,
    pub comfort_decel: f64,
    pub delta: f64,
}

/// A driver model with its per-episode state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Driver {
    /// Constant velocity.
    Cv,
    /// Random piecewise-constant acceleration: hold 0 for `stationarity` s, then hold one of
    /// {−1, 0, +1} m/s² for `stationarity` s, and alternate.
    Basic {
        stationarity: f64,
        changing: bool,
        accel: f64,
        clock: f64,
        ticks: u32,
    },
    Idm(Idm),
}

impl Driver {
    pub const CV: u8 = 0;
    pub const BASIC: u8 = 1;
    pub const IDM: u8 = 2;

    pub fn kind(&self) -> u8 {
        match self {
            Driver::Cv => Self::CV,
            Driver::Basic { .. } => Self::BASIC,
            Driver::Idm(_) => Self::IDM,
        }
    }

    pub fn basic(stationarity: f64) -> Self {
        Driver::Basic {
            stationarity,
            changing: false,
            accel: 0.0,
            clock: 0.0,
            ticks: 0,
        }
    }

    pub fn from_spec(spec: &DriverSpec) -> Self {
        match *spec {
            DriverSpec::Cv => Driver::Cv,
            DriverSpec::Basic { stationarity } => Driver::basic(stationarity),
            DriverSpec::Idm {
                v0,
                time_headway,
                min_gap,
                max_accel,
                comfort_decel,
                delta,
            } => Driver::Idm(Idm {
                v0,
                time_headway,
                min_gap,
                max_accel,
                comfort_decel,
                delta,
            }),
        }
    }
}

/// The fixed IDM of the original (act_env.py L164-177), which it calls without a leader.
const ORIGINAL_IDM_V_DES: f64 = 29.0;
const ORIGINAL_IDM_K_SPD: f64 = 1.0;
const ORIGINAL_IDM_D_MAX: f64 = 9.0;
const ORIGINAL_IDM_A_MAX: f64 = 3.0;

/// The ego's fixed lateral position, m (original L302).
pub const EGO_X: f64 = 100.0;

/// Everything that evolves during an episode. `Clone` allocates; use [`Scene::copy_from`] on
/// scratch scenes in hot paths.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub ego: Body,
    pub cars: Vec<Car>,
    pub drivers: Vec<Driver>,
    pub rng: ChaCha8Rng,
    pub steps: u32,
}

/// The parts of the config a transition reads, copied out so the hot path touches no `Vec`.
#[derive(Debug, Clone, Copy)]
pub struct Physics {
    pub dt: f64,
    /// ½·dt², computed as the original does (0.020000000000000004 for dt = 0.2).
    pub half_dt2: f64,
    pub dist_collision: f64,
    pub idm_accel_min: f64,
    pub idm_accel_max: f64,
    pub compat: bool,
}

impl Physics {
    pub fn new(cfg: &ActConfig) -> Self {
        Self {
            dt: cfg.dt,
            half_dt2: 0.5 * (cfg.dt * cfg.dt),
            dist_collision: cfg.dist_collision,
            idm_accel_min: cfg.idm.accel_min,
            idm_accel_max: cfg.idm.accel_max,
            compat: cfg.act_compat,
        }
    }
}

fn uniform(rng: &mut ChaCha8Rng, [lo, hi]: Range) -> f64 {
    // One draw whatever the range, so fixing one parameter does not shift the others' draws.
    lo + (hi - lo) * rng.random::<f64>()
}

impl Scene {
    pub fn new(rng: ChaCha8Rng, n: usize) -> Self {
        Self {
            ego: Body {
                x: EGO_X,
                y: 0.0,
                vx: 0.0,
                vy: 0.0,
            },
            cars: Vec::with_capacity(n),
            drivers: Vec::with_capacity(n),
            rng,
            steps: 0,
        }
    }

    /// Overwrites `self` with `other` without allocating (capacities already fit).
    pub fn copy_from(&mut self, other: &Scene) {
        self.ego = other.ego;
        self.cars.clear();
        self.cars.extend_from_slice(&other.cars);
        self.drivers.clear();
        self.drivers.extend_from_slice(&other.drivers);
        self.rng = other.rng.clone();
        self.steps = other.steps;
    }

    /// Places the ego and the cars for a new episode, drawing from the scene's RNG.
    pub fn populate(&mut self, cfg: &ActConfig) {
        self.steps = 0;
        self.cars.clear();
        self.drivers.clear();
        let ego_speed = cfg
            .scenario
            .as_ref()
            .and_then(|s| s.ego_speed)
            .unwrap_or(cfg.ego_speed);
        self.ego = Body {
            x: EGO_X,
            y: 0.0,
            vx: 0.0,
            vy: ego_speed,
        };
        if let Some(scenario) = &cfg.scenario {
            for CarSpec {
                x,
                y,
                vx,
                vy,
                driver,
            } in &scenario.cars
            {
                let body = Body {
                    x: *x,
                    y: *y,
                    vx: *vx,
                    vy: *vy,
                };
                let side = if body.x <= EGO_X { 1.0 } else { -1.0 };
                self.cars.push(Car {
                    body,
                    heading: heading_of(&body, side),
                });
                self.drivers.push(Driver::from_spec(driver));
            }
            return;
        }
        let n = cfg.n_objects;
        for i in 0..n {
            // Left cars (first half) drive towards +x, right cars towards −x; all drift towards
            // the ego's half of the road in y. Ranges from act_env.py L307-321.
            let side = if i < n / 2 { 1.0 } else { -1.0 };
            let x0 = if side > 0.0 { 0.0 } else { 150.0 };
            let rng = &mut self.rng;
            let body = if cfg.act_compat {
                Body {
                    x: x0 + rng.random_range(0..50) as f64,
                    y: rng.random_range(25..190) as f64,
                    vx: side * rng.random_range(10..25) as f64,
                    vy: side * rng.random_range(0..5) as f64,
                }
            } else {
                Body {
                    x: x0 + 50.0 * rng.random::<f64>(),
                    y: uniform(rng, [25.0, 190.0]),
                    vx: side * uniform(rng, [10.0, 25.0]),
                    vy: side * uniform(rng, [0.0, 5.0]),
                }
            };
            self.cars.push(Car {
                body,
                heading: heading_of(&body, side),
            });
            let driver = self.draw_driver(cfg);
            self.drivers.push(driver);
        }
    }

    fn draw_driver(&mut self, cfg: &ActConfig) -> Driver {
        let mix = &cfg.driver_mix;
        let rng = &mut self.rng;
        let u = rng.random::<f64>() * (mix.cv + mix.basic + mix.idm);
        if u < mix.cv {
            Driver::Cv
        } else if u < mix.cv + mix.basic {
            Driver::basic(uniform(rng, cfg.basic.stationarity))
        } else {
            let r = &cfg.idm;
            let sampled = Idm {
                v0: uniform(rng, r.v0),
                time_headway: uniform(rng, r.time_headway),
                min_gap: uniform(rng, r.min_gap),
                max_accel: uniform(rng, r.max_accel),
                comfort_decel: uniform(rng, r.comfort_decel),
                delta: uniform(rng, r.delta),
            };
            // Under act_compat the parameters are unused: the original's IDM is fixed.
            Driver::Idm(sampled)
        }
    }

    /// One control step: every driver reads the pre-step state, then everything moves.
    /// `accels` is scratch of length `cars.len()`. With `ego_stops_at_zero` the ego halts instead
    /// of reversing (used by look-ahead, where a held braking action must not drive backwards).
    pub fn advance(
        &mut self,
        p: &Physics,
        ego_accel: f64,
        accels: &mut [f64],
        ego_stops_at_zero: bool,
    ) {
        for (i, accel) in accels.iter_mut().enumerate().take(self.cars.len()) {
            *accel = driver_accel(
                p,
                &mut self.drivers[i],
                i,
                &self.cars,
                &self.ego,
                &mut self.rng,
            );
        }
        let (dt, h) = (p.dt, p.half_dt2);
        // The original's exact operation order: x' = (x + dt·v) + h·a, then v' = v + dt·a.
        let e = &mut self.ego;
        if ego_stops_at_zero && e.vy + dt * ego_accel < 0.0 {
            e.y += e.vy * e.vy / (-2.0 * ego_accel);
            e.vy = 0.0;
        } else {
            e.y = (e.y + dt * e.vy) + h * ego_accel;
            e.vy += dt * ego_accel;
        }
        for (car, &a) in self.cars.iter_mut().zip(accels.iter()) {
            let b = &mut car.body;
            if p.compat {
                // Original quirk: every car accelerates along +x, whatever its direction.
                b.x = (b.x + dt * b.vx) + h * a;
                b.y = (b.y + dt * b.vy) + h * 0.0;
                b.vx += dt * a;
                b.vy += dt * 0.0;
                continue;
            }
            let (hx, hy) = car.heading;
            let speed = b.vx * hx + b.vy * hy;
            let next = speed + dt * a;
            if next < 0.0 {
                // Brakes to a halt inside the step instead of reversing.
                let travel = speed * speed / (-2.0 * a);
                b.x += travel * hx;
                b.y += travel * hy;
                b.vx = 0.0;
                b.vy = 0.0;
            } else {
                b.x = (b.x + dt * b.vx) + h * a * hx;
                b.y = (b.y + dt * b.vy) + h * a * hy;
                b.vx = next * hx;
                b.vy = next * hy;
            }
        }
        // Saturating: with `max_steps: null` a restored or very long episode must not overflow.
        self.steps = self.steps.saturating_add(1);
    }
}

fn heading_of(b: &Body, side: f64) -> (f64, f64) {
    let speed = (b.vx * b.vx + b.vy * b.vy).sqrt();
    if speed > 0.0 {
        (b.vx / speed, b.vy / speed)
    } else {
        (side, 0.0)
    }
}

/// Acceleration of car `i` along its heading (along +x under compat) from the pre-step state.
fn driver_accel(
    p: &Physics,
    driver: &mut Driver,
    i: usize,
    cars: &[Car],
    ego: &Body,
    rng: &mut ChaCha8Rng,
) -> f64 {
    match driver {
        Driver::Cv => 0.0,
        Driver::Basic {
            stationarity,
            changing,
            accel,
            clock,
            ticks,
        } => {
            let switch = if p.compat {
                // The original accumulates seconds in floating point (act_env.py L146-149), so
                // stationarity 2.0 switches every 11th call: 10 × 0.2 < 2.
                *clock += p.dt;
                *clock >= *stationarity
            } else {
                *ticks = ticks.saturating_add(1);
                *ticks as f64 >= (*stationarity / p.dt).round().max(1.0)
            };
            if switch {
                *changing = !*changing;
                *clock = 0.0;
                *ticks = 0;
                *accel = if *changing {
                    rng.random_range(-1..=1) as f64
                } else {
                    0.0
                };
            }
            *accel
        }
        Driver::Idm(idm) => {
            let b = &cars[i].body;
            if p.compat {
                let v = (b.vx * b.vx + b.vy * b.vy).sqrt();
                return ((ORIGINAL_IDM_V_DES - v) * ORIGINAL_IDM_K_SPD)
                    .clamp(-ORIGINAL_IDM_D_MAX, ORIGINAL_IDM_A_MAX);
            }
            let (hx, hy) = cars[i].heading;
            let v = b.vx * hx + b.vy * hy;
            let leader = nearest_ahead(b, (hx, hy), p.dist_collision, i, cars, ego);
            idm_accel(idm, v, leader.map(|(s, vl)| (s - p.dist_collision, v - vl)))
                .clamp(p.idm_accel_min, p.idm_accel_max)
        }
    }
}

/// The nearest vehicle (the ego included) ahead of a car along its heading, within a corridor
/// of ±`half_width` m: its distance along the heading and its speed along the heading.
fn nearest_ahead(
    me: &Body,
    (hx, hy): (f64, f64),
    half_width: f64,
    skip: usize,
    cars: &[Car],
    ego: &Body,
) -> Option<(f64, f64)> {
    let mut best: Option<(f64, f64)> = None;
    let others = cars
        .iter()
        .enumerate()
        .filter(|(j, _)| *j != skip)
        .map(|(_, c)| &c.body);
    for o in std::iter::once(ego).chain(others) {
        let (dx, dy) = (o.x - me.x, o.y - me.y);
        let ahead = dx * hx + dy * hy;
        if ahead <= 0.0 || (dx * hy - dy * hx).abs() > half_width {
            continue;
        }
        if best.is_none_or(|(s, _)| ahead < s) {
            best = Some((ahead, o.vx * hx + o.vy * hy));
        }
    }
    best
}

/// IDM acceleration for speed `v`; `leader` is (bumper gap s, approach rate Δv = v − v_leader).
/// a = a_max·[1 − (v/v₀)^δ − (s*/s)²], s* = s₀ + max(0, v·T + v·Δv / (2√(a_max·b))).
pub fn idm_accel(p: &Idm, v: f64, leader: Option<(f64, f64)>) -> f64 {
    let free = 1.0 - (v / p.v0).powf(p.delta);
    let interaction = match leader {
        None => 0.0,
        Some((gap, approach)) => {
            let desired = p.min_gap
                + (v * p.time_headway
                    + v * approach / (2.0 * (p.max_accel * p.comfort_decel).sqrt()))
                .max(0.0);
            (desired / gap.max(1e-3)).powi(2)
        }
    };
    p.max_accel * (free - interaction)
}

#[cfg(test)]
mod tests {
    use super::*;

    const ADM: Idm = Idm {
        v0: 29.0,
        time_headway: 1.5,
        min_gap: 5.0,
        max_accel: 3.0,
        comfort_decel: 2.0,
        delta: 4.0,
    };

    #[test]
    fn idm_matches_hand_computed_values() {
        // Free road at 20 m/s: 3·(1 − (20/29)^4) = 3·(1 − 0.226218…) = 2.321345…
        let free = idm_accel(&ADM, 20.0, None);
        assert!((free - 3.0 * (1.0 - (20.0f64 / 29.0).powi(4))).abs() < 1e-12);
        assert!((free - 2.321345).abs() < 1e-6, "{free}");
        // Leader 40 m ahead, closing at 5 m/s: s* = 5 + 20·1.5 + 20·5/(2√6) = 35 + 20.41241…
        // = 55.41241; a = 3·(1 − 0.226218 − (55.41241/40)²) = 3·(0.773782 − 1.919085) = −3.435910.
        let follow = idm_accel(&ADM, 20.0, Some((40.0, 5.0)));
        assert!((follow - (-3.435910)).abs() < 1e-5, "{follow}");
        // At the desired speed with a distant, equally fast leader the car barely reacts.
        let cruise = idm_accel(&ADM, 29.0, Some((1e6, 0.0)));
        assert!(cruise.abs() < 1e-6);
        // A stopped car with a stopped leader at the jam distance holds still: 3·(1 − 0 − 1) = 0.
        assert!(idm_accel(&ADM, 0.0, Some((5.0, 0.0))).abs() < 1e-12);
    }

    #[test]
    fn idm_follows_the_car_ahead_in_its_corridor_only() {
        let car = |x: f64, y: f64, vx: f64| Car {
            body: Body { x, y, vx, vy: 0.0 },
            heading: (1.0, 0.0),
        };
        let ego = Body {
            x: EGO_X,
            y: -500.0,
            vx: 0.0,
            vy: 0.0,
        };
        let cars = [
            car(0.0, 50.0, 20.0),
            car(40.0, 52.0, 15.0),
            car(20.0, 80.0, 0.0),
        ];
        // Car 1 is 40 m ahead within ±10 m; car 2 is 30 m off the corridor.
        assert_eq!(
            nearest_ahead(&cars[0].body, (1.0, 0.0), 10.0, 0, &cars, &ego),
            Some((40.0, 15.0))
        );
        // Nothing ahead of car 1.
        assert_eq!(
            nearest_ahead(&cars[1].body, (1.0, 0.0), 10.0, 1, &cars, &ego),
            None
        );
        // The ego counts as a leader when it is in the corridor.
        let ego_ahead = Body {
            x: 30.0,
            y: 45.0,
            vx: 0.0,
            vy: 20.0,
        };
        assert_eq!(
            nearest_ahead(&cars[0].body, (1.0, 0.0), 10.0, 0, &cars, &ego_ahead),
            Some((30.0, 0.0))
        );
    }
}
