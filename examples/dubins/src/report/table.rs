//! Markdown tables and the number formats of the report: three significant
//! digits, a mean with its spread over seeds as `mean [min–max]`.

/// Three significant digits; scientific notation for magnitudes where fixed
/// notation would need many zeros (the true response of a collapsed latent
/// is ~1e-7, a ratio against it ~1e6).
pub fn sig(x: f64) -> String {
    if x.is_nan() {
        return "n/a".into();
    }
    if x.is_infinite() {
        return if x > 0.0 { "inf" } else { "-inf" }.into();
    }
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if !(1e-3..1e4).contains(&a) {
        return format!("{x:.2e}");
    }
    // The exponent after rounding to three digits, so that 0.9998 is
    // `1.00`, not `1.000`.
    let exponent: i32 = format!("{a:.2e}")
        .split_once('e')
        .and_then(|(_, e)| e.parse().ok())
        .unwrap_or(0);
    let decimals = (2 - exponent).max(0) as usize;
    format!("{x:.decimals$}")
}

/// [`sig`] without the zeros that only pad to three digits, for axis
/// ticks and the perturbation levels: `0.05`, `1e-4`, `0.316`.
pub fn short(x: f64) -> String {
    let s = sig(x);
    let trim = |m: &str| -> String {
        if m.contains('.') {
            m.trim_end_matches('0').trim_end_matches('.').to_owned()
        } else {
            m.to_owned()
        }
    };
    match s.split_once('e') {
        Some((m, e)) => format!("{}e{e}", trim(m)),
        None => trim(&s),
    }
}

/// A signed percentage, one decimal: `+4.1%`.
pub fn percent(fraction: f64) -> String {
    if fraction.is_finite() {
        format!("{:+.1}%", 100.0 * fraction)
    } else {
        sig(fraction)
    }
}

/// The mean and range of one figure over seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub n: usize,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    /// Over the values that are not NaN; `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Spread> {
        let v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
        if v.is_empty() {
            return None;
        }
        Some(Spread {
            n: v.len(),
            mean: v.iter().sum::<f64>() / v.len() as f64,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }

    /// `mean [min–max]` with `fmt` for each number; the mean alone for one
    /// seed, where a range would only repeat it.
    pub fn cell_with(&self, fmt: impl Fn(f64) -> String) -> String {
        if self.n == 1 {
            fmt(self.mean)
        } else {
            format!("{} [{}–{}]", fmt(self.mean), fmt(self.min), fmt(self.max))
        }
    }

    pub fn cell(&self) -> String {
        self.cell_with(sig)
    }
}

/// A cell for a figure over seeds, `–` when no seed has it.
pub fn spread_cell(values: &[f64], fmt: impl Fn(f64) -> String) -> String {
    Spread::of(values).map_or_else(|| "–".into(), |s| s.cell_with(fmt))
}

/// A markdown table, columns padded so that the source reads as a table.
#[derive(Debug, Clone, Default)]
pub struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    pub fn new<S: Into<String>>(header: impl IntoIterator<Item = S>) -> Table {
        Table {
            header: header.into_iter().map(Into::into).collect(),
            rows: Vec::new(),
        }
    }

    /// Adds a row, padded with empty cells or cut to the header's width.
    pub fn row<S: Into<String>>(&mut self, cells: impl IntoIterator<Item = S>) {
        let mut r: Vec<String> = cells.into_iter().map(Into::into).collect();
        r.resize(self.header.len(), String::new());
        self.rows.push(r);
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    pub fn render(&self) -> String {
        // A `|` inside a cell would end it.
        let esc = |s: &String| s.replace('|', "\\|");
        let header: Vec<String> = self.header.iter().map(esc).collect();
        let rows: Vec<Vec<String>> = self
            .rows
            .iter()
            .map(|r| r.iter().map(esc).collect())
            .collect();
        let widths: Vec<usize> = (0..header.len())
            .map(|c| {
                rows.iter()
                    .map(|r| r[c].chars().count())
                    .chain([header[c].chars().count(), 3])
                    .max()
                    .unwrap_or(3)
            })
            .collect();
        let line = |cells: &[String]| {
            let padded: Vec<String> = cells
                .iter()
                .zip(&widths)
                .map(|(c, &w)| format!("{c}{}", " ".repeat(w - c.chars().count())))
                .collect();
            format!("| {} |\n", padded.join(" | "))
        };
        let mut out = line(&header);
        let rule: Vec<String> = widths.iter().map(|&w| "-".repeat(w)).collect();
        out.push_str(&line(&rule));
        for r in &rows {
            out.push_str(&line(r));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_have_three_significant_digits() {
        assert_eq!(sig(0.049091), "0.0491");
        assert_eq!(sig(1.64872), "1.65");
        assert_eq!(sig(-123.4), "-123");
        assert_eq!(sig(1234.0), "1234");
        assert_eq!(sig(2960204.0), "2.96e6");
        assert_eq!(sig(1.3577e-7), "1.36e-7");
        assert_eq!(sig(0.0), "0");
        assert_eq!(sig(0.99981), "1.00");
        assert_eq!(sig(0.0099996), "0.0100");
        assert_eq!(sig(f64::INFINITY), "inf");
        assert_eq!(sig(f64::NAN), "n/a");
        assert_eq!(short(0.0500), "0.05");
        assert_eq!(short(1.0e-4), "1e-4");
        assert_eq!(short(3.16e-7), "3.16e-7");
        assert_eq!(short(120.0), "120");
        assert_eq!(short(1.0), "1");
        assert_eq!(percent(0.041), "+4.1%");
        assert_eq!(percent(-0.125), "-12.5%");
    }

    #[test]
    fn a_spread_is_the_mean_and_the_range_over_seeds() {
        let s = Spread::of(&[1.0, 2.0, f64::NAN, 6.0]).unwrap();
        assert_eq!((s.n, s.mean, s.min, s.max), (3, 3.0, 1.0, 6.0));
        assert_eq!(s.cell(), "3.00 [1.00–6.00]");
        assert_eq!(Spread::of(&[0.5]).unwrap().cell(), "0.500");
        assert_eq!(spread_cell(&[], sig), "–");
        assert_eq!(spread_cell(&[0.1, -0.05], percent), "+2.5% [-5.0%–+10.0%]");
    }

    #[test]
    fn tables_render_as_aligned_markdown() {
        let mut t = Table::new(["figure", "vanilla"]);
        t.row(["E_z", "0.0629 [0.0600–0.0650]"]);
        t.row(["a|b"]);
        assert_eq!(
            t.render(),
            "| figure | vanilla                |\n\
             | ------ | ---------------------- |\n\
             | E_z    | 0.0629 [0.0600–0.0650] |\n\
             | a\\|b   |                        |\n"
        );
    }
}
