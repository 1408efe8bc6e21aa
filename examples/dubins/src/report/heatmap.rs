//! Binning a per-sample value over position space: the mean per square bin
//! of the arena, as the paper's Figures 3a/b project the control-Jacobian
//! norm of each demonstrated pair onto the car's position.

use super::error::{ReportError, Result};

/// Square bins tiling `[-half_width, half_width]^2`, `bins` to a side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    pub half_width: f64,
    pub bins: usize,
}

impl Grid {
    /// The grid whose bins are closest to `bin` m wide while tiling the arena
    /// exactly (a partial bin at the edge would hold few samples and look
    /// like a feature of the model).
    pub fn with_bin(half_width: f64, bin: f64) -> Result<Grid> {
        if !(half_width.is_finite() && half_width > 0.0) {
            return Err(ReportError::Config(format!(
                "arena half-width {half_width} must be positive"
            )));
        }
        if !(bin.is_finite() && bin > 0.0 && bin <= 2.0 * half_width) {
            return Err(ReportError::Config(format!(
                "--bin {bin} must be in (0, {}] m",
                2.0 * half_width
            )));
        }
        let bins = ((2.0 * half_width / bin).round() as usize).max(1);
        Ok(Grid { half_width, bins })
    }

    pub fn bin_width(&self) -> f64 {
        2.0 * self.half_width / self.bins as f64
    }

    /// `(column, row)` of the bin holding `(x, y)`, column 0 at `x = -hw`,
    /// row 0 at `y = -hw`; `None` outside the arena. The far edges belong to
    /// the last bins.
    pub fn index(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let hw = self.half_width;
        if !(x.is_finite() && y.is_finite()) || x.abs() > hw || y.abs() > hw {
            return None;
        }
        let w = self.bin_width();
        let at = |v: f64| (((v + hw) / w).floor() as usize).min(self.bins - 1);
        Some((at(x), at(y)))
    }

    /// The lower-left corner of bin `(column, row)`.
    pub fn corner(&self, column: usize, row: usize) -> (f64, f64) {
        let w = self.bin_width();
        (
            -self.half_width + column as f64 * w,
            -self.half_width + row as f64 * w,
        )
    }
}

/// Sums and counts per bin, row-major (`row * bins + column`).
#[derive(Debug, Clone, PartialEq)]
pub struct Binned {
    pub grid: Grid,
    pub sum: Vec<f64>,
    pub count: Vec<usize>,
    /// Samples outside the arena or with a non-finite value, left out.
    pub dropped: usize,
}

impl Binned {
    pub fn new(grid: Grid, xy: &[[f32; 2]], values: &[f64]) -> Binned {
        assert_eq!(xy.len(), values.len(), "one value per position");
        let cells = grid.bins * grid.bins;
        let (mut sum, mut count, mut dropped) = (vec![0.0; cells], vec![0; cells], 0);
        for (p, &v) in xy.iter().zip(values) {
            match grid.index(f64::from(p[0]), f64::from(p[1])) {
                Some((c, r)) if v.is_finite() => {
                    sum[r * grid.bins + c] += v;
                    count[r * grid.bins + c] += 1;
                }
                _ => dropped += 1,
            }
        }
        Binned {
            grid,
            sum,
            count,
            dropped,
        }
    }

    /// The mean per bin; `None` (drawn blank) for bins with fewer than
    /// `min_count` samples.
    pub fn means(&self, min_count: usize) -> Vec<Option<f64>> {
        self.sum
            .iter()
            .zip(&self.count)
            .map(|(&s, &n)| (n >= min_count.max(1)).then(|| s / n as f64))
            .collect()
    }
}

/// The smallest and largest of the values present; with `positive`, only
/// values above zero count (the lower end of a log scale).
pub fn value_range<'a>(
    values: impl IntoIterator<Item = &'a Option<f64>>,
    positive: bool,
) -> Option<(f64, f64)> {
    values
        .into_iter()
        .flatten()
        .filter(|v| v.is_finite() && (!positive || **v > 0.0))
        .fold(None, |acc, &v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((f64::min(lo, v), f64::max(hi, v))),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_tiles_the_arena_and_keeps_the_edges() {
        let g = Grid::with_bin(1.5, 0.125).unwrap();
        assert_eq!(g.bins, 24);
        assert!((g.bin_width() - 0.125).abs() < 1e-12);
        // 0.14 m does not divide 3 m: the nearest exact tiling is 21 bins.
        assert_eq!(Grid::with_bin(1.5, 0.14).unwrap().bins, 21);
        assert_eq!(g.index(-1.5, -1.5), Some((0, 0)));
        assert_eq!(g.index(1.5, 1.5), Some((23, 23)));
        assert_eq!(g.index(0.0, -0.01), Some((12, 11)));
        assert_eq!(g.index(1.51, 0.0), None);
        assert_eq!(g.index(f64::NAN, 0.0), None);
        assert_eq!(g.corner(12, 11), (0.0, -0.125));
        assert!(Grid::with_bin(1.5, 0.0).is_err());
        assert!(Grid::with_bin(1.5, 4.0).is_err());
    }

    #[test]
    fn means_per_bin_follow_the_samples_and_leave_empty_bins_blank() {
        let g = Grid::with_bin(1.0, 1.0).unwrap(); // 2 x 2 bins
        let xy = [
            [-0.5, -0.5],
            [-0.2, -0.9],
            [0.5, -0.5],
            [0.5, 0.5],
            [0.9, 0.1],
            [0.7, 0.7],
            [3.0, 0.0],  // outside
            [-0.5, 0.5], // non-finite value
        ];
        let v = [1.0, 3.0, 10.0, 4.0, 5.0, 6.0, 100.0, f64::INFINITY];
        let b = Binned::new(g, &xy, &v);
        assert_eq!(b.count, vec![2, 1, 0, 3]);
        assert_eq!(b.dropped, 2);
        assert_eq!(b.means(1), vec![Some(2.0), Some(10.0), None, Some(5.0)]);
        // A minimum count blanks the thin bins too.
        assert_eq!(b.means(2), vec![Some(2.0), None, None, Some(5.0)]);
        assert_eq!(value_range(&b.means(1), false), Some((2.0, 10.0)));
        let with_zero = [Some(0.0), None, Some(0.5), Some(8.0)];
        assert_eq!(value_range(&with_zero, true), Some((0.5, 8.0)));
        assert_eq!(value_range(&with_zero, false), Some((0.0, 8.0)));
        assert_eq!(value_range(&[None, None], false), None);
    }
}
