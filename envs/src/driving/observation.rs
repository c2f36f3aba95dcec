//! Observations (highway-env `envs/common/observation.py`).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::config::KinematicsConfig;
use super::road::DEFAULT_WIDTH;
use super::vehicle::{Vehicle, MAX_SPEED};
use super::world::{RoadEntity, World};

/// `Env.PERCEPTION_DISTANCE = 5 · Vehicle.MAX_SPEED`.
pub const PERCEPTION_DISTANCE: f64 = 5.0 * MAX_SPEED;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Feature {
    Presence,
    X,
    Y,
    Vx,
    Vy,
    Heading,
    CosH,
    SinH,
    CosD,
    SinD,
    LongOff,
    LatOff,
    AngOff,
}

impl Feature {
    pub fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "presence" => Feature::Presence,
            "x" => Feature::X,
            "y" => Feature::Y,
            "vx" => Feature::Vx,
            "vy" => Feature::Vy,
            "heading" => Feature::Heading,
            "cos_h" => Feature::CosH,
            "sin_h" => Feature::SinH,
            "cos_d" => Feature::CosD,
            "sin_d" => Feature::SinD,
            "long_off" => Feature::LongOff,
            "lat_off" => Feature::LatOff,
            "ang_off" => Feature::AngOff,
            _ => return None,
        })
    }
}

/// `to_dict()` of a vehicle: every feature, absolute.
pub fn vehicle_features(world: &World, v: &Vehicle, intentions: bool) -> [f64; 13] {
    let vel = v.velocity();
    let dir = v.direction();
    let lane = &world.network.lanes()[v.lane];
    let (s, r) = lane.local_coordinates(v.position);
    let ang = lane.local_angle(v.heading, s);
    let (cos_d, sin_d) = if intentions {
        destination_direction(world, v)
    } else {
        (0.0, 0.0)
    };
    [
        1.0,
        v.position[0],
        v.position[1],
        vel[0],
        vel[1],
        v.heading,
        dir[0],
        dir[1],
        cos_d,
        sin_d,
        s,
        r,
        ang,
    ]
}

/// `destination_direction`: the unit vector to the end of the route's last lane, or 0.
fn destination_direction(world: &World, v: &Vehicle) -> (f64, f64) {
    let Some(last) = v.route.last() else {
        return (0.0, 0.0);
    };
    let index = super::road::LaneIndex::new(last.from, last.to, last.id.unwrap_or(0));
    let Some(g) = world.network.lane_number(index) else {
        return (0.0, 0.0);
    };
    let lane = &world.network.lanes()[g];
    let dest = lane.position(lane.length, 0.0);
    let (dx, dy) = (dest[0] - v.position[0], dest[1] - v.position[1]);
    if dx != 0.0 || dy != 0.0 {
        let n = (dx * dx + dy * dy).sqrt();
        (dx / n, dy / n)
    } else {
        (0.0, 0.0)
    }
}

fn thing_features(world: &World, t: RoadEntity, intentions: bool) -> [f64; 13] {
    match t {
        RoadEntity::Vehicle(i) => vehicle_features(world, &world.vehicles[i], intentions),
        RoadEntity::Object(i) => {
            // `RoadObject.to_dict`: no velocity, no intentions, no lane offsets.
            let o = &world.objects[i];
            let (c, s) = (o.heading.cos(), o.heading.sin());
            [
                1.0,
                o.position[0],
                o.position[1],
                0.0,
                0.0,
                o.heading,
                c,
                s,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ]
        }
    }
}

/// `KinematicObservation`: `vehicles_count × features`, row 0 the ego (absolute), then the
/// nearest vehicles by |lane distance|, normalised, clipped, zero-padded.
#[derive(Debug, Clone, PartialEq)]
pub struct Kinematics {
    pub features: Vec<Feature>,
    pub rows: usize,
    /// Per feature, its explicit range; `None` overall means the auto range.
    explicit: Option<Vec<Option<[f64; 2]>>>,
    absolute: bool,
    shuffled: bool,
    normalize: bool,
    clip: bool,
    see_behind: bool,
    observe_intentions: bool,
    include_obstacles: bool,
}

