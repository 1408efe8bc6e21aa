//! `monitor --png`: log10 of the martingale against the step, with the
//! alarm level log10(1/delta) dashed and the alarm's step marked.

use std::path::Path;

use anyhow::{anyhow, Result};
use oodtool::monitor::{MonitorConfig, MonitorUpdate};
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use super::figure::{ensure_font, write_png};

const SIZE: (u32, u32) = (900, 420);

pub fn write(path: &Path, steps: &[MonitorUpdate], config: &MonitorConfig) -> Result<()> {
    ensure_font()?;
    let ln10 = std::f64::consts::LN_10;
    let pts: Vec<(f64, f64)> = steps
        .iter()
        .map(|u| (u.t as f64, u.log_martingale / ln10))
        .collect();
    let level = (1.0 / config.delta).log10();
    let (lo, hi) = pts
        .iter()
        .fold((0.0f64, level), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let (x0, x1) = (pts[0].0, pts[pts.len() - 1].0.max(pts[0].0 + 1.0));
    let pad = (hi - lo) * 0.05 + 0.1;
    let mut rgb = vec![255u8; (SIZE.0 * SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, SIZE).into_drawing_area();
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "{} martingale, alarm at 1/delta = {}",
                    config.martingale.label(),
                    1.0 / config.delta
                ),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, (lo - pad)..(hi + pad))
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("step")
            .y_desc("log10 M")
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        let blue = RGBColor(31, 119, 180);
        chart
            .draw_series(LineSeries::new(pts.clone(), blue.stroke_width(2)))
            .map_err(|e| anyhow!("{e}"))?
            .label("log10 M_t")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], blue.stroke_width(2))
            });
        chart
            .draw_series(std::iter::once(DashedPathElement::new(
                vec![(x0, level), (x1, level)],
                6,
                4,
                RED.stroke_width(1),
            )))
            .map_err(|e| anyhow!("{e}"))?
            .label("alarm level log10(1/delta)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], RED.stroke_width(1)));
        if let Some(t) = steps.last().and_then(|u| u.alarm_at) {
            let t = t as f64;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(t, lo - pad), (t, hi + pad)],
                    RED.stroke_width(2),
                )))
                .map_err(|e| anyhow!("{e}"))?
                .label(format!("alarm at step {t}"))
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y - 6), (x, y + 6)], RED.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    write_png(path, &rgb, SIZE)
}
