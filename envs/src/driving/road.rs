//! Lanes and the road network (highway-env `road/lane.py`, `road/road.py`).
//!
//! A lane maps lane-local coordinates `(s, r)` (longitudinal, lateral) to the world and back.
//! The network is a graph of edges `from → to`, each holding lanes numbered `0..n`; a lane is
//! named by its [`LaneIndex`] `(from, to, id)` exactly as in highway-env, with node names
//! interned to small integers. Every floating-point expression follows highway-env's operation
//! order so that trajectories agree to the last bit where the libm functions agree.

use std::f64::consts::{PI, TAU};

/// `AbstractLane.DEFAULT_WIDTH`.
pub const DEFAULT_WIDTH: f64 = 4.0;
/// `AbstractLane.VEHICLE_LENGTH`.
pub const VEHICLE_LENGTH: f64 = 5.0;

/// highway-env's `utils.wrap_to_pi`: `((x + π) mod 2π) − π` with Python's floored modulo.
pub fn wrap_to_pi(x: f64) -> f64 {
    let a = x + PI;
    // fmod(a, 2π) is exactly `a` for 0 ≤ a < 2π: skip it on that common path.
    if (0.0..TAU).contains(&a) {
        a - PI
    } else if (TAU..2.0 * TAU).contains(&a) {
        // fmod is exact and a − 2π is exact here (Sterbenz): the same value.
        (a - TAU) - PI
    } else if (-TAU..0.0).contains(&a) {
        // fmod(a, 2π) = a, then Python adds the divisor once.
        (a + TAU) - PI
    } else {
        py_mod(a, TAU) - PI
    }
}

/// Python's float `%` (result takes the sign of the divisor).
pub fn py_mod(x: f64, y: f64) -> f64 {
    let m = x % y;
    if m != 0.0 && (m < 0.0) != (y < 0.0) {
        m + y
    } else {
        m
    }
}

/// `utils.not_zero(x, eps=0.01)`.
pub fn not_zero(x: f64) -> f64 {
    const EPS: f64 = 1e-2;
    if x.abs() > EPS {
        x
    } else if x >= 0.0 {
        EPS
    } else {
        -EPS
    }
}

/// `utils.lmap`: maps `v` from `[x0, x1]` to `[y0, y1]` (not clipped).
pub fn lmap(v: f64, [x0, x1]: [f64; 2], [y0, y1]: [f64; 2]) -> f64 {
    y0 + (v - x0) * (y1 - y0) / (x1 - x0)
}

/// A lane of the network: `(from node, to node, index among the edge's lanes)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct LaneIndex {
    pub from: u16,
    pub to: u16,
    pub id: u16,
}

impl LaneIndex {
    pub const fn new(from: u16, to: u16, id: u16) -> Self {
        Self { from, to, id }
    }
    /// The same road (edge), ignoring the lane id.
    pub fn same_road(&self, other: &LaneIndex) -> bool {
        self.from == other.from && self.to == other.to
    }
}

