//! Top-down picture of a driving scene: road, lane markings, vehicles (ego highlighted),
//! objects. highway-env's screen has y growing downwards, so world y is drawn mirrored to match
//! its pictures (lane 0 on top).

use super::road::LineType;
use super::world::World;
use crate::render::{Canvas, Rgba};
use crate::{EnvError, Image};

const GRASS: Rgba = [100, 100, 100, 255];
const ASPHALT: Rgba = [150, 150, 150, 255];
const MARKING: Rgba = [255, 255, 255, 255];
const EGO: Rgba = [50, 200, 0, 255];
const OTHER: Rgba = [100, 200, 255, 255];
const CRASHED: Rgba = [255, 100, 100, 255];
const OBSTACLE: Rgba = [200, 200, 0, 255];
const LANDMARK: Rgba = [60, 160, 60, 255];

/// Draws `world` around `anchor` (a world point, usually the ego): `centering` is where the
/// anchor sits in the picture (fractions), `scaling` px/m at a picture `screen_width` px wide
/// (scaled to `width`). Vehicle 0 is the ego.
pub fn draw(
    world: &World,
    anchor: [f64; 2],
    centering: [f64; 2],
    scaling: f64,
    width: u32,
    height: u32,
    screen_width: u32,
) -> Result<Image, EnvError> {
    let scale = scaling * width as f64 / screen_width.max(1) as f64;
    let (wm, hm) = (width as f64 / scale, height as f64 / scale);
    let (ex, ey) = (anchor[0], -anchor[1]);
    let x0 = ex - centering[0] * wm;
    let y_top = ey + centering[1] * hm;
    let view = (x0, y_top - hm, x0 + wm, y_top);
    let mut c = Canvas::new(width, height, view, GRASS)?;
    let centre = [
        ex + (0.5 - centering[0]) * wm,
        -(ey + (centering[1] - 0.5) * hm),
    ];
    let reach = (wm * wm + hm * hm).sqrt();
    for (_, lane) in world.network.all_lanes() {
        let (s0, s1) = if lane.length <= 500.0 {
            (0.0, lane.length)
        } else {
            let s = lane.local_coordinates(centre).0;
            ((s - reach).max(0.0), (s + reach).min(lane.length))
        };
        if s1 <= s0 {
            continue;
        }
        let step = 2.0f64;
        let n = ((s1 - s0) / step).ceil() as usize;
        let at = |s: f64, r: f64| {
            let p = lane.position(s, r);
            (p[0], -p[1])
        };
        for k in 0..n {
            let (a, b) = (s0 + k as f64 * step, (s0 + (k + 1) as f64 * step).min(s1));
            c.line(at(a, 0.0), at(b, 0.0), lane.width * scale, ASPHALT);
        }
        for (side, lt) in [(-1.0, lane.line_types[0]), (1.0, lane.line_types[1])] {
            let r = side * lane.width / 2.0;
            for k in 0..n {
                let (a, b) = (s0 + k as f64 * step, (s0 + (k + 1) as f64 * step).min(s1));
                let draw = match lt {
                    LineType::None => false,
                    LineType::Striped => k % 4 < 2,
                    LineType::Continuous | LineType::ContinuousLine => true,
                };
                if draw {
                    c.line(at(a, r), at(b, r), 1.0, MARKING);
                }
            }
        }
    }
    let body = |c: &mut Canvas, p: [f64; 2], h: f64, l: f64, w: f64, color: Rgba| {
        let half = ((l - w) / 2.0).max(0.0);
        let (dx, dy) = (h.cos() * half, h.sin() * half);
        c.line(
            (p[0] - dx, -(p[1] - dy)),
            (p[0] + dx, -(p[1] + dy)),
            w * scale,
            color,
        );
    };
    for o in &world.objects {
        body(
            &mut c,
            o.position,
            o.heading,
            o.length,
            o.width,
            if o.solid { OBSTACLE } else { LANDMARK },
        );
    }
    for (i, v) in world.vehicles.iter().enumerate().rev() {
        let color = if v.crashed {
            CRASHED
        } else if i == world.ego {
            EGO
        } else {
            OTHER
        };
        body(&mut c, v.position, v.heading, v.length, v.width, color);
    }
    Ok(c.finish())
}
