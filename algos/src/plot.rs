//! Learning curves as a PNG: return, cost per channel against its limit, the multipliers (or
//! the episode length when there are none) and the success / collision rates, over env steps.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use crate::train::EpochMetrics;
use crate::Result;

const SIZE: (u32, u32) = (1200, 800);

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

/// One curve: a name, a colour and (x, y) points (non-finite y are skipped).
struct Series {
    name: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
    dashed: bool,
}

fn series(name: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Series {
    Series {
        name: name.into(),
        color,
        points: points.into_iter().filter(|p| p.1.is_finite()).collect(),
        dashed: false,
    }
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    curves: &[Series],
    fixed_y: Option<(f64, f64)>,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let all = || curves.iter().flat_map(|s| s.points.iter());
    let (x0, x1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        (a.min(p.0), b.max(p.0))
    });
    let (mut y0, mut y1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        (a.min(p.1), b.max(p.1))
    });
    if !x0.is_finite() {
        area.titled(&format!("{title} (no data)"), ("sans-serif", 18))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        return Ok(());
    }
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    (y0, y1) = fixed_y.unwrap_or((y0 - pad, y1 + pad));
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1.max(x0 + 1.0), y0..y1)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    chart
        .configure_mesh()
        .x_desc("env steps")
        .label_style(("sans-serif", 13))
        .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    for s in curves {
        let style = s.color.stroke_width(2);
        let drawn = if s.dashed {
            chart.draw_series(DashedLineSeries::new(s.points.iter().copied(), 8, 5, style))
        } else {
            chart.draw_series(LineSeries::new(s.points.iter().copied(), style))
        }
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        let c = s.color;
        drawn
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// Draws the run's learning curves into `path` (PNG). `cost_channels` names the channels and
/// `cost_limits` gives each channel's limit, if it has one (drawn dashed).
pub fn learning_curves(
    path: &Path,
    title: &str,
    metrics: &[EpochMetrics],
    cost_channels: &[String],
    cost_limits: &[Option<f64>],
) -> Result<()> {
    register_font();
    let (w, h) = SIZE;
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let panels = root.split_evenly((2, 2));
        let x = |m: &EpochMetrics| m.env_steps as f64;
        let line = |f: &dyn Fn(&EpochMetrics) -> f64| {
            metrics.iter().map(|m| (x(m), f(m))).collect::<Vec<_>>()
        };
        panel(
            &panels[0],
            "episode return",
            &[series("return", PALETTE[0], line(&|m| m.ep_return))],
            None,
        )?;
        let mut costs = vec![];
        for (c, name) in cost_channels.iter().enumerate() {
            let color = PALETTE[(c + 1) % PALETTE.len()];
            costs.push(series(name.clone(), color, line(&|m| m.ep_cost[c])));
            if let Some(&Some(d)) = cost_limits.get(c) {
                let mut limit = series(format!("{name} limit"), color, line(&|_| d));
                limit.dashed = true;
                costs.push(limit);
            }
        }
        panel(&panels[1], "episode cost", &costs, None)?;
        let k = metrics.first().map_or(0, |m| m.multipliers.len());
        if k > 0 {
            let lambdas: Vec<Series> = (0..k)
                .map(|c| {
                    let name = cost_channels.get(c).cloned().unwrap_or_default();
                    series(
                        format!("λ {name}"),
                        PALETTE[(c + 1) % 6],
                        line(&|m| m.multipliers[c]),
                    )
                })
                .collect();
            panel(&panels[2], "Lagrange multipliers", &lambdas, None)?;
        } else {
            panel(
                &panels[2],
                "episode length",
                &[series("length", PALETTE[4], line(&|m| m.ep_len))],
                None,
            )?;
        }
        panel(
            &panels[3],
            "success and collision rates",
            &[
                series("success", PALETTE[2], line(&|m| m.success_rate)),
                series("collision", PALETTE[1], line(&|m| m.collision_rate)),
            ],
            Some((-0.02, 1.02)),
        )?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    let rgba: Vec<u8> = rgb
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect();
    let image = hardline_envs::render::Image {
        width: w,
        height: h,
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
            env_steps_per_s: 1.0,
            rollout_time_s: 1.0,
            update_time_s: 1.0,
        }
    }

    #[test]
    fn the_curves_are_a_png_of_the_set_size_with_ink_on_it() {
        let dir = std::env::temp_dir().join(format!("hardline-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("curves.png");
        let m: Vec<_> = (0..20).map(metrics).collect();
        let names = ["ttc_10s".to_string(), "collision".to_string()];
        learning_curves(&path, "act-v0 · ppo-lag", &m, &names, &[Some(5.0)]).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), SIZE);
        let dark = buf
            .chunks_exact(4)
            .filter(|p| p[0] < 128 && p[1] < 128 && p[2] < 128)
            .count();
        // Text, axes and curves: a blank or text-less picture has (almost) no dark pixels.
        assert!(dark > 2_000, "{dark} dark pixels");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
