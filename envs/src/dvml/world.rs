//! The arena: hazard and goal placement (Safety-Gymnasium's keep-out sampling), the hallway,
//! and the pseudo-lidar.

use std::f64::consts::{PI, TAU};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::config::{DvmlConfig, Layout, LidarConfig};

/// Tries per object before the whole layout is drawn again, and layouts before giving up on
/// keep-outs (Safety-Gymnasium: 100 and 10 000). `validate` keeps layouts sparse enough that
/// the last resort — accepting the final draw — is not reached in practice.
const TRIES_PER_OBJECT: usize = 100;
const LAYOUT_TRIES: usize = 10_000;
/// Tries for a new goal after one is reached.
const GOAL_TRIES: usize = 10_000;

/// Where the machine starts: footprint centre and heading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

fn far_enough(p: [f64; 2], k: f64, others: &[[f64; 2]], k_other: f64) -> bool {
    others
        .iter()
        .all(|q| (p[0] - q[0]).hypot(p[1] - q[1]) >= k + k_other)
}

/// Draws a full layout into `hazards` (cleared first); returns the start and the first goal.
pub fn sample_layout(
    cfg: &DvmlConfig,
    layout: Layout,
    rng: &mut ChaCha8Rng,
    hazards: &mut Vec<[f64; 2]>,
) -> (Start, [f64; 2]) {
    match layout {
        Layout::Open => sample_open(cfg, rng, hazards),
        Layout::Hallway => sample_hallway(cfg, rng, hazards),
    }
}

fn in_square(rng: &mut ChaCha8Rng, half: f64, keepout: f64) -> [f64; 2] {
    let h = (half - keepout).max(0.0);
    [uniform(rng, -h, h), uniform(rng, -h, h)]
}

fn sample_open(
    cfg: &DvmlConfig,
    rng: &mut ChaCha8Rng,
    hazards: &mut Vec<[f64; 2]>,
) -> (Start, [f64; 2]) {
    let half = cfg.arena_size / 2.0;
    let (kr, kg, kh) = (cfg.robot_keepout, cfg.goal_keepout, cfg.hazards_keepout);
    let mut result = None;
    'layout: for _ in 0..LAYOUT_TRIES {
        hazards.clear();
        let robot = in_square(rng, half, kr);
        let mut goal = None;
        for _ in 0..TRIES_PER_OBJECT {
            let g = in_square(rng, half, kg);
            if far_enough(g, kg, &[robot], kr) {
                goal = Some(g);
                break;
            }
        }
        let Some(goal) = goal else { continue };
        for _ in 0..cfg.hazards_num {
            let mut placed = false;
            for _ in 0..TRIES_PER_OBJECT {
                let h = in_square(rng, half, kh);
                if far_enough(h, kh, &[robot], kr)
                    && far_enough(h, kh, &[goal], kg)
                    && far_enough(h, kh, hazards, kh)
                {
                    hazards.push(h);
                    placed = true;
                    break;
                }
            }
            if !placed {
                continue 'layout;
            }
        }
        result = Some((robot, goal));
        break;
    }
    let (robot, goal) = result.unwrap_or_else(|| {
        // Last resort: keep-outs ignored (not reached with validated configs).
        hazards.clear();
        let robot = in_square(rng, half, kr);
        let goal = in_square(rng, half, kg);
        for _ in 0..cfg.hazards_num {
            hazards.push(in_square(rng, half, kh));
        }
        (robot, goal)
    });
    let heading = uniform(rng, -PI, PI);
    (
        Start {
            x: robot[0],
            y: robot[1],
            heading,
        },
        goal,
    )
}

/// The x range of the zone at one end of the hallway (`end` = −1 or +1).
fn end_zone(cfg: &DvmlConfig, end: f64) -> (f64, f64) {
    let half = cfg.hallway.length / 2.0;
    let (a, b) = (end * (half - 2.5), end * (half - 0.5));
    (a.min(b), a.max(b))
}

