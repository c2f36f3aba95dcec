//! MOBIL (Kesting et al., "Minimizing Overall Braking Induced by Lane changes"):
//! `IDMVehicle.change_lane_policy` and `mobil`. A vehicle's own-lane terms are computed once
//! per act and shared by its candidate lanes.

use super::idm::{Decision, MotionOnLane, MotionState};
use super::neighbours::LaneNeighbours;
use super::World;
use crate::driving::road::LaneIndex;
use crate::driving::vehicle::Vehicle;

/// One IDM vehicle's own-lane MOBIL terms, shared by its candidate lanes.
pub(super) struct Mobil {
    pub(super) me: MotionOnLane,
    pub(super) free_me: Option<f64>,
    pub(super) own: LaneNeighbours,
    pub(super) own_front: Option<MotionOnLane>,
    /// `acceleration(self, old_preceding)`.
    pub(super) a_own: f64,
    /// `(acceleration(old_following, self), acceleration(old_following, old_preceding))`.
    pub(super) old: Option<(f64, f64)>,
}

impl Mobil {
    /// The own-lane terms; the old follower's are computed on first use.
    pub(super) fn new(
        me: MotionOnLane,
        free_me: Option<f64>,
        own: LaneNeighbours,
        own_front: Option<MotionOnLane>,
        a_own: f64,
    ) -> Self {
        Self {
            me,
            free_me,
            own,
            own_front,
            a_own,
            old: None,
        }
    }
}

impl World {
    /// `change_lane_policy` while a lane change is under way: abort it when another
    /// controlled vehicle heads for the same lane from a lane of its own, too close ahead.
    pub(super) fn abort_lane_change(&self, i: usize, v: &Vehicle, d: &mut Decision) {
        if v.lane_index.same_road(&d.target_lane_index) {
            for (j, o) in self.vehicles.iter().enumerate() {
                if j != i
                    && o.lane_index != d.target_lane_index
                    && o.kind.is_controlled()
                    && o.target_lane_index == d.target_lane_index
                {
                    let dist = self.lane_distance(v.lane, v.position, o.position);
                    let d_star = self.desired_gap(&MotionState::of(v), &MotionState::of(o));
                    if 0.0 < dist && dist < d_star {
                        d.target_lane_index = v.lane_index;
                        break;
                    }
                }
            }
        }
    }

    /// MOBIL `change_lane_policy` once the lane-change timer is due, on its own lane.
    pub(super) fn change_lane_policy(
        &self,
        i: usize,
        v: &Vehicle,
        d: &mut Decision,
        m: &mut Mobil,
    ) {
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
        let me = MotionOnLane {
            kin: MotionState::of(v),
            g: g_own,
            s: net.lanes()[g_own].local_coordinates(v.position).0,
        };
        let free_me = Some(self.idm_free(v.delta, &me.kin));
        let own = self.near(Some(i), g_own, me.s);
        let own_front = self.at(g_own, own.front);
        let a_own = self.idm_at(free_me, Some(&me), own_front.as_ref());
        let mut m = Mobil::new(me, free_me, own, own_front, a_own);
        let gc = net.lane_number(cand).expect("lane index from this network");
        let s = net.lanes()[gc].local_coordinates(v.position).0;
        let d = Decision::unchanged(v);
        self.mobil_at(i, v, &d, cand, gc, s, &mut m)
    }

    /// [`mobil`](Self::mobil) for `cand` (global lane `gc`, where the vehicle has `s_c`),
    /// with the terms of the vehicle's own lane from `m` (computed at most once per act).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn mobil_at(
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
        let me_c = MotionOnLane {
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
}
