//! The lever table: one row per model, set against its vanilla twin, the
//! λ = 0 run of the same seed whose settings differ only in the
//! regularizer's. A lever that changes the model itself (the latent's
//! normalisation, say) is then compared with a vanilla model that has the
//! same change, not with the plain one.

use serde::Serialize;
use serde_json::Value;

use super::response::{nearest_level, REFERENCE_DU};
use super::runs::Run;
use super::summary::baseline_model;
use super::table::{percent, short, sig, Table};
use super::ModelReport;

/// Settings only the regularizer reads: a vanilla run ignores them.
const REGULARIZER_KEYS: &[&str] = &[
    "lam",
    "beta",
    "k",
    "support",
    "u_scale",
    "g",
    "g_rule",
    "g_mult",
    "g_du",
    "warmup_frac",
    "refresh_frac",
];
/// Settings that name files or the run, not the model.
const BOOKKEEPING_KEYS: &[&str] = &[
    "variant",
    "seed",
    "data",
    "probe",
    "json",
    "export",
    "ckpt_dir",
    "log_every",
];

fn model_settings(run: &Run) -> impl Iterator<Item = (&String, &Value)> {
    run.config.iter().filter(|(k, _)| {
        !REGULARIZER_KEYS.contains(&k.as_str()) && !BOOKKEEPING_KEYS.contains(&k.as_str())
    })
}

fn is_vanilla(run: &Run) -> bool {
    run.lam.unwrap_or(0.0) == 0.0
}

/// Whether `vanilla` is the vanilla twin of `run`: λ = 0 against λ > 0,
/// the same seed, and the same model settings.
pub fn is_twin(vanilla: &Run, run: &Run) -> bool {
    is_vanilla(vanilla)
        && !is_vanilla(run)
        && vanilla.seed == run.seed
        && model_settings(vanilla).eq(model_settings(run))
}

/// The vanilla twin of `m` among `models`, if it has one.
pub fn twin<'a>(m: &ModelReport, models: &'a [ModelReport]) -> Option<&'a ModelReport> {
    let run = m.run.as_ref()?;
    models
        .iter()
        .find(|t| t.run.as_ref().is_some_and(|v| is_twin(v, run)))
}