impl Kinematics {
    /// From a validated config.
    pub fn new(c: &KinematicsConfig) -> Self {
        let features: Vec<Feature> = c
            .features
            .iter()
            .filter_map(|f| Feature::parse(f))
            .collect();
        let explicit = c
            .features_range
            .as_ref()
            .map(|m| c.features.iter().map(|f| m.get(f).copied()).collect());
        Self {
            features,
            rows: c.vehicles_count,
            explicit,
            absolute: c.absolute,
            shuffled: c.order == "shuffled",
            normalize: c.normalize,
            clip: c.clip,
            see_behind: c.see_behind,
            observe_intentions: c.observe_intentions,
            include_obstacles: c.include_obstacles,
        }
    }

    /// The auto range's lane count: the lanes of the ego's road at the first observation of an
    /// episode (highway-env caches `features_range` then).
    pub fn auto_lanes(world: &World, ego: usize) -> usize {
        let li = world.vehicles[ego].lane_index;
        world.network.lanes_on(li.from, li.to)
    }

    fn range(&self, k: usize, auto_lanes: usize) -> Option<[f64; 2]> {
        match &self.explicit {
            Some(r) => r[k],
            None => {
                let y = DEFAULT_WIDTH * auto_lanes as f64;
                match self.features[k] {
                    Feature::X => Some([-5.0 * MAX_SPEED, 5.0 * MAX_SPEED]),
                    Feature::Y => Some([-y, y]),
                    Feature::Vx | Feature::Vy => Some([-2.0 * MAX_SPEED, 2.0 * MAX_SPEED]),
                    _ => None,
                }
            }
        }
    }

    pub fn observe(
        &self,
        world: &World,
        ego: usize,
        auto_lanes: usize,
        rng: &mut ChaCha8Rng,
        close: &mut Vec<(f64, RoadEntity)>,
        out: &mut [f32],
    ) {
        let nf = self.features.len();
        out.fill(0.0);
        let origin = vehicle_features(world, &world.vehicles[ego], true);
        world.close_objects(
            ego,
            PERCEPTION_DISTANCE,
            self.rows.saturating_sub(1),
            self.see_behind,
            true,
            !self.include_obstacles,
            close,
        );
        let others = close.len().min(self.rows - 1);
        for row in 0..=others {
            let mut f = if row == 0 {
                origin
            } else {
                thing_features(world, close[row - 1].1, self.observe_intentions)
            };
            if row > 0 && !self.absolute {
                for k in 1..=4 {
                    f[k] -= origin[k];
                }
            }
            for (k, feat) in self.features.iter().enumerate() {
                let mut x = f[*feat as usize];
                if self.normalize {
                    if let Some([lo, hi]) = self.range(k, auto_lanes) {
                        x = super::road::lmap(x, [lo, hi], [-1.0, 1.0]);
                        if self.clip {
                            x = x.clamp(-1.0, 1.0);
                        }
                    }
                }
                out[row * nf + k] = x as f32;
            }
        }
        if self.shuffled {
            // `np_random.shuffle(obs[1:])`, padded rows included (Fisher–Yates on our RNG).
            let n = self.rows - 1;
            for i in (1..n).rev() {
                let j = rng.random_range(0..=i);
                if i != j {
                    for k in 0..nf {
                        out.swap((1 + i) * nf + k, (1 + j) * nf + k);
                    }
                }
            }
        }
    }
}

