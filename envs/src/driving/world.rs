//! The road with its vehicles and objects (highway-env `Road`): neighbour search, the
//! behaviours (ControlledVehicle controllers, MDPVehicle, IDM + MOBIL) and one simulation frame
//! (act all → step all → collide all).

use super::collision::{polygon, polygon_cs, polygons_intersect};
use super::road::{not_zero, wrap_to_pi, LaneIndex, RoadNetwork};
use super::vehicle::*;

/// A reference to something on the road: a vehicle or an object (obstacle or landmark).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Thing {
    Vehicle(usize),
    Object(usize),
}

/// The kinematic facts of a vehicle or object that IDM needs.
#[derive(Debug, Clone, Copy)]
pub struct Kin {
    pub position: [f64; 2],
    pub heading: f64,
    pub speed: f64,
    pub lane: usize,
    /// `getattr(v, "target_speed", 0)`.
    pub target_speed: f64,
    /// `isinstance(v, Vehicle)`: obstacles are not.
    pub is_vehicle: bool,
    /// cos and sin of the heading (computed once).
    pub cos: f64,
    pub sin: f64,
}

impl Kin {
    pub fn of(v: &Vehicle) -> Self {
        Self {
            position: v.position,
            heading: v.heading,
            speed: v.speed,
            lane: v.lane,
            target_speed: v.idm_target_speed(),
            is_vehicle: true,
            cos: v.direction()[0],
            sin: v.direction()[1],
        }
    }
    pub fn of_object(o: &Object) -> Self {
        Self {
            position: o.position,
            heading: o.heading,
            speed: 0.0,
            lane: o.lane,
            target_speed: 0.0,
            is_vehicle: false,
            cos: o.heading.cos(),
            sin: o.heading.sin(),
        }
    }
    fn velocity(&self) -> [f64; 2] {
        [self.speed * self.cos, self.speed * self.sin]
    }
}

/// The neighbours of a position on global lane `g`, each with its own `s` on that lane.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Near {
    pub g: usize,
    pub front: Option<(Thing, f64)>,
    pub rear: Option<(Thing, f64)>,
}

/// A vehicle or object for IDM, with its `s` on global lane `g` (`usize::MAX`: none known).
#[derive(Debug, Clone, Copy)]
struct At {
    kin: Kin,
    g: usize,
    s: f64,
}

/// The fields an IDM vehicle's `act` changes.
#[derive(Debug, Clone, Copy)]
struct Decision {
    target_lane_index: LaneIndex,
    route: super::road::Route,
    timer: f64,
    steering: f64,
    acceleration: f64,
}

impl Decision {
    fn apply(&self, v: &mut Vehicle) {
        v.target_lane_index = self.target_lane_index;
        v.route = self.route;
        v.timer = self.timer;
        v.steering = self.steering;
        v.acceleration = self.acceleration;
    }
}

/// One IDM vehicle's own-lane MOBIL terms, shared by its candidate lanes.
struct Mobil {
    me: At,
    free_me: Option<f64>,
    own: Near,
    own_front: Option<At>,
    /// `acceleration(self, old_preceding)`.
    a_own: f64,
    /// `(acceleration(old_following, self), acceleration(old_following, old_preceding))`.
    old: Option<(f64, f64)>,
}

/// A high-level action of a controlled vehicle (`DiscreteMetaAction` names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Meta {
    LaneLeft,
    Idle,
    LaneRight,
    Faster,
    Slower,
}

/// Lane coordinates of every vehicle and object on the lanes queried during one `act()`
/// phase, when no position changes: each lane's row is computed once per frame instead of once
/// per neighbour query. The values are the same `local_coordinates` results, so behaviour is
/// unchanged.
#[derive(Debug, Default)]
struct LaneCache {
    active: bool,
    /// Per global lane number: (s, thing) of every vehicle and solid object on that lane
    /// (|r| ≤ width/2 + 1), sorted by s then by road order (vehicles, then objects).
    rows: Vec<Vec<(f64, u32)>>,
    valid: Vec<bool>,
    /// Collision sweep scratch: vehicles by x, candidate pairs.
    order: Vec<u32>,
    pairs: Vec<(u32, u32)>,
    /// RegulatedRoad: each vehicle's constant-speed route prediction at t = 0.25 … 2.75 s.
    predictions: Vec<[([f64; 2], f64); PREDICTION_STEPS]>,
    /// The box around each vehicle's predicted positions.
    prediction_boxes: Vec<[f64; 4]>,
}

/// The cache belongs to no state: cloning gives an empty one, and it never affects equality.
#[derive(Debug, Default)]
struct CacheCell(std::cell::RefCell<LaneCache>);

impl Clone for CacheCell {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl PartialEq for CacheCell {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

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
    cache: CacheCell,
}

impl World {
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

