//! A loaded world-model bundle: the manifest, one ONNX Runtime session per
//! graph (created once, reused for every batch), and the bundle's hash.

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::value::{Outlet, Tensor, TensorElementType, TensorRef};
use sha2::{Digest, Sha256};

use std::collections::BTreeMap;

use super::manifest::{Dtype, LatentPart, Manifest, Prior, MANIFEST_FILE};
use super::runtime::environment;
use crate::{Error, Result};

#[derive(Debug, Clone, Copy)]
pub struct BundleOptions {
    /// Threads ONNX Runtime uses inside one graph run.
    pub intra_threads: usize,
}

impl Default for BundleOptions {
    fn default() -> Self {
        BundleOptions { intra_threads: 1 }
    }
}

/// One observation array for a batch, as the encoder takes it.
pub enum ObsData<'a> {
    F32(&'a [f32]),
    U8(&'a [u8]),
}

/// The prior's parameter arrays, by ONNX output name, each [n, part size].
pub type PriorParams = BTreeMap<String, Vec<f32>>;

pub struct Bundle {
    pub dir: PathBuf,
    pub manifest: Manifest,
    /// sha256 over the manifest and every file it names, in manifest order.
    pub sha256: String,
    encoder: Session,
    dynamics: Session,
    jvp: Option<Session>,
}

/// sha256 over `bundle.json` and each graph file, in manifest order; each
/// entry contributes its name, its length and its bytes.
pub fn bundle_hash(dir: &Path, manifest: &Manifest) -> Result<String> {
    let mut h = Sha256::new();
    for name in std::iter::once(MANIFEST_FILE).chain(manifest.files()) {
        let path = dir.join(name);
        let bytes =
            std::fs::read(&path).map_err(|e| Error::input(&path, format!("cannot read: {e}")))?;
        h.update(name.as_bytes());
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    Ok(hex::encode(h.finalize()))
}

fn session(dir: &Path, file: &str, opts: BundleOptions) -> Result<Session> {
    let path = dir.join(file);
    if !path.is_file() {
        return Err(Error::input(
            &path,
            "missing: the bundle manifest names this ONNX file but it does not exist",
        ));
    }
    let bytes = std::fs::read(&path)
        .map_err(|e| Error::input(&path, format!("cannot read this graph: {e}")))?;
    match oodtool_onnx::weights::first_nonfinite(&bytes) {
        Ok(Some((name, count))) => {
            return Err(Error::input(
                &path,
                format!(
                "weight `{name}` holds {count} NaN or infinite values: the graph would answer NaN \
                     for every input; re-export the model"
            ),
            ))
        }
        Ok(None) => {}
        Err(e) => return Err(Error::input(&path, e)),
    }
    let env = environment()?;
    let builder = Session::builder(env).map_err(|e| Error::Runtime(e.to_string()))?;
    // No pool left spinning between a planner's control steps.
    let mut builder = builder
        .with_intra_threads(opts.intra_threads.max(1))
        .map_err(|e| Error::Runtime(e.to_string()))?
        .with_intra_op_spinning(false)
        .map_err(|e| Error::Runtime(e.to_string()))?;
    builder
        .commit_from_file(&path)
        .map_err(|e| Error::input(&path, format!("ONNX Runtime cannot load this graph: {e}")))
}

fn dims_text(d: &[i64]) -> String {
    let parts: Vec<String> = d
        .iter()
        .map(|x| if *x < 0 { "?".into() } else { x.to_string() })
        .collect();
    format!("[{}]", parts.join(", "))
}

/// Checks one graph input or output against what the manifest says.
fn check_outlet(
    file: &Path,
    outlets: &[Outlet],
    side: &str,
    name: &str,
    dims: &[usize],
    ty: TensorElementType,
    role: &str,
) -> Result<()> {
    let Some(o) = outlets.iter().find(|o| o.name() == name) else {
        let have: Vec<&str> = outlets.iter().map(Outlet::name).collect();
        return Err(Error::input(
            file,
            format!("manifest/graph mismatch: no {side} named `{name}` ({role}); the graph's {side}s are: {}", have.join(", ")),
        ));
    };
    let (Some(shape), Some(found_ty)) = (o.dtype().tensor_shape(), o.dtype().tensor_type()) else {
        return Err(Error::input(
            file,
            format!("{side} `{name}` is not a tensor"),
        ));
    };
    let mut want = vec![-1i64];
    want.extend(dims.iter().map(|&d| d as i64));
    let mismatch = shape.len() != want.len()
        || shape
            .iter()
            .zip(&want)
            .skip(1)
            .any(|(&have, &w)| have >= 0 && have != w);
    if mismatch {
        return Err(Error::input(
            file,
            format!(
                "manifest/graph mismatch: {side} `{name}` ({role}) has shape {} but the manifest declares [B, {}]",
                dims_text(shape),
                dims.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")
            ),
        ));
    }
    if found_ty != ty {
        return Err(Error::input(
            file,
            format!("manifest/graph mismatch: {side} `{name}` ({role}) holds {found_ty:?} but the manifest declares {ty:?}"),
        ));
    }
    Ok(())
}

/// Every graph input must be one the manifest maps.
fn check_all_inputs_mapped(file: &Path, s: &Session, mapped: &[&str]) -> Result<()> {
    if let Some(o) = s.inputs().iter().find(|o| !mapped.contains(&o.name())) {
        return Err(Error::input(
            file,
            format!(
                "manifest/graph mismatch: graph input `{}` is not named in the manifest",
                o.name()
            ),
        ));
    }
    Ok(())
}

fn element(d: &Dtype) -> TensorElementType {
    match d {
        Dtype::Float32 => TensorElementType::Float32,
        Dtype::Uint8 => TensorElementType::Uint8,
    }
}

impl Bundle {
    pub fn open(dir: &Path, opts: BundleOptions) -> Result<Bundle> {
        // ONNX Runtime starts every intra-op thread it is asked for at once.
        oodtool_sdk::limits::threads("the ONNX Runtime intra-op thread count", opts.intra_threads)
            .map_err(Error::Usage)?;
        if !dir.is_dir() {
            return Err(Error::input(
                dir,
                "not a world-model bundle (no such folder)",
            ));
        }
        let manifest = Manifest::read(dir)?;
        for file in manifest.files() {
            let path = dir.join(file);
            if !path.is_file() {
                return Err(Error::input(
                    &path,
                    "missing: the bundle manifest names this ONNX file but it does not exist",
                ));
            }
        }
        let sha256 = bundle_hash(dir, &manifest)?;
        let encoder = session(dir, &manifest.encoder.file, opts)?;
        let dynamics = session(dir, &manifest.dynamics.file, opts)?;
        let jvp = manifest
            .jvp
            .as_ref()
            .map(|j| session(dir, &j.file, opts))
            .transpose()?;
        let bundle = Bundle {
            dir: dir.to_owned(),
            manifest,
            sha256,
            encoder,
            dynamics,
            jvp,
        };
        bundle.check_signatures()?;
        Ok(bundle)
    }

    fn check_signatures(&self) -> Result<()> {
        let m = &self.manifest;
        let f32t = TensorElementType::Float32;
        let du = [m.control.dim];
        let part = |name: &str| {
            m.latent
                .iter()
                .find(|p| p.name == name)
                .expect("checked in manifest")
        };

        let file = self.dir.join(&m.encoder.file);
        for o in &m.observations {
            let onnx = &m.encoder.observation_inputs[&o.name];
            check_outlet(
                &file,
                self.encoder.inputs(),
                "input",
                onnx,
                &o.shape,
                element(&o.dtype),
                &format!("observation `{}`", o.name),
            )?;
        }
        for (p, onnx) in &m.encoder.latent_outputs {
            check_outlet(
                &file,
                self.encoder.outputs(),
                "output",
                onnx,
                &part(p).shape,
                f32t,
                &format!("latent part `{p}`"),
            )?;
        }
        let mut mapped: Vec<&str> = m
            .encoder
            .observation_inputs
            .values()
            .map(String::as_str)
            .collect();
        for (p, onnx) in &m.encoder.state_inputs {
            check_outlet(
                &file,
                self.encoder.inputs(),
                "input",
                onnx,
                &part(p).shape,
                f32t,
                &format!("previous latent part `{p}`"),
            )?;
            mapped.push(onnx);
        }
        if let Some(c) = &m.encoder.control_input {
            check_outlet(
                &file,
                self.encoder.inputs(),
                "input",
                c,
                &du,
                f32t,
                "previous control",
            )?;
            mapped.push(c);
        }
        check_all_inputs_mapped(&file, &self.encoder, &mapped)?;

        let file = self.dir.join(&m.dynamics.file);
        let d = &m.dynamics;
        for (p, onnx) in &d.latent_inputs {
            check_outlet(
                &file,
                self.dynamics.inputs(),
                "input",
                onnx,
                &part(p).shape,
                f32t,
                &format!("latent part `{p}`"),
            )?;
        }
        check_outlet(
            &file,
            self.dynamics.inputs(),
            "input",
            &d.control_input,
            &du,
            f32t,
            "control",
        )?;
        for (p, onnx) in &d.latent_outputs {
            check_outlet(
                &file,
                self.dynamics.outputs(),
                "output",
                onnx,
                &part(p).shape,
                f32t,
                &format!("predicted latent part `{p}`"),
            )?;
        }
        for (p, prior) in &d.prior {
            let outs: Vec<&String> = match prior {
                Prior::Gaussian { mean, std } => vec![mean, std],
                Prior::Categorical { probs } => vec![probs],
            };
            for o in outs {
                check_outlet(
                    &file,
                    self.dynamics.outputs(),
                    "output",
                    o,
                    &part(p).shape,
                    f32t,
                    &format!("prior of latent part `{p}`"),
                )?;
            }
        }
        let mut mapped: Vec<&str> = d.latent_inputs.values().map(String::as_str).collect();
        mapped.push(&d.control_input);
        check_all_inputs_mapped(&file, &self.dynamics, &mapped)?;

        if let (Some(j), Some(s)) = (&m.jvp, &self.jvp) {
            let file = self.dir.join(&j.file);
            for (p, onnx) in &j.latent_inputs {
                check_outlet(
                    &file,
                    s.inputs(),
                    "input",
                    onnx,
                    &part(p).shape,
                    f32t,
                    &format!("latent part `{p}`"),
                )?;
            }
            check_outlet(
                &file,
                s.inputs(),
                "input",
                &j.control_input,
                &du,
                f32t,
                "control",
            )?;
            check_outlet(
                &file,
                s.inputs(),
                "input",
                &j.tangent_input,
                &du,
                f32t,
                "tangent direction",
            )?;
            for (p, onnx) in &j.latent_outputs {
                check_outlet(
                    &file,
                    s.outputs(),
                    "output",
                    onnx,
                    &part(p).shape,
                    f32t,
                    &format!("predicted latent part `{p}`"),
                )?;
            }
            for (p, onnx) in &j.tangent_outputs {
                check_outlet(
                    &file,
                    s.outputs(),
                    "output",
                    onnx,
                    &part(p).shape,
                    f32t,
                    &format!("tangent of latent part `{p}`"),
                )?;
            }
            let mut mapped: Vec<&str> = j.latent_inputs.values().map(String::as_str).collect();
            mapped.push(&j.control_input);
            mapped.push(&j.tangent_input);
            check_all_inputs_mapped(&file, s, &mapped)?;
        }
        Ok(())
    }

    pub fn dz(&self) -> usize {
        self.manifest.dz()
    }

    /// The latent's layout, as the manifest declares it (checked at open).
    pub fn layout(&self) -> crate::Result<oodtool_sdk::LatentLayout> {
        self.manifest
            .layout()
            .map_err(|e| crate::Error::Internal(format!("a checked manifest's layout: {e}")))
    }

    pub fn du(&self) -> usize {
        self.manifest.control.dim
    }

    pub fn has_jvp(&self) -> bool {
        self.jvp.is_some()
    }

    pub fn is_recurrent(&self) -> bool {
        self.manifest.is_recurrent()
    }

    /// Encodes a batch of `n` observations (one slice per manifest
    /// observation, in manifest order) into flat latents [n, Dz]. A recurrent
    /// encoder also takes the previous latents [n, Dz] and controls [n, Du].
    pub fn encode(
        &mut self,
        n: usize,
        obs: &[ObsData<'_>],
        previous: Option<(&[f32], &[f32])>,
    ) -> Result<Vec<f32>> {
        self.split().0.encode(n, obs, previous)
    }

    /// F(z, u) for a batch: z [n, Dz], u [n, Du] -> z_pred [n, Dz].
    pub fn predict(&mut self, n: usize, z: &[f32], u: &[f32]) -> Result<Vec<f32>> {
        self.split().1.predict(n, z, u)
    }

    /// The encoder and the dynamics as two handles, which can run on two
    /// threads at once: a file's next batch is encoded while this one's
    /// successors are predicted.
    pub(crate) fn split(&mut self) -> (Encoder<'_>, Dynamics<'_>) {
        (
            Encoder {
                manifest: &self.manifest,
                dir: &self.dir,
                session: &mut self.encoder,
            },
            Dynamics {
                manifest: &self.manifest,
                dir: &self.dir,
                session: &mut self.dynamics,
            },
        )
    }

    /// F(z, u) and the prior's parameters, one flat array [n, part size]
    /// per output the manifest's `dynamics.prior` names, by output name.
    pub fn predict_prior(
        &mut self,
        n: usize,
        z: &[f32],
        u: &[f32],
    ) -> Result<(Vec<f32>, PriorParams)> {
        let m = &self.manifest;
        let d = &m.dynamics;
        let mut inputs = split_latent(&m.latent, &d.latent_inputs, n, z)?;
        inputs.push((d.control_input.clone(), tensor(vec![n, m.control.dim], u)?));
        let file = self.dir.join(&d.file);
        let outputs = self.dynamics.run(inputs).map_err(|e| run_error(&file, e))?;
        let z_pred = gather(&file, &outputs, &m.latent, &d.latent_outputs, n)?;
        let mut params = BTreeMap::new();
        for prior in d.prior.values() {
            let names: Vec<&String> = match prior {
                Prior::Gaussian { mean, std } => vec![mean, std],
                Prior::Categorical { probs } => vec![probs],
            };
            for name in names {
                let value = outputs.get(name.as_str()).ok_or_else(|| {
                    Error::Internal(format!(
                        "{}: the graph produced no output `{name}`",
                        file.display()
                    ))
                })?;
                let (_, data) = value.try_extract_tensor::<f32>().map_err(|e| {
                    Error::Internal(format!("{}: output `{name}`: {e}", file.display()))
                })?;
                params.insert(name.clone(), data.to_vec());
            }
        }
        Ok((z_pred, params))
    }

    /// (F(z, u), J_u F(z, u) v) for a batch; `None` without a JVP graph.
    pub fn jvp(
        &mut self,
        n: usize,
        z: &[f32],
        u: &[f32],
        v: &[f32],
    ) -> Result<Option<(Vec<f32>, Vec<f32>)>> {
        let m = &self.manifest;
        let (Some(j), Some(s)) = (&m.jvp, self.jvp.as_mut()) else {
            return Ok(None);
        };
        let mut inputs = split_latent(&m.latent, &j.latent_inputs, n, z)?;
        inputs.push((j.control_input.clone(), tensor(vec![n, m.control.dim], u)?));
        inputs.push((j.tangent_input.clone(), tensor(vec![n, m.control.dim], v)?));
        let file = self.dir.join(&j.file);
        let outputs = s.run(inputs).map_err(|e| run_error(&file, e))?;
        let zp = gather(&file, &outputs, &m.latent, &j.latent_outputs, n)?;
        let tangent = gather(&file, &outputs, &m.latent, &j.tangent_outputs, n)?;
        Ok(Some((zp, tangent)))
    }
}

/// A bundle's encoder graph, borrowed apart from its dynamics.
pub(crate) struct Encoder<'a> {
    pub manifest: &'a Manifest,
    dir: &'a Path,
    session: &'a mut Session,
}

impl Encoder<'_> {
    /// [`Bundle::encode`].
    pub fn encode(
        &mut self,
        n: usize,
        obs: &[ObsData<'_>],
        previous: Option<(&[f32], &[f32])>,
    ) -> Result<Vec<f32>> {
        let m = self.manifest;
        let mut inputs: Vec<(String, ort::session::SessionInputValue<'_>)> = Vec::new();
        if let (Some((z_prev, u_prev)), Some(c)) = (previous, &m.encoder.control_input) {
            inputs.extend(split_latent(&m.latent, &m.encoder.state_inputs, n, z_prev)?);
            inputs.push((c.clone(), tensor(vec![n, m.control.dim], u_prev)?));
        } else if m.is_recurrent() {
            return Err(Error::Internal(
                "a recurrent encoder needs the previous latent and control".into(),
            ));
        }
        for (o, data) in m.observations.iter().zip(obs) {
            let mut shape = vec![n];
            shape.extend(&o.shape);
            let name = m.encoder.observation_inputs[&o.name].clone();
            // Views of the caller's rows: an image batch is not copied.
            let value = match data {
                ObsData::F32(d) => TensorRef::from_array_view((shape, *d)).map(|t| t.into()),
                ObsData::U8(d) => TensorRef::from_array_view((shape, *d)).map(|t| t.into()),
            }
            .map_err(|e| Error::Runtime(e.to_string()))?;
            inputs.push((name, value));
        }
        let file = self.dir.join(&m.encoder.file);
        let outputs = self.session.run(inputs).map_err(|e| run_error(&file, e))?;
        gather(&file, &outputs, &m.latent, &m.encoder.latent_outputs, n)
    }
}

/// A bundle's dynamics graph, borrowed apart from its encoder.
pub(crate) struct Dynamics<'a> {
    pub manifest: &'a Manifest,
    dir: &'a Path,
    session: &'a mut Session,
}

impl Dynamics<'_> {
    /// [`Bundle::predict`].
    pub fn predict(&mut self, n: usize, z: &[f32], u: &[f32]) -> Result<Vec<f32>> {
        let m = self.manifest;
        let d = &m.dynamics;
        let mut inputs = split_latent(&m.latent, &d.latent_inputs, n, z)?;
        inputs.push((d.control_input.clone(), tensor(vec![n, m.control.dim], u)?));
        let file = self.dir.join(&d.file);
        let outputs = self.session.run(inputs).map_err(|e| run_error(&file, e))?;
        gather(&file, &outputs, &m.latent, &d.latent_outputs, n)
    }
}

/// A graph that loads but cannot run on inputs of the manifest's shapes is
/// the bundle's fault (a fixed batch dimension, an input the manifest does
/// not describe), so it is bad input, naming the graph.
fn run_error(file: &Path, e: ort::Error) -> Error {
    Error::input(
        file,
        format!("ONNX Runtime cannot run this graph on inputs of the manifest's shapes: {e}"),
    )
}

fn tensor(shape: Vec<usize>, data: &[f32]) -> Result<ort::session::SessionInputValue<'static>> {
    Tensor::from_array((shape, data.to_vec()))
        .map(Into::into)
        .map_err(|e| Error::Runtime(e.to_string()))
}