/// `OccupancyGridObservation`: `layers × nx × ny`, cell `[layer, ix, iy]`; vehicle layers are
/// written in reverse road order (the first vehicle wins a shared cell), `on_road` marks lane
/// centreline waypoints every `min(grid_step)` within ±100 m of the observer's projection.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    /// `None` is the `on_road` layer.
    layers: Vec<Option<Feature>>,
    pub shape: [usize; 3],
    grid_min: [f64; 2],
    step: [f64; 2],
    /// Per Kinematics feature (by index), its range; `x`/`y` ranges also un-normalise cells.
    ranges: [Option<[f64; 2]>; 13],
    align: bool,
    clip: bool,
    as_image: bool,
    /// Skip centreline points that cannot reach the grid (always on; off only to test that
    /// the skipping changes nothing).
    windowed: bool,
}

impl OccupancyGrid {
    #[cfg(test)]
    pub(crate) fn set_windowed(&mut self, on: bool) {
        self.windowed = on;
    }

    pub fn new(c: &super::config::OccupancyGridConfig) -> Self {
        let layers = c.features.iter().map(|f| Feature::parse(f)).collect();
        let n =
            |a: usize| ((c.grid_size[a][1] - c.grid_size[a][0]) / c.grid_step[a]).floor() as usize;
        let mut ranges = [None; 13];
        match &c.features_range {
            None => {
                ranges[Feature::Vx as usize] = Some([-2.0 * MAX_SPEED, 2.0 * MAX_SPEED]);
                ranges[Feature::Vy as usize] = Some([-2.0 * MAX_SPEED, 2.0 * MAX_SPEED]);
            }
            Some(m) => {
                for (name, r) in m {
                    if let Some(f) = Feature::parse(name) {
                        ranges[f as usize] = Some(*r);
                    }
                }
            }
        }
        Self {
            layers,
            shape: [c.features.len(), n(0), n(1)],
            grid_min: [c.grid_size[0][0], c.grid_size[1][0]],
            step: c.grid_step,
            ranges,
            align: c.align_to_vehicle_axes,
            clip: c.clip,
            as_image: c.as_image,
            windowed: true,
        }
    }

    #[cfg(test)]
    pub fn dim(&self) -> usize {
        self.shape.iter().product()
    }

    /// `pos_to_index` of a position relative to the observer.
    fn cell(&self, p: [f64; 2], cs: (f64, f64)) -> Option<(usize, usize)> {
        let p = if self.align {
            [cs.0 * p[0] + cs.1 * p[1], -cs.1 * p[0] + cs.0 * p[1]]
        } else {
            p
        };
        let i = fast_floor((p[0] - self.grid_min[0]) / self.step[0]);
        let j = fast_floor((p[1] - self.grid_min[1]) / self.step[1]);
        if i >= 0.0 && j >= 0.0 && (i as usize) < self.shape[1] && (j as usize) < self.shape[2] {
            Some((i as usize, j as usize))
        } else {
            None
        }
    }

    pub fn observe(&self, world: &World, ego: usize, out: &mut [f32]) {
        let (nx, ny) = (self.shape[1], self.shape[2]);
        out.fill(f32::NAN);
        let o = &world.vehicles[ego];
        let origin = vehicle_features(world, o, true);
        let cs = (o.heading.cos(), o.heading.sin());
        for (layer, feat) in self.layers.iter().enumerate() {
            let plane = &mut out[layer * nx * ny..(layer + 1) * nx * ny];
            match feat {
                Some(f) => {
                    for v in world.vehicles.iter().rev() {
                        let mut d = vehicle_features(world, v, true);
                        for k in 1..=4 {
                            d[k] -= origin[k];
                        }
                        // Normalised, then x/y un-normalised again for the cell (highway-env's
                        // round trip through lmap).
                        let norm = |k: usize, x: f64| match self.ranges[k] {
                            Some([lo, hi]) => super::road::lmap(x, [lo, hi], [-1.0, 1.0]),
                            None => x,
                        };
                        let unnorm = |k: usize, x: f64| match self.ranges[k] {
                            Some([lo, hi]) => super::road::lmap(x, [-1.0, 1.0], [lo, hi]),
                            None => x,
                        };
                        let x = unnorm(1, norm(1, d[1]));
                        let y = unnorm(2, norm(2, d[2]));
                        if let Some((i, j)) = self.cell([x, y], cs) {
                            plane[i * ny + j] = norm(*f as usize, d[*f as usize]) as f32;
                        }
                    }
                }
                None => self.fill_road(world, o, cs, plane),
            }
        }
        for x in out.iter_mut() {
            let mut v = *x;
            if self.clip {
                v = v.clamp(-1.0, 1.0);
            }
            if self.as_image {
                v = (((v.clamp(-1.0, 1.0) + 1.0) / 2.0 * 255.0) as u8) as f32;
            }
            *x = if v.is_nan() { 0.0 } else { v };
        }
    }

