//! The report's text: `report.md` (the summary table first, then a section
//! per model with its figures) and `report.json` with the same numbers for
//! scripts.

use std::fmt::Write;

use super::heatmap::Grid;
use super::levers::LeverRow;
use super::plot::ColorScale;
use super::response::{Group, NearFar, Stats};
use super::runs::Support;
use super::summary::Summary;
use super::table::{short, sig, Table};
use super::{Config, ModelReport};

/// What the document says about the run as a whole.
pub struct Context<'a> {
    pub config: &'a Config,
    pub grid: Grid,
    pub near_radius: f64,
    /// The unsafe disk's radius, m (the data set's `meta.json`).
    pub unsafe_radius: f64,
    pub train_pairs: usize,
    pub test_rows: usize,
    pub scales: &'a [ColorScale],
}

fn stat(s: Option<Stats>, f: impl Fn(&Stats) -> f64) -> String {
    s.map_or_else(|| "–".into(), |s| sig(f(&s)))
}

fn count(s: Option<Stats>) -> String {
    s.map_or_else(|| "0".into(), |s| s.n.to_string())
}

fn ratio(j: &NearFar<Stats>) -> String {
    match (j.near, j.far) {
        (Some(n), Some(f)) => sig(n.mean / f.mean),
        _ => "–".into(),
    }
}

fn share(s: &Support) -> String {
    let lift = |in_set: f64, base: f64| {
        if base > 0.0 {
            format!(", lift {}", sig(in_set / base))
        } else {
            String::new()
        }
    };
    format!(
        "`near` {} in the set vs {} base{}; `expert` {} vs {} base{}",
        sig(s.near.in_set),
        sig(s.near.base),
        lift(s.near.in_set, s.near.base),
        sig(s.expert.in_set),
        sig(s.expert.base),
        lift(s.expert.in_set, s.expert.base)
    )
}

fn seed_text(m: &ModelReport) -> String {
    m.seed
        .map_or_else(|| "seed ?".into(), |s| format!("seed {s}"))
}

pub fn document(
    ctx: &Context<'_>,
    models: &[ModelReport],
    summary: &Summary,
    levers: &[LeverRow],
) -> String {
    let mut out = String::new();
    let c = ctx.config;
    let _ = writeln!(out, "# Dubins world models: control sensitivity\n");
    let _ = writeln!(
        out,
        "Made by `dubins report` from the data set `{}` ({} training pairs, {} test steps){}. \
         The paper's section 3: the squared control-Jacobian norm ‖J_u F‖² over position \
         space (Figures 3a/b) and the model's response E^F = ‖F(z, u') − F(z, u)‖² against \
         the true response E^O = ‖enc(o'_{{t+1}}) − enc(o_{{t+1}})‖² embedded by the same \
         encoder (Figures 3c/d). Near obstacle means within {} m of the origin (the data's \
         `near` flag); the unsafe disk has radius {} m.\n",
        c.data.display(),
        ctx.train_pairs,
        ctx.test_rows,
        c.runs
            .as_ref()
            .map(|r| format!(" and the run JSON in `{}`", r.display()))
            .unwrap_or_default(),
        short(ctx.near_radius),
        short(ctx.unsafe_radius),
    );
    let _ = writeln!(out, "## Summary over seeds\n");
    let _ = writeln!(
        out,
        "Each cell is the mean over seeds with [min–max] when there is more than one. \
         The last columns compare each variant with the {} model of the same seed: a ratio \
         (×) or a change in percent. E^F/E^O is the ratio of the mean responses over the \
         test rows (1 is a model that responds as much as the true system, in the encoder's \
         own units); E_z is the mean ‖F(enc(o_t), u_t) − enc(o_{{t+1}})‖² over the test \
         transitions.\n",
        summary.baseline
    );
    out.push_str(&summary.table().render());
    out.push('\n');
    if !summary.one_seed.is_empty() {
        let names: Vec<String> = summary.one_seed.iter().map(|v| format!("`{v}`")).collect();
        let _ = writeln!(
            out,
            "Run with one seed, and so only in the next table: {}.\n",
            names.join(", ")
        );
    }
    if let Some(l) = models.first().and_then(|m| m.measures.levels.first()) {
        if let (Some(n), Some(f)) = (l.near, l.far) {
            let _ = writeln!(
                out,
                "A control change of {} rad/s turns the heading by only {} rad in one step: the \
                 next image changes in {:.0}% of the near-obstacle rows and {:.0}% of the far-field \
                 rows, and in the others the true response is exactly zero. Read the smallest \
                 levels with that in mind.\n",
                short(l.du),
                short(l.du * crate::sim::DT),
                100.0 * n.changed,
                100.0 * f.changed
            );
        }
    }
    if summary.flags.is_empty() {
        if summary.variants.len() > 1 && summary.variants.contains(&summary.baseline) {
            let _ = writeln!(
                out,
                "No model's E_z is more than {:.0}% worse than its seed's {} model.\n",
                100.0 * super::summary::EZ_TOLERANCE,
                summary.baseline
            );
        }
    } else {
        for f in &summary.flags {
            let _ = writeln!(out, "- **Flag:** {f}");
        }
        out.push('\n');
    }
    let _ = writeln!(
        out,
        "## Each model against its vanilla twin\n\n\
         One row per model: the lever study. A model's vanilla twin is the λ = 0 run of the \
         same seed with the same model settings, so that a lever that changes the model \
         itself is compared with a vanilla model that has the same change; the settings list \
         the regularizer's and each model setting that differs from the {} run of the seed. \
         ‖J_u F‖² is the mean over the training pairs; E^F/E^O is over the near-obstacle test \
         rows; the shares are of the high-support set ranked with the final model \
         (base rates as above).\n",
        summary.baseline
    );
    out.push_str(&super::levers::table(levers).render());
    out.push('\n');
    if !summary.extra_runs.is_empty() {
        let _ = writeln!(
            out,
            "### Runs without a bundle here\n\nRun JSON in the runs folder that none of the \
             reported bundles belongs to (lever runs that were not exported), with the figures \
             the run JSON has; E_z against the {} run of the same seed.\n",
            summary.baseline
        );
        out.push_str(&super::summary::extra_runs_table(summary, models).render());
        out.push('\n');
    }
    for n in &summary.notes {
        let _ = writeln!(out, "- Note: {n}");
    }
    if !summary.notes.is_empty() {
        out.push('\n');
    }
    for (m, scale) in models.iter().zip(ctx.scales) {
        model_section(&mut out, ctx, m, scale);
    }
    out
}

