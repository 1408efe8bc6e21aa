//! Writing a replay: one row per step as CSV or JSONL, and every
//! candidate's control and score in an NPZ beside it.
//!
//! Columns: `row,episode,t,reference_rejected,chosen,u_0..u_{Du-1},
//! reference_score,best_score,tau,all_ood`. `chosen` is `reference` or the
//! candidate's index; `u_*` is the control the filter chose; flags are 0/1.
//! CSV writes an unscorable score as `inf`, JSONL as `null`. The NPZ
//! (`<out stem>.candidates.npz`) holds `candidates` float32 [N, K, Du],
//! `candidate_scores` float32 [N, K] and `row` int64 [N].

use std::path::{Path, PathBuf};

use ndarray::Array1;
use ndarray_npy::NpzWriter;

use super::replay::{candidate_arrays, Replay};
use super::Choice;
use crate::fileio::{write_atomic, write_atomic_file};
use crate::output::Format;
use crate::{Error, Result};

/// The NPZ written beside `out`.
pub fn candidates_path(out: &Path) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "filter".into());
    out.with_file_name(format!("{stem}.candidates.npz"))
}

fn chosen(c: Choice) -> String {
    match c {
        Choice::Reference => "reference".into(),
        Choice::Candidate(i) => i.to_string(),
    }
}

fn json_score(s: f32) -> serde_json::Value {
    if s.is_finite() {
        f64::from(s).into()
    } else {
        serde_json::Value::Null
    }
}

/// Writes the step table to `out` (.csv or .jsonl) and the candidates NPZ
/// beside it; returns the NPZ's path. Neither is left half-written.
pub fn write_replay(out: &Path, replay: &Replay) -> Result<PathBuf> {
    let format = Format::from_path(out)?;
    if format == Format::Npy {
        return Err(Error::Usage(format!(
            "{}: a filter replay is written as .csv or .jsonl",
            out.display()
        )));
    }
    let npz = candidates_path(out);
    let (controls, scores) = candidate_arrays(replay)?;
    let rows = Array1::from_iter(replay.steps.iter().map(|s| s.row as i64));
    write_atomic_file(&npz, |f| {
        let mut w = NpzWriter::new(f);
        let io = |e: ndarray_npy::WriteNpzError| std::io::Error::other(e.to_string());
        w.add_array("candidates", &controls).map_err(io)?;
        w.add_array("candidate_scores", &scores).map_err(io)?;
        w.add_array("row", &rows).map_err(io)?;
        w.finish().map(|_| ()).map_err(io)
    })?;
    let du = replay.du;
    let written = write_atomic(out, |w| {
        if format == Format::Csv {
            let us: Vec<String> = (0..du).map(|j| format!("u_{j}")).collect();
            writeln!(
                w,
                "row,episode,t,reference_rejected,chosen,{},reference_score,best_score,tau,all_ood",
                us.join(",")
            )?;
        }
        for s in &replay.steps {
            let d = &s.decision;
            if format == Format::Csv {
                let us: Vec<String> = d.control.iter().map(f32::to_string).collect();
                writeln!(
                    w,
                    "{},{},{},{},{},{},{},{},{},{}",
                    s.row,
                    s.episode,
                    s.t,
                    u8::from(d.reference_rejected),
                    chosen(d.choice),
                    us.join(","),
                    d.reference_score,
                    d.best_score,
                    d.tau,
                    u8::from(d.all_ood)
                )?;
            } else {
                let obj = serde_json::json!({
                    "row": s.row,
                    "episode": s.episode,
                    "t": s.t,
                    "reference_rejected": u8::from(d.reference_rejected),
                    "chosen": chosen(d.choice),
                    "u": d.control,
                    "reference_score": json_score(d.reference_score),
                    "best_score": json_score(d.best_score),
                    "tau": json_score(d.tau),
                    "all_ood": u8::from(d.all_ood),
                });
                writeln!(w, "{obj}")?;
            }
        }
        Ok(())
    });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&npz);
        return Err(e);
    }
    Ok(npz)
}