    /// `fill_road_layer_by_lanes(layer, lane_perception_distance = 100)`: for every lane, the
    /// centreline points at `np.arange(s_o − 100, s_o + 100, min(grid_step)).clip(0, length)`.
    /// Points that cannot fall in the grid (farther than its corner radius) are skipped
    /// without computing them; the cells marked are the same.
    fn fill_road(&self, world: &World, o: &Vehicle, cs: (f64, f64), plane: &mut [f32]) {
        let spacing = self.step[0].min(self.step[1]);
        let ny = self.shape[2];
        // No point farther than this from the observer maps into a cell.
        let reach = {
            let ext = |a: usize, n: usize| {
                let lo = self.grid_min[a];
                let hi = lo + n as f64 * self.step[a];
                lo.abs().max(hi.abs())
            };
            let (ex, ey) = (ext(0, self.shape[1]), ext(1, self.shape[2]));
            (ex * ex + ey * ey).sqrt() * (1.0 + 1e-9) + 1e-6
        };
        for (_, lane) in world.network.all_lanes() {
            let (origin, lat) = lane.local_coordinates(o.position);
            let window = if self.windowed {
                lane_window(lane, o.position, origin, lat, reach)
            } else {
                Some(Window::All)
            };
            let Some(window) = window else { continue };
            let (start, stop) = (origin - 100.0, origin + 100.0);
            let n = ((stop - start) / spacing).ceil().max(0.0) as usize;
            // numpy's arange: start, start + step, then start + i·((start + step) − start).
            let delta = (start + spacing) - start;
            let mut last = f64::NAN;
            for k in 0..n {
                let raw = match k {
                    0 => start,
                    1 => start + spacing,
                    _ => start + k as f64 * delta,
                };
                let wp = raw.clamp(0.0, lane.length);
                if wp == last {
                    continue; // clipped waypoints repeat: same cell
                }
                last = wp;
                if !window.admits(lane, wp) {
                    continue;
                }
                let p = lane.position(wp, 0.0);
                if let Some((i, j)) = self.cell([p[0] - o.position[0], p[1] - o.position[1]], cs) {
                    plane[i * ny + j] = 1.0;
                }
            }
        }
    }
}

/// Which centreline points of a lane can lie within `reach` of the observer.
enum Window {
    /// Straight lanes: |s − s_o| ≤ reach (the lateral offset only adds distance).
    Straight {
        s_o: f64,
        reach: f64,
    },
    /// Circular lanes: the phase within `alpha` of the observer's bearing from the centre.
    Circular {
        bearing: f64,
        alpha: f64,
    },
    All,
}

impl Window {
    fn admits(&self, lane: &super::road::Lane, s: f64) -> bool {
        match *self {
            Window::All => true,
            Window::Straight { s_o, reach } => (s - s_o).abs() <= reach,
            Window::Circular { bearing, alpha } => {
                if let super::road::Geometry::Circular {
                    radius,
                    start_phase,
                    direction,
                    ..
                } = lane.geometry
                {
                    let phi = direction * s / radius + start_phase;
                    super::road::wrap_to_pi(phi - bearing).abs() <= alpha
                } else {
                    true
                }
            }
        }
    }
}