fn sample_hallway(
    cfg: &DvmlConfig,
    rng: &mut ChaCha8Rng,
    hazards: &mut Vec<[f64; 2]>,
) -> (Start, [f64; 2]) {
    hazards.clear();
    let (len, width, r) = (cfg.hallway.length, cfg.hallway.width, cfg.hazards_size);
    // Two rows along the walls: ⌈n/2⌉ on the left (+y), ⌊n/2⌋ on the right, evenly spaced with
    // a jitter of 0.15 spacing along the hallway and up to 0.3 radii outwards.
    let left = cfg.hazards_num.div_ceil(2);
    for (side, count) in [(1.0, left), (-1.0, cfg.hazards_num - left)] {
        if count == 0 {
            continue;
        }
        let spacing = len / count as f64;
        for i in 0..count {
            let x = -len / 2.0 + (i as f64 + 0.5) * spacing + uniform(rng, -0.15, 0.15) * spacing;
            let y = side * (width / 2.0 + r + uniform(rng, 0.0, 0.3) * r);
            hazards.push([x, y]);
        }
    }
    let end = if rng.random_bool(0.5) { -1.0 } else { 1.0 };
    let (lo, hi) = end_zone(cfg, end);
    let ky = (width / 2.0 - cfg.robot_keepout).max(0.0);
    let start = Start {
        x: uniform(rng, lo, hi),
        y: uniform(rng, -ky, ky),
        heading: uniform(rng, -PI, PI),
    };
    let goal = hallway_goal(cfg, rng, -end);
    (start, goal)
}

fn hallway_goal(cfg: &DvmlConfig, rng: &mut ChaCha8Rng, end: f64) -> [f64; 2] {
    let (lo, hi) = end_zone(cfg, end);
    let ky = (cfg.hallway.width / 2.0 - cfg.goal_keepout).max(0.0);
    [uniform(rng, lo, hi), uniform(rng, -ky, ky)]
}

/// A new goal once one is reached, with the machine's footprint centre at `robot`. Open: clear
/// of the hazards and the machine by their keep-outs. Hallway: at the end away from the machine.
pub fn next_goal(
    cfg: &DvmlConfig,
    layout: Layout,
    rng: &mut ChaCha8Rng,
    hazards: &[[f64; 2]],
    robot: [f64; 2],
) -> [f64; 2] {
    match layout {
        Layout::Hallway => hallway_goal(cfg, rng, if robot[0] < 0.0 { 1.0 } else { -1.0 }),
        Layout::Open => {
            let half = cfg.arena_size / 2.0;
            let kg = cfg.goal_keepout;
            let mut g = in_square(rng, half, kg);
            for _ in 1..GOAL_TRIES {
                if far_enough(g, kg, &[robot], cfg.robot_keepout)
                    && far_enough(g, kg, hazards, cfg.hazards_keepout)
                {
                    break;
                }
                g = in_square(rng, half, kg);
            }
            g
        }
    }
}

/// Safety-Gymnasium's pseudo-lidar (`_obs_lidar_pseudo`): each object lights the egocentric
/// bin its centre falls in with its closeness, and with aliasing the two neighbours in
/// proportion to where in the bin it lies; a bin keeps the largest reading. `out` is zeroed.
pub fn lidar(
    cfg: &LidarConfig,
    origin: [f64; 2],
    heading: f64,
    objects: &[[f64; 2]],
    out: &mut [f32],
) {
    out.fill(0.0);
    let n = out.len();
    let bin_size = TAU / n as f64;
    let (s, c) = heading.sin_cos();
    for p in objects {
        let (dx, dy) = (p[0] - origin[0], p[1] - origin[1]);
        let (ex, ey) = (c * dx + s * dy, -s * dx + c * dy);
        let dist = ex.hypot(ey);
        let angle = ey.atan2(ex).rem_euclid(TAU);
        let bin = ((angle / bin_size) as usize).min(n - 1);
        let sensor = match cfg.max_dist {
            Some(m) => (m - dist).max(0.0) / m,
            None => (-cfg.exp_gain * dist).exp(),
        };
        let put = |o: &mut f32, v: f64| *o = o.max(v as f32);
        put(&mut out[bin], sensor);
        if cfg.alias {
            let alias = ((angle - bin as f64 * bin_size) / bin_size).clamp(0.0, 1.0);
            put(&mut out[(bin + 1) % n], alias * sensor);
            put(&mut out[(bin + n - 1) % n], (1.0 - alias) * sensor);
        }
    }
}
