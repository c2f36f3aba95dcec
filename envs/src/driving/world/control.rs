//! `ControlledVehicle` and `MDPVehicle`: the meta-actions of a controlled vehicle, its
//! pure-pursuit steering towards the target lane and its proportional speed control.

use super::World;
use crate::driving::road::{not_zero, wrap_to_pi, Lane, LaneIndex};
use crate::driving::vehicle::{
    speed_to_index, Kind, Vehicle, DELTA_SPEED, KP_A, KP_HEADING, KP_LATERAL, MAX_STEERING_ANGLE,
    TAU_PURSUIT,
};

/// A high-level action of a controlled vehicle (`DiscreteMetaAction` names).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MetaAction {
    LaneLeft,
    Idle,
    LaneRight,
    Faster,
    Slower,
}

impl World {
    /// `ControlledVehicle.steering_control(target_lane_index)`.
    pub fn steering_control(&self, v: &Vehicle, target: LaneIndex) -> f64 {
        let lane = self.network.lane(target);
        self.steering_at(v, lane, lane.local_coordinates(v.position))
    }

    /// [`steering_control`](Self::steering_control) towards `lane`, on which the vehicle has
    /// coordinates `(s, r)`.
    pub(super) fn steering_at(&self, v: &Vehicle, lane: &Lane, (s, r): (f64, f64)) -> f64 {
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
    pub(super) fn follow_road(&self, v: &mut Vehicle) {
        if self.network.lane(v.target_lane_index).after_end(v.position) {
            v.target_lane_index =
                self.network
                    .next_lane(v.target_lane_index, &mut v.route, v.position);
        }
    }

    /// `ControlledVehicle.act(action)` (and `MDPVehicle.act`) for the vehicle `v`.
    pub fn controlled_act(&self, v: &mut Vehicle, action: Option<MetaAction>) {
        if v.kind == Kind::Mdp {
            if let Some(m @ (MetaAction::Faster | MetaAction::Slower)) = action {
                let base = speed_to_index(v.speed, &self.target_speeds) as i64;
                let idx = if m == MetaAction::Faster {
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
            Some(MetaAction::Faster) => v.target_speed += DELTA_SPEED,
            Some(MetaAction::Slower) => v.target_speed -= DELTA_SPEED,
            Some(m @ (MetaAction::LaneLeft | MetaAction::LaneRight)) => {
                let t = v.target_lane_index;
                let n = self.network.lanes_on(t.from, t.to) as i64;
                let id = t.id as i64 + if m == MetaAction::LaneRight { 1 } else { -1 };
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
}