fn model_section(out: &mut String, ctx: &Context<'_>, m: &ModelReport, scale: &ColorScale) {
    let _ = writeln!(out, "## `{}`: {}, {}\n", m.label, m.variant, seed_text(m));
    let _ = writeln!(
        out,
        "- bundle `{}` (`{}`, sha256 `{}…`), Dz = {}; ‖J_u F‖² from {}",
        m.dir.display(),
        m.manifest_name,
        &m.sha256[..m.sha256.len().min(12)],
        m.measures.dz,
        m.derivative
    );
    if let Some(r) = &m.run {
        let mut bits = Vec::new();
        if let Some(l) = r.lam {
            bits.push(format!("λ = {}", sig(l)));
        }
        if let Some(b) = r.beta {
            bits.push(format!("β = {}", sig(b)));
        }
        if let Some(s) = r.steps {
            bits.push(format!("{s} steps"));
        }
        if let Some(t) = r.train_seconds {
            bits.push(format!("{} s of training", sig(t)));
        }
        let _ = writeln!(out, "- run `{}`: {}", r.path.display(), bits.join(", "));
    }
    out.push('\n');

    let j = &m.measures;
    let mut t = Table::new(["‖J_u F‖²", "near obstacle", "far field", "near / far"]);
    t.row([
        "pairs, train (heat map)".to_owned(),
        count(j.jac_train.near),
        count(j.jac_train.far),
        String::new(),
    ]);
    t.row([
        "mean, train".to_owned(),
        stat(j.jac_train.near, |s| s.mean),
        stat(j.jac_train.far, |s| s.mean),
        ratio(&j.jac_train),
    ]);
    t.row([
        "median, train".to_owned(),
        stat(j.jac_train.near, |s| s.median),
        stat(j.jac_train.far, |s| s.median),
        String::new(),
    ]);
    t.row([
        "mean, test".to_owned(),
        stat(j.jac_test.near, |s| s.mean),
        stat(j.jac_test.far, |s| s.mean),
        ratio(&j.jac_test),
    ]);
    if let Some(r) = &m.run {
        t.row([
            "mean, test (run JSON)".to_owned(),
            r.jac_test_near.map_or("–".into(), sig),
            r.jac_test_far.map_or("–".into(), sig),
            String::new(),
        ]);
    }
    out.push_str(&t.render());
    let _ = writeln!(
        out,
        "\n![‖J_u F‖² over position space, {}]({})\n",
        m.label,
        m.heatmap_file()
    );
    let _ = writeln!(
        out,
        "Mean over the training pairs in each {} m bin ({} bins a side; {} blank); colour \
         scale {} from {} to {}{}. The solid circle is the unsafe disk, the dashed one the \
         near-obstacle radius.\n",
        short(ctx.grid.bin_width()),
        ctx.grid.bins,
        match ctx.config.min_count {
            1 => "empty bins".to_owned(),
            n => format!("bins with fewer than {n} pairs"),
        },
        if scale.log { "logarithmic" } else { "linear" },
        sig(scale.lo),
        sig(scale.hi),
        if ctx.config.shared_scale {
            ", shared by all models"
        } else {
            ""
        }
    );

    let mut t = Table::new([
        "|du| rad/s",
        "near: rows",
        "image changed",
        "E^F",
        "E^O",
        "E^F/E^O",
        "far: rows",
        "image changed",
        "E^F",
        "E^O",
        "E^F/E^O",
    ]);
    for l in &j.levels {
        let mut cells = vec![short(l.du)];
        for g in [l.near, l.far] {
            cells.extend(group_cells(g));
        }
        t.row(cells);
    }
    out.push_str(&t.render());
    let _ = writeln!(
        out,
        "\nMeans over the test rows (± one standard deviation in report.json, quartiles in \
         the plot's band).\n\n![E^F and E^O against |du|, {}]({})\n",
        m.label,
        m.response_file()
    );

    let mut facts = Vec::new();
    if let Some(ez) = j.ez {
        facts.push(format!(
            "E_z recomputed from the bundle on the test split: {} over {} transitions",
            sig(ez.mean),
            ez.n
        ));
    }
    if let Some(r) = &m.run {
        facts.push(format!(
            "E_z in the run JSON: {} (Σ over dims; {} per dim)",
            sig(r.ez_sqnorm),
            sig(r.ez)
        ));
        facts.push(format!(
            "reconstruction error (run JSON; the bundle has no decoder): MSE {} per pixel{}",
            sig(r.recon_mse),
            r.recon_sse
                .map(|s| format!(", {} per image", sig(s)))
                .unwrap_or_default()
        ));
        let trained = r.lam.is_none_or(|l| l > 0.0);
        match (r.g, r.g_reference) {
            (Some(g), _) if trained => {
                facts.push(format!("g = {} (the margin it trained with)", sig(g)))
            }
            (Some(g), _) => facts.push(format!(
                "g = {} (the margin a regularized run sets; λ = 0, so this run did not train with it)",
                sig(g)
            )),
            (None, Some(g)) => facts.push(format!(
                "g = {} (the margin a regularized run sets at the same warm-up step; this run has none)",
                sig(g)
            )),
            (None, None) => {}
        }
        facts.push(format!(
            "latent scale: mean per-dimension variance of μ over the training images {}{}",
            sig(r.latent_mean_var),
            r.active_dims
                .map(|a| format!(", {a} dims with variance above 0.1"))
                .unwrap_or_default()
        ));
        if let Some(s) = &r.support_final {
            facts.push(format!(
                "high-support set ranked with the final model: {}",
                share(s)
            ));
        }
        if let Some(s) = &r.support_last_refresh {
            facts.push(format!(
                "high-support set the regularizer last trained on{}: {}",
                s.step.map(|t| format!(" (step {t})")).unwrap_or_default(),
                share(s)
            ));
        }
    }
    for f in facts {
        let _ = writeln!(out, "- {f}");
    }
    out.push('\n');
}

