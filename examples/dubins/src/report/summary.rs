//! The summary over seeds: each figure's mean and range per variant, and
//! each variant against the baseline seed by seed (a ratio, or a change in
//! percent), with the flags the report raises.

use serde::Serialize;

use super::response::{nearest_level, REFERENCE_DU};
use super::runs::Run;
use super::table::{percent, short, sig, spread_cell, Table};
use super::ModelReport;

/// How a variant's figure is set against the baseline's of the same seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Compare {
    /// variant / baseline.
    Ratio,
    /// (variant - baseline) / baseline.
    Change,
    None,
}

#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub figure: String,
    pub compare: Compare,
    /// Per variant (in [`Summary::variants`] order), the value of each seed.
    pub values: Vec<Vec<f64>>,
    /// Per non-baseline variant, the comparison of each seed with a
    /// baseline of the same seed.
    pub against_baseline: Vec<Vec<f64>>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub baseline: String,
    /// The baseline first (when present), then the others.
    pub variants: Vec<String>,
    pub seeds: Vec<usize>,
    pub rows: Vec<Row>,
    /// Findings the reader must not miss (E_z more than 10% worse).
    pub flags: Vec<String>,
    /// Smaller remarks (a model without a baseline of its seed, a bundle
    /// whose E_z disagrees with its run JSON).
    pub notes: Vec<String>,
    /// Run JSON in the runs folder that no reported bundle belongs to
    /// (lever runs that were not exported), by variant and seed.
    pub extra_runs: Vec<Run>,
    /// Variants left out of the table because they have one seed where
    /// others have several.
    pub one_seed: Vec<String>,
}

/// How much worse than the baseline's E_z a variant's may be before it is
/// flagged.
pub const EZ_TOLERANCE: f64 = 0.10;

fn variant_rank(variant: &str, baseline: &str) -> (u8, String) {
    let rank = if variant == baseline {
        0
    } else if variant == "regularized" {
        1
    } else {
        2
    };
    (rank, variant.to_owned())
}

/// Baseline first, then `regularized`, then the rest by name; seeds in
/// order within each.
pub fn order(models: &mut [ModelReport], baseline: &str) {
    models.sort_by_key(|m| {
        (
            variant_rank(&m.variant, baseline),
            m.seed.is_none(),
            m.seed,
            m.label.clone(),
        )
    });
}

type Getter = Box<dyn Fn(&ModelReport) -> Option<f64>>;

fn figures(models: &[ModelReport]) -> Vec<(String, Compare, Getter)> {
    let mut f: Vec<(String, Compare, Getter)> = vec![
        (
            "mean ‖J_u F‖², near obstacle (train pairs)".into(),
            Compare::Ratio,
            Box::new(|m| m.measures.jac_train.near.map(|s| s.mean)),
        ),
        (
            "mean ‖J_u F‖², far field (train pairs)".into(),
            Compare::Ratio,
            Box::new(|m| m.measures.jac_train.far.map(|s| s.mean)),
        ),
        (
            "near / far mean ‖J_u F‖²".into(),
            Compare::Ratio,
            Box::new(|m| {
                let j = &m.measures.jac_train;
                Some(j.near?.mean / j.far?.mean)
            }),
        ),
    ];
    // The levels are the data's, the same for every model; how many rows a
    // level changes the image in is a property of the data too.
    let levels = models
        .first()
        .map(|m| m.measures.levels.clone())
        .unwrap_or_default();
    for (k, l) in levels.iter().enumerate() {
        let changed = l
            .near
            .map(|g| format!(", image changed in {:.0}% of rows", 100.0 * g.changed))
            .unwrap_or_default();
        f.push((
            format!(
                "E^F/E^O near obstacle, |du| = {} rad/s{changed}",
                short(l.du)
            ),
            Compare::Ratio,
            Box::new(move |m| m.measures.levels.get(k)?.near.map(|g| g.ratio())),
        ));
    }
    // The far field at the level nearest the one g is measured at.
    if let Some(k) = nearest_level(&levels, REFERENCE_DU) {
        let l = &levels[k];
        f.push((
            format!("E^F/E^O far field, |du| = {} rad/s", short(l.du)),
            Compare::Ratio,
            Box::new(move |m| m.measures.levels.get(k)?.far.map(|g| g.ratio())),
        ));
    }
    f.extend::<[(String, Compare, Getter); 8]>([
        (
            "E_z, run JSON (test, Σ over dims)".into(),
            Compare::Change,
            Box::new(|m| m.run.as_ref().map(|r| r.ez_sqnorm)),
        ),
        (
            "E_z, recomputed from the bundle (test)".into(),
            Compare::Change,
            Box::new(|m| m.measures.ez.map(|s| s.mean)),
        ),
        (
            "reconstruction MSE per pixel, run JSON".into(),
            Compare::Change,
            Box::new(|m| m.run.as_ref().map(|r| r.recon_mse)),
        ),
        (
            "g, the margin on ‖J_u F‖² (run JSON)".into(),
            Compare::None,
            Box::new(|m| m.run.as_ref().and_then(|r| r.g.or(r.g_reference))),
        ),
        (
            "latent scale: mean per-dim var of μ".into(),
            Compare::Ratio,
            Box::new(|m| m.run.as_ref().map(|r| r.latent_mean_var)),
        ),
        (
            support_name(models, "near", |s| s.near.base),
            Compare::None,
            Box::new(|m| support(m).map(|s| s.near.in_set)),
        ),
        (
            support_name(models, "expert", |s| s.expert.base),
            Compare::None,
            Box::new(|m| support(m).map(|s| s.expert.in_set)),
        ),
        (
            "training time of the steps the run ran, s".into(),
            Compare::None,
            Box::new(|m| m.run.as_ref().and_then(|r| r.train_seconds)),
        ),
    ]);
    f
}

