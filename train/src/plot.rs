//! `pi0 plot RUN`: the loss (training and held-out, log scale), sampled-action MSE and
//! learning-rate curves of a run's `metrics.jsonl`, drawn to one PNG with `plotters`.
//!
//! Text needs a TrueType font: the first of [`FONT_CANDIDATES`] that exists (or `$PI0_FONT`)
//! is used; `scripts/setup.sh` installs DejaVu where none is present.

use std::path::Path;

use plotters::prelude::*;

use crate::error::TrainError;
use crate::metrics::{Record, read_metrics};

/// Fonts tried in order.
pub const FONT_CANDIDATES: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
];

fn register_font() -> Result<(), TrainError> {
    use std::sync::OnceLock;
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        let path = std::env::var("PI0_FONT")
            .ok()
            .into_iter()
            .chain(FONT_CANDIDATES.iter().map(|s| s.to_string()))
            .find(|p| Path::new(p).exists())
            .ok_or_else(|| {
                format!(
                    "no TrueType font found (tried $PI0_FONT and {}); install fonts-dejavu-core or set PI0_FONT",
                    FONT_CANDIDATES.join(", ")
                )
            })?;
        let bytes = std::fs::read(&path).map_err(|e| format!("{path}: {e}"))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{path}: not a usable TrueType font"))
    })
    .clone()
    .map_err(TrainError::Mismatch)
}

type Series = Vec<(f64, f64)>;

/// The series labels in a box at the upper right (every chart here).
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|x| format!("{x:?}"))
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    series: &[(&str, &Series, RGBColor)],
    log: bool,
    x_max: f64,
) -> Result<(), String> {
    let e = |e: &dyn std::fmt::Debug| format!("{e:?}");
    let ys = series.iter().flat_map(|(_, s, _)| s.iter().map(|p| p.1));
    let ys: Vec<f64> = ys.filter(|y| y.is_finite() && (!log || *y > 0.0)).collect();
    if ys.is_empty() {
        return Ok(());
    }
    let (lo, hi) = ys
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(*y), b.max(*y))
        });
    let (lo, hi) = if hi > lo {
        (lo, hi)
    } else {
        (lo * 0.9 - 1e-12, hi * 1.1 + 1e-12)
    };
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(70);
    let x = 0.0..x_max.max(1.0);
    macro_rules! finish {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc("step")
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.2e}"))
                .draw()
                .map_err(|x| e(&x))?;
            for (name, s, color) in series {
                let color = *color;
                chart
                    .draw_series(LineSeries::new(s.iter().copied(), color.stroke_width(2)))
                    .map_err(|x| e(&x))?
                    .label(*name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color));
            }
            draw_legend(&mut chart)?;
        }};
    }
    if log {
        finish!(
            builder
                .build_cartesian_2d(x, (lo * 0.9..hi * 1.1).log_scale())
                .map_err(|x| e(&x))?
        );
    } else {
        let pad = (hi - lo) * 0.05;
        finish!(
            builder
                .build_cartesian_2d(x, lo - pad..hi + pad)
                .map_err(|x| e(&x))?
        );
    }
    Ok(())
}

