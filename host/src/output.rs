//! Writing score tables. The format follows the extension:
//! - `.csv`: `index,score,p_value,ood` (ood as 0/1; `inf` for a score that
//!   could not be computed); only `index,score` for an uncalibrated detector.
//! - `.jsonl`: one object per row with the same keys; a score of +inf is
//!   written as `null` (JSON has no infinity).
//! - `.npy`: float64 [N, 4] with the same columns (or [N, 2] uncalibrated).

use std::path::Path;

use crate::fileio::write_atomic;
use crate::scoring::ScoreTable;
use crate::{Error, Result};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Csv,
    Jsonl,
    Npy,
}

impl Format {
    pub fn from_path(path: &Path) -> Result<Format> {
        match path.extension().and_then(|e| e.to_str()) {
            Some("csv") => Ok(Format::Csv),
            Some("jsonl") => Ok(Format::Jsonl),
            Some("npy") => Ok(Format::Npy),
            _ => Err(Error::Usage(format!(
                "{}: unknown output format; use a .csv, .jsonl or .npy extension",
                path.display()
            ))),
        }
    }
}

fn rows(table: &ScoreTable) -> impl Iterator<Item = (usize, f32, Option<f64>, Option<bool>)> + '_ {
    table.scored.scores.iter().enumerate().map(|(i, &s)| {
        (
            i,
            s,
            table.p_values.as_ref().map(|p| p[i]),
            table.ood.as_ref().map(|o| o[i]),
        )
    })
}

pub fn write_scores(path: &Path, table: &ScoreTable) -> Result<()> {
    let format = Format::from_path(path)?;
    match format {
        Format::Csv => write_atomic(path, |w| {
            let calibrated = table.ood.is_some();
            writeln!(
                w,
                "{}",
                if calibrated {
                    "index,score,p_value,ood"
                } else {
                    "index,score"
                }
            )?;
            for (i, s, p, o) in rows(table) {
                match (p, o) {
                    (Some(p), Some(o)) => writeln!(w, "{i},{s},{p},{}", u8::from(o))?,
                    _ => writeln!(w, "{i},{s}")?,
                }
            }
            Ok(())
        }),
        Format::Jsonl => write_atomic(path, |w| {
            for (i, s, p, o) in rows(table) {
                let mut obj = serde_json::Map::new();
                obj.insert("index".into(), i.into());
                obj.insert(
                    "score".into(),
                    if s.is_finite() {
                        serde_json::Value::from(f64::from(s))
                    } else {
                        serde_json::Value::Null
                    },
                );
                if let (Some(p), Some(o)) = (p, o) {
                    obj.insert("p_value".into(), p.into());
                    obj.insert("ood".into(), u8::from(o).into());
                }
                writeln!(w, "{}", serde_json::Value::Object(obj))?;
            }
            Ok(())
        }),
        Format::Npy => {
            let cols = if table.ood.is_some() { 4 } else { 2 };
            let n = table.scored.scores.len();
            let mut data = Vec::with_capacity(n * cols);
            for (i, s, p, o) in rows(table) {
                data.push(i as f64);
                data.push(f64::from(s));
                if let (Some(p), Some(o)) = (p, o) {
                    data.push(p);
                    data.push(f64::from(u8::from(o)));
                }
            }
            let array = ndarray::Array2::from_shape_vec((n, cols), data).expect("n x cols");
            write_atomic(path, |w| {
                ndarray_npy::WriteNpyExt::write_npy(&array, w)
                    .map_err(|e| std::io::Error::other(e.to_string()))
            })
        }
    }
}
