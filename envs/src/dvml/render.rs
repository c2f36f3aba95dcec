//! Top-down picture of a DVML scene with a side inset of the mast.

use super::{world, DvmlEnv, Layout};
use crate::render::{text, Canvas, Rgba};
use crate::{EnvError, Image};

const FLOOR: Rgba = [228, 228, 222, 255];
const GRID: Rgba = [205, 205, 198, 255];
const ARENA: Rgba = [150, 150, 150, 255];
pub(super) const HAZARD: Rgba = [60, 110, 220, 150];
const HAZARD_EDGE: Rgba = [40, 80, 190, 255];
pub(super) const GOAL: Rgba = [40, 190, 80, 170];
pub(super) const MACHINE: Rgba = [240, 170, 20, 255];
const AXLE: Rgba = [90, 60, 10, 255];
const BASKET: Rgba = [200, 40, 40, 255];
const RAY_HAZARD: Rgba = [40, 80, 190, 200];
const RAY_GOAL: Rgba = [30, 150, 60, 200];
const INSET_BG: Rgba = [250, 250, 250, 235];
const INK: Rgba = [30, 30, 30, 255];
const FORE_AFT: Rgba = [230, 120, 20, 255];
const LATERAL: Rgba = [20, 150, 200, 255];

pub fn draw(env: &DvmlEnv, width: u32, height: u32) -> Result<Image, EnvError> {
    let cfg = &env.cfg;
    let p = &env.params;
    let m = &env.state.machine;
    let centre = m.centre(p);
    let goal = env.state.goal;
    // The region to show: the arena, and the machine and goal wherever they are.
    let (mut x0, mut y0, mut x1, mut y1) = match env.layout {
        Layout::Open => {
            let h = cfg.arena_size / 2.0;
            (-h, -h, h, h)
        }
        Layout::Hallway => {
            let (l, w) = (
                cfg.hallway.length / 2.0,
                cfg.hallway.width / 2.0 + 2.6 * cfg.hazards_size,
            );
            (-l, -w, l, w)
        }
    };
    for q in [centre, goal] {
        x0 = x0.min(q[0] - 1.0);
        x1 = x1.max(q[0] + 1.0);
        y0 = y0.min(q[1] - 1.0);
        y1 = y1.max(q[1] + 1.0);
    }
    let margin = 1.0;
    let (mut x0, mut y0, mut x1, mut y1) = (x0 - margin, y0 - margin, x1 + margin, y1 + margin);
    // Match the image's aspect so that circles stay round.
    let aspect = width as f64 / height.max(1) as f64;
    let (w, h) = (x1 - x0, y1 - y0);
    if w / h < aspect {
        let extra = (h * aspect - w) / 2.0;
        x0 -= extra;
        x1 += extra;
    } else {
        let extra = (w / aspect - h) / 2.0;
        y0 -= extra;
        y1 += extra;
    }
    let mut c = Canvas::new(width, height, (x0, y0, x1, y1), FLOOR)?;
    // One-metre grid, left out where its lines would be closer than a pixel (so the count
    // is bounded by the picture's size whatever the view spans).
    let lines = |lo: f64, hi: f64, px: u32| {
        let n = (hi - lo.ceil()).ceil();
        if n > 0.0 && n <= px as f64 {
            n as u32
        } else {
            0
        }
    };
    for k in 0..lines(x0, x1, width) {
        let gx = x0.ceil() + k as f64;
        c.line((gx, y0), (gx, y1), 1.0, GRID);
    }
    for k in 0..lines(y0, y1, height) {
        let gy = y0.ceil() + k as f64;
        c.line((x0, gy), (x1, gy), 1.0, GRID);
    }
    match env.layout {
        Layout::Open => {
            let h = cfg.arena_size / 2.0;
            for (a, b) in [
                ((-h, -h), (h, -h)),
                ((h, -h), (h, h)),
                ((h, h), (-h, h)),
                ((-h, h), (-h, -h)),
            ] {
                c.line(a, b, 2.0, ARENA);
            }
        }
        Layout::Hallway => {
            let (l, w) = (cfg.hallway.length / 2.0, cfg.hallway.width / 2.0);
            c.line((-l, w), (l, w), 1.5, ARENA);
            c.line((-l, -w), (l, -w), 1.5, ARENA);
        }
    }
    let r = cfg.hazards_size;
    for hz in &env.hazards {
        c.fill_circle(hz[0], hz[1], r, HAZARD);
        c.stroke_circle(hz[0], hz[1], r, 2.0, HAZARD_EDGE);
    }
    c.fill_circle(goal[0], goal[1], cfg.goal_size, GOAL);
    c.stroke_circle(goal[0], goal[1], cfg.goal_size, 2.0, [20, 120, 50, 255]);

    // Lidar rays: each bin's reading as a ray from the centre, as long as its closeness says
    // (a full-length ray is an object at the sensor).
    let n = cfg.lidar.num_bins;
    let mut readings = [0f32; 2 * super::config::MAX_BINS];
    let (hz_read, goal_read) = readings.split_at_mut(n);
    world::lidar(&cfg.lidar, centre, m.heading(), &env.hazards, hz_read);
    world::lidar(
        &cfg.lidar,
        centre,
        m.heading(),
        &[goal],
        &mut goal_read[..n],
    );
    let ray_len = cfg.lidar.max_dist.unwrap_or(5.0).min(4.0);
    for (reading, color) in [(&hz_read[..n], RAY_HAZARD), (&goal_read[..n], RAY_GOAL)] {
        for (i, &v) in reading.iter().enumerate() {
            if v <= 0.0 {
                continue;
            }
            let a = m.heading() + (i as f64 + 0.5) * std::f64::consts::TAU / n as f64;
            let len = ray_len * v as f64;
            c.line(
                (centre[0], centre[1]),
                (centre[0] + len * a.cos(), centre[1] + len * a.sin()),
                1.5,
                color,
            );
        }
    }

    // Footprint: a rotated rectangle filled with strokes along its length.
    let [fl, fw] = p.footprint;
    let stroke = 2.0 * (x1 - x0) / width as f64;
    let mut off = -fw / 2.0;
    // Strokes are 2 px apart: a footprint wider than the picture needs no more than this.
    let most = 2 * (width + height);
    let mut strokes = 0;
    while off <= fw / 2.0 && strokes < most {
        let a = m.body_to_world(p.centre_x - fl / 2.0, off);
        let b = m.body_to_world(p.centre_x + fl / 2.0, off);
        c.line((a[0], a[1]), (b[0], b[1]), 2.5, MACHINE);
        off += stroke;
        strokes += 1;
    }
    // Drive axle and heading tick.
    let (wl, wr) = (
        m.body_to_world(0.0, p.half_track),
        m.body_to_world(0.0, -p.half_track),
    );
    c.line((wl[0], wl[1]), (wr[0], wr[1]), 3.0, AXLE);
    let nose = m.body_to_world(p.centre_x + fl / 2.0 + 0.3, 0.0);
    let front = m.body_to_world(p.centre_x + fl / 2.0, 0.0);
    c.line((front[0], front[1]), (nose[0], nose[1]), 2.0, AXLE);
    // The basket's deflection from the mast foot, exaggerated as in the inset.
    let factor = exaggeration(m);
    let [ux, uy] = m.deflection(2);
    let foot = m.body_to_world(p.mast_x, 0.0);
    let basket = m.body_to_world(p.mast_x + factor * ux, factor * uy);
    c.line((foot[0], foot[1]), (basket[0], basket[1]), 2.0, BASKET);
    c.fill_circle(basket[0], basket[1], 0.08, BASKET);
    let mut img = c.finish();
    // Keep the inset off the machine and the goal.
    let to_px = |q: [f64; 2]| {
        let px = (q[0] - x0) / (x1 - x0) * width as f64;
        let py = (y1 - q[1]) / (y1 - y0) * height as f64;
        (px, py)
    };
    inset(env, factor, [to_px(centre), to_px(goal)], &mut img)?;
    Ok(img)
}