fn support(m: &ModelReport) -> Option<&super::runs::Support> {
    m.run.as_ref()?.support_final.as_ref()
}

/// The base rate is the training data's, the same for every model.
fn support_name(
    models: &[ModelReport],
    label: &str,
    base: impl Fn(&super::runs::Support) -> f64,
) -> String {
    let b = models
        .iter()
        .find_map(support)
        .map(|s| format!(" (base rate {})", sig(base(s))))
        .unwrap_or_default();
    format!("`{label}` share of the high-support set{b}")
}

pub fn summarize(models: &[ModelReport], baseline: &str, mut extra_runs: Vec<Run>) -> Summary {
    let mut variants: Vec<String> = Vec::new();
    for m in models {
        if !variants.contains(&m.variant) {
            variants.push(m.variant.clone());
        }
    }
    variants.sort_by_key(|v| variant_rank(v, baseline));
    // Variants run with one seed (the levers) would widen the table past
    // reading when others have several; the lever table has them.
    let seeds_of = |v: &String| models.iter().filter(|m| &m.variant == v).count();
    let most = variants.iter().map(seeds_of).max().unwrap_or(0);
    let (variants, one_seed): (Vec<String>, Vec<String>) = variants
        .iter()
        .cloned()
        .partition(|v| most < 2 || seeds_of(v) > 1 || v == baseline);
    let others: Vec<&String> = variants.iter().filter(|v| *v != baseline).collect();
    let partner = |m: &ModelReport| baseline_model(models, baseline, m);

    let rows = figures(models)
        .into_iter()
        .map(|(figure, compare, get)| {
            let values = variants
                .iter()
                .map(|v| {
                    models
                        .iter()
                        .filter(|m| &m.variant == v)
                        .filter_map(&get)
                        .collect()
                })
                .collect();
            let against_baseline = others
                .iter()
                .map(|v| {
                    models
                        .iter()
                        .filter(|m| &&m.variant == v)
                        .filter_map(|m| {
                            let (x, b) = (get(m)?, get(partner(m)?)?);
                            match compare {
                                Compare::Ratio => Some(x / b),
                                Compare::Change => Some((x - b) / b),
                                Compare::None => None,
                            }
                        })
                        .collect()
                })
                .collect();
            Row {
                figure,
                compare,
                values,
                against_baseline,
            }
        })
        .collect();

    let mut flags = Vec::new();
    let mut notes = Vec::new();
    for m in models.iter().filter(|m| m.variant != baseline) {
        let Some(b) = partner(m) else {
            // Without the baseline's bundle, its run JSON still gives E_z.
            let run = m
                .seed
                .and_then(|s| baseline_run(models, &extra_runs, baseline, s));
            let seed = m.seed.map_or("?".into(), |s| s.to_string());
            notes.push(format!(
                "`{}` ({} seed {seed}) has no {baseline} bundle of its seed to compare with{}.",
                m.label,
                m.variant,
                if run.is_some() {
                    "; its E_z is checked against that run's JSON"
                } else {
                    ""
                }
            ));
            if let (Some(x), Some(r)) = (m.ez(), run) {
                let change = (x - r.ez_sqnorm) / r.ez_sqnorm;
                if change > EZ_TOLERANCE {
                    flags.push(format!(
                        "`{}`: E_z {} is {} against {baseline} seed {seed}'s {} in `{}` (more than {:.0}% worse).",
                        m.label,
                        sig(x),
                        percent(change),
                        sig(r.ez_sqnorm),
                        r.path.display(),
                        100.0 * EZ_TOLERANCE
                    ));
                }
            }
            continue;
        };
        if let (Some(x), Some(y)) = (m.ez(), b.ez()) {
            let change = (x - y) / y;
            if change > EZ_TOLERANCE {
                flags.push(format!(
                    "`{}`: E_z {} is {} against `{}`'s {} (more than {:.0}% worse).",
                    m.label,
                    sig(x),
                    percent(change),
                    b.label,
                    sig(y),
                    100.0 * EZ_TOLERANCE
                ));
            }
        }
    }
    for m in models {
        if let (Some(run), Some(ez)) = (&m.run, m.measures.ez) {
            let gap = (ez.mean - run.ez_sqnorm) / run.ez_sqnorm;
            if gap.abs() > 0.05 {
                notes.push(format!(
                    "`{}`: E_z recomputed from the bundle ({}) differs from the run JSON's ({}) by {}: \
                     the bundle, the run JSON or the data set may be from different runs.",
                    m.label,
                    sig(ez.mean),
                    sig(run.ez_sqnorm),
                    percent(gap)
                ));
            }
        }
    }
    extra_runs.sort_by_key(|r| (variant_rank(&r.variant, baseline), r.seed));
    for r in extra_runs.iter().filter(|r| r.variant != baseline) {
        if let Some(b) = baseline_run(models, &extra_runs, baseline, r.seed) {
            let change = (r.ez_sqnorm - b.ez_sqnorm) / b.ez_sqnorm;
            if change > EZ_TOLERANCE {
                flags.push(format!(
                    "run `{}` (no bundle here): E_z {} is {} against {} seed {}'s {} (more than {:.0}% worse).",
                    r.path.display(),
                    sig(r.ez_sqnorm),
                    percent(change),
                    baseline,
                    r.seed,
                    sig(b.ez_sqnorm),
                    100.0 * EZ_TOLERANCE
                ));
            }
        }
    }
    let seeds = variants
        .iter()
        .map(|v| models.iter().filter(|m| &m.variant == v).count())
        .collect();
    Summary {
        baseline: baseline.to_owned(),
        variants,
        seeds,
        rows,
        flags,
        notes,
        extra_runs,
        one_seed,
    }
}

