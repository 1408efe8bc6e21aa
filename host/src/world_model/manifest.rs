//! The world-model bundle manifest, `bundle.json`. Its format is documented
//! in the README; `schema_version` changes when it does.

use std::collections::BTreeMap;
use std::path::Path;

use oodtool_sdk::limits;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

pub const FORMAT: &str = "oodtool-world-model";
pub const SCHEMA_VERSION: u32 = 1;
pub const MANIFEST_FILE: &str = "bundle.json";

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dtype {
    Float32,
    Uint8,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Observation {
    pub name: String,
    /// Per-step shape, without the batch dimension.
    pub shape: Vec<usize>,
    pub dtype: Dtype,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PartKind {
    #[default]
    Continuous,
    /// Groups of class probabilities or one-hot modes, shape [groups, classes].
    /// The encoder and dynamics outputs named for it are what is scored (mode
    /// or probabilities); the JVP graph's are the differentiable ones.
    Categorical,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LatentPart {
    pub name: String,
    /// Per-sample shape, without the batch dimension; flattened row-major.
    pub shape: Vec<usize>,
    #[serde(default)]
    pub kind: PartKind,
}

impl LatentPart {
    pub fn size(&self) -> usize {
        self.shape.iter().product()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Control {
    pub dim: usize,
    pub low: Vec<f32>,
    pub high: Vec<f32>,
    /// A discrete control space (a quadruped's commands, a gripper's open
    /// and close): the controls the robot can execute, each of `dim` values
    /// within the bounds. The filter's `Candidates::Discrete` enumerates them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub discrete: Option<Vec<Vec<f32>>>,
}

impl Control {
    /// The discrete set flattened row-major [K, dim], if declared.
    pub fn discrete_flat(&self) -> Option<Vec<f32>> {
        self.discrete
            .as_ref()
            .map(|set| set.iter().flatten().copied().collect())
    }

    /// Whether `u` (one control) lies within the bounds.
    pub fn in_bounds(&self, u: &[f32]) -> bool {
        u.iter()
            .zip(self.low.iter().zip(&self.high))
            .all(|(v, (lo, hi))| *v >= *lo && *v <= *hi)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EncoderKind {
    /// `obs -> z`.
    Markov,
    /// `(z_prev, u_prev, obs) -> z`, DreamerV3-style; the state starts at
    /// zeros (latent and control) at each episode start.
    Recurrent,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderGraph {
    pub kind: EncoderKind,
    pub file: String,
    /// Observation name -> ONNX input name.
    pub observation_inputs: BTreeMap<String, String>,
    /// Latent part -> ONNX output name.
    pub latent_outputs: BTreeMap<String, String>,
    /// Recurrent only: latent part -> ONNX input of the previous latent.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub state_inputs: BTreeMap<String, String>,
    /// Recurrent only: the ONNX input of the previous control.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control_input: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsGraph {
    pub file: String,
    pub latent_inputs: BTreeMap<String, String>,
    pub control_input: String,
    pub latent_outputs: BTreeMap<String, String>,
    /// Stochastic dynamics: the prior's parameters per latent part, for
    /// `encode --samples`. Parts without an entry are deterministic.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub prior: BTreeMap<String, Prior>,
}

/// The outputs holding a latent part's prior distribution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Prior {
    /// Independent Gaussians: mean and standard deviation, each of the part's shape.
    Gaussian { mean: String, std: String },
    /// Class probabilities [groups, classes]; a sample is one-hot per group.
    Categorical { probs: String },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JvpGraph {
    pub file: String,
    pub latent_inputs: BTreeMap<String, String>,
    pub control_input: String,
    /// The tangent direction v in control space.
    pub tangent_input: String,
    pub latent_outputs: BTreeMap<String, String>,
    /// Latent part -> ONNX output holding that part of J_u F v.
    pub tangent_outputs: BTreeMap<String, String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: String,
    pub schema_version: u32,
    pub name: String,
    pub observations: Vec<Observation>,
    /// Flattened and concatenated in this order into z.
    pub latent: Vec<LatentPart>,
    pub control: Control,
    pub encoder: EncoderGraph,
    pub dynamics: DynamicsGraph,
    #[serde(default)]
    pub jvp: Option<JvpGraph>,
}

impl Manifest {
    pub fn read(dir: &Path) -> Result<Manifest> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Error::input(&path, format!("cannot read the bundle manifest: {e}")))?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| Error::input(&path, format!("not valid JSON: {e}")))?;
        if value.get("format").and_then(|f| f.as_str()) != Some(FORMAT) {
            return Err(Error::input(
                &path,
                format!("not a world-model bundle (`format` is not \"{FORMAT}\")"),
            ));
        }
        let version = value.get("schema_version").and_then(|v| v.as_u64());
        if version != Some(u64::from(SCHEMA_VERSION)) {
            return Err(Error::input(
                &path,
                format!("bundle schema version {version:?}; this oodtool reads version {SCHEMA_VERSION}"),
            ));
        }
        let m: Manifest = serde_json::from_value(value)
            .map_err(|e| Error::input(&path, format!("malformed manifest: {e}")))?;
        m.check().map_err(|problem| Error::input(&path, problem))?;
        Ok(m)
    }

    /// Consistency of the manifest with itself; the graphs are checked on load.
    fn check(&self) -> std::result::Result<(), String> {
        if self.latent.is_empty() {
            return Err("`latent` declares no parts".into());
        }
        // Every per-step size is checked before anything multiplies it by a
        // batch: a shape that overflows, or whose one step would not fit in
        // memory, is refused here.
        let shapes = self
            .latent
            .iter()
            .map(|p| (format!("latent part `{}`", p.name), &p.shape))
            .chain(
                self.observations
                    .iter()
                    .map(|o| (format!("observation `{}`", o.name), &o.shape)),
            );
        let mut dz = 0usize;
        for (what, shape) in shapes {
            if shape.contains(&0) {
                return Err(format!(
                    "{what} has shape {shape:?}: every dimension must be at least 1"
                ));
            }
            let n = limits::product(&format!("the shape {shape:?} of {what}"), shape)?;
            limits::allocation(&format!("one step of {what} (shape {shape:?})"), n, 8)?;
            if what.starts_with("latent") {
                dz = dz
                    .checked_add(n)
                    .ok_or_else(|| "the latent parts' sizes overflow".to_owned())?;
            }
        }
        limits::allocation("one latent row (Dz)", dz, 8)?;
        limits::allocation("`control.dim`", self.control.dim, 8)?;
        let c = &self.control;
        if c.dim == 0 || c.low.len() != c.dim || c.high.len() != c.dim {
            return Err(format!(
                "`control`: dim {} with {} low and {} high bounds; give one bound of each per dimension",
                c.dim,
                c.low.len(),
                c.high.len()
            ));
        }
        if let Some(i) =
            (0..c.dim).find(|&i| c.low[i].partial_cmp(&c.high[i]) != Some(std::cmp::Ordering::Less))
        {
            return Err(format!(
                "`control`: dimension {i} has low {} >= high {}",
                c.low[i], c.high[i]
            ));
        }
        if let Some(set) = &c.discrete {
            if set.is_empty() {
                return Err(
                    "`control.discrete` is empty; leave it out for a continuous control space"
                        .into(),
                );
            }
            for (k, u) in set.iter().enumerate() {
                if u.len() != c.dim {
                    return Err(format!(
                        "`control.discrete[{k}]` has {} values; the control has dim {}",
                        u.len(),
                        c.dim
                    ));
                }
                if !c.in_bounds(u) {
                    return Err(format!(
                        "`control.discrete[{k}]` = {u:?} lies outside the control bounds"
                    ));
                }
            }
        }
        let parts: Vec<&str> = self.latent.iter().map(|p| p.name.as_str()).collect();
        let check_parts = |what: &str, map: &BTreeMap<String, String>| {
            for p in &parts {
                if !map.contains_key(*p) {
                    return Err(format!("`{what}` does not map latent part `{p}`"));
                }
            }
            if let Some(k) = map.keys().find(|k| !parts.contains(&k.as_str())) {
                return Err(format!("`{what}` maps `{k}`, which is not a latent part"));
            }
            Ok(())
        };
        check_parts("encoder.latent_outputs", &self.encoder.latent_outputs)?;
        let e = &self.encoder;
        match e.kind {
            EncoderKind::Markov if !e.state_inputs.is_empty() || e.control_input.is_some() => {
                return Err("a markov encoder takes no `state_inputs` or `control_input`; use \"kind\": \"recurrent\"".into());
            }
            EncoderKind::Recurrent => {
                check_parts("encoder.state_inputs", &e.state_inputs)?;
                if e.control_input.is_none() {
                    return Err(
                        "a recurrent encoder needs `control_input` (the previous control)".into(),
                    );
                }
            }
            EncoderKind::Markov => {}
        }
        for o in &self.observations {
            if !self.encoder.observation_inputs.contains_key(&o.name) {
                return Err(format!(
                    "`encoder.observation_inputs` does not map observation `{}`",
                    o.name
                ));
            }
        }
        self.layout()?;
        check_parts("dynamics.latent_inputs", &self.dynamics.latent_inputs)?;
        check_parts("dynamics.latent_outputs", &self.dynamics.latent_outputs)?;
        for (p, prior) in &self.dynamics.prior {
            let Some(part) = self.latent.iter().find(|l| &l.name == p) else {
                return Err(format!(
                    "`dynamics.prior` names `{p}`, which is not a latent part"
                ));
            };
            if matches!(prior, Prior::Categorical { .. })
                && (part.kind != PartKind::Categorical || part.shape.len() != 2)
            {
                return Err(format!("`dynamics.prior.{p}` is categorical, but part `{p}` is not a categorical [groups, classes] part"));
            }
        }
        if let Some(j) = &self.jvp {
            check_parts("jvp.latent_inputs", &j.latent_inputs)?;
            check_parts("jvp.latent_outputs", &j.latent_outputs)?;
            check_parts("jvp.tangent_outputs", &j.tangent_outputs)?;
        }
        Ok(())
    }

    /// True for an encoder that takes the previous latent and control.
    pub fn is_recurrent(&self) -> bool {
        self.encoder.kind == EncoderKind::Recurrent
    }

    pub fn dz(&self) -> usize {
        self.latent.iter().map(LatentPart::size).sum()
    }

    /// The latent's layout as plugins see it: a categorical part of shape
    /// [groups, classes] (or [classes], one group) is that many one-hot
    /// columns, group-major.
    pub fn layout(&self) -> std::result::Result<oodtool_sdk::LatentLayout, String> {
        use oodtool_sdk::{LatentLayout, LatentPart as Part, PartKind as Kind};
        let mut offset = 0;
        let mut parts = Vec::with_capacity(self.latent.len());
        for p in &self.latent {
            let width = p.size();
            let kind = match (p.kind, p.shape.as_slice()) {
                (PartKind::Continuous, _) => Kind::Continuous,
                (PartKind::Categorical, [classes]) => Kind::Categorical {
                    groups: 1,
                    classes: *classes,
                },
                (PartKind::Categorical, [groups, classes]) => Kind::Categorical {
                    groups: *groups,
                    classes: *classes,
                },
                (PartKind::Categorical, shape) => {
                    return Err(format!(
                        "categorical latent part `{}` has shape {shape:?}; it must be [groups, classes] or [classes]",
                        p.name
                    ))
                }
            };
            parts.push(Part {
                name: p.name.clone(),
                offset,
                width,
                kind,
            });
            offset += width;
        }
        LatentLayout::new(parts).map_err(|e| format!("`latent`: {e}"))
    }

    /// Files in manifest order: encoder, dynamics, jvp.
    pub fn files(&self) -> Vec<&str> {
        let mut f = vec![self.encoder.file.as_str(), self.dynamics.file.as_str()];
        if let Some(j) = &self.jvp {
            f.push(j.file.as_str());
        }
        f
    }
}
