//! The closed loop's trace figure: the arena, the unsafe disk, every
//! trial's trajectory (failed ones highlighted) and the steps where the
//! filter rejected the reference control.

use plotters::prelude::*;

use super::plot::{circle, encode_png, ensure_font, text_err};
use crate::sim::{ARENA_HALF_WIDTH, UNSAFE_RADIUS};

/// One trial's path.
pub struct Trajectory {
    /// Positions, the start first.
    pub path: Vec<(f64, f64)>,
    /// Positions at which the reference control was rejected.
    pub rejected_at: Vec<(f64, f64)>,
    pub failed: bool,
}

const SIZE: (u32, u32) = (640, 660);
const SAFE: RGBColor = RGBColor(70, 110, 190);
const FAILED: RGBColor = RGBColor(205, 30, 30);
const REJECTED: RGBColor = RGBColor(240, 150, 20);

/// The figure in the paper's world.
pub fn trajectories_png(title: &str, trials: &[Trajectory]) -> Result<Vec<u8>, String> {
    trajectories_png_in(title, trials, UNSAFE_RADIUS)
}

/// The figure with the unsafe disk drawn at `obstacle_radius`, m.
pub fn trajectories_png_in(
    title: &str,
    trials: &[Trajectory],
    obstacle_radius: f64,
) -> Result<Vec<u8>, String> {
    ensure_font()?;
    let (w, h) = SIZE;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(text_err)?;
        let hw = ARENA_HALF_WIDTH;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(44)
            .build_cartesian_2d(-hw..hw, -hw..hw)
            .map_err(text_err)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(text_err)?;
        chart
            .draw_series([Polygon::new(
                circle(obstacle_radius),
                BLACK.mix(0.25).filled(),
            )])
            .map_err(text_err)?;
        // Safe trials first and faint, so the failures stay visible on top.
        for failed in [false, true] {
            let style = if failed {
                FAILED.mix(0.8).stroke_width(1)
            } else {
                SAFE.mix(0.35).stroke_width(1)
            };
            let paths = trials
                .iter()
                .filter(|t| t.failed == failed)
                .map(|t| PathElement::new(t.path.clone(), style));
            chart.draw_series(paths).map_err(text_err)?;
        }
        let marks = trials
            .iter()
            .flat_map(|t| t.rejected_at.iter())
            .map(|&p| Circle::new(p, 2, REJECTED.filled()));
        chart.draw_series(marks).map_err(text_err)?;
        let starts = trials
            .iter()
            .filter_map(|t| t.path.first())
            .map(|&p| Circle::new(p, 2, BLACK.filled()));
        chart.draw_series(starts).map_err(text_err)?;
        let n_failed = trials.iter().filter(|t| t.failed).count();
        let legend = [
            (format!("{} safe", trials.len() - n_failed), SAFE),
            (format!("{n_failed} failed"), FAILED),
            ("reference rejected".to_owned(), REJECTED),
            ("start".to_owned(), BLACK),
        ];
        for (i, (text, colour)) in legend.iter().enumerate() {
            let y = hw - 0.12 - 0.11 * i as f64;
            chart
                .draw_series([Circle::new((-hw + 0.1, y), 4, colour.filled())])
                .map_err(text_err)?;
            chart
                .draw_series([Text::new(
                    text.clone(),
                    (-hw + 0.17, y + 0.04),
                    ("sans-serif", 12),
                )])
                .map_err(text_err)?;
        }
        root.present().map_err(text_err)?;
    }
    encode_png(&buf, w, h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_figure_is_a_png_of_its_size() {
        let t = Trajectory {
            path: vec![(-1.0, 0.0), (-0.9, 0.05), (-0.5, 0.1)],
            rejected_at: vec![(-0.9, 0.05)],
            failed: true,
        };
        let png = trajectories_png("test", &[t]).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        let ihdr = &png[16..24];
        assert_eq!(u32::from_be_bytes(ihdr[..4].try_into().unwrap()), SIZE.0);
        assert_eq!(u32::from_be_bytes(ihdr[4..].try_into().unwrap()), SIZE.1);
    }
}
