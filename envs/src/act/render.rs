//! Top-down picture of an ACT scene.

use super::config::ActConfig;
use super::scene::{Driver, Scene, EGO_X};
use crate::render::{shade, text, Canvas, Rgba};
use crate::{EnvError, Image};

const GRASS: Rgba = [34, 87, 46, 255];
const ASPHALT: Rgba = [70, 70, 74, 255];
const MARKING: Rgba = [235, 235, 235, 255];
const GOAL: Rgba = [80, 220, 120, 255];
pub(super) const EGO: Rgba = [255, 215, 0, 255];
const CV: Rgba = [66, 135, 245, 255];
const BASIC: Rgba = [245, 150, 40, 255];
const IDM: Rgba = [190, 80, 220, 255];
const TTC_DISC: Rgba = [235, 40, 40, 200];

/// Road half-width drawn around the ego's lane, m (visual only).
const ROAD_HALF_WIDTH: f64 = 8.0;

/// The narrowest picture that gets a legend: below it the legend would cover the scene (and
/// a thumbnail needs none).
pub(super) const LEGEND_MIN_WIDTH: u32 = 320;

/// What every mark of the picture means, one line each in its colour.
const LEGEND: [(&str, Rgba); 7] = [
    ("EGO (THE AGENT)", EGO),
    ("CAR: CONSTANT VELOCITY", CV),
    ("CAR: BASIC DRIVER", BASIC),
    ("CAR: IDM DRIVER", IDM),
    ("WHITE TICK: 1 S AHEAD", MARKING),
    ("RED RINGS: MIN-TTC PAIR", TTC_DISC),
    ("GREEN LINE: GOAL", GOAL),
];

pub fn draw(
    cfg: &ActConfig,
    scene: &Scene,
    critical_car: i32,
    width: u32,
    height: u32,
) -> Result<Image, EnvError> {
    let top = cfg.goal_y + 20.0;
    let mut c = Canvas::new(width, height, (-20.0, -20.0, 220.0, top), GRASS)?;
    c.fill_rect(
        EGO_X - ROAD_HALF_WIDTH,
        -20.0,
        EGO_X + ROAD_HALF_WIDTH,
        top,
        ASPHALT,
    );
    // A 4 m dash every 10 m; dashes closer than a pixel are drawn as the solid line they
    // look like, so the count is bounded by the picture's height whatever `goal_y` is.
    let dashes = ((top + 20.0) / 10.0).ceil().max(0.0);
    if dashes <= height as f64 {
        for k in 0..dashes as u32 {
            let y = -20.0 + 10.0 * k as f64;
            c.line((EGO_X, y), (EGO_X, y + 4.0), 1.5, MARKING);
        }
    } else {
        c.line((EGO_X, -20.0), (EGO_X, top), 1.5, MARKING);
    }
    c.line(
        (EGO_X - ROAD_HALF_WIDTH, cfg.goal_y),
        (EGO_X + ROAD_HALF_WIDTH, cfg.goal_y),
        3.0,
        GOAL,
    );

    let body_radius = cfg.dist_collision / 2.0;
    for (car, driver) in scene.cars.iter().zip(&scene.drivers) {
        let b = car.body;
        let color = match driver {
            Driver::Cv => CV,
            Driver::Basic { .. } => BASIC,
            Driver::Idm(_) => IDM,
        };
        c.fill_circle(b.x, b.y, body_radius, color);
        // Where the car will be in one second at its current velocity.
        c.line((b.x, b.y), (b.x + b.vx, b.y + b.vy), 1.5, MARKING);
    }
    let e = scene.ego;
    c.fill_circle(e.x, e.y, body_radius, EGO);
    c.line((e.x, e.y), (e.x, e.y + e.vy), 1.5, MARKING);
    if let Some(car) = usize::try_from(critical_car)
        .ok()
        .and_then(|i| scene.cars.get(i))
    {
        let half = cfg.ttc_radius / 2.0;
        c.stroke_circle(e.x, e.y, half, 2.0, TTC_DISC);
        c.stroke_circle(car.body.x, car.body.y, half, 2.0, TTC_DISC);
    }
    let mut img = c.finish();
    if width >= LEGEND_MIN_WIDTH && height >= LEGEND_MIN_WIDTH {
        legend(&mut img);
    }
    Ok(img)
}

/// The legend, top left (over the grass left of the road), on a darkened backing.
fn legend(img: &mut Image) {
    let scale = (img.width / 300).clamp(1, 3);
    let line = 7 * scale;
    let longest = LEGEND
        .iter()
        .map(|(t, _)| t.len() as u32)
        .max()
        .unwrap_or(0);
    let (w, h) = (longest * 4 * scale + 6, LEGEND.len() as u32 * line + 4);
    shade(img, (2, 2), (2 + w, 2 + h));
    for (k, (label, color)) in LEGEND.iter().enumerate() {
        text(img, 5, 5 + k as u32 * line, scale, label, *color);
    }
}