/// The model of the baseline variant with `m`'s seed (`m` itself when it is
/// one).
pub fn baseline_model<'a>(
    models: &'a [ModelReport],
    baseline: &str,
    m: &ModelReport,
) -> Option<&'a ModelReport> {
    let seed = m.seed?;
    models
        .iter()
        .find(|b| b.variant == baseline && b.seed == Some(seed))
}

/// The baseline's run of `seed`: a reported model's, else one of the
/// extra runs.
fn baseline_run<'a>(
    models: &'a [ModelReport],
    extra: &'a [Run],
    baseline: &str,
    seed: i64,
) -> Option<&'a Run> {
    models
        .iter()
        .filter_map(|m| m.run.as_ref())
        .chain(extra)
        .find(|r| r.variant == baseline && r.seed == seed)
}

/// The run JSON of the extra runs, one row each, E_z against the baseline
/// run of the same seed.
pub fn extra_runs_table(summary: &Summary, models: &[ModelReport]) -> Table {
    let b = &summary.baseline;
    let mut t = Table::new([
        "run".to_owned(),
        "λ".into(),
        "β".into(),
        "E_z (Σ)".into(),
        format!("E_z vs {b}"),
        "recon MSE".into(),
        "g".into(),
        "latent var".into(),
        "‖J_u F‖² near / far (test)".into(),
        "`near` share of the high-support set".into(),
    ]);
    let opt = |v: Option<f64>| v.map_or_else(|| "–".into(), sig);
    for r in &summary.extra_runs {
        let name = r
            .path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let against = baseline_run(models, &summary.extra_runs, b, r.seed)
            .filter(|base| base.path != r.path)
            .map_or_else(
                || "–".into(),
                |base| percent((r.ez_sqnorm - base.ez_sqnorm) / base.ez_sqnorm),
            );
        t.row([
            format!("`{name}`"),
            opt(r.lam),
            opt(r.beta),
            sig(r.ez_sqnorm),
            against,
            sig(r.recon_mse),
            opt(r.g.or(r.g_reference)),
            sig(r.latent_mean_var),
            format!("{} / {}", opt(r.jac_test_near), opt(r.jac_test_far)),
            r.support_final
                .as_ref()
                .map_or_else(|| "–".into(), |s| sig(s.near.in_set)),
        ]);
    }
    t
}

impl Summary {
    /// The main table: a row per figure, a column per variant (mean [min–max]
    /// over seeds), and one per variant against the baseline.
    pub fn table(&self) -> Table {
        let mut header = vec!["figure".to_owned()];
        for (v, n) in self.variants.iter().zip(&self.seeds) {
            header.push(format!("{v} (seeds: {n})"));
        }
        let others: Vec<&String> = self
            .variants
            .iter()
            .filter(|v| **v != self.baseline)
            .collect();
        let has_baseline = self.variants.contains(&self.baseline);
        if has_baseline {
            for v in &others {
                header.push(format!("{v} / {}", self.baseline));
            }
        }
        let mut t = Table::new(header);
        // A figure no model has (the run JSON's, without them) is left out.
        for r in self
            .rows
            .iter()
            .filter(|r| r.values.iter().any(|v| !v.is_empty()))
        {
            let mut cells = vec![r.figure.clone()];
            cells.extend(r.values.iter().map(|v| spread_cell(v, sig)));
            if has_baseline {
                cells.extend(r.against_baseline.iter().map(|v| match r.compare {
                    Compare::Ratio => spread_cell(v, |x| format!("{}×", sig(x))),
                    Compare::Change => spread_cell(v, percent),
                    Compare::None => String::new(),
                }));
            }
            t.row(cells);
        }
        t
    }
}