fn lane_window(
    lane: &super::road::Lane,
    p: [f64; 2],
    s_o: f64,
    lat: f64,
    reach: f64,
) -> Option<Window> {
    match lane.geometry {
        super::road::Geometry::Straight { .. } => {
            if lat.abs() > reach {
                None
            } else {
                Some(Window::Straight {
                    s_o,
                    reach: reach + 1e-6,
                })
            }
        }
        super::road::Geometry::Circular { center, radius, .. } => {
            let (dx, dy) = (p[0] - center[0], p[1] - center[1]);
            let d = (dx * dx + dy * dy).sqrt();
            if (d - radius).abs() > reach {
                return None;
            }
            if d < 1e-6 {
                return Some(Window::All);
            }
            // |point − p|² = R² + d² − 2Rd·cos(Δφ) ≤ reach² ⇔ cos(Δφ) ≥ κ.
            let kappa = (radius * radius + d * d - reach * reach) / (2.0 * radius * d);
            if kappa <= -1.0 {
                return Some(Window::All);
            }
            let alpha = kappa.min(1.0).acos() + 1e-6;
            Some(Window::Circular {
                bearing: dy.atan2(dx),
                alpha,
            })
        }
        super::road::Geometry::Sine { .. } => Some(Window::All),
    }
}

/// `floor` without the libm call for the magnitudes a grid index can have (exact: the
/// truncation of a float below 2⁵² is exact, and one correction step gives the floor).
fn fast_floor(x: f64) -> f64 {
    if x.abs() < 4.0e15 {
        let t = x as i64 as f64;
        if t > x {
            t - 1.0
        } else {
            t
        }
    } else {
        x.floor()
    }
}

/// `TimeToCollisionObservation(horizon)`: `3 speeds × 3 lanes × horizon·policy_frequency`
/// bins of predicted collision (1 centre, 0.5 at ±half lengths) for the ego's speed index ±1
/// and lane ±1 (out-of-road lanes padded with 1, out-of-range speeds repeat the extreme row).
#[derive(Debug, Clone, PartialEq)]
pub struct TimeToCollision {
    pub bins: usize,
    quantum: f64,
    /// Scratch: speeds × lanes × bins.
    grid: Vec<f64>,
}

impl TimeToCollision {
    pub fn new(horizon: f64, policy_frequency: u32) -> Self {
        let quantum = 1.0 / policy_frequency as f64;
        Self {
            bins: (horizon / quantum) as usize,
            quantum,
            grid: Vec::new(),
        }
    }

    /// Sizes the scratch grid for a speed grid and lane count (call before stepping).
    pub fn prepare(&mut self, speeds: usize, lanes: usize) {
        let n = speeds * lanes * self.bins;
        if self.grid.len() < n {
            self.grid.resize(n, 0.0);
        }
    }

