//! Splitting a data set by episode. The ICP guarantee needs calibration data
//! exchangeable with, and disjoint from, the data it is used on; steps of one
//! episode are correlated, so an episode is never cut across splits.

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use ndarray_npy::NpzWriter;
use rand::{seq::SliceRandom, SeedableRng};

use crate::npz::{AnyArray, Npz};
use crate::{Error, Result};

#[derive(Debug, Clone)]
pub struct SplitPart {
    pub name: String,
    pub path: PathBuf,
    pub episodes: usize,
    pub rows: usize,
}

/// Names used when `--names` is not given.
pub fn default_names(count: usize) -> Vec<String> {
    match count {
        2 => vec!["train".into(), "test".into()],
        3 => vec!["train".into(), "cal".into(), "test".into()],
        _ => (0..count).map(|i| format!("part{i}")).collect(),
    }
}

/// Episodes per part by largest remainder, so counts add up exactly.
fn episode_counts(total: usize, fractions: &[f64]) -> Vec<usize> {
    let targets: Vec<f64> = fractions.iter().map(|f| f * total as f64).collect();
    let mut counts: Vec<usize> = targets.iter().map(|t| t.floor() as usize).collect();
    let mut order: Vec<usize> = (0..fractions.len()).collect();
    order.sort_by(|&a, &b| {
        (targets[b] - targets[b].floor()).total_cmp(&(targets[a] - targets[a].floor()))
    });
    let mut left = total - counts.iter().sum::<usize>();
    for &i in order.iter().cycle() {
        if left == 0 {
            break;
        }
        counts[i] += 1;
        left -= 1;
    }
    counts
}

pub fn check_fractions(fractions: &[f64]) -> Result<()> {
    if fractions.len() < 2 {
        return Err(Error::Usage(
            "`fractions` needs at least two parts, e.g. 0.7,0.15,0.15".into(),
        ));
    }
    if fractions.iter().any(|f| !(*f > 0.0 && *f < 1.0)) {
        return Err(Error::Usage(format!(
            "`fractions` must each lie in (0, 1): {fractions:?}"
        )));
    }
    let sum: f64 = fractions.iter().sum();
    if (sum - 1.0).abs() > 1e-6 {
        return Err(Error::Usage(format!(
            "`fractions` must add up to 1, they add up to {sum}"
        )));
    }
    Ok(())
}

pub fn split_by_episode(
    data: &Path,
    fractions: &[f64],
    names: &[String],
    seed: u64,
    out_prefix: &str,
) -> Result<Vec<SplitPart>> {
    check_fractions(fractions)?;
    if names.len() != fractions.len() {
        return Err(Error::Usage(format!(
            "{} names for {} fractions",
            names.len(),
            fractions.len()
        )));
    }
    let mut npz = Npz::open(data)?;
    let episode = npz.vector_i64("episode").map_err(|e| match e {
        Error::Input { path, problem } => Error::Input {
            path,
            problem: format!("{problem}; splitting by episode needs it"),
        },
        other => other,
    })?;
    let n = episode.len();
    let mut arrays = Vec::new();
    for key in npz.names().to_vec() {
        let array = npz.any(&key)?;
        // A per-row array that is not as long as `episode` would be copied
        // whole into every part: parts that hold rows of the wrong episodes.
        if !crate::npz::is_meta(&key) && array.rows() != n {
            return Err(Error::input(
                data,
                format!(
                    "`{key}` has {} rows but `episode` has {n}: every array must have one row per step \
                     (file-level metadata goes in a `meta.` entry)",
                    array.rows()
                ),
            ));
        }
        arrays.push((key, array));
    }
    let mut first_seen: Vec<i64> = Vec::new();
    let mut index_of: HashMap<i64, usize> = HashMap::new();
    for &e in episode.iter() {
        index_of.entry(e).or_insert_with(|| {
            first_seen.push(e);
            first_seen.len() - 1
        });
    }
    let counts = episode_counts(first_seen.len(), fractions);
    if let Some(i) = counts.iter().position(|&c| c == 0) {
        return Err(Error::input(
            data,
            format!(
                "{} episodes are too few for these fractions: part `{}` would get none",
                first_seen.len(),
                names[i]
            ),
        ));
    }
    let mut shuffled: Vec<usize> = (0..first_seen.len()).collect();
    shuffled.shuffle(&mut rand::rngs::StdRng::seed_from_u64(seed));
    let mut part_of_episode = vec![0usize; first_seen.len()];
    let mut start = 0;
    for (part, &c) in counts.iter().enumerate() {
        for &ep in &shuffled[start..start + c] {
            part_of_episode[ep] = part;
        }
        start += c;
    }

    let mut parts = Vec::new();
    let mut written: Vec<(PathBuf, PathBuf)> = Vec::new();
    let mut listed = Vec::new();
    let result = (|| {
        for (p, name) in names.iter().enumerate() {
            let rows: Vec<usize> = (0..n)
                .filter(|&i| part_of_episode[index_of[&episode[i]]] == p)
                .collect();
            let path = PathBuf::from(format!("{out_prefix}_{name}.npz"));
            crate::fileio::clean_stale(&path);
            let tmp = crate::fileio::sibling(&path, "tmp");
            listed.push(crate::fileio::Temporary::new(tmp.clone()));
            let file = File::create(&tmp).map_err(|e| Error::io(&path, "cannot create", e))?;
            written.push((tmp.clone(), path.clone()));
            let mut writer = NpzWriter::new(file);
            for (key, array) in &arrays {
                let out: AnyArray = if crate::npz::is_meta(key) {
                    array.clone()
                } else {
                    array.select_rows(&rows)
                };
                out.write(&mut writer, key)
                    .map_err(|e| Error::Internal(format!("{}: {e}", path.display())))?;
            }
            let file = writer
                .finish()
                .map_err(|e| Error::Internal(format!("{}: {e}", path.display())))?;
            file.sync_all()
                .map_err(|e| Error::io(&path, "cannot sync", e))?;
            parts.push(SplitPart {
                name: name.clone(),
                path,
                episodes: counts[p],
                rows: rows.len(),
            });
        }
        for (tmp, path) in &written {
            std::fs::rename(tmp, path).map_err(|e| Error::io(path, "cannot move into place", e))?;
        }
        Ok(())
    })();
    if let Err(e) = result {
        for (tmp, _) in &written {
            let _ = std::fs::remove_file(tmp);
        }
        return Err(e);
    }
    Ok(parts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn largest_remainder_adds_up() {
        assert_eq!(episode_counts(20, &[0.7, 0.15, 0.15]), vec![14, 3, 3]);
        assert_eq!(
            episode_counts(10, &[0.7, 0.15, 0.15]).iter().sum::<usize>(),
            10
        );
        assert_eq!(episode_counts(3, &[0.5, 0.5]).iter().sum::<usize>(), 3);
    }
}