/// A success-rate chart (PNG, 900×500, y in %): `points` as a line with markers (e.g. success
/// per layer of a single-layer ablation) and `baselines` as labelled horizontal lines.
pub fn plot_rates(
    out: &Path,
    title: &str,
    x_desc: &str,
    points: &[(f64, f64)],
    baselines: &[(&str, f64)],
) -> Result<(), TrainError> {
    register_font()?;
    let (w, h) = (900u32, 500u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let x_lo = points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let x_hi = points.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let (x_lo, x_hi) = if x_lo.is_finite() {
        (x_lo - 0.5, x_hi + 0.5)
    } else {
        (0.0, 1.0)
    };
    let fail = |m: String| TrainError::Mismatch(format!("plotting {}: {m}", out.display()));
    {
        let e = |x: &dyn std::fmt::Debug| fail(format!("{x:?}"));
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x_lo..x_hi, 0.0..105.0)
            .map_err(|x| e(&x))?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc("success (%)")
            .x_labels(((x_hi - x_lo) as usize + 1).min(30))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .draw()
            .map_err(|x| e(&x))?;
        let pct: Vec<(f64, f64)> = points.iter().map(|&(x, y)| (x, 100.0 * y)).collect();
        chart
            .draw_series(LineSeries::new(pct.iter().copied(), BLUE.stroke_width(2)))
            .map_err(|x| e(&x))?
            .label("single layer")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLUE));
        chart
            .draw_series(pct.iter().map(|&p| Circle::new(p, 4, BLUE.filled())))
            .map_err(|x| e(&x))?;
        let colors = [RED, GREEN, MAGENTA, BLACK];
        for (i, (name, y)) in baselines.iter().enumerate() {
            let c = colors[i % colors.len()];
            let y = 100.0 * y;
            chart
                .draw_series(LineSeries::new([(x_lo, y), (x_hi, y)], c.stroke_width(1)))
                .map_err(|x| e(&x))?
                .label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c));
        }
        draw_legend(&mut chart).map_err(fail)?;
        root.present().map_err(|x| e(&x))?;
    }
    save_png_atomic(&buf, w, h, out)
}

/// Renders `metrics` (a run's `metrics.jsonl`) to `out` (PNG, 1000×900).
pub fn plot_metrics(metrics: &Path, out: &Path) -> Result<(), TrainError> {
    register_font()?;
    let records = read_metrics(metrics)?;
    let (mut loss, mut lr, mut val, mut mse) =
        (Series::new(), Series::new(), Series::new(), Series::new());
    for r in &records {
        match r {
            Record::Train {
                step,
                loss: l,
                lr: r,
                ..
            } => {
                loss.push((*step as f64, *l));
                lr.push((*step as f64, *r));
            }
            Record::Val {
                step,
                loss: l,
                action_mse,
            } => {
                val.push((*step as f64, *l));
                mse.push((*step as f64, *action_mse));
            }
        }
    }
    if loss.is_empty() {
        return Err(TrainError::Mismatch(format!(
            "{}: no training records",
            metrics.display()
        )));
    }
    let x_max = records.iter().map(|r| r.step() as f64).fold(0.0, f64::max);
    let (w, h) = (1000u32, 900u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let fail = |m: String| TrainError::Mismatch(format!("plotting {}: {m}", metrics.display()));
        root.fill(&WHITE).map_err(|x| fail(format!("{x:?}")))?;
        let panels = root.split_evenly((3, 1));
        draw_panel(
            &panels[0],
            "flow-matching loss",
            &[("train", &loss, BLUE), ("held out", &val, RED)],
            true,
            x_max,
        )
        .map_err(fail)?;
        draw_panel(
            &panels[1],
            "sampled-action MSE (held out)",
            &[("held out", &mse, RED)],
            true,
            x_max,
        )
        .map_err(fail)?;
        draw_panel(
            &panels[2],
            "learning rate",
            &[("lr", &lr, GREEN)],
            false,
            x_max,
        )
        .map_err(fail)?;
        root.present().map_err(|x| fail(format!("{x:?}")))?;
    }
    save_png_atomic(&buf, w, h, out)
}

/// An RGB buffer to `out` as PNG via a temp file and rename.
fn save_png_atomic(buf: &[u8], w: u32, h: u32, out: &Path) -> Result<(), TrainError> {
    let tmp = pi0_model::checkpoint::temp_path(out);
    image::save_buffer_with_format(
        &tmp,
        buf,
        w,
        h,
        image::ColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|e| TrainError::Mismatch(format!("{}: {e}", out.display())))?;
    std::fs::rename(&tmp, out).map_err(|e| TrainError::io(out, e))
}
