//! `RegulatedRoad` (intersection-v0): at 2 Hz, vehicles whose constant-speed predictions
//! conflict yield by lane priority (the rear one at equal priority).

use super::World;
use crate::driving::road::{LaneIndex, RouteStep, MAX_ROUTE};
use crate::driving::vehicle::{Kind, Vehicle};

/// `RegulatedRoad.REGULATION_FREQUENCY`, Hz.
pub const REGULATION_FREQUENCY: f64 = 2.0;
/// `RegulatedRoad.YIELD_DURATION`, s: 0, so a yielding vehicle is released at the next tick.
pub const YIELD_DURATION: f64 = 0.0;

/// `is_conflict_possible(horizon = 3, step = 0.25)`: `np.arange(0.25, 3, 0.25)`, 11 times.
pub const PREDICTION_STEPS: usize = 11;

impl World {
    /// `predict_trajectory_constant_speed(times)` of vehicle `i`: along its route (controlled
    /// vehicles), or by integrating a copy with zero acceleration and its steering (plain).
    pub fn predict(&self, i: usize) -> [([f64; 2], f64); PREDICTION_STEPS] {
        let v = &self.vehicles[i];
        let mut out = [([0.0; 2], 0.0); PREDICTION_STEPS];
        if v.kind.is_controlled() {
            let lanes = self.network.lanes();
            let s0 = lanes[v.lane].local_coordinates(v.position).0;
            // The route's lanes are looked up once for the 11 samples.
            let (route, n) = self.route_lanes(v);
            for (k, o) in out.iter_mut().enumerate() {
                let t = 0.25 + k as f64 * 0.25;
                // `RoadNetwork.position_heading_along_route(route or [lane_index], s, 0,
                // lane_index)`.
                let mut s = s0 + v.speed * t;
                let mut r = 0;
                while n - r > 1 {
                    let len = match route[r] {
                        Some(g) => lanes[g].length,
                        None => break,
                    };
                    if s <= len {
                        break;
                    }
                    s -= len;
                    r += 1;
                }
                *o = match route[r] {
                    Some(g) => (lanes[g].position(s, 0.0), lanes[g].heading_at(s)),
                    // A route through a lane id the next road lacks: highway-env raises; keep
                    // still.
                    None => (v.position, v.heading),
                };
            }
        } else {
            let mut c = *v;
            c.acceleration = 0.0;
            for o in out.iter_mut() {
                c.integrate(0.25);
                *o = (c.position, c.heading);
            }
        }
        out
    }

    /// The global lane numbers of a controlled vehicle's route steps (or of its own lane when
    /// it has no route), as `position_heading_along_route` resolves them, and their count.
    pub(super) fn route_lanes(&self, v: &Vehicle) -> ([Option<usize>; MAX_ROUTE], usize) {
        let own = [RouteStep {
            from: v.lane_index.from,
            to: v.lane_index.to,
            id: Some(v.lane_index.id),
        }];
        let route = if v.route.is_empty() {
            &own[..]
        } else {
            v.route.as_slice()
        };
        let mut out = [None; MAX_ROUTE];
        for (o, r) in out.iter_mut().zip(route) {
            let id = r.id.unwrap_or_else(|| {
                let n = self.network.lanes_on(v.lane_index.from, v.lane_index.to);
                if (v.lane_index.id as usize) < n {
                    v.lane_index.id
                } else {
                    0
                }
            });
            *o = self.network.lane_number(LaneIndex::new(r.from, r.to, id));
        }
        (out, route.len())
    }

