//! The control-sensitivity check: per-sample ||J_u F||_F^2 on a set of
//! latent transitions, the high-support set (the beta fraction with the
//! smallest kNN score), and the regularizer's hinge L_reg = mean over that set
//! of max(0, g - ||J_u F||_F^2).
//!
//! ||J_u F||_F^2 = sum_j ||J_u F e_j||^2 exactly over the control basis, or
//! E_v ||J_u F v||^2 with v ~ N(0, I) (Hutchinson). Directional derivatives
//! come from the bundle's JVP graph, or from finite differences of the
//! dynamics graph when it has none.

use rand::{rngs::StdRng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

pub use super::jvp_check::JvpCheck;

use super::finite_difference::finite_difference;
use super::manifest::PartKind;
use super::Bundle;
use crate::progress::Report;
use crate::{Error, Registry, Result, TransitionSet};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    Exact,
    Hutchinson,
    /// Exact when Du <= probes, Hutchinson otherwise.
    Auto,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SupportSpace {
    ZPred,
    Z,
    Zu,
}

/// The kNN plugin's index for ranking the support: exact, IVF, or `auto`
/// (flat below [`AUTO_IVF_FROM`] samples, the plugin's `auto` IVF from
/// there on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SupportIndex {
    Flat,
    Ivf,
    Auto,
}

/// The knn plugin's own switch to IVF under `index = "auto"`
/// (`oodtool_knn::AUTO_IVF_FROM`; the host does not link plugins).
pub const AUTO_IVF_FROM: usize = 250_000;

impl SupportIndex {
    /// Flat or Ivf for `n` samples.
    pub fn resolve(self, n: usize) -> SupportIndex {
        match self {
            SupportIndex::Auto if n < AUTO_IVF_FROM => SupportIndex::Flat,
            SupportIndex::Auto => SupportIndex::Ivf,
            other => other,
        }
    }
}

/// How an IVF support ranking compares with exact search, on evenly
/// spaced sampled rows: the share whose kNN score is the exact one (all k
/// neighbours found), and the median and largest relative excess of the
/// others' scores (0 when there are none).
#[derive(Debug, Clone, Serialize)]
pub struct SupportCheck {
    /// The index asked for (ivf, or auto that chose IVF).
    pub requested: SupportIndex,
    pub rows: usize,
    pub exact_share: f64,
    pub median_excess: f64,
    pub max_excess: f64,
}

/// Sampled rows the approximate ranking is checked on.
const SUPPORT_CHECK_ROWS: usize = 1000;

/// The knn plugin's largest k (FAISS's limit).
const MAX_CHECK_K: usize = 2048;

#[derive(Debug, Clone)]
pub struct Request {
    pub beta: f64,
    pub k: usize,
    pub g: f64,
    pub probes: usize,
    pub method: Method,
    pub seed: u64,
    pub support_space: SupportSpace,
    pub support_index: SupportIndex,
    /// Also compare the JVP graph with the dynamics graph (see
    /// [`super::jvp_check`]).
    pub check_jvp: bool,
    pub tolerance: f64,
    /// The finite-difference step of that check, relative to the control
    /// range.
    pub fd_step: f64,
}

