//! The report's two figures, drawn with plotters into an in-memory RGB
//! buffer and encoded as PNG here (so that the file can be written
//! atomically, and without plotters' `image` dependency): the heat map of
//! the control-Jacobian norm over position space (the paper's Figures 3a/b)
//! and the response curves (Figures 3c/d).

use std::f64::consts::TAU;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};

use super::heatmap::Grid;
use super::response::{Group, Level};
use super::table::short;

/// Text needs a font, and plotters' `ttf` feature would load the system's
/// through fontconfig; DejaVu Sans is embedded instead (see Cargo.toml).
pub(crate) fn ensure_font() -> Result<(), String> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    ok.then_some(())
        .ok_or_else(|| "the embedded DejaVu Sans font does not load".to_owned())
}

pub(crate) fn text_err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Blue for low, red for high, as in the paper; no white in it, so blank
/// (empty) bins stay distinguishable from low ones.
pub fn colormap(t: f64) -> RGBColor {
    const ANCHORS: [(f64, [f64; 3]); 6] = [
        (0.0, [49.0, 54.0, 149.0]),
        (0.2, [69.0, 117.0, 180.0]),
        (0.4, [116.0, 193.0, 200.0]),
        (0.6, [200.0, 220.0, 90.0]),
        (0.8, [244.0, 150.0, 60.0]),
        (1.0, [180.0, 20.0, 30.0]),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let k = ANCHORS
        .windows(2)
        .position(|w| t <= w[1].0)
        .unwrap_or(ANCHORS.len() - 2);
    let ((t0, a), (t1, b)) = (ANCHORS[k], ANCHORS[k + 1]);
    let s = (t - t0) / (t1 - t0);
    let mix = |i: usize| (a[i] + (b[i] - a[i]) * s).round() as u8;
    RGBColor(mix(0), mix(1), mix(2))
}

/// The colour scale of a heat map: linear, or logarithmic (the norm spans
/// orders of magnitude between a collapsed near-obstacle region and the far
/// field).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorScale {
    pub log: bool,
    pub lo: f64,
    pub hi: f64,
}

impl ColorScale {
    /// The coordinate colours are linear in.
    fn axis(&self, v: f64) -> f64 {
        if self.log {
            v.max(self.lo).log10()
        } else {
            v
        }
    }

    fn value_at(&self, a: f64) -> f64 {
        if self.log {
            10f64.powf(a)
        } else {
            a
        }
    }

    /// Position of `v` along the bar, 0 at `lo`, 1 at `hi`.
    pub fn position(&self, v: f64) -> f64 {
        let (a, b) = (self.axis(self.lo), self.axis(self.hi));
        if b > a {
            (self.axis(v) - a) / (b - a)
        } else {
            0.5
        }
    }
}

/// What the heat map shows, besides the values.
pub struct HeatMap<'a> {
    pub title: &'a str,
    pub grid: Grid,
    /// Row-major means, `None` blank.
    pub means: &'a [Option<f64>],
    pub scale: ColorScale,
    pub unsafe_radius: f64,
    pub near_radius: f64,
}

const HEAT_SIZE: (u32, u32) = (680, 600);

pub fn heatmap_png(h: &HeatMap<'_>) -> Result<Vec<u8>, String> {
    ensure_font()?;
    let (w, ht) = HEAT_SIZE;
    let mut buf = vec![255u8; (w * ht * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, ht)).into_drawing_area();
        root.fill(&WHITE).map_err(text_err)?;
        let body = root.titled(h.title, ("sans-serif", 17)).map_err(text_err)?;
        // The map square: its side is what the height leaves after the
        // margins and the x labels; the colour bar takes the rest.
        let (margin, xlab, ylab) = (12u32, 42u32, 52u32);
        let (_, body_h) = body.dim_in_pixel();
        let side = body_h - 2 * margin - xlab;
        let (map_area, bar_area) = body.split_horizontally(side + 2 * margin + ylab);
        draw_map(&map_area, h, margin, xlab, ylab)?;
        draw_bar(&bar_area, &h.scale, margin, xlab)?;
        root.present().map_err(text_err)?;
    }
    encode_png(&buf, w, ht)
}

pub(crate) fn circle(r: f64) -> Vec<(f64, f64)> {
    (0..=180)
        .map(|i| {
            let a = TAU * f64::from(i) / 180.0;
            (r * a.cos(), r * a.sin())
        })
        .collect()
}