    /// Sizes the neighbour cache for the current vehicles and objects, so that stepping does
    /// not allocate (called after a scene is placed).
    pub fn prepare(&self) {
        let mut c = self.cache.0.borrow_mut();
        let (lanes, things) = (
            self.network.lanes().len(),
            self.vehicles.len() + self.objects.len(),
        );
        if c.rows.len() < lanes {
            c.rows.resize_with(lanes, Vec::new);
            c.valid.resize(lanes, false);
        }
        for row in &mut c.rows {
            if row.capacity() < things {
                row.reserve(things - row.len());
            }
        }
        let n = self.vehicles.capacity();
        let c = &mut *c;
        if c.predictions.capacity() < n {
            let len = c.predictions.len();
            c.predictions.reserve(n - len);
        }
        if c.prediction_boxes.capacity() < n {
            let len = c.prediction_boxes.len();
            c.prediction_boxes.reserve(n - len);
        }
        if c.order.capacity() < n {
            let len = c.order.len();
            c.order.reserve(n - len);
        }
        if c.pairs.capacity() < 8 * n {
            let len = c.pairs.len();
            c.pairs.reserve(8 * n - len);
        }
    }

    pub(crate) fn begin_cache(&self) {
        self.prepare();
        let mut c = self.cache.0.borrow_mut();
        c.active = true;
        c.valid.fill(false);
    }