/// Splits flat latents [n, Dz] into one tensor per part.
fn split_latent(
    parts: &[LatentPart],
    names: &std::collections::BTreeMap<String, String>,
    n: usize,
    z: &[f32],
) -> Result<Vec<(String, ort::session::SessionInputValue<'static>)>> {
    let dz: usize = parts.iter().map(LatentPart::size).sum();
    let mut out = Vec::with_capacity(parts.len());
    let mut offset = 0;
    for p in parts {
        let size = p.size();
        let mut data = Vec::with_capacity(n * size);
        for row in z.chunks_exact(dz).take(n) {
            data.extend_from_slice(&row[offset..offset + size]);
        }
        let mut shape = vec![n];
        shape.extend(&p.shape);
        out.push((names[&p.name].clone(), tensor(shape, &data)?));
        offset += size;
    }
    Ok(out)
}

/// Flattens and concatenates the named outputs, part by part, into [n, Dz].
fn gather(
    file: &Path,
    outputs: &ort::session::SessionOutputs<'_>,
    parts: &[LatentPart],
    names: &std::collections::BTreeMap<String, String>,
    n: usize,
) -> Result<Vec<f32>> {
    let dz: usize = parts.iter().map(LatentPart::size).sum();
    let mut z = vec![0.0f32; n * dz];
    let mut offset = 0;
    for p in parts {
        let name = &names[&p.name];
        let value = outputs.get(name.as_str()).ok_or_else(|| {
            Error::Internal(format!(
                "{}: the graph produced no output `{name}`",
                file.display()
            ))
        })?;
        let (_, data) = value
            .try_extract_tensor::<f32>()
            .map_err(|e| Error::Internal(format!("{}: output `{name}`: {e}", file.display())))?;
        let size = p.size();
        if data.len() != n * size {
            return Err(Error::Internal(format!(
                "{}: output `{name}` holds {} values for {n} samples of {size}",
                file.display(),
                data.len()
            )));
        }
        for (i, chunk) in data.chunks_exact(size).enumerate() {
            z[i * dz + offset..i * dz + offset + size].copy_from_slice(chunk);
        }
        offset += size;
    }
    Ok(z)
}
