//! Who is around a vehicle: `Road.neighbour_vehicles` (the nearest thing ahead and behind on
//! a lane) and `close_objects_to` (what an observation lists). `act()` asks the same lanes the
//! same question once per vehicle while nothing moves, so each lane's row is computed once per
//! frame ([`LaneCache`]); the answers are the ones the plain scan gives.

use super::regulation::PREDICTION_STEPS;
use super::{RoadEntity, World};
use crate::driving::road::LaneIndex;

/// The neighbours of a position on global lane `g`, each with its own `s` on that lane.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LaneNeighbours {
    pub g: usize,
    pub front: Option<(RoadEntity, f64)>,
    pub rear: Option<(RoadEntity, f64)>,
}

/// Lane coordinates of every vehicle and object on the lanes queried during one `act()`
/// phase, when no position changes: each lane's row is computed once per frame instead of once
/// per neighbour query. The values are the same `local_coordinates` results, so behaviour is
/// unchanged.
#[derive(Debug, Default)]
pub(super) struct LaneCache {
    pub(super) active: bool,
    /// Per global lane number: (s, thing) of every vehicle and solid object on that lane
    /// (|r| ≤ width/2 + 1), sorted by s then by road order (vehicles, then objects).
    pub(super) rows: Vec<Vec<(f64, u32)>>,
    pub(super) valid: Vec<bool>,
    /// Collision sweep scratch: vehicles by x, candidate pairs.
    pub(super) order: Vec<u32>,
    pub(super) pairs: Vec<(u32, u32)>,
    /// RegulatedRoad: each vehicle's constant-speed route prediction at t = 0.25 … 2.75 s.
    pub(super) predictions: Vec<[([f64; 2], f64); PREDICTION_STEPS]>,
    /// The box around each vehicle's predicted positions.
    pub(super) prediction_boxes: Vec<[f64; 4]>,
}

/// The cache belongs to no state: cloning gives an empty one, and it never affects equality.
#[derive(Debug, Default)]
pub(super) struct CacheCell(pub(super) std::cell::RefCell<LaneCache>);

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

impl World {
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

    /// `Road.neighbour_vehicles(vehicle, lane_index)`: the nearest vehicle or obstacle ahead
    /// (`s ≤ s_v`, later ones win ties) and behind on that lane, among those with
    /// |r| ≤ width/2 + 1. `me` is skipped; landmarks are never neighbours.
    pub fn neighbours(
        &self,
        me: Option<usize>,
        position: [f64; 2],
        lane_index: LaneIndex,
    ) -> (Option<RoadEntity>, Option<RoadEntity>) {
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
    pub(crate) fn near(&self, me: Option<usize>, g: usize, s: f64) -> LaneNeighbours {
        let lane = &self.network.lanes()[g];
        let (mut front, mut rear) = (None::<(RoadEntity, f64)>, None::<(RoadEntity, f64)>);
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
                    RoadEntity::Vehicle(k)
                } else {
                    RoadEntity::Object(k - nv)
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
            return LaneNeighbours { g, front, rear };
        }
        drop(cache);
        let mut consider = |t: RoadEntity, p: [f64; 2]| {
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
                consider(RoadEntity::Vehicle(i), v.position);
            }
        }
        for (i, o) in self.objects.iter().enumerate() {
            if o.solid {
                consider(RoadEntity::Object(i), o.position);
            }
        }
        LaneNeighbours { g, front, rear }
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
        out: &mut Vec<(f64, RoadEntity)>,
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
                out.push((d, RoadEntity::Vehicle(i)));
            }
        }
        if !vehicles_only {
            for (i, o) in self.objects.iter().enumerate() {
                if !near(o.position) {
                    continue;
                }
                let d = lane_distance(o.position);
                if -2.0 * ego.length < d {
                    out.push((d, RoadEntity::Object(i)));
                }
            }
        }
        if sort {
            // Python's stable sort by |d|: ties keep their order (vehicles before objects, by
            // index), which is `RoadEntity`'s order; unstable sorting with that tie-break never
            // allocates.
            out.sort_unstable_by(|a, b| a.0.abs().total_cmp(&b.0.abs()).then(a.1.cmp(&b.1)));
        }
        if count > 0 {
            out.truncate(count);
        }
    }
}