impl Default for Request {
    fn default() -> Self {
        Request {
            beta: 0.3,
            k: 20,
            g: 8.0,
            probes: 5,
            method: Method::Auto,
            seed: 0,
            support_space: SupportSpace::ZPred,
            support_index: SupportIndex::Auto,
            check_jvp: false,
            tolerance: 1e-3,
            fd_step: 1e-3,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Quantiles {
    pub min: f64,
    pub q05: f64,
    pub q25: f64,
    pub median: f64,
    pub q75: f64,
    pub q95: f64,
    pub max: f64,
    pub mean: f64,
}

impl Quantiles {
    pub fn of(values: &[f64]) -> Quantiles {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let x = p * (v.len() - 1) as f64;
            let (lo, hi) = (x.floor() as usize, x.ceil() as usize);
            v[lo] + (v[hi] - v[lo]) * (x - lo as f64)
        };
        Quantiles {
            min: v[0],
            q05: q(0.05),
            q25: q(0.25),
            median: q(0.5),
            q75: q(0.75),
            q95: q(0.95),
            max: v[v.len() - 1],
            mean: v.iter().sum::<f64>() / v.len() as f64,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct GroupShare {
    pub value: i64,
    /// Fraction of the high-support set with this value.
    pub share_high_support: f64,
    /// Fraction of all samples with this value.
    pub share_all: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct SensitivityReport {
    pub n: usize,
    pub method: Method,
    pub probes: usize,
    /// "jvp graph" or "finite differences".
    pub derivative: String,
    pub support_space: SupportSpace,
    /// With an IVF ranking: its kNN scores against exact search on sampled
    /// rows.
    pub support_check: Option<SupportCheck>,
    pub k: usize,
    pub beta: f64,
    pub g: f64,
    pub high_support_n: usize,
    pub norm_all: Quantiles,
    pub norm_high_support: Quantiles,
    /// Total variance of z over the data set; the scale-free norm is the
    /// norm divided by it.
    pub latent_total_variance: f64,
    pub scale_free_all: Quantiles,
    pub scale_free_high_support: Quantiles,
    pub fraction_high_support_below_g: f64,
    pub l_reg: f64,
    pub groups: Option<Vec<GroupShare>>,
    pub jvp_check: Option<JvpCheck>,
}

/// Per-sample values, for plotting.
#[derive(Debug, Clone, Default)]
pub struct Samples {
    pub norm2: Vec<f64>,
    pub scale_free: Vec<f64>,
    pub knn_score: Vec<f32>,
    pub high_support: Vec<bool>,
    /// Exact finite-difference norms, with --check-jvp.
    pub fd_norm2: Option<Vec<f64>>,
    /// The detectability estimate at the detector's first alpha (the
    /// deviation to be rejected), given a detector.
    pub deviation: Option<Vec<f64>>,
}

impl Samples {
    /// Writes the per-sample values, atomically: `.csv` with columns
    /// index,norm2,scale_free,knn_score,high_support[,fd_norm2][,deviation], or `.npz`
    /// with one array per column.
    pub fn write(&self, path: &std::path::Path) -> Result<()> {
        let n = self.norm2.len();
        match path.extension().and_then(|e| e.to_str()) {
            Some("csv") => crate::fileio::write_atomic(path, |w| {
                let fd = self.fd_norm2.is_some();
                writeln!(
                    w,
                    "index,norm2,scale_free,knn_score,high_support{}{}",
                    if fd { ",fd_norm2" } else { "" },
                    if self.deviation.is_some() {
                        ",deviation"
                    } else {
                        ""
                    }
                )?;
                for i in 0..n {
                    write!(
                        w,
                        "{i},{},{},{},{}",
                        self.norm2[i],
                        self.scale_free[i],
                        self.knn_score[i],
                        u8::from(self.high_support[i])
                    )?;
                    if let Some(f) = &self.fd_norm2 {
                        write!(w, ",{}", f[i])?;
                    }
                    if let Some(d) = &self.deviation {
                        write!(w, ",{}", d[i])?;
                    }
                    writeln!(w)?;
                }
                Ok(())
            }),
            Some("npz") => crate::fileio::write_atomic_file(path, |file| {
                let e = |e: ndarray_npy::WriteNpzError| std::io::Error::other(e.to_string());
                let mut w = ndarray_npy::NpzWriter::new(file);
                w.add_array("norm2", &ndarray::Array1::from(self.norm2.clone()))
                    .map_err(e)?;
                w.add_array(
                    "scale_free",
                    &ndarray::Array1::from(self.scale_free.clone()),
                )
                .map_err(e)?;
                w.add_array("knn_score", &ndarray::Array1::from(self.knn_score.clone()))
                    .map_err(e)?;
                w.add_array(
                    "high_support",
                    &ndarray::Array1::from_iter(self.high_support.iter().map(|&b| u8::from(b))),
                )
                .map_err(e)?;
                if let Some(f) = &self.fd_norm2 {
                    w.add_array("fd_norm2", &ndarray::Array1::from(f.clone()))
                        .map_err(e)?;
                }
                if let Some(d) = &self.deviation {
                    w.add_array("deviation", &ndarray::Array1::from(d.clone()))
                        .map_err(e)?;
                }
                w.finish().map_err(e)?;
                Ok(())
            }),
            _ => Err(Error::Usage(format!(
                "{}: use a .csv or .npz extension",
                path.display()
            ))),
        }
    }
}

const BATCH: usize = 1024;

/// The outputs finite differences are taken on, for `n` rows of (z, u).
/// The directional derivative J_u F v for a batch, by JVP graph or, for a
/// bundle without one, finite differences of the dynamics (a step of 1e-3
/// of the control range).
fn directional(
    bundle: &mut Bundle,
    use_jvp: bool,
    n: usize,
    z: &[f32],
    u: &[f32],
    v: &[f32],
) -> Result<Vec<f32>> {
    if use_jvp {
        if let Some((_, t)) = bundle.jvp(n, z, u, v)? {
            return Ok(t);
        }
    }
    let c = &bundle.manifest.control;
    let h = 1e-3
        * (0..c.dim)
            .map(|j| f64::from(c.high[j] - c.low[j]))
            .sum::<f64>()
        / c.dim as f64;
    finite_difference(bundle, n, z, u, v, h as f32, &mut |b, n, z, u| {
        b.predict(n, z, u)
    })
    .map(|d| d.tangent)
}

fn norm2_rows(t: &[f32], dz: usize) -> impl Iterator<Item = f64> + '_ {
    t.chunks_exact(dz)
        .map(|r| r.iter().map(|x| f64::from(*x) * f64::from(*x)).sum())
}

/// Per-sample ||J_u F||_F^2 over the whole set, batch by batch.
fn jacobian_norms(
    bundle: &mut Bundle,
    set: &TransitionSet,
    use_jvp: bool,
    exact: bool,
    probes: usize,
    seed: u64,
    report: &dyn Report,
) -> Result<Vec<f64>> {
    let (n, dz, du) = (set.n, set.dz, set.du);
    let mut rng = StdRng::seed_from_u64(seed);
    let mut norms = Vec::with_capacity(n);
    report.stage(
        if use_jvp {
            "control Jacobian (JVP)"
        } else {
            "control Jacobian (finite differences)"
        },
        n as u64,
    );
    for start in (0..n).step_by(BATCH) {
        let end = (start + BATCH).min(n);
        let m = end - start;
        let z = &set.z[start * dz..end * dz];
        let u = &set.u[start * du..end * du];
        let mut acc = vec![0.0f64; m];
        let count = if exact { du } else { probes };
        for p in 0..count {
            let v: Vec<f32> = if exact {
                (0..m * du)
                    .map(|i| if i % du == p { 1.0 } else { 0.0 })
                    .collect()
            } else {
                (0..m * du)
                    .map(|_| StandardNormal.sample(&mut rng))
                    .collect()
            };
            let t = directional(bundle, use_jvp, m, z, u, &v)?;
            for (a, x) in acc.iter_mut().zip(norm2_rows(&t, dz)) {
                *a += x;
            }
        }
        let scale = if exact { 1.0 } else { 1.0 / probes as f64 };
        norms.extend(acc.into_iter().map(|a| a * scale));
        report.position(end as u64, n as u64, "");
    }
    report.finish();
    Ok(norms)
}

/// Mean distance of each sample to its k nearest other samples in the
/// support space, with the kNN plugin (FAISS) through the plugin ABI, and,
/// for an index other than flat, its check against exact search.
fn knn_scores(
    registry: &Registry,
    set: &TransitionSet,
    space: SupportSpace,
    index: SupportIndex,
    k: usize,
) -> Result<(Vec<f32>, Option<SupportCheck>)> {
    let (n, dz, du) = (set.n, set.dz, set.du);
    if n <= k + 1 {
        return Err(Error::input(
            &set.path,
            format!("{n} transitions are too few for k = {k} nearest neighbours"),
        ));
    }
    let (vectors, d): (Vec<f32>, usize) = match space {
        SupportSpace::ZPred => (set.z_pred.clone(), dz),
        SupportSpace::Z => (set.z.clone(), dz),
        SupportSpace::Zu => (
            (0..n)
                .flat_map(|i| {
                    set.z[i * dz..(i + 1) * dz]
                        .iter()
                        .chain(&set.u[i * du..(i + 1) * du])
                        .copied()
                        .collect::<Vec<_>>()
                })
                .collect(),
            dz + du,
        ),
    };
    let dummy = vec![0.0f32; n];
    let view = oodtool_sdk::Transitions::new(n, d, 1, &vectors, &dummy, &vectors)
        .map_err(|e| Error::Internal(e.to_string()))?;
    let lib = registry.get("knn")?;
    let fitted = |config: String| -> Result<oodtool_sdk::SurrogateInstance> {
        let mut knn = lib.create(&config).map_err(|e| Error::plugin("knn", e))?;
        knn.fit(&view, 0, &mut oodtool_sdk::NoProgress)
            .map_err(|e| Error::plugin("knn", e))?;
        Ok(knn)
    };
    // The plugin's own score, each sample left out of its neighbours. A flat
    // ranking sends no index key, as before IVF was offered here.
    let ivf = index.resolve(n) == SupportIndex::Ivf;
    let index_key = match (ivf, index) {
        (false, _) => "",
        (true, SupportIndex::Auto) => ", \"index\": \"auto\"",
        (true, _) => ", \"index\": \"ivf\"",
    };
    let mut knn = fitted(format!("{{\"k\": {k}, \"exclude_self\": true{index_key}}}"))?;
    let mut scores = vec![0.0f32; n];
    knn.score(&view, &mut scores)
        .map_err(|e| Error::plugin("knn", e))?;
    drop(knn);
    // The exact pass below needs k + 1 neighbours, one more than the
    // plugin's largest k allows at k = 2048.
    if !ivf || k + 1 > MAX_CHECK_K {
        return Ok((scores, None));
    }
    // Exact scores of sampled rows: their k + 1 nearest include the row
    // itself at distance 0, so the mean over the other k is (k + 1) / k
    // times the mean over k + 1. One IVF cell probed is an exhaustive scan
    // of direct differences, where the row's own distance is exactly 0 (the
    // flat index's inner products leave a rounding residue there).
    let rows = n.min(SUPPORT_CHECK_ROWS);
    let picked: Vec<usize> = (0..rows).map(|i| i * n / rows).collect();
    let sample: Vec<f32> = picked
        .iter()
        .flat_map(|&i| vectors[i * d..(i + 1) * d].iter().copied())
        .collect();
    let sample_u = vec![0.0f32; rows];
    let queries = oodtool_sdk::Transitions::new(rows, d, 1, &sample, &sample_u, &sample)
        .map_err(|e| Error::Internal(e.to_string()))?;
    let mut exact = vec![0.0f32; rows];
    fitted(format!(
        "{{\"k\": {}, \"index\": \"ivf\", \"nlist\": 1, \"nprobe\": 1}}",
        k + 1
    ))?
    .score(&queries, &mut exact)
    .map_err(|e| Error::plugin("knn", e))?;
    let mut excess: Vec<f64> = picked
        .iter()
        .zip(&exact)
        .map(|(&i, &e)| {
            let e = f64::from(e) * (k + 1) as f64 / k as f64;
            if e > 0.0 {
                (f64::from(scores[i]) - e) / e
            } else {
                f64::from(scores[i])
            }
        })
        .collect();
    // Float rounding of the two searches, not a missed neighbour.
    let exact_share = excess.iter().filter(|x| x.abs() <= 1e-4).count() as f64 / rows as f64;
    excess.retain(|x| x.abs() > 1e-4);
    excess.sort_by(f64::total_cmp);
    let check = SupportCheck {
        requested: index,
        rows,
        exact_share,
        median_excess: excess.get(excess.len() / 2).copied().unwrap_or(0.0),
        max_excess: excess.last().copied().unwrap_or(0.0),
    };
    Ok((scores, Some(check)))
}

/// Total variance (trace of the covariance) of the rows of `x`.
fn total_variance(x: &[f32], d: usize) -> f64 {
    let n = x.len() / d;
    let mut total = 0.0;
    for j in 0..d {
        let col = x.iter().skip(j).step_by(d).map(|v| f64::from(*v));
        let mean = col.clone().sum::<f64>() / n as f64;
        total += col.map(|v| (v - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0).max(1.0);
    }
    total
}

pub fn check(
    bundle: &mut Bundle,
    set: &TransitionSet,
    group: Option<&[i64]>,
    req: &Request,
    registry: &Registry,
    report: &dyn Report,
) -> Result<(SensitivityReport, Samples)> {
    if !(req.beta > 0.0 && req.beta <= 1.0) {
        return Err(Error::Usage(format!(
            "`beta` must lie in (0, 1], got {}",
            req.beta
        )));
    }
    if req.k == 0 || req.probes == 0 {
        return Err(Error::Usage("`k` and `probes` must be at least 1".into()));
    }
    if !(req.g.is_finite() && req.g >= 0.0) {
        return Err(Error::Usage(format!(
            "`g` must be a finite margin >= 0, got {}",
            req.g
        )));
    }
    if !(req.tolerance.is_finite() && req.tolerance > 0.0) {
        return Err(Error::Usage(format!(
            "`tolerance` must be a finite number > 0, got {}",
            req.tolerance
        )));
    }
    set.require_dims(
        bundle.dz(),
        bundle.du(),
        &format!("the bundle {}", bundle.dir.display()),
    )?;
    set.require_finite()?;
    let exact = match req.method {
        Method::Exact => true,
        Method::Hutchinson => false,
        Method::Auto => set.du <= req.probes,
    };
    let use_jvp = bundle.has_jvp();
    if !use_jvp {
        if let Some(p) = bundle
            .manifest
            .latent
            .iter()
            .find(|p| p.kind == PartKind::Categorical)
        {
            return Err(Error::Usage(format!(
                "{} has no JVP graph and its latent part `{}` is categorical: finite differences of a one-hot mode are zero; \
                 export a JVP graph on the class probabilities",
                bundle.dir.display(),
                p.name
            )));
        }
    }
    if req.check_jvp && !use_jvp {
        return Err(Error::Usage(format!(
            "`check_jvp` needs a JVP graph; {} has none",
            bundle.dir.display()
        )));
    }
    let norm2 = jacobian_norms(bundle, set, use_jvp, exact, req.probes, req.seed, report)?;
    let (jvp_check, fd_norm2) = if req.check_jvp {
        let (c, fd) = super::jvp_check::check_jvp(bundle, set, req.tolerance, req.fd_step, report)?;
        (Some(c), Some(fd.fd_norm2))
    } else {
        (None, None)
    };

    let (knn, support_check) =
        knn_scores(registry, set, req.support_space, req.support_index, req.k)?;
    let n = set.n;
    let m = ((req.beta * n as f64).round() as usize).clamp(1, n);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| knn[a].total_cmp(&knn[b]));
    let mut high = vec![false; n];
    for &i in &order[..m] {
        high[i] = true;
    }
    let var = total_variance(&set.z, set.dz);
    let scale_free: Vec<f64> = norm2.iter().map(|x| x / var).collect();
    let pick = |v: &[f64]| -> Vec<f64> { (0..n).filter(|&i| high[i]).map(|i| v[i]).collect() };
    let high_norm = pick(&norm2);
    let l_reg = high_norm.iter().map(|x| (req.g - x).max(0.0)).sum::<f64>() / m as f64;
    let below = high_norm.iter().filter(|&&x| x < req.g).count() as f64 / m as f64;
    let groups = group.map(|g| {
        let mut values: Vec<i64> = g.to_vec();
        values.sort_unstable();
        values.dedup();
        values
            .into_iter()
            .map(|value| GroupShare {
                value,
                share_high_support: (0..n).filter(|&i| high[i] && g[i] == value).count() as f64
                    / m as f64,
                share_all: g.iter().filter(|&&x| x == value).count() as f64 / n as f64,
            })
            .collect()
    });
    let out = SensitivityReport {
        n,
        method: if exact {
            Method::Exact
        } else {
            Method::Hutchinson
        },
        probes: if exact { set.du } else { req.probes },
        derivative: if use_jvp {
            "jvp graph".into()
        } else {
            "finite differences".into()
        },
        support_space: req.support_space,
        support_check,
        k: req.k,
        beta: req.beta,
        g: req.g,
        high_support_n: m,
        norm_all: Quantiles::of(&norm2),
        norm_high_support: Quantiles::of(&high_norm),
        latent_total_variance: var,
        scale_free_all: Quantiles::of(&scale_free),
        scale_free_high_support: Quantiles::of(&pick(&scale_free)),
        fraction_high_support_below_g: below,
        l_reg,
        groups,
        jvp_check,
    };
    Ok((
        out,
        Samples {
            norm2,
            scale_free,
            knn_score: knn,
            high_support: high,
            fd_norm2,
            deviation: None,
        },
    ))
}
