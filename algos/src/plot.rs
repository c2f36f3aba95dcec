//! Learning curves as a PNG: one panel per quantity — the return; each cost channel on its own
//! axis with the limit the algorithm enforces dashed across it (CPO's one summed constraint
//! as its own panel); each Lagrange multiplier; each of the env's task metrics (success,
//! goals reached, …); the episode length — over env steps. One curve per panel, named by the
//! panel's title, so no legend covers data and no channel is flattened by another's scale.

use std::path::Path;
use std::sync::Once;

use hardline_envs::TaskMetric;
use plotters::prelude::*;

use crate::train::EpochMetrics;
use crate::Result;

/// Width of the picture and height of one row of panels, pixels.
const WIDTH: u32 = 1500;
const ROW_HEIGHT: u32 = 300;
const COLUMNS: usize = 3;

/// ab_glyph draws text only with registered fonts; Ubuntu Light travels inside the binary
/// (epaint's default fonts, under the Ubuntu Font Licence), so no system font is needed.
fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        for style in [FontStyle::Normal, FontStyle::Bold] {
            plotters::style::register_font("sans-serif", style, epaint_default_fonts::UBUNTU_LIGHT)
                .unwrap_or_else(|_| panic!("the embedded font parses"));
        }
    });
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// One panel: a titled curve (non-finite points skipped), an optional dashed limit and an
/// optional fixed y range.
struct Panel {
    title: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
    limit: Option<f64>,
    y_range: Option<(f64, f64)>,
}

impl Panel {
    fn new(title: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Self {
        Self {
            title: title.into(),
            color,
            points: points.into_iter().filter(|p| p.1.is_finite()).collect(),
            limit: None,
            y_range: None,
        }
    }
}

fn draw<DB: DrawingBackend>(area: &DrawingArea<DB, plotters::coord::Shift>, p: &Panel) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e}");
    let (x0, x1) = p
        .points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
            (a.min(q.0), b.max(q.0))
        });
    if !x0.is_finite() {
        area.titled(&format!("{} (no data)", p.title), ("sans-serif", 16))
            .map_err(err)?;
        return Ok(());
    }
    let ys = p.points.iter().map(|q| q.1).chain(p.limit);
    let (mut y0, mut y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
        (a.min(y), b.max(y))
    });
    // A flat curve gets a readable range around its value rather than ±0.001.
    let pad = if y1 - y0 > 1e-9 {
        (y1 - y0) * 0.05
    } else {
        (y1.abs() * 0.1).max(1.0)
    };
    (y0, y1) = p.y_range.unwrap_or((y0 - pad, y1 + pad));
    // Training starts at step 0: the axis does too, so one epoch's point sits where it
    // belongs instead of alone on an axis whose every tick reads the same.
    let (x0, x1) = (x0.min(0.0), x1.max(1.0) * 1.02);
    let span = x1 - x0;
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .label_style(("sans-serif", 12))
        .x_label_formatter(&|x| match span {
            s if s >= 20_000.0 => format!("{:.0}k", x / 1000.0),
            s if s >= 2_000.0 => format!("{:.1}k", x / 1000.0),
            _ => format!("{x:.0}"),
        })
        .draw()
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            p.points.iter().copied(),
            p.color.stroke_width(2),
        ))
        .map_err(err)?;
    // A few epochs: each one marked, so a single epoch shows as a point, not as nothing.
    if p.points.len() <= 30 {
        chart
            .draw_series(
                p.points
                    .iter()
                    .map(|&q| Circle::new(q, 3, p.color.filled())),
            )
            .map_err(err)?;
    }
    if let Some(d) = p.limit {
        let line = [(x0, d), (x1, d)];
        chart
            .draw_series(DashedLineSeries::new(line, 8, 5, BLACK.stroke_width(1)))
            .map_err(err)?;
    }
    Ok(())
}

/// What the curves show beyond the metrics: the env's channels and task metrics and the limits
/// the algorithm enforces.
pub struct Curves<'a> {
    pub cost_channels: &'a [String],
    /// Each channel's limit, if it is constrained.
    pub limits: &'a [Option<f64>],
    /// The constrained channels are enforced as one summed constraint (CPO): their panels
    /// carry no limit line, and a panel of the sum carries the summed limit.
    pub summed: bool,
    pub task_metrics: &'a [TaskMetric],
}