fn group_cells(g: Option<Group>) -> Vec<String> {
    match g {
        Some(g) => vec![
            g.model.n.to_string(),
            format!("{:.0}%", 100.0 * g.changed),
            sig(g.model.mean),
            sig(g.truth.mean),
            sig(g.ratio()),
        ],
        None => vec!["0".into(), "–".into(), "–".into(), "–".into(), "–".into()],
    }
}

/// The same numbers as JSON (non-finite values as null).
pub fn json(
    ctx: &Context<'_>,
    models: &[ModelReport],
    summary: &Summary,
    levers: &[LeverRow],
) -> String {
    let c = ctx.config;
    let value = serde_json::json!({
        "data": c.data,
        "runs": c.runs,
        "bin_m": ctx.grid.bin_width(),
        "bins": ctx.grid.bins,
        "min_count": c.min_count,
        "near_radius": ctx.near_radius,
        "train_pairs": ctx.train_pairs,
        "test_rows": ctx.test_rows,
        "models": models.iter().zip(ctx.scales).map(|(m, s)| serde_json::json!({
            "label": m.label,
            "bundle": m.dir,
            "name": m.manifest_name,
            "sha256": m.sha256,
            "variant": m.variant,
            "seed": m.seed,
            "derivative": m.derivative,
            "measures": m.measures,
            "run": m.run,
            "heatmap": m.heatmap_file(),
            "response": m.response_file(),
            "heatmap_bin_counts": m.binned.count,
            "color_scale": {"log": s.log, "lo": s.lo, "hi": s.hi},
        })).collect::<Vec<_>>(),
        "summary": summary,
        "levers": levers,
    });
    let mut text = serde_json::to_string_pretty(&value).expect("JSON values always serialize");
    text.push('\n');
    text
}