    pub fn observe(&mut self, world: &World, ego: usize, out: &mut [f32]) {
        let v = &world.vehicles[ego];
        let net = &world.network;
        let lanes = net.lanes_on(v.lane_index.from, v.lane_index.to);
        let speeds = world.target_speeds.len();
        let t = self.bins;
        self.prepare(speeds, lanes);
        let grid = &mut self.grid[..speeds * lanes * t];
        grid.fill(0.0);
        let dir = v.direction();
        let my_lanes = lanes;
        for (si, &ego_speed) in world.target_speeds.iter().enumerate() {
            for (j, o) in world.vehicles.iter().enumerate() {
                if j == ego || ego_speed == o.speed {
                    continue;
                }
                let margin = o.length / 2.0 + v.length / 2.0;
                let od = o.direction();
                let proj = o.speed * (od[0] * dir[0] + od[1] * dir[1]);
                let base = world.lane_distance(v.lane, v.position, o.position);
                for (m, cost) in [(0.0, 1.0), (-margin, 0.5), (margin, 0.5)] {
                    let ttc = (base + m) / super::road::not_zero(ego_speed - proj);
                    if ttc < 0.0 {
                        continue;
                    }
                    if !net.is_connected_road(v.lane_index, o.lane_index, v.route.as_slice(), 3) {
                        continue;
                    }
                    let same = net.lanes_on(o.lane_index.from, o.lane_index.to) == my_lanes;
                    let (l0, l1) = if same {
                        (o.lane_index.id as usize, o.lane_index.id as usize + 1)
                    } else {
                        (0, lanes)
                    };
                    let q = ttc / self.quantum;
                    for time in [q as i64, q.ceil() as i64] {
                        if time >= 0 && (time as usize) < t {
                            for l in l0..l1.min(lanes) {
                                let c = &mut grid[(si * lanes + l) * t + time as usize];
                                *c = c.max(cost);
                            }
                        }
                    }
                }
            }
        }
        // Lanes ego ±1 (padded with ones), speeds index ±1 (clamped to the extreme rows).
        let lane = v.lane_index.id as i64;
        let idx = v.speed_index as i64;
        for (r, ds) in (-1..=1).enumerate() {
            let s = (idx + ds).clamp(0, speeds as i64 - 1) as usize;
            for (c, dl) in (-1..=1).enumerate() {
                let l = lane + dl;
                for k in 0..t {
                    out[(r * 3 + c) * t + k] = if l < 0 || l >= lanes as i64 {
                        1.0
                    } else {
                        grid[(s * lanes + l as usize) * t + k] as f32
                    };
                }
            }
        }
    }
}

/// `LidarObservation(cells, maximum_range, normalize)`: per angular sector of the observer,
/// [distance to the nearest solid vehicle or object, its relative speed along the ray].
/// The grid is float32 as in highway-env (distances are rounded when stored and compared
/// against the stored values).
#[derive(Debug, Clone, PartialEq)]
pub struct Lidar {
    pub cells: usize,
    range: f64,
    normalize: bool,
    angle: f64,
}

impl Lidar {
    pub fn new(c: &super::config::LidarConfig) -> Self {
        Self {
            cells: c.cells,
            range: c.maximum_range,
            normalize: c.normalize,
            angle: 2.0 * std::f64::consts::PI / c.cells as f64,
        }
    }

    fn to_angle(&self, p: [f64; 2], o: [f64; 2]) -> f64 {
        (p[1] - o[1]).atan2(p[0] - o[0]) + self.angle / 2.0
    }

    fn to_index(&self, angle: f64) -> usize {
        ((angle / self.angle).floor() as i64).rem_euclid(self.cells as i64) as usize
    }

    fn direction(&self, index: usize) -> [f64; 2] {
        let a = index as f64 * self.angle;
        [a.cos(), a.sin()]
    }