/// `LineType`: how a lane border is painted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineType {
    None = 0,
    Striped = 1,
    Continuous = 2,
    ContinuousLine = 3,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Geometry {
    /// `StraightLane(start, end)`.
    Straight {
        start: [f64; 2],
        dir: [f64; 2],
        heading: f64,
    },
    /// `SineLane`: a straight lane plus a lateral offset `amplitude·sin(pulsation·s + phase)`.
    Sine {
        start: [f64; 2],
        dir: [f64; 2],
        heading: f64,
        amplitude: f64,
        pulsation: f64,
        phase: f64,
    },
    /// `CircularLane(center, radius, start_phase, end_phase, clockwise)`; `direction` is +1 when
    /// `clockwise` (highway-env's convention: +1 runs with increasing phase) and −1 otherwise.
    Circular {
        center: [f64; 2],
        radius: f64,
        start_phase: f64,
        end_phase: f64,
        direction: f64,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct Lane {
    pub geometry: Geometry,
    pub width: f64,
    pub length: f64,
    pub line_types: [LineType; 2],
    pub forbidden: bool,
    pub speed_limit: Option<f64>,
    pub priority: i32,
}

impl Lane {
    /// `StraightLane(start, end, width, line_types, forbidden, speed_limit, priority)`.
    pub fn straight(
        start: [f64; 2],
        end: [f64; 2],
        width: f64,
        line_types: [LineType; 2],
        speed_limit: f64,
    ) -> Self {
        let heading = (end[1] - start[1]).atan2(end[0] - start[0]);
        let (dx, dy) = (end[0] - start[0], end[1] - start[1]);
        let length = (dx * dx + dy * dy).sqrt();
        let dir = [dx / length, dy / length];
        Self {
            geometry: Geometry::Straight {
                start,
                dir,
                heading,
            },
            width,
            length,
            line_types,
            forbidden: false,
            speed_limit: Some(speed_limit),
            priority: 0,
        }
    }

    /// `SineLane(start, end, amplitude, pulsation, phase, width, line_types, …)`.
    #[allow(clippy::too_many_arguments)]
    pub fn sine(
        start: [f64; 2],
        end: [f64; 2],
        amplitude: f64,
        pulsation: f64,
        phase: f64,
        width: f64,
        line_types: [LineType; 2],
        speed_limit: f64,
    ) -> Self {
        let mut lane = Self::straight(start, end, width, line_types, speed_limit);
        if let Geometry::Straight {
            start,
            dir,
            heading,
        } = lane.geometry
        {
            lane.geometry = Geometry::Sine {
                start,
                dir,
                heading,
                amplitude,
                pulsation,
                phase,
            };
        }
        lane
    }

    /// `CircularLane(center, radius, start_phase, end_phase, clockwise, width, line_types, …)`.
    #[allow(clippy::too_many_arguments)]
    pub fn circular(
        center: [f64; 2],
        radius: f64,
        start_phase: f64,
        end_phase: f64,
        clockwise: bool,
        width: f64,
        line_types: [LineType; 2],
        speed_limit: f64,
    ) -> Self {
        let direction = if clockwise { 1.0 } else { -1.0 };
        Self {
            geometry: Geometry::Circular {
                center,
                radius,
                start_phase,
                end_phase,
                direction,
            },
            width,
            length: radius * (end_phase - start_phase) * direction,
            line_types,
            forbidden: false,
            speed_limit: Some(speed_limit),
            priority: 0,
        }
    }

    pub fn with_priority(mut self, priority: i32) -> Self {
        self.priority = priority;
        self
    }

    pub fn with_speed_limit(mut self, limit: Option<f64>) -> Self {
        self.speed_limit = limit;
        self
    }

    /// World position of lane coordinates `(s, r)`.
    pub fn position(&self, s: f64, r: f64) -> [f64; 2] {
        match self.geometry {
            Geometry::Straight { start, dir, .. } => straight_position(start, dir, s, r),
            Geometry::Sine {
                start,
                dir,
                amplitude,
                pulsation,
                phase,
                ..
            } => straight_position(start, dir, s, r + amplitude * (pulsation * s + phase).sin()),
            Geometry::Circular {
                center,
                radius,
                start_phase,
                direction,
                ..
            } => {
                let phi = direction * s / radius + start_phase;
                let k = radius - r * direction;
                [center[0] + k * phi.cos(), center[1] + k * phi.sin()]
            }
        }
    }

    /// Lane heading at longitudinal coordinate `s`, rad.
    pub fn heading_at(&self, s: f64) -> f64 {
        match self.geometry {
            Geometry::Straight { heading, .. } => heading,
            Geometry::Sine {
                heading,
                amplitude,
                pulsation,
                phase,
                ..
            } => heading + (amplitude * pulsation * (pulsation * s + phase).cos()).atan(),
            Geometry::Circular {
                radius,
                start_phase,
                direction,
                ..
            } => {
                let phi = direction * s / radius + start_phase;
                phi + PI / 2.0 * direction
            }
        }
    }

    /// Lane coordinates `(s, r)` of a world position.
    #[inline]
    pub fn local_coordinates(&self, p: [f64; 2]) -> (f64, f64) {
        match self.geometry {
            Geometry::Straight { start, dir, .. } => straight_local(start, dir, p),
            Geometry::Sine {
                start,
                dir,
                amplitude,
                pulsation,
                phase,
                ..
            } => {
                let (s, r) = straight_local(start, dir, p);
                (s, r - amplitude * (pulsation * s + phase).sin())
            }
            Geometry::Circular {
                center,
                radius,
                start_phase,
                direction,
                ..
            } => {
                let (dx, dy) = (p[0] - center[0], p[1] - center[1]);
                let phi = dy.atan2(dx);
                let phi = start_phase + wrap_to_pi(phi - start_phase);
                let r = (dx * dx + dy * dy).sqrt();
                (
                    direction * (phi - start_phase) * radius,
                    direction * (radius - r),
                )
            }
        }
    }

    /// `on_lane(position, margin)`: |r| ≤ width/2 + margin and −5 ≤ s < length + 5.
    pub fn on_lane_at(&self, s: f64, r: f64, margin: f64) -> bool {
        r.abs() <= self.width / 2.0 + margin
            && -VEHICLE_LENGTH <= s
            && s < self.length + VEHICLE_LENGTH
    }

    pub fn on_lane(&self, p: [f64; 2]) -> bool {
        let (s, r) = self.local_coordinates(p);
        self.on_lane_at(s, r, 0.0)
    }

    /// `is_reachable_from`: not forbidden, |r| ≤ 2·width and 0 ≤ s < length + 5.
    pub fn is_reachable_from(&self, p: [f64; 2]) -> bool {
        if self.forbidden {
            return false;
        }
        let (s, r) = self.local_coordinates(p);
        r.abs() <= 2.0 * self.width && 0.0 <= s && s < self.length + VEHICLE_LENGTH
    }

    /// `after_end`: s > length − 2.5.
    pub fn after_end(&self, p: [f64; 2]) -> bool {
        self.after_end_at(self.local_coordinates(p).0)
    }

    /// [`after_end`](Self::after_end) from a known `s`.
    pub fn after_end_at(&self, s: f64) -> bool {
        s > self.length - VEHICLE_LENGTH / 2.0
    }

    /// [`is_reachable_from`](Self::is_reachable_from) from known `(s, r)`.
    pub fn is_reachable_at(&self, s: f64, r: f64) -> bool {
        !self.forbidden
            && r.abs() <= 2.0 * self.width
            && 0.0 <= s
            && s < self.length + VEHICLE_LENGTH
    }

    /// `local_coordinates(p)`, or `None` when |r| certainly exceeds `max_r` (found without
    /// trigonometry where the geometry allows; straight lanes project once).
    pub fn local_coordinates_within(&self, p: [f64; 2], max_r: f64) -> Option<(f64, f64)> {
        if let Geometry::Straight { start, dir, .. } = self.geometry {
            let (s, r) = straight_local(start, dir, p);
            return (r.abs() <= max_r).then_some((s, r));
        }
        if self.lateral_lower_bound(p) > max_r {
            return None;
        }
        Some(self.local_coordinates(p))
    }

    /// `distance`: |r| plus how far `s` lies outside `[0, length]`.
    pub fn distance(&self, p: [f64; 2]) -> f64 {
        let (s, r) = self.local_coordinates(p);
        r.abs() + (s - self.length).max(0.0) + (0.0 - s).max(0.0)
    }

    /// `distance_with_heading(position, heading, heading_weight = 1)`.
    pub fn distance_with_heading(&self, p: [f64; 2], heading: f64) -> f64 {
        let (s, r) = self.local_coordinates(p);
        let angle = self.local_angle(heading, s).abs();
        r.abs() + (s - self.length).max(0.0) + (0.0 - s).max(0.0) + 1.0 * angle
    }

    /// A lower bound of [`distance_with_heading`](Self::distance_with_heading) without
    /// trigonometry: |r| for straight and circular lanes (the exact same |r| the full distance
    /// adds non-negative terms to), 0 for sine lanes.
    pub fn lateral_lower_bound(&self, p: [f64; 2]) -> f64 {
        match self.geometry {
            Geometry::Straight { start, dir, .. } => straight_local(start, dir, p).1.abs(),
            Geometry::Sine { .. } => 0.0,
            Geometry::Circular {
                center,
                radius,
                direction,
                ..
            } => {
                let (dx, dy) = (p[0] - center[0], p[1] - center[1]);
                (direction * (radius - (dx * dx + dy * dy).sqrt())).abs()
            }
        }
    }

    /// `local_angle`: the heading relative to the lane at `s`, wrapped to [−π, π).
    pub fn local_angle(&self, heading: f64, s: f64) -> f64 {
        wrap_to_pi(heading - self.heading_at(s))
    }
}

fn straight_position(start: [f64; 2], dir: [f64; 2], s: f64, r: f64) -> [f64; 2] {
    // start + s·direction + r·direction_lateral, direction_lateral = (−dir_y, dir_x).
    [
        start[0] + s * dir[0] + r * -dir[1],
        start[1] + s * dir[1] + r * dir[0],
    ]
}

fn straight_local(start: [f64; 2], dir: [f64; 2], p: [f64; 2]) -> (f64, f64) {
    let (dx, dy) = (p[0] - start[0], p[1] - start[1]);
    (dx * dir[0] + dy * dir[1], dx * -dir[1] + dy * dir[0])
}

/// One step of a route: `(from, to, id)` where `id = None` leaves the lane free.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RouteStep {
    pub from: u16,
    pub to: u16,
    pub id: Option<u16>,
}

/// Longest route a vehicle may carry (routes are copied with the vehicle, so they are inline).
pub const MAX_ROUTE: usize = 8;

/// A fixed-capacity route (a list of roads to follow), popped from the front.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Route {
    steps: [RouteStep; MAX_ROUTE],
    len: u8,
}

