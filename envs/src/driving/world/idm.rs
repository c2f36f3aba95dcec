//! `IDMVehicle`: the Intelligent Driver Model (Treiber et al.) that sets every IDM vehicle's
//! acceleration, and the act of an IDM vehicle (follow the road, MOBIL, steer, accelerate),
//! computed with the lane projections and neighbour queries shared between its parts.

use super::mobil::Mobil;
use super::{RoadEntity, World};
use crate::driving::road::{not_zero, LaneIndex};
use crate::driving::vehicle::{Object, Vehicle, MAX_STEERING_ANGLE};

/// The kinematic facts of a vehicle or object that IDM needs.
#[derive(Debug, Clone, Copy)]
pub struct MotionState {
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

impl MotionState {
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
    pub(super) fn velocity(&self) -> [f64; 2] {
        [self.speed * self.cos, self.speed * self.sin]
    }
}

/// A vehicle or object for IDM, with its `s` on global lane `g` (`usize::MAX`: none known).
#[derive(Debug, Clone, Copy)]
pub(super) struct MotionOnLane {
    pub(super) kin: MotionState,
    pub(super) g: usize,
    pub(super) s: f64,
}

/// The fields an IDM vehicle's `act` changes.
#[derive(Debug, Clone, Copy)]
pub(super) struct Decision {
    pub(super) target_lane_index: LaneIndex,
    pub(super) route: crate::driving::road::Route,
    pub(super) timer: f64,
    pub(super) steering: f64,
    pub(super) acceleration: f64,
}

impl Decision {
    /// What `v` does now, before its act changes any of it.
    pub(super) fn unchanged(v: &Vehicle) -> Self {
        Self {
            target_lane_index: v.target_lane_index,
            route: v.route,
            timer: v.timer,
            steering: v.steering,
            acceleration: v.acceleration,
        }
    }

    pub(super) fn apply(&self, v: &mut Vehicle) {
        v.target_lane_index = self.target_lane_index;
        v.route = self.route;
        v.timer = self.timer;
        v.steering = self.steering;
        v.acceleration = self.acceleration;
    }
}

impl World {
    /// A neighbour as IDM sees it, with its `s` on the lane it was found on.
    pub(super) fn at(&self, g: usize, found: Option<(RoadEntity, f64)>) -> Option<MotionOnLane> {
        found.map(|(t, s)| MotionOnLane {
            kin: self.kin(t),
            g,
            s,
        })
    }

    /// `s` of `at` on global lane `lane`: the known value when it was found there.
    pub(super) fn s_on(&self, lane: usize, at: &MotionOnLane) -> f64 {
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
    pub(super) fn idm_at(
        &self,
        free: Option<f64>,
        ego: Option<&MotionOnLane>,
        front: Option<&MotionOnLane>,
    ) -> f64 {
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
    pub fn idm_acceleration(
        &self,
        delta: f64,
        ego: Option<MotionState>,
        front: Option<MotionState>,
    ) -> f64 {
        let free = ego.map(|e| self.idm_free(delta, &e));
        self.idm_with_free(free, ego, front)
    }

    /// The free-road term `COMFORT_ACC_MAX · (1 − (v / v0)^δ)` of `idm_acceleration`, which
    /// does not depend on the front vehicle (computed once per ego and reused).
    pub fn idm_free(&self, delta: f64, ego: &MotionState) -> f64 {
        let p = &self.idm;
        let lane = &self.network.lanes()[ego.lane];
        let mut target = ego.target_speed;
        if let Some(limit) = lane.speed_limit {
            target = target.clamp(0.0, limit);
        }
        p.comfort_acc_max * (1.0 - (ego.speed.max(0.0) / not_zero(target).abs()).powf(delta))
    }

    /// `idm_acceleration` given the ego's free-road term (from [`Self::idm_free`]).
    pub fn idm_with_free(
        &self,
        free: Option<f64>,
        ego: Option<MotionState>,
        front: Option<MotionState>,
    ) -> f64 {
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
    pub fn desired_gap(&self, ego: &MotionState, front: &MotionState) -> f64 {
        let p = &self.idm;
        let ab = -p.comfort_acc_max * p.comfort_acc_min;
        let (ve, vf) = (ego.velocity(), front.velocity());
        let dir = [ego.cos, ego.sin];
        let dv = (ve[0] - vf[0]) * dir[0] + (ve[1] - vf[1]) * dir[1];
        p.distance_wanted + ego.speed * p.time_wanted + ego.speed * dv / (2.0 * ab.sqrt())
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
    pub(super) fn idm_decide(&self, i: usize, v: &Vehicle) -> Option<Decision> {
        if v.crashed {
            return None;
        }
        let mut d = Decision::unchanged(v);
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
        let me = MotionOnLane {
            kin: MotionState::of(v),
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
                let mut m = Mobil::new(me, free_me, own, own_front, a_own);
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
}
