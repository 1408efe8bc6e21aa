//! The scores of a deployment log written by `score` (column `score`) or by
//! the filter's replay (column `reference_score`: the logged control is the
//! transition the log executed), as CSV or JSON lines, in row order.

use std::path::Path;

use crate::{Error, Result};

/// The columns read, in order of preference.
const COLUMNS: [&str; 2] = ["score", "reference_score"];

fn parse(path: &Path, line: usize, text: &str) -> Result<f32> {
    match text.trim() {
        "inf" | "+inf" | "infinity" | "null" => Ok(f32::INFINITY),
        t => t
            .parse::<f32>()
            .map_err(|_| Error::input(path, format!("line {line}: `{t}` is not a score"))),
    }
}

fn csv(path: &Path, text: &str) -> Result<Vec<f32>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(str::trim)
        .collect();
    let Some(col) = COLUMNS
        .iter()
        .find_map(|c| header.iter().position(|h| h == c))
    else {
        return Err(Error::input(
            path,
            format!(
                "no `score` or `reference_score` column (the header is `{}`)",
                header.join(",")
            ),
        ));
    };
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let field = l.split(',').nth(col).ok_or_else(|| {
                Error::input(
                    path,
                    format!("line {}: fewer than {} fields", i + 2, col + 1),
                )
            })?;
            parse(path, i + 2, field)
        })
        .collect()
}

fn jsonl(path: &Path, text: &str) -> Result<Vec<f32>> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let v: serde_json::Value = serde_json::from_str(l)
                .map_err(|e| Error::input(path, format!("line {}: not JSON: {e}", i + 1)))?;
            let field = COLUMNS.iter().find_map(|c| v.get(*c)).ok_or_else(|| {
                Error::input(
                    path,
                    format!("line {}: no `score` or `reference_score`", i + 1),
                )
            })?;
            match field {
                serde_json::Value::Null => Ok(f32::INFINITY),
                serde_json::Value::Number(n) => Ok(n.as_f64().unwrap_or(f64::INFINITY) as f32),
                other => Err(Error::input(
                    path,
                    format!("line {}: `{other}` is not a score", i + 1),
                )),
            }
        })
        .collect()
}

/// The scores of `path` (.csv or .jsonl), NaN and missing as +inf (a
/// transition that could not be scored fails closed).
pub fn read_scores(path: &Path) -> Result<Vec<f32>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::input(path, format!("cannot read this file: {e}")))?;
    let scores = match path.extension().and_then(|e| e.to_str()) {
        Some("csv") => csv(path, &text)?,
        Some("jsonl") => jsonl(path, &text)?,
        _ => return Err(Error::input(
            path,
            "a scores log is .csv or .jsonl (as `oodtool score` and `oodtool filter` write them)",
        )),
    };
    if scores.is_empty() {
        return Err(Error::input(path, "holds no scores"));
    }
    Ok(scores
        .into_iter()
        .map(|s| if s.is_nan() { f32::INFINITY } else { s })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_writers_columns_are_read_and_bad_files_named() {
        let d = tempfile::tempdir().unwrap();
        let a = d.path().join("s.csv");
        std::fs::write(&a, "index,score,p_value,ood\n0,0.5,0.3,0\n1,inf,0,1\n").unwrap();
        assert_eq!(read_scores(&a).unwrap(), vec![0.5, f32::INFINITY]);
        let b = d.path().join("f.jsonl");
        std::fs::write(
            &b,
            "{\"row\":0,\"reference_score\":1.5}\n{\"row\":1,\"reference_score\":null}\n",
        )
        .unwrap();
        assert_eq!(read_scores(&b).unwrap(), vec![1.5, f32::INFINITY]);
        let c = d.path().join("c.csv");
        std::fs::write(&c, "index,p\n0,1\n").unwrap();
        let e = read_scores(&c).unwrap_err().to_string();
        assert!(e.contains("c.csv") && e.contains("no `score`"), "{e}");
    }
}