/// The panels of a run, in reading order.
fn panels(metrics: &[EpochMetrics], c: &Curves) -> Vec<Panel> {
    let x = |m: &EpochMetrics| m.env_steps as f64;
    let line =
        |f: &dyn Fn(&EpochMetrics) -> f64| metrics.iter().map(|m| (x(m), f(m))).collect::<Vec<_>>();
    let mut out = vec![Panel::new(
        "episode return",
        PALETTE[0],
        line(&|m| m.ep_return),
    )];
    let constrained: Vec<usize> = (0..c.cost_channels.len())
        .filter(|&i| c.limits.get(i).copied().flatten().is_some())
        .collect();
    if c.summed && constrained.len() > 1 {
        let names: Vec<&str> = constrained
            .iter()
            .map(|&i| c.cost_channels[i].as_str())
            .collect();
        let limit: f64 = constrained.iter().filter_map(|&i| c.limits[i]).sum();
        let mut p = Panel::new(
            format!("{} (the constraint) · limit {limit}", names.join(" + ")),
            PALETTE[1],
            line(&|m| constrained.iter().map(|&i| m.ep_cost[i]).sum()),
        );
        p.limit = Some(limit);
        out.push(p);
    }
    for (i, name) in c.cost_channels.iter().enumerate() {
        let limit = c.limits.get(i).copied().flatten();
        let enforced = limit.filter(|_| !(c.summed && constrained.len() > 1));
        let title = match (limit, enforced) {
            (_, Some(d)) => format!("{name} cost per episode · limit {d} (dashed)"),
            (Some(_), None) => format!("{name} cost per episode (in the summed constraint)"),
            (None, _) => format!("{name} cost per episode (unconstrained)"),
        };
        let mut p = Panel::new(title, PALETTE[1 + i % 5], line(&|m| m.ep_cost[i]));
        p.limit = enforced;
        out.push(p);
    }
    let k = metrics.first().map_or(0, |m| m.multipliers.len());
    for j in 0..k {
        let name = constrained
            .get(j)
            .map_or(String::new(), |&i| c.cost_channels[i].clone());
        out.push(Panel::new(
            format!("λ {name}"),
            PALETTE[4],
            line(&|m| m.multipliers.get(j).copied().unwrap_or(f64::NAN)),
        ));
    }
    for m in c.task_metrics {
        let key = m.key.clone();
        let value = move |e: &EpochMetrics| e.task.get(&key).copied().unwrap_or(f64::NAN);
        let mut p = if m.rate {
            Panel::new(format!("{} rate", m.key), PALETTE[2], line(&value))
        } else {
            Panel::new(format!("{} per episode", m.key), PALETTE[2], line(&value))
        };
        if m.rate {
            p.y_range = Some((-0.02, 1.02));
        }
        out.push(p);
    }
    out.push(Panel::new(
        "episode length",
        PALETTE[5],
        line(&|m| m.ep_len),
    ));
    out
}