    pub(crate) fn end_cache(&self) {
        self.cache.0.borrow_mut().active = false;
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

    pub fn kin(&self, t: Thing) -> Kin {
        match t {
            Thing::Vehicle(i) => Kin::of(&self.vehicles[i]),
            Thing::Object(i) => Kin::of_object(&self.objects[i]),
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

    /// `Road.neighbour_vehicles(vehicle, lane_index)`: the nearest vehicle or obstacle ahead
    /// (`s ≤ s_v`, later ones win ties) and behind on that lane, among those with
    /// |r| ≤ width/2 + 1. `me` is skipped; landmarks are never neighbours.
    pub fn neighbours(
        &self,
        me: Option<usize>,
        position: [f64; 2],
        lane_index: LaneIndex,
    ) -> (Option<Thing>, Option<Thing>) {
        let g = self
            .network
            .lane_number(lane_index)
            .expect("lane index from this network");
        let s = self.network.lanes()[g].local_coordinates(position).0;
        let n = self.near(me, g, s);
        (n.front.map(|f| f.0), n.rear.map(|r| r.0))
    }

    /// [`neighbours`](Self::neighbours) on global lane `g` of a position whose `s` on that
    /// lane is known, with each neighbour's own `s` there (the values `local_coordinates`
    /// gives, so lane distances built from them are the ones highway-env computes).
    pub(crate) fn near(&self, me: Option<usize>, g: usize, s: f64) -> Near {
        let lane = &self.network.lanes()[g];
        let (mut front, mut rear) = (None::<(Thing, f64)>, None::<(Thing, f64)>);
        let mut cache = self.cache.0.borrow_mut();
        if cache.active {
            let nv = self.vehicles.len();
            if !cache.valid[g] {
                let row = &mut cache.rows[g];
                row.clear();
                let max_r = lane.width / 2.0 + 1.0;
                for (k, v) in self.vehicles.iter().enumerate() {
                    if let Some((sv, rv)) = lane.local_coordinates_within(v.position, max_r) {
                        if lane.on_lane_at(sv, rv, 1.0) {
                            row.push((sv, k as u32));
                        }
                    }
                }
                for (k, o) in self.objects.iter().enumerate() {
                    if o.solid {
                        if let Some((sv, rv)) = lane.local_coordinates_within(o.position, max_r) {
                            if lane.on_lane_at(sv, rv, 1.0) {
                                row.push((sv, (nv + k) as u32));
                            }
                        }
                    }
                }
                row.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                cache.valid[g] = true;
            }
            let row = &cache.rows[g];
            let thing = |k: u32| {
                let k = k as usize;
                if k < nv {
                    Thing::Vehicle(k)
                } else {
                    Thing::Object(k - nv)
                }
            };
            let me = me.map(|m| m as u32);
            // Python scans in order with `s <= s_v and s_v <= s_front` (the last of equal
            // fronts wins) and `s_v < s and s_v > s_rear` (the first of equal rears wins).
            // Rows are short: counting is branch-free and equals the partition point.
            let p = if row.len() <= 32 {
                row.iter().map(|e| (e.0 < s) as usize).sum()
            } else {
                row.partition_point(|e| e.0 < s)
            };
            let mut k = p;
            while k < row.len() && Some(row[k].1) == me {
                k += 1;
            }
            if k < row.len() {
                let s_min = row[k].0;
                let mut best = row[k].1;
                k += 1;
                while k < row.len() && row[k].0 == s_min {
                    if Some(row[k].1) != me {
                        best = row[k].1;
                    }
                    k += 1;
                }
                front = Some((thing(best), s_min));
            }
            if p > 0 {
                let s_max = row[p - 1].0;
                let mut k = p - 1;
                while k > 0 && row[k - 1].0 == s_max {
                    k -= 1;
                }
                // `me` sits at exactly `s`, never among the rears.
                rear = Some((thing(row[k].1), s_max));
            }
            return Near { g, front, rear };
        }
        drop(cache);
        let mut consider = |t: Thing, p: [f64; 2]| {
            let (sv, rv) = lane.local_coordinates(p);
            if !lane.on_lane_at(sv, rv, 1.0) {
                return;
            }
            if s <= sv && front.is_none_or(|f| sv <= f.1) {
                front = Some((t, sv));
            }
            if sv < s && rear.is_none_or(|r| sv > r.1) {
                rear = Some((t, sv));
            }
        };
        for (i, v) in self.vehicles.iter().enumerate() {
            if Some(i) != me {
                consider(Thing::Vehicle(i), v.position);
            }
        }
        for (i, o) in self.objects.iter().enumerate() {
            if o.solid {
                consider(Thing::Object(i), o.position);
            }
        }
        Near { g, front, rear }
    }

    /// A neighbour as IDM sees it, with its `s` on the lane it was found on.
    fn at(&self, g: usize, found: Option<(Thing, f64)>) -> Option<At> {
        found.map(|(t, s)| At {
            kin: self.kin(t),
            g,
            s,
        })
    }

    /// `s` of `at` on global lane `lane`: the known value when it was found there.
    fn s_on(&self, lane: usize, at: &At) -> f64 {
        if at.g == lane {
            at.s
        } else {
            self.network.lanes()[lane]
                .local_coordinates(at.kin.position)
                .0
        }
    }

    /// [`idm_with_free`](Self::idm_with_free) with the lane distance taken from known `s`
    /// values where the lanes match (the same numbers, fewer projections).
    fn idm_at(&self, free: Option<f64>, ego: Option<&At>, front: Option<&At>) -> f64 {
        let Some(ego) = ego else { return 0.0 };
        if !ego.kin.is_vehicle {
            return 0.0;
        }
        let p = &self.idm;
        let mut a = free.unwrap_or_else(|| self.idm_free(4.0, &ego.kin));
        if let Some(f) = front {
            let l = ego.kin.lane;
            let d = self.s_on(l, f) - self.s_on(l, ego);
            a -= p.comfort_acc_max * (self.desired_gap(&ego.kin, &f.kin) / not_zero(d)).powi(2);
        }
        a
    }

    /// `IDMVehicle.acceleration(ego_vehicle, front_vehicle)` as computed by a vehicle with
    /// exponent `delta` (the caller's δ is used even for other vehicles, as in highway-env).
    pub fn idm_acceleration(&self, delta: f64, ego: Option<Kin>, front: Option<Kin>) -> f64 {
        let free = ego.map(|e| self.idm_free(delta, &e));
        self.idm_with_free(free, ego, front)
    }

    /// The free-road term `COMFORT_ACC_MAX · (1 − (v / v0)^δ)` of `idm_acceleration`, which
    /// does not depend on the front vehicle (computed once per ego and reused).
    pub fn idm_free(&self, delta: f64, ego: &Kin) -> f64 {
        let p = &self.idm;
        let lane = &self.network.lanes()[ego.lane];
        let mut target = ego.target_speed;
        if let Some(limit) = lane.speed_limit {
            target = target.clamp(0.0, limit);
        }
        p.comfort_acc_max * (1.0 - (ego.speed.max(0.0) / not_zero(target).abs()).powf(delta))
    }

    /// `idm_acceleration` given the ego's free-road term (from [`Self::idm_free`]).
    pub fn idm_with_free(&self, free: Option<f64>, ego: Option<Kin>, front: Option<Kin>) -> f64 {
        let Some(ego) = ego else { return 0.0 };
        if !ego.is_vehicle {
            return 0.0;
        }
        let p = &self.idm;
        let mut a = free.unwrap_or_else(|| self.idm_free(4.0, &ego));
        if let Some(f) = front {
            let d = self.lane_distance(ego.lane, ego.position, f.position);
            a -= p.comfort_acc_max * (self.desired_gap(&ego, &f) / not_zero(d)).powi(2);
        }
        a
    }

    /// `desired_gap(ego, front, projected=True)`, not clamped at 0.
    pub fn desired_gap(&self, ego: &Kin, front: &Kin) -> f64 {
        let p = &self.idm;
        let ab = -p.comfort_acc_max * p.comfort_acc_min;
        let (ve, vf) = (ego.velocity(), front.velocity());
        let dir = [ego.cos, ego.sin];
        let dv = (ve[0] - vf[0]) * dir[0] + (ve[1] - vf[1]) * dir[1];
        p.distance_wanted + ego.speed * p.time_wanted + ego.speed * dv / (2.0 * ab.sqrt())
    }

    /// `ControlledVehicle.steering_control(target_lane_index)`.
    pub fn steering_control(&self, v: &Vehicle, target: LaneIndex) -> f64 {
        let lane = self.network.lane(target);
        self.steering_at(v, lane, lane.local_coordinates(v.position))
    }

    /// [`steering_control`](Self::steering_control) towards `lane`, on which the vehicle has
    /// coordinates `(s, r)`.
    fn steering_at(&self, v: &Vehicle, lane: &super::road::Lane, (s, r): (f64, f64)) -> f64 {
        let s_next = s + v.speed * TAU_PURSUIT;
        let future_heading = lane.heading_at(s_next);
        let lateral_speed_command = -KP_LATERAL * r;
        let heading_command = (lateral_speed_command / not_zero(v.speed))
            .clamp(-1.0, 1.0)
            .asin();
        let quarter = std::f64::consts::FRAC_PI_4;
        let heading_ref = future_heading + heading_command.clamp(-quarter, quarter);
        let heading_rate_command = KP_HEADING * wrap_to_pi(heading_ref - v.heading);
        let slip = (v.length / 2.0 / not_zero(v.speed) * heading_rate_command)
            .clamp(-1.0, 1.0)
            .asin();
        let steering = (2.0 * slip.tan()).atan();
        steering.clamp(-MAX_STEERING_ANGLE, MAX_STEERING_ANGLE)
    }

    /// `follow_road`: switch the target lane to the next one near its end.
    fn follow_road(&self, v: &mut Vehicle) {
        if self.network.lane(v.target_lane_index).after_end(v.position) {
            v.target_lane_index =
                self.network
                    .next_lane(v.target_lane_index, &mut v.route, v.position);
        }
    }

    /// `ControlledVehicle.act(action)` (and `MDPVehicle.act`) for the vehicle `v`.
    pub fn controlled_act(&self, v: &mut Vehicle, action: Option<Meta>) {
        if v.kind == Kind::Mdp {
            if let Some(m @ (Meta::Faster | Meta::Slower)) = action {
                let base = speed_to_index(v.speed, &self.target_speeds) as i64;
                let idx = if m == Meta::Faster {
                    base + 1
                } else {
                    base - 1
                };
                v.speed_index = idx.clamp(0, self.target_speeds.len() as i64 - 1) as usize;
                v.target_speed = self.target_speeds[v.speed_index];
                return self.controlled_act(v, None);
            }
        }
        self.follow_road(v);
        match action {
            Some(Meta::Faster) => v.target_speed += DELTA_SPEED,
            Some(Meta::Slower) => v.target_speed -= DELTA_SPEED,
            Some(m @ (Meta::LaneLeft | Meta::LaneRight)) => {
                let t = v.target_lane_index;
                let n = self.network.lanes_on(t.from, t.to) as i64;
                let id = t.id as i64 + if m == Meta::LaneRight { 1 } else { -1 };
                let cand = LaneIndex {
                    id: id.clamp(0, n - 1) as u16,
                    ..t
                };
                if self.network.lane(cand).is_reachable_from(v.position) {
                    v.target_lane_index = cand;
                }
            }
            _ => {}
        }
        v.steering = self
            .steering_control(v, v.target_lane_index)
            .clamp(-MAX_STEERING_ANGLE, MAX_STEERING_ANGLE);
        v.acceleration = KP_A * (v.target_speed - v.speed);
    }

    /// `IDMVehicle.act()` for vehicle `i` (whose live copy is `v`).
    pub fn idm_act(&self, i: usize, v: &mut Vehicle) {
        if let Some(d) = self.idm_decide(i, v) {
            d.apply(v);
        }
    }

    /// What `IDMVehicle.act()` decides for vehicle `v` (index `i`), or `None` when crashed.
    ///
    /// Every lane projection, neighbour query and free-road term is computed once and shared
    /// between follow_road, MOBIL, steering and IDM: positions do not move during `act`, and
    /// MOBIL changes neither speed, target speed nor lane, so each is the value highway-env
    /// recomputes.
    #[inline(always)]
    fn idm_decide(&self, i: usize, v: &Vehicle) -> Option<Decision> {
        if v.crashed {
            return None;
        }
        let mut d = Decision {
            target_lane_index: v.target_lane_index,
            route: v.route,
            timer: v.timer,
            steering: v.steering,
            acceleration: v.acceleration,
        };
        let net = &self.network;
        let lanes = net.lanes();
        let target_number =
            |t: LaneIndex| net.lane_number(t).expect("lane index from this network");
        // follow_road, keeping the target lane's coordinates for steering.
        let mut gt = target_number(d.target_lane_index);
        let mut ct = lanes[gt].local_coordinates(v.position);
        if lanes[gt].after_end_at(ct.0) {
            d.target_lane_index = net.next_lane(d.target_lane_index, &mut d.route, v.position);
            let g = target_number(d.target_lane_index);
            if g != gt {
                gt = g;
                ct = lanes[gt].local_coordinates(v.position);
            }
        }
        let g_own = target_number(v.lane_index);
        let s_own = if g_own == gt {
            ct.0
        } else {
            lanes[g_own].local_coordinates(v.position).0
        };
        let me = At {
            kin: Kin::of(v),
            g: g_own,
            s: s_own,
        };
        let free_me = Some(self.idm_free(v.delta, &me.kin));
        let own = self.near(Some(i), g_own, s_own);
        let own_front = self.at(g_own, own.front);
        let a_own = self.idm_at(free_me, Some(&me), own_front.as_ref());
        if v.enable_lane_change {
            let before = d.target_lane_index;
            if v.lane_index != d.target_lane_index {
                self.abort_lane_change(i, v, &mut d);
            } else if self.idm.lane_change_delay < d.timer {
                let mut m = Mobil {
                    me,
                    free_me,
                    own,
                    own_front,
                    a_own,
                    old: None,
                };
                self.change_lane_policy(i, v, &mut d, &mut m);
            }
            if d.target_lane_index != before {
                let g = target_number(d.target_lane_index);
                if g != gt {
                    gt = g;
                    ct = lanes[gt].local_coordinates(v.position);
                }
            }
        }
        d.steering = self
            .steering_at(v, &lanes[gt], ct)
            .clamp(-MAX_STEERING_ANGLE, MAX_STEERING_ANGLE);
        let mut a = a_own;
        if v.lane_index != d.target_lane_index {
            let target = self.near(Some(i), gt, ct.0);
            let front = self.at(gt, target.front);
            let b = self.idm_at(free_me, Some(&me), front.as_ref());
            a = a.min(b);
        }
        d.acceleration = a.clamp(-self.idm.acc_max, self.idm.acc_max);
        Some(d)
    }

    /// `change_lane_policy` while a lane change is under way: abort it when another
    /// controlled vehicle heads for the same lane from a lane of its own, too close ahead.
    fn abort_lane_change(&self, i: usize, v: &Vehicle, d: &mut Decision) {
        if v.lane_index.same_road(&d.target_lane_index) {
            for (j, o) in self.vehicles.iter().enumerate() {
                if j != i
                    && o.lane_index != d.target_lane_index
                    && o.kind.is_controlled()
                    && o.target_lane_index == d.target_lane_index
                {
                    let dist = self.lane_distance(v.lane, v.position, o.position);
                    let d_star = self.desired_gap(&Kin::of(v), &Kin::of(o));
                    if 0.0 < dist && dist < d_star {
                        d.target_lane_index = v.lane_index;
                        break;
                    }
                }
            }
        }
    }

    /// MOBIL `change_lane_policy` once the lane-change timer is due, on its own lane.
    fn change_lane_policy(&self, i: usize, v: &Vehicle, d: &mut Decision, m: &mut Mobil) {
        d.timer = 0.0;
        let (sides, n) = self.network.side_lanes(v.lane_index);
        for &cand in &sides[..n] {
            if v.speed.abs() < 1.0 {
                continue;
            }
            let gc = self
                .network
                .lane_number(cand)
                .expect("lane index from this network");
            let lane = &self.network.lanes()[gc];
            let (s, r) = lane.local_coordinates(v.position);
            if !lane.is_reachable_at(s, r) {
                continue;
            }
            if self.mobil_at(i, v, d, cand, gc, s, m) {
                d.target_lane_index = cand;
            }
        }
    }

    /// `IDMVehicle.mobil(lane_index)`: would changing to `cand` be safe and worth it?
    pub fn mobil(&self, i: usize, v: &Vehicle, cand: LaneIndex) -> bool {
        let net = &self.network;
        let g_own = net
            .lane_number(v.lane_index)
            .expect("lane index from this network");
        let me = At {
            kin: Kin::of(v),
            g: g_own,
            s: net.lanes()[g_own].local_coordinates(v.position).0,
        };
        let free_me = Some(self.idm_free(v.delta, &me.kin));
        let own = self.near(Some(i), g_own, me.s);
        let own_front = self.at(g_own, own.front);
        let a_own = self.idm_at(free_me, Some(&me), own_front.as_ref());
        let mut m = Mobil {
            me,
            free_me,
            own,
            own_front,
            a_own,
            old: None,
        };
        let gc = net.lane_number(cand).expect("lane index from this network");
        let s = net.lanes()[gc].local_coordinates(v.position).0;
        let d = Decision {
            target_lane_index: v.target_lane_index,
            route: v.route,
            timer: v.timer,
            steering: v.steering,
            acceleration: v.acceleration,
        };
        self.mobil_at(i, v, &d, cand, gc, s, &mut m)
    }

    /// [`mobil`](Self::mobil) for `cand` (global lane `gc`, where the vehicle has `s_c`),
    /// with the terms of the vehicle's own lane from `m` (computed at most once per act).
    #[allow(clippy::too_many_arguments)]
    fn mobil_at(
        &self,
        i: usize,
        v: &Vehicle,
        d: &Decision,
        cand: LaneIndex,
        gc: usize,
        s_c: f64,
        m: &mut Mobil,
    ) -> bool {
        let p = &self.idm;
        let me_c = At {
            s: s_c,
            g: gc,
            ..m.me
        };
        let new = self.near(Some(i), gc, s_c);
        let (new_pre, new_fol) = (self.at(gc, new.front), self.at(gc, new.rear));
        let free_new = new_fol.map(|f| self.idm_free(v.delta, &f.kin));
        let new_following_a = self.idm_at(free_new, new_fol.as_ref(), new_pre.as_ref());
        let new_following_pred_a = self.idm_at(free_new, new_fol.as_ref(), Some(&me_c));
        if new_following_pred_a < -p.lane_change_max_braking_imposed {
            return false;
        }
        let self_pred_a = self.idm_at(m.free_me, Some(&m.me), new_pre.as_ref());
        match d.route.first() {
            Some(step) if step.id.is_some() => {
                let want = step.id.unwrap_or(0) as i64;
                let t = d.target_lane_index.id as i64;
                if (cand.id as i64 - t).signum() != (want - t).signum() {
                    return false;
                }
                if self_pred_a < -p.lane_change_max_braking_imposed {
                    return false;
                }
            }
            _ => {
                let self_a = m.a_own;
                let (old_following_a, old_following_pred_a) = match m.old {
                    Some(old) => old,
                    None => {
                        let old_fol = self.at(m.own.g, m.own.rear);
                        let free_old = old_fol.map(|f| self.idm_free(v.delta, &f.kin));
                        let old = (
                            self.idm_at(free_old, old_fol.as_ref(), Some(&m.me)),
                            self.idm_at(free_old, old_fol.as_ref(), m.own_front.as_ref()),
                        );
                        m.old = Some(old);
                        old
                    }
                };
                let jerk = self_pred_a - self_a
                    + p.politeness
                        * (new_following_pred_a - new_following_a + old_following_pred_a
                            - old_following_a);
                if jerk < p.lane_change_min_acc_gain {
                    return false;
                }
            }
        }
        true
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
        let net = &self.network;
        for v in self.vehicles.iter_mut() {
            v.integrate(dt);
            let g = net.closest_lane_hinted(v.position, v.heading, Some(v.lane));
            v.lane = g;
            v.lane_index = net.index_of(g);
        }
        let n = self.vehicles.len();
        let mut cache = std::mem::take(self.cache.0.get_mut());
        let checkers = self.vehicles.iter().filter(|v| v.check_collisions).count();
        if checkers < n && 4 * checkers <= n && cache.order.capacity() >= n {
            // Few vehicles check collisions (highway-fast-v0: the ego only), and a pair with
            // neither checking is skipped anyway: visit only the pairs with a checker, in the
            // same (i, j) order.
            cache.order.clear();
            for (k, v) in self.vehicles.iter().enumerate() {
                if v.check_collisions {
                    cache.order.push(k as u32);
                }
            }
            for i in 0..n {
                if self.vehicles[i].check_collisions {
                    for j in i + 1..n {
                        self.collide_vehicles(i, j, dt);
                    }
                } else {
                    for &j in cache.order.iter().filter(|&&j| j as usize > i) {
                        self.collide_vehicles(i, j as usize, dt);
                    }
                }
                for j in 0..self.objects.len() {
                    self.collide_object(i, j, dt);
                }
            }
        } else if !self.candidate_pairs(dt, &mut cache) {
            for i in 0..n {
                for j in i + 1..n {
                    self.collide_vehicles(i, j, dt);
                }
                for j in 0..self.objects.len() {
                    self.collide_object(i, j, dt);
                }
            }
        } else {
            // highway-env's order: for each i, the pairs (i, j > i), then i against every
            // object. Only pairs the sweep found can pass the circle pre-check.
            let mut k = 0;
            for i in 0..n {
                while k < cache.pairs.len() && cache.pairs[k].0 as usize == i {
                    self.collide_vehicles(i, cache.pairs[k].1 as usize, dt);
                    k += 1;
                }
                for j in 0..self.objects.len() {
                    self.collide_object(i, j, dt);
                }
            }
        }
        *self.cache.0.get_mut() = cache;
        self.frames += 1;
    }

    /// `step` without the sweep (the plain double loop), to test their equality.
    #[cfg(test)]
    pub(crate) fn step_unswept(&mut self, dt: f64) {
        let net = &self.network;
        for v in self.vehicles.iter_mut() {
            v.integrate(dt);
            let g = net.closest_lane_hinted(v.position, v.heading, Some(v.lane));
            v.lane = g;
            v.lane_index = net.index_of(g);
        }
        let n = self.vehicles.len();
        for i in 0..n {
            for j in i + 1..n {
                self.collide_vehicles(i, j, dt);
            }
            for j in 0..self.objects.len() {
                self.collide_object(i, j, dt);
            }
        }
        self.frames += 1;
    }

    /// Sweep and prune along x: every vehicle pair whose x distance is within a bound that no
    /// pair passing highway-env's circle pre-check can exceed, sorted as (i, j), i < j.
    /// Returns false (use the plain double loop) for small scenes or when the preallocated
    /// pair buffer would overflow.
    fn candidate_pairs(&self, dt: f64, c: &mut LaneCache) -> bool {
        let n = self.vehicles.len();
        if n < 12 || c.order.capacity() < n || c.pairs.capacity() < 4 * n {
            return false;
        }
        let mut max_lw = 0.0f64;
        let mut max_reach = 0.0f64;
        c.order.clear();
        for (i, v) in self.vehicles.iter().enumerate() {
            max_lw = max_lw.max(v.length + v.width);
            max_reach = max_reach.max((v.speed * dt).abs());
            c.order.push(i as u32);
        }
        let bound = (max_lw + max_reach) * (1.0 + 1e-9) + 1e-9;
        let vs = &self.vehicles;
        c.order.sort_unstable_by(|&a, &b| {
            vs[a as usize].position[0]
                .total_cmp(&vs[b as usize].position[0])
                .then(a.cmp(&b))
        });
        c.pairs.clear();
        for a in 0..n {
            let ia = c.order[a] as usize;
            let xa = vs[ia].position[0];
            for b in a + 1..n {
                let ib = c.order[b] as usize;
                if vs[ib].position[0] - xa > bound {
                    break;
                }
                if c.pairs.len() == c.pairs.capacity() {
                    return false;
                }
                c.pairs.push((ia.min(ib) as u32, ia.max(ib) as u32));
            }
        }
        if !vs.iter().all(|v| v.position[0].is_finite()) {
            return false;
        }
        c.pairs.sort_unstable();
        true
    }

    fn collide_vehicles(&mut self, i: usize, j: usize, dt: f64) {
        let (a, b) = (&self.vehicles[i], &self.vehicles[j]);
        if !(a.check_collisions || b.check_collisions) {
            return;
        }
        let (dx, dy) = (b.position[0] - a.position[0], b.position[1] - a.position[1]);
        if far_apart(
            dx,
            dy,
            a.length + a.width + b.length + b.width,
            a.speed * dt,
        ) {
            return;
        }
        if (dx * dx + dy * dy).sqrt() > (a.diagonal() + b.diagonal()) / 2.0 + a.speed * dt {
            return;
        }
        let pa = polygon_cs(a.position, a.direction(), a.length, a.width);
        let pb = polygon_cs(b.position, b.direction(), b.length, b.width);
        let (va, vb) = (a.velocity(), b.velocity());
        let c = polygons_intersect(&pa, &pb, [va[0] * dt, va[1] * dt], [vb[0] * dt, vb[1] * dt]);
        if c.will_intersect {
            let t = c.translation;
            self.vehicles[i].impact = Some([t[0] / 2.0, t[1] / 2.0]);
            self.vehicles[j].impact = Some([-t[0] / 2.0, -t[1] / 2.0]);
        }
        if c.intersecting {
            self.vehicles[i].crashed = true;
            self.vehicles[j].crashed = true;
        }
    }

    fn collide_object(&mut self, i: usize, j: usize, dt: f64) {
        let (a, o) = (&self.vehicles[i], &self.objects[j]);
        // Objects keep highway-env's default `check_collisions = True`, so a pair is never
        // skipped on that account.
        let (dx, dy) = (o.position[0] - a.position[0], o.position[1] - a.position[1]);
        if far_apart(
            dx,
            dy,
            a.length + a.width + o.length + o.width,
            a.speed * dt,
        ) {
            return;
        }
        if separated_on_object_axes(a.position, a.diagonal(), (a.speed * dt).abs(), o) {
            return;
        }
        if (dx * dx + dy * dy).sqrt() > (a.diagonal() + o.diagonal()) / 2.0 + a.speed * dt {
            return;
        }
        let pa = polygon_cs(a.position, a.direction(), a.length, a.width);
        let po = polygon(o.position, o.heading, o.length, o.width);
        let va = a.velocity();
        let c = polygons_intersect(&pa, &po, [va[0] * dt, va[1] * dt], [0.0, 0.0]);
        let solid = o.solid;
        if c.will_intersect && solid {
            self.vehicles[i].impact = Some(c.translation);
        }
        if c.intersecting {
            if solid {
                self.vehicles[i].crashed = true;
                self.objects[j].crashed = true;
            } else {
                self.objects[j].hit = true;
            }
        }
    }

    /// `Road.close_objects_to(vehicle, distance, count, see_behind, sort=True, vehicles_only)`
    /// into `out` (cleared first): things within `distance` of vehicle `me`, sorted by
    /// |lane distance| (stable), at most `count`.
    #[allow(clippy::too_many_arguments)]
    pub fn close_objects(
        &self,
        me: usize,
        distance: f64,
        count: usize,
        see_behind: bool,
        sort: bool,
        vehicles_only: bool,
        out: &mut Vec<(f64, Thing)>,
    ) {
        out.clear();
        let ego = &self.vehicles[me];
        let near = |p: [f64; 2]| {
            let (dx, dy) = (p[0] - ego.position[0], p[1] - ego.position[1]);
            (dx * dx + dy * dy).sqrt() < distance
        };
        // `lane_distance` with the ego's own `s` projected once.
        let lane = &self.network.lanes()[ego.lane];
        let s_ego = lane.local_coordinates(ego.position).0;
        let lane_distance = |p: [f64; 2]| lane.local_coordinates(p).0 - s_ego;
        for (i, v) in self.vehicles.iter().enumerate() {
            if i == me || !near(v.position) {
                continue;
            }
            let d = lane_distance(v.position);
            if see_behind || -2.0 * ego.length < d {
                out.push((d, Thing::Vehicle(i)));
            }
        }
        if !vehicles_only {
            for (i, o) in self.objects.iter().enumerate() {
                if !near(o.position) {
                    continue;
                }
                let d = lane_distance(o.position);
                if -2.0 * ego.length < d {
                    out.push((d, Thing::Object(i)));
                }
            }
        }
        if sort {
            // Python's stable sort by |d|: ties keep their order (vehicles before objects, by
            // index), which is `Thing`'s order; unstable sorting with that tie-break never
            // allocates.
            out.sort_unstable_by(|a, b| a.0.abs().total_cmp(&b.0.abs()).then(a.1.cmp(&b.1)));
        }
        if count > 0 {
            out.truncate(count);
        }
    }
}

/// A cheap, conservative form of highway-env's circle pre-check: each diagonal is at most
/// length + width, so beyond `(Σ (l + w)) / 2 + reach` (with a relative margin far above
/// rounding) the exact test would skip the pair too. Pairs inside go to the exact test.
fn far_apart(dx: f64, dy: f64, sum_lw: f64, reach: f64) -> bool {
    let bound = (sum_lw / 2.0 + reach.abs()) * (1.0 + 1e-9) + 1e-9;
    dx * dx + dy * dy > bound * bound
}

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
    fn route_lanes(&self, v: &Vehicle) -> ([Option<usize>; super::road::MAX_ROUTE], usize) {
        let own = [super::road::RouteStep {
            from: v.lane_index.from,
            to: v.lane_index.to,
            id: Some(v.lane_index.id),
        }];
        let route = if v.route.is_empty() {
            &own[..]
        } else {
            v.route.as_slice()
        };
        let mut out = [None; super::road::MAX_ROUTE];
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
    fn respect_priorities(&self, i: usize, j: usize) -> usize {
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

/// True when, along one of the object's own axes, the vehicle's circumcircle grown by its
/// displacement lies wholly outside the object: SAT then separates both the static and the
/// swept intervals on that axis (one of the axes highway-env tests), so it would report
/// neither `intersecting` nor `will_intersect`. Skipping such pairs changes nothing.
pub(crate) fn separated_on_object_axes(p: [f64; 2], diag: f64, reach: f64, o: &Object) -> bool {
    let (c, s) = (o.heading.cos(), o.heading.sin());
    let (dx, dy) = (p[0] - o.position[0], p[1] - o.position[1]);
    let (u, v) = ((c * dx + s * dy).abs(), (-s * dx + c * dy).abs());
    let grow = (diag / 2.0 + reach) * (1.0 + 1e-9) + 1e-9;
    u - o.length / 2.0 > grow || v - o.width / 2.0 > grow
}
