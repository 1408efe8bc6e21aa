//! The run JSON `models/dubins/train.py` writes per variant and seed
//! (`runs/<variant>_seed<S>.json`): what the bundle cannot tell, such as the
//! reconstruction error (the bundle has no decoder), the margin g and the
//! make-up of the high-support set.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde_json::Value;

use super::error::{ReportError, Result};

/// A label's share of the high-support set against its share of all
/// training transitions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Share {
    pub in_set: f64,
    pub base: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Support {
    pub near: Share,
    pub expert: Share,
    /// The training step of the model the set was ranked with.
    pub step: Option<i64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Run {
    pub path: PathBuf,
    pub variant: String,
    pub seed: i64,
    /// The margin of the run (a vanilla run may record the one it would
    /// have used: see `lam`).
    pub g: Option<f64>,
    /// The margin a regularized run would set at the same warm-up step.
    pub g_reference: Option<f64>,
    /// Mean per-dimension variance of the posterior mean over the training
    /// images.
    pub latent_mean_var: f64,
    pub active_dims: Option<i64>,
    /// E_z per latent dimension, and summed over them.
    pub ez: f64,
    pub ez_sqnorm: f64,
    /// Per pixel and channel, images in [0, 1]; and summed per image.
    pub recon_mse: f64,
    pub recon_sse: Option<f64>,
    pub jac_test_near: Option<f64>,
    pub jac_test_far: Option<f64>,
    /// The set ranked with the final model (every variant has it).
    pub support_final: Option<Support>,
    /// The set the regularizer last trained on (regularized runs only).
    pub support_last_refresh: Option<Support>,
    pub lam: Option<f64>,
    pub beta: Option<f64>,
    pub steps: Option<i64>,
    pub train_seconds: Option<f64>,
    /// The training settings (`config`) as written.
    pub config: BTreeMap<String, Value>,
}

/// Python's `json.dump` writes `NaN` and `Infinity` (a lift over a zero
/// base rate is NaN), which JSON does not have: they are read as null.
fn nonfinite_to_null(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut in_string = false;
    let mut escaped = false;
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            in_string = c != '"' || escaped;
            escaped = c == '\\' && !escaped;
        } else if c == '"' {
            in_string = true;
        } else {
            let token = ["-Infinity", "Infinity", "NaN"]
                .into_iter()
                .find(|t| rest.starts_with(t));
            if let Some(t) = token {
                out.push_str("null");
                rest = &rest[t.len()..];
                continue;
            }
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    out
}

struct Doc<'a> {
    path: &'a Path,
    root: Value,
}

impl Doc<'_> {
    fn get(&self, dotted: &str) -> Option<&Value> {
        dotted
            .split('.')
            .try_fold(&self.root, |v, key| v.get(key))
            .filter(|v| !v.is_null())
    }

    fn missing(&self, dotted: &str, what: &str) -> ReportError {
        ReportError::input(
            self.path,
            format!("malformed run JSON: `{dotted}` is missing or not {what}"),
        )
    }

    fn f64(&self, dotted: &str) -> Result<f64> {
        self.opt_f64(dotted)
            .ok_or_else(|| self.missing(dotted, "a number"))
    }

    fn opt_f64(&self, dotted: &str) -> Option<f64> {
        self.get(dotted).and_then(Value::as_f64)
    }

    fn opt_i64(&self, dotted: &str) -> Option<i64> {
        self.get(dotted).and_then(Value::as_i64)
    }

    fn share(&self, dotted: &str) -> Result<Share> {
        Ok(Share {
            in_set: self.f64(&format!("{dotted}.in_set"))?,
            base: self.f64(&format!("{dotted}.base"))?,
        })
    }

    fn support(&self, dotted: &str) -> Result<Option<Support>> {
        if self.get(dotted).is_none() {
            return Ok(None);
        }
        Ok(Some(Support {
            near: self.share(&format!("{dotted}.labels.near"))?,
            expert: self.share(&format!("{dotted}.labels.expert"))?,
            step: self.opt_i64(&format!("{dotted}.step")),
        }))
    }
}

/// Reads and checks one run JSON.
pub fn read_run(path: &Path) -> Result<Run> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        ReportError::input(
            path,
            format!(
                "cannot read the run JSON ({e}); models/dubins/train.py writes it, \
                 or leave the runs out with --no-runs"
            ),
        )
    })?;
    parse_run(path, &text)
}