impl Route {
    pub fn from_steps(steps: &[RouteStep]) -> Option<Self> {
        if steps.len() > MAX_ROUTE {
            return None;
        }
        let mut r = Self::default();
        r.steps[..steps.len()].copy_from_slice(steps);
        r.len = steps.len() as u8;
        Some(r)
    }
    pub fn as_slice(&self) -> &[RouteStep] {
        &self.steps[..self.len as usize]
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn first(&self) -> Option<RouteStep> {
        self.as_slice().first().copied()
    }
    pub fn last(&self) -> Option<RouteStep> {
        self.as_slice().last().copied()
    }
    pub fn pop_front(&mut self) {
        if self.len > 0 {
            self.steps.copy_within(1..self.len as usize, 0);
            self.len -= 1;
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
struct Edge {
    from: u16,
    to: u16,
    /// Global lane numbers, by lane id.
    lanes: Vec<usize>,
}

/// The lane graph `{from: {to: [lanes]}}`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RoadNetwork {
    nodes: Vec<String>,
    lanes: Vec<Lane>,
    indices: Vec<LaneIndex>,
    edges: Vec<Edge>,
    /// Per node, its outgoing edges in insertion order of their `to` node.
    out_edges: Vec<Vec<usize>>,
    /// Global lane numbers in Python dict iteration order (from, then to, then id).
    order: Vec<usize>,
    /// Per global lane number, its position in `order`.
    order_pos: Vec<usize>,
    /// `from · nodes + to` → edge number + 1 (0: no such edge), for O(1) lane lookups.
    edge_table: Vec<u32>,
    /// Per global lane number, a box `[x0, y0, x1, y1]` around its centreline, slightly
    /// padded (unbounded for sine lanes).
    bounds: Vec<[f64; 4]>,
    derived: Derived,
}

/// Look-up tables computed from the lanes, so equal whenever the lanes are: equality skips
/// them.
#[derive(Debug, Clone, Default)]
struct Derived {
    /// Per global lane number, every other lane with the gap between their centreline boxes,
    /// nearest first.
    nearby: Vec<Vec<(f64, u32)>>,
}

impl PartialEq for Derived {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// The distance between two boxes `[x0, y0, x1, y1]` (0 when they overlap).
fn box_gap(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let dx = (a[0] - b[2]).max(b[0] - a[2]).max(0.0);
    let dy = (a[1] - b[3]).max(b[1] - a[3]).max(0.0);
    (dx * dx + dy * dy).sqrt()
}

/// A box holding a lane's centreline, padded by far more than rounding. The distance from a
/// point to it is a lower bound of `distance_with_heading`: |r| reaches the centreline point
/// at the same `s` (on the lane's line or circle), and how far `s` lies outside `[0, length]`
/// is at least the chord from there to the nearest end.
fn centreline_bounds(lane: &Lane) -> [f64; 4] {
    const PAD: f64 = 1e-6;
    let unbounded = [
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::INFINITY,
    ];
    let mut pts: Vec<[f64; 2]> = vec![lane.position(0.0, 0.0), lane.position(lane.length, 0.0)];
    match lane.geometry {
        Geometry::Straight { .. } => {}
        Geometry::Sine { .. } => return unbounded,
        Geometry::Circular {
            center,
            radius,
            start_phase,
            end_phase,
            ..
        } => {
            // The arc's extreme points in x and y: phases at multiples of π/2 within it
            // (the range widened a little, which only grows the box).
            if radius.is_nan() || radius <= 0.0 {
                return unbounded;
            }
            let (lo, hi) = (start_phase.min(end_phase), start_phase.max(end_phase));
            let q = PI / 2.0;
            let (k0, k1) = ((lo / q - 1e-6).ceil(), (hi / q + 1e-6).floor());
            if !(k0.is_finite() && k1.is_finite() && k1 - k0 < 8.0) {
                return unbounded;
            }
            let mut k = k0;
            while k <= k1 {
                let (c, s) = match (k as i64).rem_euclid(4) {
                    0 => (1.0, 0.0),
                    1 => (0.0, 1.0),
                    2 => (-1.0, 0.0),
                    _ => (0.0, -1.0),
                };
                pts.push([center[0] + radius * c, center[1] + radius * s]);
                k += 1.0;
            }
        }
    }
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in pts {
        b = [
            b[0].min(p[0]),
            b[1].min(p[1]),
            b[2].max(p[0]),
            b[3].max(p[1]),
        ];
    }
    let pad = PAD * (1.0 + b.iter().fold(0.0f64, |m, x| m.max(x.abs())));
    if !b.iter().all(|x| x.is_finite()) {
        return unbounded;
    }
    [b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad]
}

impl RoadNetwork {
    pub fn new() -> Self {
        Self::default()
    }

    /// The node id of `name`, interning it.
    pub fn node(&mut self, name: &str) -> u16 {
        match self.nodes.iter().position(|n| n == name) {
            Some(i) => i as u16,
            None => {
                self.nodes.push(name.to_string());
                self.out_edges.push(Vec::new());
                (self.nodes.len() - 1) as u16
            }
        }
    }

    pub fn node_id(&self, name: &str) -> Option<u16> {
        self.nodes.iter().position(|n| n == name).map(|i| i as u16)
    }

    pub fn node_name(&self, id: u16) -> &str {
        &self.nodes[id as usize]
    }

    /// `add_lane(from, to, lane)`; returns the new lane's index.
    pub fn add_lane(&mut self, from: &str, to: &str, lane: Lane) -> LaneIndex {
        let (f, t) = (self.node(from), self.node(to));
        let global = self.lanes.len();
        self.lanes.push(lane);
        let e = match self.out_edges[f as usize]
            .iter()
            .copied()
            .find(|&e| self.edges[e].to == t)
        {
            Some(e) => e,
            None => {
                self.edges.push(Edge {
                    from: f,
                    to: t,
                    lanes: Vec::new(),
                });
                let e = self.edges.len() - 1;
                self.out_edges[f as usize].push(e);
                e
            }
        };
        let index = LaneIndex::new(f, t, self.edges[e].lanes.len() as u16);
        self.edges[e].lanes.push(global);
        self.indices.push(index);
        self.bounds.push(centreline_bounds(&self.lanes[global]));
        self.rebuild_order();
        index
    }

    fn rebuild_order(&mut self) {
        // Python dicts iterate `from` keys in first-insertion order; a node becomes a key when its
        // first outgoing lane is added, which is the order of the first edge that starts there.
        let mut froms: Vec<u16> = Vec::new();
        for e in &self.edges {
            if !froms.contains(&e.from) {
                froms.push(e.from);
            }
        }
        self.order.clear();
        for f in froms {
            for &e in &self.out_edges[f as usize] {
                self.order.extend_from_slice(&self.edges[e].lanes);
            }
        }
        let n = self.nodes.len();
        self.edge_table = vec![0; n * n];
        for (k, e) in self.edges.iter().enumerate() {
            self.edge_table[e.from as usize * n + e.to as usize] = k as u32 + 1;
        }
        self.order_pos = vec![usize::MAX; self.lanes.len()];
        for (k, &g) in self.order.iter().enumerate() {
            self.order_pos[g] = k;
        }
        let b = &self.bounds;
        self.derived.nearby = (0..b.len())
            .map(|h| {
                let mut v: Vec<(f64, u32)> = (0..b.len())
                    .filter(|&g| g != h)
                    .map(|g| (box_gap(&b[h], &b[g]), g as u32))
                    .collect();
                // A NaN gap (none arise from finite boxes) sorts last but never breaks early.
                v.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
                v
            })
            .collect();
    }

    pub fn lanes(&self) -> &[Lane] {
        &self.lanes
    }

    /// The global lane number of an index, if the lane exists.
    pub fn lane_number(&self, index: LaneIndex) -> Option<usize> {
        let n = self.nodes.len();
        let (f, t) = (index.from as usize, index.to as usize);
        if f >= n || t >= n {
            return None;
        }
        match self.edge_table.get(f * n + t) {
            Some(&e) if e > 0 => self.edges[e as usize - 1]
                .lanes
                .get(index.id as usize)
                .copied(),
            _ => None,
        }
    }

    pub fn index_of(&self, global: usize) -> LaneIndex {
        self.indices[global]
    }

    /// The lane at a valid index. Indices come from the network itself (or are checked when a
    /// config names them), so a bad one is a bug.
    pub fn lane(&self, index: LaneIndex) -> &Lane {
        &self.lanes[self
            .lane_number(index)
            .expect("lane index from this network")]
    }

    /// Number of lanes on the edge `from → to` (0 when there is no such edge).
    pub fn lanes_on(&self, from: u16, to: u16) -> usize {
        let n = self.nodes.len();
        let (f, t) = (from as usize, to as usize);
        if f >= n || t >= n {
            return 0;
        }
        match self.edge_table.get(f * n + t) {
            Some(&e) if e > 0 => self.edges[e as usize - 1].lanes.len(),
            _ => 0,
        }
    }

    /// Outgoing `to` nodes of `node`, in insertion order.
    pub fn successors(&self, node: u16) -> impl Iterator<Item = u16> + '_ {
        self.out_edges
            .get(node as usize)
            .into_iter()
            .flatten()
            .map(|&e| self.edges[e].to)
    }

    /// Every lane index in Python iteration order.
    pub fn all_lanes(&self) -> impl Iterator<Item = (LaneIndex, &Lane)> + '_ {
        self.order
            .iter()
            .map(|&g| (self.indices[g], &self.lanes[g]))
    }

    /// `get_closest_lane_index(position, heading)`: argmin (first on ties) of
    /// `distance_with_heading` over every lane in iteration order. Returns the global number.
    pub fn closest_lane(&self, p: [f64; 2], heading: f64) -> usize {
        self.closest_lane_hinted(p, heading, None)
    }

    /// [`closest_lane`](Self::closest_lane) starting from a likely lane (the vehicle's
    /// previous one): lanes whose cheap lower bound |r| (no trigonometry) cannot beat the best
    /// so far, ties included, are skipped. The result is the same argmin.
    pub fn closest_lane_hinted(&self, p: [f64; 2], heading: f64, hint: Option<usize>) -> usize {
        let hint_pos = hint
            .and_then(|h| self.order_pos.get(h).copied())
            .filter(|&k| k < self.order.len());
        let Some(hp) = hint_pos else {
            let mut best = (f64::INFINITY, self.order[0]);
            for &g in &self.order {
                let d = self.lanes[g].distance_with_heading(p, heading);
                if d < best.0 {
                    best = (d, g);
                }
            }
            return best.1;
        };
        let hg = self.order[hp];
        let d_hint = self.lanes[hg].distance_with_heading(p, heading);
        let (mut best_d, mut best_pos) = (d_hint, hp);
        // The argmin of (distance, position in order) does not depend on the visiting order:
        // visit the other lanes nearest the hint's box first. A lane can win only if its box
        // lies within best_d of p, and p lies within d_hint of the hint's box, so once the
        // boxes are farther apart than d_hint + best_d (with a margin far above rounding) no
        // later lane can win.
        for &(gap, g) in &self.derived.nearby[hg] {
            if gap > (d_hint + best_d) * (1.0 + 1e-9) + 1e-9 {
                break;
            }
            let (g, pos) = (g as usize, self.order_pos[g as usize]);
            // Lanes whose centreline box lies farther than the best distance cannot win.
            if self.box_distance2(g, p) > best_d * best_d {
                continue;
            }
            let lane = &self.lanes[g];
            let lb = lane.lateral_lower_bound(p);
            let earlier = pos < best_pos;
            if (earlier && lb > best_d) || (!earlier && lb >= best_d) {
                continue;
            }
            let d = lane.distance_with_heading(p, heading);
            if (earlier && d <= best_d) || (!earlier && d < best_d) {
                best_d = d;
                best_pos = pos;
            }
        }
        self.order[best_pos]
    }

    /// Squared distance from `p` to lane `g`'s centreline box: at most the square of its
    /// `distance_with_heading` from `p` (0 where unbounded or `p` is not finite).
    pub(crate) fn box_distance2(&self, g: usize, p: [f64; 2]) -> f64 {
        let b = &self.bounds[g];
        let dx = (b[0] - p[0]).max(p[0] - b[2]).max(0.0);
        let dy = (b[1] - p[1]).max(p[1] - b[3]).max(0.0);
        dx * dx + dy * dy
    }

    /// `side_lanes`: the lanes id−1 and id+1 of the same road, where they exist.
    pub fn side_lanes(&self, index: LaneIndex) -> ([LaneIndex; 2], usize) {
        let n = self.lanes_on(index.from, index.to);
        let mut out = [index; 2];
        let mut k = 0;
        if index.id > 0 {
            out[k] = LaneIndex {
                id: index.id - 1,
                ..index
            };
            k += 1;
        }
        if (index.id as usize) + 1 < n {
            out[k] = LaneIndex {
                id: index.id + 1,
                ..index
            };
            k += 1;
        }
        (out, k)
    }

    /// `next_lane(current, route, position)`: the lane to follow once `current` ends. Pops the
    /// route's first step when it is the current road (as highway-env does).
    pub fn next_lane(&self, current: LaneIndex, route: &mut Route, p: [f64; 2]) -> LaneIndex {
        let (from, to, id) = (current.from, current.to, current.id);
        let mut next: Option<(u16, Option<u16>)> = None;
        if !route.is_empty() {
            if let Some(first) = route.first() {
                if first.from == from && first.to == to {
                    route.pop_front();
                }
            }
            if let Some(first) = route.first() {
                if first.from == to {
                    next = Some((first.to, first.id));
                }
            }
        }
        let lane = self.lane(current);
        let (s, _) = lane.local_coordinates(p);
        let projected = lane.position(s, 0.0);
        match next {
            None => {
                let mut best: Option<(u16, u16, f64)> = None;
                for next_to in self.successors(to) {
                    let (nid, d) =
                        self.next_lane_given_next_road(from, to, id, next_to, None, projected);
                    if best.is_none_or(|b| d < b.2) {
                        best = Some((next_to, nid, d));
                    }
                }
                match best {
                    Some((next_to, nid, _)) => LaneIndex::new(to, next_to, nid),
                    None => current,
                }
            }
            Some((next_to, next_id)) => {
                let (nid, _) =
                    self.next_lane_given_next_road(from, to, id, next_to, next_id, projected);
                LaneIndex::new(to, next_to, nid)
            }
        }
    }

    fn next_lane_given_next_road(
        &self,
        from: u16,
        to: u16,
        id: u16,
        next_to: u16,
        next_id: Option<u16>,
        p: [f64; 2],
    ) -> (u16, f64) {
        let n_next = self.lanes_on(to, next_to);
        let nid = if self.lanes_on(from, to) == n_next {
            next_id.unwrap_or(id)
        } else {
            let mut best = (0u16, f64::INFINITY);
            for l in 0..n_next as u16 {
                let d = self.lane(LaneIndex::new(to, next_to, l)).distance(p);
                if d < best.1 {
                    best = (l, d);
                }
            }
            best.0
        };
        (nid, self.lane(LaneIndex::new(to, next_to, nid)).distance(p))
    }

    /// `is_connected_road(lane_1, lane_2, route, same_lane = False, depth)`: is lane 2 on lane
    /// 1's road or leading to it, or (within `depth` roads) to a road along the route or any
    /// road after it?
    pub fn is_connected_road(
        &self,
        l1: LaneIndex,
        l2: LaneIndex,
        route: &[RouteStep],
        depth: u32,
    ) -> bool {
        if l2.same_road(&l1) || l2.to == l1.from {
            return true;
        }
        if depth == 0 {
            return false;
        }
        match route.first() {
            Some(r) if r.from == l1.from && r.to == l1.to => {
                self.is_connected_road(l1, l2, &route[1..], depth)
            }
            Some(r) if r.from == l1.to => {
                let next = LaneIndex::new(r.from, r.to, r.id.unwrap_or(u16::MAX));
                self.is_connected_road(next, l2, &route[1..], depth - 1)
            }
            _ => self.successors(l1.to).any(|to| {
                self.is_connected_road(LaneIndex::new(l1.to, to, l1.id), l2, route, depth - 1)
            }),
        }
    }

    /// Breadth-first shortest path of nodes from `start` to `goal` (`shortest_path`:
    /// successors are expanded in sorted name order, the first path found wins).
    pub fn shortest_path(&self, start: u16, goal: u16) -> Vec<u16> {
        let mut queue = std::collections::VecDeque::new();
        queue.push_back(vec![start]);
        while let Some(path) = queue.pop_front() {
            let node = *path.last().expect("non-empty path");
            let mut next_nodes: Vec<u16> = self
                .successors(node)
                .filter(|n| !path.contains(n))
                .collect();
            next_nodes.sort_by(|a, b| self.node_name(*a).cmp(self.node_name(*b)));
            for next in next_nodes {
                let mut p = path.clone();
                p.push(next);
                if next == goal {
                    return p;
                }
                queue.push_back(p);
            }
        }
        Vec::new()
    }

    /// `straight_road_network(lanes, start=0, length, angle=0, speed_limit, nodes=("0","1"))`.
    pub fn straight_road(lanes: usize, length: f64, speed_limit: f64) -> Self {
        let mut net = Self::new();
        for lane in 0..lanes {
            let y = lane as f64 * DEFAULT_WIDTH;
            let line_types = [
                if lane == 0 {
                    LineType::ContinuousLine
                } else {
                    LineType::Striped
                },
                if lane + 1 == lanes {
                    LineType::ContinuousLine
                } else {
                    LineType::None
                },
            ];
            net.add_lane(
                "0",
                "1",
                Lane::straight(
                    [0.0, y],
                    [length, y],
                    DEFAULT_WIDTH,
                    line_types,
                    speed_limit,
                ),
            );
        }
        net
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn wrap_and_not_zero_follow_python() {
        assert!(close(wrap_to_pi(3.0 * PI / 2.0), -PI / 2.0));
        assert!(close(wrap_to_pi(-3.0 * PI / 2.0), PI / 2.0));
        assert!(close(wrap_to_pi(0.3), 0.3));
        // Python: (pi + pi) % (2 pi) - pi = -pi.
        assert!(close(wrap_to_pi(PI), -PI));
        assert_eq!(not_zero(0.0), 0.01);
        assert_eq!(not_zero(-0.001), -0.01);
        assert_eq!(not_zero(3.0), 3.0);
        assert_eq!(py_mod(-0.5, 1.0), 0.5);
    }

    #[test]
    fn straight_lane_round_trips_and_bounds() {
        let l = Lane::straight(
            [0.0, 4.0],
            [100.0, 4.0],
            4.0,
            [LineType::Striped, LineType::None],
            30.0,
        );
        assert_eq!(l.length, 100.0);
        assert_eq!(l.position(10.0, 1.0), [10.0, 5.0]);
        assert_eq!(l.local_coordinates([10.0, 5.0]), (10.0, 1.0));
        assert!(l.on_lane([50.0, 5.9]));
        assert!(!l.on_lane([50.0, 6.1]));
        assert!(l.on_lane([-4.9, 4.0]) && !l.on_lane([-5.1, 4.0]) && !l.on_lane([105.0, 4.0]));
        assert!(l.is_reachable_from([0.0, 12.0]) && !l.is_reachable_from([0.0, 12.1]));
        assert!(!l.is_reachable_from([-0.1, 4.0]));
        assert!(l.after_end([97.6, 4.0]) && !l.after_end([97.5, 4.0]));
        assert!(close(l.distance([-2.0, 1.0]), 3.0 + 2.0));
        assert!(close(l.distance_with_heading([50.0, 4.0], 0.5), 0.5));
    }

    #[test]
    fn circular_lane_follows_the_clockwise_convention() {
        // Counter-clockwise (clockwise = false): the phase decreases along the lane.
        let ccw = Lane::circular(
            [0.0, 0.0],
            10.0,
            PI / 2.0,
            0.0,
            false,
            4.0,
            [LineType::None; 2],
            10.0,
        );
        assert!(close(ccw.length, 10.0 * PI / 2.0));
        let p = ccw.position(0.0, 0.0);
        assert!(close(p[0], 0.0) && close(p[1], 10.0));
        // Moving with decreasing phase from the top of the circle is heading +x (east).
        assert!(close(ccw.heading_at(0.0), 0.0));
        // Lateral +1 with direction −1 moves outward: R − r·dir = 11.
        let q = ccw.position(0.0, 1.0);
        assert!(close(q[1], 11.0));
        let (s, r) = ccw.local_coordinates(ccw.position(7.0, -0.5));
        assert!(close(s, 7.0) && close(r, -0.5));
        // Clockwise: phase increases, heading = φ + π/2.
        let cw = Lane::circular(
            [0.0, 0.0],
            10.0,
            0.0,
            PI,
            true,
            4.0,
            [LineType::None; 2],
            10.0,
        );
        assert!(close(cw.heading_at(0.0), PI / 2.0));
        let (s, r) = cw.local_coordinates(cw.position(20.0, 1.5));
        assert!(close(s, 20.0) && close(r, 1.5));
    }

    #[test]
    fn sine_lane_offsets_and_heading() {
        let l = Lane::sine(
            [0.0, 0.0],
            [100.0, 0.0],
            2.0,
            0.1,
            0.0,
            4.0,
            [LineType::None; 2],
            20.0,
        );
        let p = l.position(5.0, 0.0);
        assert!(close(p[1], 2.0 * (0.5f64).sin()));
        assert!(close(l.heading_at(0.0), (2.0 * 0.1f64).atan()));
        let (s, r) = l.local_coordinates(l.position(12.0, 0.7));
        assert!(close(s, 12.0) && close(r, 0.7));
    }

    #[test]
    fn network_closest_lane_side_lanes_and_next_lane() {
        let net = RoadNetwork::straight_road(4, 10000.0, 30.0);
        let g = net.closest_lane([50.0, 5.0], 0.0);
        assert_eq!(net.index_of(g).id, 1);
        // A tie (exactly between lanes 1 and 2) goes to the first in order.
        let g = net.closest_lane([50.0, 6.0], 0.0);
        assert_eq!(net.index_of(g).id, 1);
        let (side, n) = net.side_lanes(LaneIndex::new(0, 1, 0));
        assert_eq!((n, side[0].id), (1, 1));
        let (side, n) = net.side_lanes(LaneIndex::new(0, 1, 2));
        assert_eq!((n, side[0].id, side[1].id), (2, 1, 3));
        // No road after "1": the current lane is kept.
        let cur = LaneIndex::new(0, 1, 2);
        assert_eq!(
            net.next_lane(cur, &mut Route::default(), [9999.0, 8.0]),
            cur
        );

        let mut net = RoadNetwork::new();
        net.add_lane(
            "a",
            "b",
            Lane::straight([0.0, 0.0], [10.0, 0.0], 4.0, [LineType::None; 2], 10.0),
        );
        net.add_lane(
            "a",
            "b",
            Lane::straight([0.0, 4.0], [10.0, 4.0], 4.0, [LineType::None; 2], 10.0),
        );
        net.add_lane(
            "b",
            "c",
            Lane::straight([10.0, 0.0], [20.0, 0.0], 4.0, [LineType::None; 2], 10.0),
        );
        let (a, b, c) = (
            net.node_id("a").unwrap(),
            net.node_id("b").unwrap(),
            net.node_id("c").unwrap(),
        );
        // Different lane counts: the closest lane of the next road.
        assert_eq!(
            net.next_lane(LaneIndex::new(a, b, 1), &mut Route::default(), [9.0, 4.0]),
            LaneIndex::new(b, c, 0)
        );
        // A route whose first step is the current road is popped.
        let mut route = Route::from_steps(&[
            RouteStep {
                from: a,
                to: b,
                id: None,
            },
            RouteStep {
                from: b,
                to: c,
                id: None,
            },
        ])
        .unwrap();
        assert_eq!(
            net.next_lane(LaneIndex::new(a, b, 0), &mut route, [9.0, 0.0]),
            LaneIndex::new(b, c, 0)
        );
        assert_eq!(route.as_slice().len(), 1);
        assert_eq!(net.shortest_path(a, c), vec![a, b, c]);
    }
}