/// The exaggeration factor of drawn deflections: a round number that makes the largest
/// node deflection about 0.6 m (inset) — at least ×1, at most ×1000.
fn exaggeration(m: &super::Machine) -> f64 {
    let largest = (0..3)
        .map(|j| m.deflection(j))
        .flat_map(|[a, b]| [a.abs(), b.abs()])
        .fold(0.0, f64::max);
    let wanted = if largest > 0.0 { 0.6 / largest } else { 1000.0 };
    [1000.0, 500.0, 200.0, 100.0, 50.0, 20.0, 10.0, 5.0, 2.0, 1.0]
        .into_iter()
        .find(|&f| f <= wanted)
        .unwrap_or(1.0)
}

/// The side inset: the mast from the side with its nodes' fore-aft (orange) and lateral (blue)
/// deflections exaggerated, labelled with the factor and ψ; in the first corner (bottom right,
/// bottom left, top right, top left) that keeps clear of the pixels in `avoid`.
fn inset(
    env: &DvmlEnv,
    factor: f64,
    avoid: [(f64, f64); 2],
    img: &mut Image,
) -> Result<(), EnvError> {
    let h = (img.height as f64 * 0.34).round() as u32;
    let w = ((h as f64 * 0.7).round() as u32).min((img.width as f64 * 0.3).round() as u32);
    if w < 40 || h < 60 {
        return Ok(()); // too small a picture for an inset
    }
    let p = &env.params;
    let m = &env.state.machine;
    let top = p.basket_z + 0.8;
    // The longest label (17 characters of 4 font pixels) fits the inset's width.
    let scale = (h / 70).min(w.saturating_sub(6) / (4 * 17)).clamp(1, 3);
    let line = 7 * scale;
    // Room above the mast for three lines of labels.
    let band = ((3 * line + 4) as f64 / h as f64).min(0.5);
    let text_band = band * (top + 0.3) / (1.0 - band);
    // World: x is deflection in (exaggerated) metres, y is height.
    let half = top * w as f64 / h as f64 / 2.0;
    let mut c = Canvas::new(w, h, (-half, -0.3, half, top + text_band), INSET_BG)?;
    c.line((-half, 0.0), (half, 0.0), 2.0, INK);
    let [fl, _] = p.footprint;
    c.fill_rect(-fl / 2.0, 0.15, fl / 2.0, p.deck_z, MACHINE);
    c.fill_circle(-fl / 2.0 + 0.2, 0.15, 0.15, INK);
    c.fill_circle(fl / 2.0 - 0.2, 0.15, 0.15, INK);
    // The undeflected mast, then the two deflected chains.
    c.line((0.0, p.deck_z), (0.0, p.basket_z), 1.0, GRID);
    for (axis, color) in [(0, FORE_AFT), (1, LATERAL)] {
        let mut prev = (0.0, p.deck_z);
        for j in 0..3 {
            let node = (factor * m.deflection(j)[axis], p.node_z[j]);
            c.line(prev, node, 3.0, color);
            prev = node;
        }
        let bx = prev.0;
        let s = 0.35;
        c.line((bx - s, prev.1), (bx + s, prev.1), 3.0, color);
        c.line((bx - s, prev.1), (bx - s, prev.1 + 1.0), 2.0, color);
        c.line((bx + s, prev.1), (bx + s, prev.1 + 1.0), 2.0, color);
    }
    let mut small = c.finish();
    text(
        &mut small,
        3,
        3,
        scale,
        &format!("SWAY DRAWN {}X", factor as u32),
        INK,
    );
    text(
        &mut small,
        3,
        3 + line,
        scale,
        &format!("VIBRATION {:.1} MM", 1000.0 * m.psi()),
        INK,
    );
    text(&mut small, 3, 3 + 2 * line, scale, "FORE-AFT", FORE_AFT);
    text(
        &mut small,
        3 + 9 * 4 * scale,
        3 + 2 * line,
        scale,
        "LATERAL",
        LATERAL,
    );
    // Paste it, framed, into the first corner clear of the machine and the goal.
    let (right, bottom) = (img.width - w - 4, img.height - h - 4);
    let corners = [(right, bottom), (4, bottom), (right, 4), (4, 4)];
    let clear = |&(ox, oy): &(u32, u32)| {
        avoid.iter().all(|&(px, py)| {
            let pad = 20.0;
            px < ox as f64 - pad
                || px > (ox + w) as f64 + pad
                || py < oy as f64 - pad
                || py > (oy + h) as f64 + pad
        })
    };
    let (ox, oy) = corners
        .iter()
        .copied()
        .find(|c| clear(c))
        .unwrap_or(corners[0]);
    for y in 0..h {
        for x in 0..w {
            let frame = x == 0 || y == 0 || x == w - 1 || y == h - 1;
            let px = if frame { INK } else { small.pixel(x, y) };
            let i = 4 * (((oy + y) * img.width) + ox + x) as usize;
            img.rgba[i..i + 4].copy_from_slice(&px);
        }
    }
    Ok(())
}