/// Draws the run's learning curves into `path` (PNG): one panel per quantity (see the
/// module doc) in rows of three.
pub fn learning_curves(
    path: &Path,
    title: &str,
    metrics: &[EpochMetrics],
    curves: &Curves,
) -> Result<()> {
    register_font();
    let panels = panels(metrics, curves);
    let rows = panels.len().div_ceil(COLUMNS).max(1);
    let size = (WIDTH, 40 + ROW_HEIGHT * rows as u32);
    let mut rgb = vec![0u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let areas = root.split_evenly((rows, COLUMNS));
        for (area, p) in areas.iter().zip(&panels) {
            draw(area, p)?;
        }
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let rgba: Vec<u8> = rgb
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect();
    let image = hardline_envs::render::Image {
        width: size.0,
        height: size.1,
        rgba,
    };
    std::fs::write(path, image.to_png())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics(epoch: usize) -> EpochMetrics {
        let x = epoch as f64;
        EpochMetrics {
            epoch,
            env_steps: (epoch as u64 + 1) * 1000,
            episodes: 3,
            ep_return: x.sqrt(),
            ep_cost: vec![10.0 / (1.0 + x), f64::NAN],
            ep_len: 40.0,
            success_rate: 0.5,
            collision_rate: 0.1,
            task: Default::default(),
            unfinished_episodes: 0,
            lost_episodes: 0,
            lost_steps: 0,
            multipliers: vec![0.1 * x],
            kl: 0.01,
            entropy: 1.0,
            policy_passes: 1,
            actor_loss: 0.0,
            critic_loss: 0.0,
            line_search_step: None,
            cpo_case: None,
            alpha: None,
            violating_steps: vec![0, 0],
            run_violating_steps: vec![0, 0],
            shield: None,
            eval: None,
            env_steps_per_s: 1.0,
            rollout_time_s: 1.0,
            update_time_s: 1.0,
        }
    }

    #[test]
    fn the_curves_are_a_png_with_ink_on_it() {
        let dir = std::env::temp_dir().join(format!("hardline-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("curves.png");
        let m: Vec<_> = (0..20).map(metrics).collect();
        let names = ["ttc_10s".to_string(), "collision".to_string()];
        let task = [TaskMetric::rate("success")];
        let curves = Curves {
            cost_channels: &names,
            limits: &[Some(5.0)],
            summed: false,
            task_metrics: &task,
        };
        learning_curves(&path, "act-v0 · ppo-lag", &m, &curves).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        // return, 2 channels, λ, success, length: two rows.
        assert_eq!((info.width, info.height), (WIDTH, 40 + 2 * ROW_HEIGHT));
        let dark = buf
            .chunks_exact(4)
            .filter(|p| p[0] < 128 && p[1] < 128 && p[2] < 128)
            .count();
        // Text, axes and curves: a blank or text-less picture has (almost) no dark pixels.
        assert!(dark > 2_000, "{dark} dark pixels");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// After one epoch every panel shows its one point (a marker), on an axis from step 0
    /// whose ticks differ (they all read "20k" once: four empty panels).
    #[test]
    fn one_epoch_draws_a_point_in_every_panel() {
        let dir = std::env::temp_dir().join(format!("hardline-plot1-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("curves.png");
        let names = ["hazard".to_string()];
        let curves = Curves {
            cost_channels: &names,
            limits: &[Some(5.0)],
            summed: false,
            task_metrics: &[],
        };
        learning_curves(&path, "one epoch", &[metrics(0)], &curves).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        reader.next_frame(&mut buf).unwrap();
        // Curve colours are saturated; text, axes and the background are not.
        let coloured = buf
            .chunks_exact(4)
            .filter(|p| p.iter().take(3).max().unwrap() - p.iter().take(3).min().unwrap() > 80)
            .count();
        // Return, hazard, λ and length: four markers of ~28 pixels each, at least.
        assert!(coloured > 4 * 20, "{coloured} coloured pixels");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Each constrained channel gets its own panel with its own limit; under CPO the channels
    /// carry no limit of their own and the sum gets a panel with the summed limit.
    #[test]
    fn each_channel_has_a_panel_with_the_limit_the_algorithm_enforces() {
        let m: Vec<_> = (0..5).map(metrics).collect();
        let names = ["hazard".to_string(), "tip_over".to_string()];
        let limits = [Some(5.0), Some(0.05)];
        let task = [TaskMetric::mean("goals_reached")];
        let mut curves = Curves {
            cost_channels: &names,
            limits: &limits,
            summed: false,
            task_metrics: &task,
        };
        let titled =
            |p: &[Panel], s: &str| p.iter().find(|p| p.title.starts_with(s)).map(|p| p.limit);
        let lag = panels(&m, &curves);
        assert_eq!(titled(&lag, "hazard cost"), Some(Some(5.0)));
        assert_eq!(titled(&lag, "tip_over cost"), Some(Some(0.05)));
        assert!(titled(&lag, "goals_reached per episode").is_some());
        assert!(titled(&lag, "hazard + tip_over").is_none());
        curves.summed = true;
        let cpo = panels(&m, &curves);
        assert_eq!(titled(&cpo, "hazard cost"), Some(None));
        assert_eq!(titled(&cpo, "tip_over cost"), Some(None));
        assert_eq!(titled(&cpo, "hazard + tip_over"), Some(Some(5.05)));
    }
}
