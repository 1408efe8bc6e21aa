use std::path::PathBuf;

use clap::Args;
use oodtool::detector::read_meta;
use serde_json::json;

/// Describe a detector (plugin, version, config, data hashes, calibration)
/// or a world-model bundle (latent parts, control, graphs, hash).
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// Detector folder, or world-model bundle folder.
    pub path: PathBuf,
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: InspectArgs) -> anyhow::Result<()> {
    if args
        .path
        .join(oodtool::world_model::manifest::MANIFEST_FILE)
        .is_file()
    {
        return bundle(args);
    }
    let meta = read_meta(&args.path)?;
    let thresholds = meta.thresholds()?;
    if args.json {
        let mut v = serde_json::to_value(&meta)?;
        if let Some(cal) = v.get_mut("calibration").and_then(|c| c.as_object_mut()) {
            cal.remove("scores");
            cal.insert(
                "thresholds".into(),
                thresholds
                    .iter()
                    .map(|t| json!({"alpha": t.alpha.get(), "k": t.k, "tau": if t.tau.is_finite() { json!(t.tau) } else { json!(null) }}))
                    .collect(),
            );
        }
        return super::print_json(&v);
    }
    println!("detector   {}", args.path.display());
    println!(
        "format     {} v{} ({})",
        meta.format, meta.schema_version, meta.created_by
    );
    println!(
        "plugin     {} {} (oodtool-sdk {})",
        meta.plugin.name, meta.plugin.version, meta.plugin.sdk_version
    );
    println!("config     {}", meta.config);
    println!("dims       Dz = {}, Du = {}", meta.dz, meta.du);
    println!(
        "train      {} ({} transitions, sha256 {})",
        meta.train.file, meta.train.n, meta.train.sha256
    );
    match &meta.model_sha256 {
        Some(h) => println!("model      bound to world-model bundle sha256 {h}"),
        None => println!(
            "model      unbound (fitted on latent files that record no world-model bundle)"
        ),
    }
    println!(
        "state      {} bytes, sha256 {}",
        meta.state_bytes, meta.state_sha256
    );
    match &meta.calibration {
        None => println!("calibration  none: run `oodtool calibrate`"),
        Some(c) => {
            println!(
                "calibration  {} ({} transitions, sha256 {})",
                c.data.file, c.data.n, c.data.sha256
            );
            for t in &thresholds {
                println!(
                    "  alpha {:<6} threshold {} (k = {} of n = {})",
                    t.alpha, t.tau, t.k, t.n
                );
            }
        }
    }
    Ok(())
}

fn bundle(args: InspectArgs) -> anyhow::Result<()> {
    use oodtool::world_model::{bundle::bundle_hash, Bundle, BundleOptions, Manifest};
    let m = Manifest::read(&args.path)?;
    let sha = bundle_hash(&args.path, &m)?;
    // Loading checks every graph against the manifest.
    let check = Bundle::open(&args.path, BundleOptions::default()).map(|_| ());
    if args.json {
        super::print_json(&json!({
            "manifest": m,
            "dz": m.dz(),
            "sha256": sha,
            "graphs_match_manifest": check.is_ok(),
            "problem": check.as_ref().err().map(|e| e.to_string()),
        }))?;
        return Ok(check?);
    }
    println!("bundle     {} ({})", args.path.display(), m.name);
    println!("format     {} v{}", m.format, m.schema_version);
    println!("sha256     {sha}");
    let parts: Vec<String> = m
        .latent
        .iter()
        .map(|p| format!("{} {:?}", p.name, p.shape))
        .collect();
    println!("latent     Dz = {} from {}", m.dz(), parts.join(" + "));
    println!(
        "control    Du = {}, low {:?}, high {:?}",
        m.control.dim, m.control.low, m.control.high
    );
    for o in &m.observations {
        println!("observation {} {:?} {:?}", o.name, o.shape, o.dtype);
    }
    println!("encoder    {} ({:?})", m.encoder.file, m.encoder.kind);
    println!("dynamics   {}", m.dynamics.file);
    match &m.jvp {
        Some(j) => println!("jvp        {}", j.file),
        None => println!("jvp        none (the sensitivity check uses finite differences)"),
    }
    match &check {
        Ok(()) => println!("graphs     match the manifest"),
        Err(_) => println!("graphs     DO NOT match the manifest (see the error below)"),
    }
    Ok(check?)
}
