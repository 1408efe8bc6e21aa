use clap::Args;
use oodtool::discovery::{Origin, Status, PLUGIN_PATH_ENV};
use serde_json::json;

use super::PluginArgs;

/// List every plugin found, where it was found, its version, and why a
/// rejected one was rejected.
///
/// A plugin built against oodtool-sdk 0.1.0 predates latent layouts: it
/// loads and works, but is marked "no latent layout" and treats the classes
/// of categorical latent parts as continuous columns.
#[derive(Debug, Args)]
pub struct PluginsArgs {
    /// Show one plugin's config keys (name, type, default, meaning).
    #[arg(long, value_name = "NAME")]
    pub describe: Option<String>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: PluginsArgs, plugins: &PluginArgs) -> anyhow::Result<()> {
    let registry = plugins.registry();
    if let Some(name) = args.describe {
        let lib = registry.get(&name)?;
        let info = lib.info();
        if args.json {
            let keys: Vec<_> = info
                .config_keys
                .iter()
                .map(|k| json!({"name": k.name, "type": k.ty, "default": k.default, "meaning": k.meaning}))
                .collect();
            return super::print_json(&json!({
                "name": info.name, "version": info.version, "sdk_version": lib.sdk_version(),
                "latent_layout": lib.supports_layout(),
                "summary": info.summary, "config": keys,
            }));
        }
        println!(
            "{} {} (oodtool-sdk {})",
            info.name,
            info.version,
            lib.sdk_version()
        );
        if !lib.supports_layout() {
            println!("  built before latent layouts: it sees categorical latent parts as continuous columns");
        }
        println!("  {}", info.summary);
        println!("\nconfig keys (pass as --config key=value):");
        for k in &info.config_keys {
            println!(
                "  {:<12} {:<20} default {:<10} {}",
                k.name, k.ty, k.default, k.meaning
            );
        }
        return Ok(());
    }
    if args.json {
        let entries: Vec<_> = registry
            .entries
            .iter()
            .map(|e| {
                let mut v = json!({"path": e.path, "origin": label(e.origin)});
                match &e.status {
                    Status::Loaded(l) => {
                        v["status"] = "loaded".into();
                        v["name"] = l.info().name.clone().into();
                        v["version"] = l.info().version.clone().into();
                        v["sdk_version"] = l.sdk_version().into();
                        v["latent_layout"] = l.supports_layout().into();
                    }
                    Status::Rejected(r) => {
                        v["status"] = "rejected".into();
                        v["reason"] = r.clone().into();
                    }
                    Status::Shadowed(by) => {
                        v["status"] = "shadowed".into();
                        v["shadowed_by"] = json!(by);
                    }
                }
                v
            })
            .collect();
        let searched: Vec<_> = registry
            .searched
            .iter()
            .map(|(d, o)| json!({"dir": d, "origin": label(*o)}))
            .collect();
        return super::print_json(&json!({"searched": searched, "plugins": entries}));
    }
    if registry.entries.is_empty() {
        println!("no plugins found");
    }
    for e in &registry.entries {
        match &e.status {
            Status::Loaded(l) => println!(
                "{:<12} {:<8} {}  ({}, sdk {}{})",
                l.info().name,
                l.info().version,
                e.path.display(),
                label(e.origin),
                l.sdk_version(),
                if l.supports_layout() {
                    ""
                } else {
                    ", no latent layout: categorical parts are seen as continuous"
                }
            ),
            Status::Rejected(r) => println!(
                "{:<12} {:<8} {}\n             {r}",
                "REJECTED",
                "-",
                e.path.display()
            ),
            Status::Shadowed(by) => println!(
                "{:<12} {:<8} {}  (shadowed by {})",
                "SHADOWED",
                "-",
                e.path.display(),
                by.display()
            ),
        }
    }
    println!("\nsearched, in order:");
    for (d, o) in &registry.searched {
        println!("  {} ({})", d.display(), label(*o));
    }
    Ok(())
}

/// How the listing names where a folder came from.
fn label(origin: Origin) -> &'static str {
    match origin {
        Origin::PluginDir => "--plugin-dir",
        Origin::EnvPath => PLUGIN_PATH_ENV,
        Origin::UserDir => "user data folder",
        Origin::ExeDir => "beside the executable",
    }
}