pub fn parse_run(path: &Path, text: &str) -> Result<Run> {
    let root: Value = serde_json::from_str(&nonfinite_to_null(text))
        .map_err(|e| ReportError::input(path, format!("malformed run JSON: {e}")))?;
    if !root.is_object() {
        return Err(ReportError::input(
            path,
            "malformed run JSON: not an object",
        ));
    }
    let d = Doc { path, root };
    let variant = d
        .get("variant")
        .and_then(Value::as_str)
        .ok_or_else(|| d.missing("variant", "a string"))?
        .to_owned();
    let seed = d
        .opt_i64("seed")
        .ok_or_else(|| d.missing("seed", "an integer"))?;
    Ok(Run {
        path: path.to_owned(),
        variant,
        seed,
        g: d.opt_f64("g"),
        // `g_eval` is what newer runs write; older ones only `g_reference.g`.
        g_reference: d.opt_f64("g_eval").or(d.opt_f64("g_reference.g")),
        latent_mean_var: d.f64("latent_scale.mean_var")?,
        active_dims: d.opt_i64("latent_scale.active_dims"),
        ez: d.f64("ez")?,
        ez_sqnorm: d.f64("ez_sqnorm")?,
        recon_mse: d.f64("recon_mse")?,
        recon_sse: d.opt_f64("recon_sse"),
        jac_test_near: d.opt_f64("jac_sqnorm_test.near"),
        jac_test_far: d.opt_f64("jac_sqnorm_test.far"),
        support_final: d.support("support_final")?,
        support_last_refresh: d.support("support_last_refresh")?,
        lam: d.opt_f64("config.lam"),
        beta: d.opt_f64("config.beta"),
        steps: d.opt_i64("config.steps"),
        train_seconds: d.opt_f64("train_seconds"),
        config: d
            .get("config")
            .and_then(Value::as_object)
            .map(|o| o.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const RUN: &str = r#"{
      "variant": "regularized", "seed": 1, "g": 0.02,
      "g_reference": {"g": 0.02, "du": 0.25},
      "config": {"lam": 0.4, "beta": 0.3, "steps": 10000, "note": "NaN in a string"},
      "latent_scale": {"mean_var": 0.8, "active_dims": 12},
      "ez": 0.004, "ez_sqnorm": 0.064, "recon_mse": 0.001, "recon_sse": 3.1,
      "jac_sqnorm_test": {"near": 0.5, "far": 0.7},
      "support_final": {"step": 10000, "labels": {
        "near": {"in_set": 0.6, "base": 0.35, "lift": 1.7},
        "expert": {"in_set": 0.3, "base": 0.0, "lift": NaN}}},
      "train_seconds": -Infinity
    }"#;

    #[test]
    fn a_run_json_is_read_with_python_nans() {
        let r = parse_run(Path::new("r.json"), RUN).unwrap();
        assert_eq!((r.variant.as_str(), r.seed), ("regularized", 1));
        assert_eq!(
            (r.g, r.ez_sqnorm, r.active_dims),
            (Some(0.02), 0.064, Some(12))
        );
        let s = r.support_final.unwrap();
        assert_eq!(
            (s.near.in_set, s.near.base, s.step),
            (0.6, 0.35, Some(10000))
        );
        assert_eq!(s.expert.base, 0.0);
        assert!(r.support_last_refresh.is_none());
        assert_eq!(r.train_seconds, None);
        assert_eq!(r.lam, Some(0.4));
        assert_eq!(r.config["steps"], serde_json::json!(10000));
        assert_eq!(
            nonfinite_to_null(r#"{"a": "NaN \"x\" Infinity", "b": NaN}"#),
            r#"{"a": "NaN \"x\" Infinity", "b": null}"#
        );
    }

    #[test]
    fn a_malformed_run_json_names_the_file_and_the_key() {
        let p = Path::new("runs/vanilla_seed0.json");
        let e = parse_run(p, &RUN.replace(r#""ez": 0.004,"#, "")).unwrap_err();
        assert!(e.is_user_error());
        let m = e.to_string();
        assert!(
            m.contains("runs/vanilla_seed0.json") && m.contains("`ez`"),
            "{m}"
        );
        let m = parse_run(p, "{not json").unwrap_err().to_string();
        assert!(m.contains("malformed run JSON"), "{m}");
        let m = parse_run(p, &RUN.replace("\"in_set\": 0.6", "\"in_set\": \"x\""))
            .unwrap_err()
            .to_string();
        assert!(m.contains("support_final.labels.near.in_set"), "{m}");
        let m = read_run(Path::new("/nonexistent/r.json"))
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("/nonexistent/r.json") && m.contains("--no-runs"),
            "{m}"
        );
    }
}
