//! `perturb --figure`: the paper's Figure 4, the mean score against |du|
//! per group, with each calibrated threshold as a dashed line.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{anyhow, Result};
use oodtool::perturb::PerturbReport;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

const SIZE: (u32, u32) = (720, 480);
const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
];

pub(crate) fn ensure_font() -> Result<()> {
    static OK: OnceLock<bool> = OnceLock::new();
    let ok = *OK.get_or_init(|| {
        register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    ok.then_some(())
        .ok_or_else(|| anyhow!("the embedded DejaVu Sans font does not load"))
}

/// Mean score per group at |du| = 0 (the demonstrated controls) and at
/// each size, and tau per alpha.
pub fn write(path: &Path, report: &PerturbReport) -> Result<()> {
    ensure_font()?;
    let mut groups: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for b in &report.baselines {
        groups.push((b.group.clone(), vec![(0.0, b.mean_score)]));
    }
    for r in &report.rows {
        if let Some(g) = groups.iter_mut().find(|g| g.0 == r.group) {
            g.1.push((r.du as f64, r.mean_score));
        }
    }
    let finite = |v: f64| v.is_finite().then_some(v);
    let ys: Vec<f64> = groups
        .iter()
        .flat_map(|g| g.1.iter().filter_map(|p| finite(p.1)))
        .chain(report.thresholds.iter().filter_map(|t| finite(t.1 as f64)))
        .collect();
    let (lo, hi) = ys
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
            (a.min(y), b.max(y))
        });
    if !lo.is_finite() {
        return Err(anyhow!("no finite scores to plot"));
    }
    let pad = ((hi - lo) * 0.1).max(1e-6);
    let x_max = report.rows.iter().map(|r| r.du as f64).fold(0.0, f64::max) * 1.05;
    let mut rgb = vec![255u8; (SIZE.0 * SIZE.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, SIZE).into_drawing_area();
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("{}: mean score against |du|", report.plugin),
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max.max(1e-3), (lo - pad)..(hi + pad))
            .map_err(|e| anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc("|du| (control units)")
            .y_desc("mean score")
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        for (i, (name, points)) in groups.iter().enumerate() {
            let color = COLORS[i % COLORS.len()];
            let pts: Vec<(f64, f64)> = points.iter().copied().filter(|p| p.1.is_finite()).collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(|e| anyhow!("{e}"))?
                .label(name.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))
                .map_err(|e| anyhow!("{e}"))?;
        }
        for (alpha, tau) in &report.thresholds {
            let tau = *tau as f64;
            if !tau.is_finite() {
                continue;
            }
            chart
                .draw_series(std::iter::once(DashedPathElement::new(
                    vec![(0.0, tau), (x_max, tau)],
                    6,
                    4,
                    BLACK.stroke_width(1),
                )))
                .map_err(|e| anyhow!("{e}"))?
                .label(format!("tau at alpha {alpha}"))
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(1))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| anyhow!("{e}"))?;
        root.present().map_err(|e| anyhow!("{e}"))?;
    }
    write_png(path, &rgb, SIZE)
}

/// Encodes an RGB buffer and writes it atomically.
pub(crate) fn write_png(path: &Path, rgb: &[u8], size: (u32, u32)) -> Result<()> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, size.0, size.1);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()?.write_image_data(rgb)?;
    }
    oodtool::perturb::write_bytes(path, &out)?;
    Ok(())
}