fn value_text(v: &Value) -> String {
    match v {
        Value::Number(n) => n.as_f64().map_or_else(|| n.to_string(), short),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// What the run set: λ and, for a regularized run, the regularizer's
/// settings; then each model setting that differs from `reference`'s.
pub fn settings(run: &Run, reference: Option<&Run>) -> String {
    let c = |k: &str| run.config.get(k).map_or_else(|| "?".into(), value_text);
    let mut parts = vec![format!("λ {}", c("lam"))];
    if !is_vanilla(run) {
        parts.push(format!("β {}", c("beta")));
        parts.push(if c("support") == "zu" {
            format!("support (z, {}·u)", c("u_scale"))
        } else {
            format!("support {}", c("support"))
        });
        let g = run.g.map_or_else(|| "?".into(), sig);
        parts.push(match run.config.get("g").filter(|v| !v.is_null()) {
            Some(_) => format!("g {g}"),
            None => format!("g {g} = {}× {}", c("g_mult"), c("g_rule")),
        });
    }
    if let Some(r) = reference.filter(|r| r.path != run.path) {
        for (k, v) in model_settings(run) {
            if r.config.get(k) != Some(v) {
                parts.push(format!("{k} {}", value_text(v)));
            }
        }
    }
    parts.join(", ")
}

#[derive(Debug, Clone, Serialize)]
pub struct LeverRow {
    pub label: String,
    pub settings: String,
    pub twin: Option<String>,
    /// Mean ||J_u F||^2 over the training pairs.
    pub jac_near: Option<f64>,
    pub jac_far: Option<f64>,
    /// E^F/E^O over the near-obstacle test rows at `response_du`.
    pub response_du: Option<f64>,
    pub response_near: Option<f64>,
    /// E_z, summed over the latent dimensions.
    pub ez: Option<f64>,
    pub near_share: Option<f64>,
    pub expert_share: Option<f64>,
    /// The same figures of the twin, when there is one.
    pub twin_jac_near: Option<f64>,
    pub twin_jac_far: Option<f64>,
    pub twin_response_near: Option<f64>,
    pub twin_ez: Option<f64>,
}

fn response_near(m: &ModelReport, level: Option<usize>) -> Option<f64> {
    m.measures.levels.get(level?)?.near.map(|g| g.ratio())
}

/// A row per model, in `models`' order; `baseline` is the variant whose
/// run of the same seed the settings are listed against.
pub fn rows(models: &[ModelReport], baseline: &str) -> Vec<LeverRow> {
    models
        .iter()
        .map(|m| {
            let t = twin(m, models);
            let level = nearest_level(&m.measures.levels, REFERENCE_DU);
            let reference = baseline_model(models, baseline, m).and_then(|b| b.run.as_ref());
            let support = m.run.as_ref().and_then(|r| r.support_final.as_ref());
            LeverRow {
                label: m.label.clone(),
                settings: m
                    .run
                    .as_ref()
                    .map_or_else(|| "no run JSON".into(), |r| settings(r, reference)),
                twin: t.map(|t| t.label.clone()),
                jac_near: m.measures.jac_train.near.map(|s| s.mean),
                jac_far: m.measures.jac_train.far.map(|s| s.mean),
                response_du: level.map(|k| m.measures.levels[k].du),
                response_near: response_near(m, level),
                ez: m.ez(),
                near_share: support.map(|s| s.near.in_set),
                expert_share: support.map(|s| s.expert.in_set),
                twin_jac_near: t.and_then(|t| t.measures.jac_train.near.map(|s| s.mean)),
                twin_jac_far: t.and_then(|t| t.measures.jac_train.far.map(|s| s.mean)),
                twin_response_near: t.and_then(|t| response_near(t, level)),
                twin_ez: t.and_then(ModelReport::ez),
            }
        })
        .collect()
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "–".into(), sig)
}

fn times(x: Option<f64>, of: Option<f64>) -> String {
    match (x, of) {
        (Some(x), Some(b)) => format!("{}×", sig(x / b)),
        _ => "–".into(),
    }
}

pub fn table(rows: &[LeverRow]) -> Table {
    let du = rows
        .iter()
        .find_map(|r| r.response_du)
        .map_or_else(String::new, |d| format!(", |du| = {}", short(d)));
    let mut t = Table::new([
        "model".to_owned(),
        "settings".into(),
        "vanilla twin".into(),
        "‖J_u F‖² near".into(),
        "× twin".into(),
        "‖J_u F‖² far".into(),
        "× twin".into(),
        "near / far".into(),
        format!("E^F/E^O near{du}"),
        "× twin".into(),
        "E_z".into(),
        "vs twin".into(),
        "`near` share".into(),
        "`expert` share".into(),
    ]);
    for r in rows {
        let near_far = match (r.jac_near, r.jac_far) {
            (Some(n), Some(f)) => sig(n / f),
            _ => "–".into(),
        };
        let ez_change = match (r.ez, r.twin_ez) {
            (Some(x), Some(b)) => percent((x - b) / b),
            _ => "–".into(),
        };
        t.row([
            format!("`{}`", r.label),
            r.settings.clone(),
            r.twin
                .as_ref()
                .map_or_else(|| "–".into(), |l| format!("`{l}`")),
            opt(r.jac_near),
            times(r.jac_near, r.twin_jac_near),
            opt(r.jac_far),
            times(r.jac_far, r.twin_jac_far),
            near_far,
            opt(r.response_near),
            times(r.response_near, r.twin_response_near),
            opt(r.ez),
            ez_change,
            opt(r.near_share),
            opt(r.expert_share),
        ]);
    }
    t
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::report::runs::parse_run;

    fn run(name: &str, seed: i64, config: Value) -> Run {
        let text = serde_json::json!({
            "variant": name, "seed": seed, "g": 0.0101, "config": config,
            "latent_scale": {"mean_var": 1.0}, "ez": 0.001, "ez_sqnorm": 0.016, "recon_mse": 5e-5,
        });
        parse_run(
            Path::new(&format!("{name}_seed{seed}.json")),
            &text.to_string(),
        )
        .unwrap()
    }

    fn config(extra: Value) -> Value {
        let mut c = serde_json::json!({
            "lam": 0.0, "beta": 0.3, "support": "z", "u_scale": 1.0, "g": null, "g_rule": "true",
            "g_mult": 1.0, "kl": 0.1, "latent_norm": "none", "steps": 12000, "variant": "x",
            "export": "somewhere",
        });
        for (k, v) in extra.as_object().unwrap() {
            c[k] = v.clone();
        }
        c
    }

    #[test]
    fn a_twin_differs_only_in_the_regularizer() {
        let vanilla = run("vanilla", 0, config(serde_json::json!({"export": "a"})));
        let lever = run(
            "zu",
            0,
            config(serde_json::json!({"lam": 100.0, "support": "zu", "beta": 0.1, "export": "b"})),
        );
        assert!(is_twin(&vanilla, &lever));
        assert!(!is_twin(&lever, &vanilla));
        assert!(!is_twin(&vanilla, &vanilla));
        let other_seed = run("vanilla", 1, config(serde_json::json!({})));
        assert!(!is_twin(&other_seed, &lever));
        // A model setting (the latent's normalisation) makes another model.
        let ln = config(serde_json::json!({"latent_norm": "layernorm"}));
        let ln_vanilla = run("ln", 0, ln.clone());
        let mut ln_reg = ln;
        ln_reg["lam"] = 100.0.into();
        let ln_reg = run("ln_lam100", 0, ln_reg);
        assert!(!is_twin(&vanilla, &ln_reg));
        assert!(is_twin(&ln_vanilla, &ln_reg));
    }

    #[test]
    fn settings_name_the_regularizer_and_what_differs_from_the_reference() {
        let vanilla = run("vanilla", 0, config(serde_json::json!({})));
        assert_eq!(settings(&vanilla, Some(&vanilla)), "λ 0");
        let zu = run(
            "zu",
            0,
            config(
                serde_json::json!({"lam": 100.0, "support": "zu", "u_scale": 3.0, "g_mult": 2.0}),
            ),
        );
        assert_eq!(
            settings(&zu, Some(&vanilla)),
            "λ 100, β 0.3, support (z, 3·u), g 0.0101 = 2× true"
        );
        let fixed = run(
            "ln",
            0,
            config(serde_json::json!({"lam": 1.0, "g": 0.05, "latent_norm": "layernorm"})),
        );
        assert_eq!(
            settings(&fixed, Some(&vanilla)),
            "λ 1, β 0.3, support z, g 0.0101, latent_norm layernorm"
        );
    }
}