    pub fn observe(&self, world: &World, ego: usize, out: &mut [f32]) {
        let e = &world.vehicles[ego];
        let (origin, ov) = (e.position, e.velocity());
        let range32 = self.range as f32;
        for k in 0..self.cells {
            out[2 * k] = range32;
            out[2 * k + 1] = range32;
        }
        let solids = world
            .vehicles
            .iter()
            .enumerate()
            .filter(|&(j, _)| j != ego)
            .map(|(_, v)| (v.position, v.heading, v.length, v.width, v.velocity()))
            .chain(
                world
                    .objects
                    .iter()
                    .filter(|o| o.solid)
                    .map(|o| (o.position, o.heading, o.length, o.width, [0.0; 2])),
            );
        for (p, h, l, w, vel) in solids {
            let (dx, dy) = (p[0] - origin[0], p[1] - origin[1]);
            let centre = (dx * dx + dy * dy).sqrt();
            if centre > self.range {
                continue;
            }
            let ci = self.to_index(self.to_angle(p, origin));
            let distance = centre - w / 2.0;
            let rel = [vel[0] - ov[0], vel[1] - ov[1]];
            let put = |k: usize, d: f64, out: &mut [f32]| {
                if d <= out[2 * k] as f64 {
                    let dir = self.direction(k);
                    out[2 * k] = d as f32;
                    out[2 * k + 1] = (rel[0] * dir[0] + rel[1] * dir[1]) as f32;
                }
            };
            put(ci, distance, out);
            let corners = rect_corners(p, l, w, h);
            let angles = corners.map(|c| self.to_angle(c, origin));
            let (mut lo, mut hi) = (angles[0], angles[0]);
            for &a in &angles[1..] {
                if a < lo {
                    lo = a;
                }
                if a > hi {
                    hi = a;
                }
            }
            let half_pi = std::f64::consts::FRAC_PI_2;
            if lo < -half_pi && half_pi < hi {
                (lo, hi) = (hi, lo + 2.0 * std::f64::consts::PI);
            }
            let (start, end) = (self.to_index(lo), self.to_index(hi));
            let sweep = |k: usize, out: &mut [f32]| {
                let dir = self.direction(k);
                let q = [
                    origin[0] + self.range * dir[0],
                    origin[1] + self.range * dir[1],
                ];
                let d = distance_to_rect(origin, q, &corners);
                put(k, d, out);
            };
            if start < end {
                for k in start..=end {
                    sweep(k, out);
                }
            } else {
                // Wrapping around 0 (start == end sweeps every sector, as highway-env does).
                for k in (start..self.cells).chain(0..=end) {
                    sweep(k, out);
                }
            }
        }
        if self.normalize {
            for x in out[..2 * self.cells].iter_mut() {
                *x /= range32;
            }
        }
    }
}

/// `utils.rect_corners(center, length, width, angle)` (no midpoints, no centre).
fn rect_corners(c: [f64; 2], l: f64, w: f64, angle: f64) -> [[f64; 2]; 4] {
    let (hl, hw) = (l / 2.0, w / 2.0);
    let (co, si) = (angle.cos(), angle.sin());
    [[-hl, -hw], [-hl, hw], [hl, hw], [hl, -hw]]
        .map(|[x, y]| [co * x + -si * y + c[0], si * x + co * y + c[1]])
}

fn interval_distance(min_a: f64, max_a: f64, min_b: f64, max_b: f64) -> f64 {
    if min_a < min_b {
        min_b - max_a
    } else {
        min_a - max_b
    }
}

/// `utils.distance_to_rect((r, q), rect)`: where the segment r → q enters the rectangle, or ∞.
fn distance_to_rect(r: [f64; 2], q: [f64; 2], rect: &[[f64; 2]; 4]) -> f64 {
    let [a, b, _, d] = *rect;
    let unit = |x: [f64; 2]| {
        let n = (x[0] * x[0] + x[1] * x[1]).sqrt();
        [x[0] / n, x[1] / n]
    };
    let u = unit([b[0] - a[0], b[1] - a[1]]);
    let v = unit([d[0] - a[0], d[1] - a[1]]);
    let dot = |x: [f64; 2], y: [f64; 2]| x[0] * y[0] + x[1] * y[1];
    let qr = [q[0] - r[0], q[1] - r[1]];
    let (rqu, rqv) = (dot(qr, u), dot(qr, v));
    let ar = [a[0] - r[0], a[1] - r[1]];
    let (br, dr) = ([b[0] - r[0], b[1] - r[1]], [d[0] - r[0], d[1] - r[1]]);
    let mut i1 = [dot(ar, u) / rqu, dot(br, u) / rqu];
    let mut i2 = [dot(ar, v) / rqv, dot(dr, v) / rqv];
    // `if not rqu >= 0` in highway-env: a NaN (degenerate ray) reverses too.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(rqu >= 0.0) {
        i1.reverse();
    }
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(rqv >= 0.0) {
        i2.reverse();
    }
    if interval_distance(i1[0], i1[1], i2[0], i2[1]) <= 0.0
        && interval_distance(0.0, 1.0, i1[0], i1[1]) <= 0.0
        && interval_distance(0.0, 1.0, i2[0], i2[1]) <= 0.0
    {
        let m = if i2[0] > i1[0] { i2[0] } else { i1[0] };
        m * (qr[0] * qr[0] + qr[1] * qr[1]).sqrt()
    } else {
        f64::INFINITY
    }
}

