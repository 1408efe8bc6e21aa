use std::path::PathBuf;

use clap::Args;
use oodtool::fit::{fit, parse_config_pair, read_config_file, FitRequest};

use super::{progress::Bars, PluginArgs};

/// Fit a surrogate on training transitions and write a detector folder.
///
/// The folder is written atomically: on any error nothing is left behind.
#[derive(Debug, Args)]
pub struct FitArgs {
    /// Plugin name: the built-ins are knn, fm and ensemble; `oodtool plugins` lists what is installed.
    #[arg(long)]
    pub surrogate: String,
    /// Training transitions (.npz with z, u, z_pred).
    #[arg(long, value_name = "NPZ")]
    pub train: PathBuf,
    /// Detector folder to create.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// A config value, key=value (repeatable). Values parse as JSON where they
    /// can (k=20 is a number), as strings otherwise. Overrides --config-file.
    #[arg(long = "config", value_name = "KEY=VALUE")]
    pub config: Vec<String>,
    /// A JSON object of config values.
    #[arg(long, value_name = "JSON")]
    pub config_file: Option<PathBuf>,
    /// Seed for every random choice the plugin makes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Replace an existing, non-empty --out folder.
    #[arg(long)]
    pub force: bool,
    /// Print the detector's metadata as JSON.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub model: super::ModelArg,
}

pub fn run(args: FitArgs, plugins: &PluginArgs) -> anyhow::Result<()> {
    let mut config = match &args.config_file {
        Some(p) => read_config_file(p)?,
        None => serde_json::Map::new(),
    };
    for pair in &args.config {
        let (k, v) = parse_config_pair(pair)?;
        config.insert(k, v);
    }
    let req = FitRequest {
        surrogate: args.surrogate,
        train: args.train,
        out: args.out,
        config,
        seed: args.seed,
        force: args.force,
        model: args.model.model.clone(),
    };
    let registry = plugins.registry();
    let meta = fit(&req, &registry, &Bars::new())?;
    let layout = meta.layout();
    if !layout.is_continuous() && !registry.get(&meta.plugin.name)?.supports_layout() {
        eprintln!(
            "warning: plugin `{}` was built against oodtool-sdk {}, before latent layouts: it treats the \
             categorical parts of this latent ({layout}) as continuous columns",
            meta.plugin.name, meta.plugin.sdk_version
        );
    }
    if args.json {
        let mut v = serde_json::to_value(&meta)?;
        v.as_object_mut().map(|o| o.remove("calibration"));
        return super::print_json(&v);
    }
    println!(
        "fitted {} {} on {} transitions (Dz = {}, Du = {}) -> {}",
        meta.plugin.name,
        meta.plugin.version,
        meta.train.n,
        meta.dz,
        meta.du,
        req.out.display()
    );
    println!("config: {}", meta.config);
    println!("latent layout: {layout}");
    match &meta.model_sha256 {
        Some(h) => {
            println!("world model: sha256 {h} (scoring data encoded by another model is refused)")
        }
        None => {
            println!("world model: none recorded (the data came from outside `oodtool encode`)")
        }
    }
    println!(
        "next: oodtool calibrate --detector {} --data CAL.npz --alpha 0.1",
        req.out.display()
    );
    Ok(())
}