fn draw_map(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    h: &HeatMap<'_>,
    margin: u32,
    xlab: u32,
    ylab: u32,
) -> Result<(), String> {
    let hw = h.grid.half_width;
    let mut chart = ChartBuilder::on(area)
        .margin(margin)
        .x_label_area_size(xlab)
        .y_label_area_size(ylab)
        .build_cartesian_2d(-hw..hw, -hw..hw)
        .map_err(text_err)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(text_err)?;
    let n = h.grid.bins;
    let w = h.grid.bin_width();
    let cells = h.means.iter().enumerate().filter_map(|(i, m)| {
        let v = (*m)?;
        let (x, y) = h.grid.corner(i % n, i / n);
        let colour = colormap(h.scale.position(v));
        Some(Rectangle::new([(x, y), (x + w, y + w)], colour.filled()))
    });
    chart.draw_series(cells).map_err(text_err)?;
    chart
        .draw_series([PathElement::new(
            circle(h.unsafe_radius),
            BLACK.stroke_width(2),
        )])
        .map_err(text_err)?
        .label(format!("unsafe disk, r = {} m", h.unsafe_radius))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLACK.stroke_width(2)));
    chart
        .draw_series([DashedPathElement::new(
            circle(h.near_radius),
            6,
            4,
            BLACK.mix(0.7).stroke_width(1),
        )])
        .map_err(text_err)?
        .label(format!("near-obstacle, r <= {} m", h.near_radius))
        .legend(|(x, y)| {
            DashedPathElement::new(vec![(x, y), (x + 18, y)], 4, 3, BLACK.stroke_width(1))
        });
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(text_err)?;
    Ok(())
}

fn draw_bar(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    scale: &ColorScale,
    margin: u32,
    xlab: u32,
) -> Result<(), String> {
    let (a, b) = (scale.axis(scale.lo), scale.axis(scale.hi));
    let (a, b) = if b > a { (a, b) } else { (a - 0.5, a + 0.5) };
    let mut chart = ChartBuilder::on(area)
        .margin(margin)
        .margin_left(4)
        .margin_right(4)
        .x_label_area_size(xlab)
        .set_label_area_size(LabelAreaPosition::Right, 62)
        .build_cartesian_2d(0f64..1f64, a..b)
        .map_err(text_err)?;
    let desc = if scale.log {
        "mean ||J_u F||² (log)"
    } else {
        "mean ||J_u F||²"
    };
    chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(8)
        .set_tick_mark_size(LabelAreaPosition::Right, 6)
        .y_label_formatter(&|v| short(scale.value_at(*v)))
        .y_desc(desc)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(text_err)?;
    let steps = 200;
    let strips = (0..steps).map(|i| {
        let y0 = a + (b - a) * f64::from(i) / f64::from(steps);
        let y1 = a + (b - a) * f64::from(i + 1) / f64::from(steps);
        let t = (f64::from(i) + 0.5) / f64::from(steps);
        Rectangle::new([(0.0, y0), (1.0, y1)], colormap(t).filled())
    });
    chart.draw_series(strips).map_err(text_err)?;
    Ok(())
}

/// What the response plot shows.
pub struct ResponsePlot<'a> {
    pub title: &'a str,
    pub levels: &'a [Level],
}

const RESPONSE_SIZE: (u32, u32) = (720, 520);

const MODEL_COLOUR: RGBColor = RGBColor(200, 40, 40);
const TRUE_COLOUR: RGBColor = RGBColor(40, 70, 190);