/// The observation of a lane-based scenario (highway, racetrack, intersection): the type the
/// `observation` dict selects, with what observing needs between steps. One struct so that
/// each scenario does not repeat the dispatch, the spaces and the Kinematics scratch.
#[derive(Debug, Clone, PartialEq)]
pub struct RoadObserver {
    kind: ObservationKind,
    /// The auto Kinematics range's lane count, cached at reset as highway-env caches
    /// `features_range` (scenarios that never recompute it keep the value they start with).
    pub auto_lanes: usize,
    /// Kinematics scratch: the ego's close vehicles, reused every step.
    close: Vec<(f64, RoadEntity)>,
}

// One per instance and never moved on the hot path: boxing the grid would only add an
// indirection to every step.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
enum ObservationKind {
    Kinematics(Kinematics),
    Grid(OccupancyGrid),
    Ttc(TimeToCollision),
    Lidar(Lidar),
}

impl RoadObserver {
    /// From a validated config; `None` for `KinematicsGoal`, which needs a goal (parking-v0).
    /// `ttc_grid` is the (speeds, lanes) a TimeToCollision observation sizes its scratch for.
    pub fn new(
        config: &super::config::ObservationConfig,
        policy_frequency: u32,
        ttc_grid: (usize, usize),
        auto_lanes: usize,
        capacity: usize,
    ) -> Option<Self> {
        use super::config::ObservationConfig as C;
        let kind = match config {
            C::Kinematics(k) => ObservationKind::Kinematics(Kinematics::new(k)),
            C::OccupancyGrid(g) => ObservationKind::Grid(OccupancyGrid::new(g)),
            C::TimeToCollision(t) => {
                let mut ttc = TimeToCollision::new(t.horizon, policy_frequency);
                ttc.prepare(ttc_grid.0, ttc_grid.1);
                ObservationKind::Ttc(ttc)
            }
            C::LidarObservation(l) => ObservationKind::Lidar(Lidar::new(l)),
            C::KinematicsGoal(_) => return None,
        };
        Some(Self {
            kind,
            auto_lanes,
            close: Vec::with_capacity(capacity),
        })
    }

    /// The observation's shape, as highway-env's `space()` gives it.
    pub fn shape(&self) -> Vec<usize> {
        match &self.kind {
            ObservationKind::Kinematics(k) => vec![k.rows, k.features.len()],
            ObservationKind::Grid(g) => g.shape.to_vec(),
            ObservationKind::Ttc(t) => vec![3, 3, t.bins],
            ObservationKind::Lidar(l) => vec![l.cells, 2],
        }
    }

    /// The Box space: TimeToCollision lies in [0, 1], the others are unbounded.
    pub fn space(&self) -> crate::Space {
        let shape = self.shape();
        let dim: usize = shape.iter().product();
        let (low, high) = match self.kind {
            ObservationKind::Ttc(_) => (0.0, 1.0),
            _ => (f32::NEG_INFINITY, f32::INFINITY),
        };
        crate::Space::Box(crate::BoxSpace {
            low: vec![low; dim],
            high: vec![high; dim],
            shape,
        })
    }

    /// Observes `world` from vehicle `ego` into `out`.
    #[inline]
    pub fn observe(&mut self, world: &World, ego: usize, rng: &mut ChaCha8Rng, out: &mut [f32]) {
        match &mut self.kind {
            ObservationKind::Kinematics(k) => {
                k.observe(world, ego, self.auto_lanes, rng, &mut self.close, out)
            }
            ObservationKind::Grid(g) => g.observe(world, ego, out),
            ObservationKind::Ttc(t) => t.observe(world, ego, out),
            ObservationKind::Lidar(l) => l.observe(world, ego, out),
        }
    }
}