    /// `RegulatedRoad.enforce_road_rules`: release the vehicles that yielded, then make the
    /// lower-priority (or, at equal priority, the rear) vehicle of every possible conflict
    /// yield — only non-MDP controlled vehicles do.
    pub fn enforce_road_rules(&mut self) {
        for v in self.vehicles.iter_mut() {
            if v.yielding {
                if v.yield_timer as f64 >= YIELD_DURATION * REGULATION_FREQUENCY {
                    v.target_speed = self.network.lanes()[v.lane]
                        .speed_limit
                        .unwrap_or(v.target_speed);
                    v.yielding = false;
                } else {
                    v.yield_timer += 1;
                }
            }
        }
        let n = self.vehicles.len();
        if n < 2 {
            return;
        }
        let mut cache = std::mem::take(self.cache.0.get_mut());
        cache.predictions.clear();
        cache.prediction_boxes.clear();
        for i in 0..n {
            let p = self.predict(i);
            let mut b = [
                f64::INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::NEG_INFINITY,
            ];
            for (q, _) in &p {
                b = [
                    b[0].min(q[0]),
                    b[1].min(q[1]),
                    b[2].max(q[0]),
                    b[3].max(q[1]),
                ];
            }
            cache.predictions.push(p);
            cache.prediction_boxes.push(b);
        }
        for i in 0..n - 1 {
            for j in i + 1..n {
                // Predicted paths whose boxes lie farther apart than the conflict distance
                // (with a margin far above rounding) never come close at any sample.
                let (a, b) = (&cache.prediction_boxes[i], &cache.prediction_boxes[j]);
                let gx = (a[0] - b[2]).max(b[0] - a[2]);
                let gy = (a[1] - b[3]).max(b[1] - a[3]);
                let reach = self.vehicles[i].length * (1.0 + 1e-9) + 1e-9;
                if gx > reach || gy > reach {
                    continue;
                }
                if !conflict_possible(
                    &self.vehicles[i],
                    &self.vehicles[j],
                    &cache.predictions[i],
                    &cache.predictions[j],
                ) {
                    continue;
                }
                let y = self.respect_priorities(i, j);
                let v = &mut self.vehicles[y];
                if v.kind.is_controlled() && v.kind != Kind::Mdp {
                    v.target_speed = 0.0;
                    v.yielding = true;
                    v.yield_timer = 0;
                }
            }
        }
        *self.cache.0.get_mut() = cache;
    }

    /// `respect_priorities(v1, v2)`: the index that yields.
    pub(super) fn respect_priorities(&self, i: usize, j: usize) -> usize {
        let (a, b) = (&self.vehicles[i], &self.vehicles[j]);
        let (pa, pb) = (
            self.network.lanes()[a.lane].priority,
            self.network.lanes()[b.lane].priority,
        );
        if pa > pb {
            j
        } else if pa < pb {
            i
        } else {
            let front = |v: &Vehicle, o: &Vehicle| {
                let d = v.direction();
                d[0] * (o.position[0] - v.position[0]) + d[1] * (o.position[1] - v.position[1])
            };
            if front(a, b) > front(b, a) {
                i
            } else {
                j
            }
        }
    }
}

fn conflict_possible(
    v1: &Vehicle,
    v2: &Vehicle,
    p1: &[([f64; 2], f64); PREDICTION_STEPS],
    p2: &[([f64; 2], f64); PREDICTION_STEPS],
) -> bool {
    for (&(a, ha), &(b, hb)) in p1.iter().zip(p2) {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let d2 = dx * dx + dy * dy;
        // Far beyond rounding, the square decides without the root.
        if d2 > v1.length * v1.length * (1.0 + 1e-9) || d2.sqrt() > v1.length {
            continue;
        }
        let r1 = (a, 1.5 * v1.length, 0.9 * v1.width, ha);
        let r2 = (b, 1.5 * v2.length, 0.9 * v2.width, hb);
        if has_corner_inside(r1, r2) || has_corner_inside(r2, r1) {
            return true;
        }
    }
    false
}

type Rect = ([f64; 2], f64, f64, f64);

/// `utils.has_corner_inside(rect1, rect2)`: any of rect1's 4 corners, centre or 4 edge
/// midpoints inside rect2 (tested with highway-env's `point_in_rotated_rectangle`).
fn has_corner_inside((c1, l1, w1, a1): Rect, (c2, l2, w2, a2): Rect) -> bool {
    let (hl, hw) = (l1 / 2.0, w1 / 2.0);
    let pts = [
        [-hl, -hw],
        [-hl, hw],
        [hl, hw],
        [hl, -hw],
        [0.0, 0.0],
        [-hl, 0.0],
        [hl, 0.0],
        [0.0, -hw],
        [0.0, hw],
    ];
    let (c, s) = (a1.cos(), a1.sin());
    let (c2c, c2s) = (a2.cos(), a2.sin());
    pts.iter().any(|&[x, y]| {
        let p = [c * x + -s * y + c1[0], s * x + c * y + c1[1]];
        // `r = [[c, -s], [s, c]]; ru = r.dot(point - center)`: highway-env rotates by +angle
        // here (not −angle); kept for identical decisions.
        let (dx, dy) = (p[0] - c2[0], p[1] - c2[1]);
        let ru = [c2c * dx + -c2s * dy, c2s * dx + c2c * dy];
        -l2 / 2.0 <= ru[0] && ru[0] <= l2 / 2.0 && -w2 / 2.0 <= ru[1] && ru[1] <= w2 / 2.0
    })
}