pub fn response_png(p: &ResponsePlot<'_>) -> Result<Vec<u8>, String> {
    ensure_font()?;
    type Pick = fn(&Group) -> (f64, f64, f64);
    let model: Pick = |g| (g.model.mean, g.model.q25, g.model.q75);
    let truth: Pick = |g| (g.truth.mean, g.truth.q25, g.truth.q75);
    let series = |near: bool, pick: Pick| -> Vec<(f64, f64, f64, f64)> {
        p.levels
            .iter()
            .filter_map(|l| {
                let g = if near { l.near } else { l.far }?;
                let (m, lo, hi) = pick(&g);
                Some((l.du, m, lo, hi))
            })
            .collect()
    };
    let curves = [
        (
            "E^F near obstacle (model)",
            series(true, model),
            MODEL_COLOUR,
            true,
        ),
        (
            "E^O near obstacle (true)",
            series(true, truth),
            TRUE_COLOUR,
            true,
        ),
        ("E^F far field", series(false, model), MODEL_COLOUR, false),
        ("E^O far field", series(false, truth), TRUE_COLOUR, false),
    ];
    // Log axes need positive values: zero means (nothing changed) and zero
    // quartiles are left off, and the band is cut at the bottom.
    let positive: Vec<f64> = curves
        .iter()
        .flat_map(|c| c.1.iter().flat_map(|&(_, m, lo, hi)| [m, lo, hi]))
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    let ylo = positive.iter().copied().fold(f64::INFINITY, f64::min);
    let yhi = positive.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (ylo, yhi) = if ylo.is_finite() {
        (ylo / 2.0, yhi * 2.0)
    } else {
        (1e-12, 1.0)
    };
    let dus: Vec<f64> = p.levels.iter().map(|l| l.du).collect();
    let xlo = dus.iter().copied().fold(f64::INFINITY, f64::min) / 1.3;
    let xhi = dus.iter().copied().fold(f64::NEG_INFINITY, f64::max) * 1.3;

    let (w, h) = RESPONSE_SIZE;
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(text_err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(p.title, ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d((xlo..xhi).log_scale(), (ylo..yhi).log_scale())
            .map_err(text_err)?;
        chart
            .configure_mesh()
            .x_desc("|du| (rad/s)")
            .y_desc("squared latent distance")
            .x_labels(0)
            .x_label_formatter(&|_| String::new())
            .y_label_formatter(&|v| short(*v))
            .label_style(("sans-serif", 13))
            .light_line_style(TRANSPARENT)
            .bold_line_style(BLACK.mix(0.1))
            .draw()
            .map_err(text_err)?;
        // Ticks at the levels themselves: a log axis's own ticks would name
        // values no row was perturbed by.
        for &du in &dus {
            chart
                .draw_series([PathElement::new(vec![(du, ylo), (du, yhi)], BLACK.mix(0.1))])
                .map_err(text_err)?;
            let (px, py) = chart.backend_coord(&(du, ylo));
            let style = TextStyle::from(("sans-serif", 13).into_font())
                .pos(Pos::new(HPos::Center, VPos::Top));
            root.draw(&Text::new(short(du), (px, py + 6), style))
                .map_err(text_err)?;
        }
        for (name, points, colour, near) in &curves {
            let points: Vec<_> = points
                .iter()
                .filter(|q| q.1.is_finite() && q.1 > 0.0)
                .copied()
                .collect();
            if points.is_empty() {
                continue;
            }
            let style = if *near {
                colour.stroke_width(3)
            } else {
                colour.mix(0.45).stroke_width(2)
            };
            if *near {
                // The interquartile band of the near-obstacle rows.
                let upper = points.iter().map(|q| (q.0, q.3.max(ylo)));
                let lower = points.iter().rev().map(|q| (q.0, q.2.max(ylo)));
                let band: Vec<(f64, f64)> = upper.chain(lower).collect();
                chart
                    .draw_series([Polygon::new(band, colour.mix(0.12).filled())])
                    .map_err(text_err)?;
            }
            let line: Vec<(f64, f64)> = points.iter().map(|q| (q.0, q.1)).collect();
            let legend_style = style;
            chart
                .draw_series(LineSeries::new(line.clone(), style))
                .map_err(text_err)?
                .label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], legend_style));
            let marker = if *near {
                colour.filled()
            } else {
                colour.mix(0.45).filled()
            };
            chart
                .draw_series(line.iter().map(|&c| Circle::new(c, 4, marker)))
                .map_err(text_err)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(text_err)?;
        root.present().map_err(text_err)?;
    }
    encode_png(&buf, w, h)
}

pub(crate) fn encode_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        // The figures are committed: the smallest file is worth the time.
        enc.set_compression(png::Compression::Best);
        enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        let mut writer = enc.write_header().map_err(text_err)?;
        writer.write_image_data(rgb).map_err(text_err)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_colour_scale_maps_the_range_onto_the_bar() {
        let lin = ColorScale {
            log: false,
            lo: 0.0,
            hi: 4.0,
        };
        assert_eq!(lin.position(1.0), 0.25);
        let log = ColorScale {
            log: true,
            lo: 0.01,
            hi: 1.0,
        };
        assert!((log.position(0.1) - 0.5).abs() < 1e-12);
        // Below the range (a zero mean on a log scale) is the bottom.
        assert_eq!(log.position(0.0), 0.0);
        assert_eq!(colormap(0.0), RGBColor(49, 54, 149));
        assert_eq!(colormap(1.0), RGBColor(180, 20, 30));
        assert_eq!(colormap(f64::NAN), colormap(0.0));
        assert_eq!(colormap(7.0), colormap(1.0));
    }
}
