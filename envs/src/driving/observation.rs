//! Observations (highway-env `envs/common/observation.py`).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::config::KinematicsConfig;
use super::road::DEFAULT_WIDTH;
use super::vehicle::{Vehicle, MAX_SPEED};
use super::world::{Thing, World};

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

fn thing_features(world: &World, t: Thing, intentions: bool) -> [f64; 13] {
    match t {
        Thing::Vehicle(i) => vehicle_features(world, &world.vehicles[i], intentions),
        Thing::Object(i) => {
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

    pub fn dim(&self) -> usize {
        self.rows * self.features.len()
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
        close: &mut Vec<(f64, Thing)>,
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
