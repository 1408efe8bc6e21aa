//! The in-memory path to a filter: demonstrations from the Dubins generator,
//! encoded by the world model into latent transitions, and a kNN detector
//! fitted on one part of the episodes and calibrated on the rest.

use std::path::Path;

use anyhow::{Context, Result};
use oodtool::filter::{FitSpec, PluginSearch};
use oodtool::world_model::bundle::ObsData;
use oodtool::world_model::Bundle;
use oodtool::{Alpha, Filter, FilterOptions};
use oodtool_dubins::dataset::{generate_episodes, Episode};
use oodtool_dubins::render::Renderer;
use oodtool_dubins::GenerateConfig;
use oodtool_sdk::Transitions;

/// Latent transitions (z, u, F(z, u)), row-major.
#[derive(Default)]
pub struct Latents {
    pub n: usize,
    pub z: Vec<f32>,
    pub u: Vec<f32>,
    z_pred: Vec<f32>,
}

impl Latents {
    fn view(&self, dz: usize, du: usize) -> Result<Transitions<'_>> {
        Ok(Transitions::new(
            self.n,
            dz,
            du,
            &self.z,
            &self.u,
            &self.z_pred,
        )?)
    }
}

/// Encodes every step of the episodes and predicts its successor with the
/// bundle's dynamics: the detector scores predicted successors, so it must
/// learn from the model's own predictions, not from the next frames. A
/// Markov encoder takes an episode in one batch; a recurrent one steps
/// through it from a zero state, as the filter's observer does in the loop.
pub fn encode(bundle: &mut Bundle, renderer: &Renderer, episodes: &[Episode]) -> Result<Latents> {
    let mut out = Latents::default();
    let frame_len = renderer.frame_len();
    for episode in episodes {
        let n = episode.len();
        // `states` holds one more state than `controls`: the last successor,
        // which no transition starts from.
        let mut frames = vec![0u8; n * frame_len];
        for (state, frame) in episode
            .states
            .iter()
            .zip(frames.chunks_exact_mut(frame_len))
        {
            renderer.render_into(state, frame);
        }
        let u: Vec<f32> = episode.controls.iter().map(|&u| u as f32).collect();
        let z = if bundle.is_recurrent() {
            filter_episode(bundle, &frames, frame_len, &u)?
        } else {
            bundle.encode(n, &[ObsData::U8(&frames)], None)?
        };
        let z_pred = bundle.predict(n, &z, &u)?;
        out.n += n;
        out.z.extend(z);
        out.u.extend(u);
        out.z_pred.extend(z_pred);
    }
    Ok(out)
}

/// A recurrent encoder's latents for the frames of one episode, each step
/// fed the previous latent and control (zero at the first step).
fn filter_episode(
    bundle: &mut Bundle,
    frames: &[u8],
    frame_len: usize,
    u: &[f32],
) -> Result<Vec<f32>> {
    let (dz, du) = (bundle.dz(), bundle.du());
    let mut z = Vec::with_capacity(u.len() / du * dz);
    let mut z_prev = vec![0.0f32; dz];
    let mut u_prev = vec![0.0f32; du];
    for (frame, u_t) in frames.chunks_exact(frame_len).zip(u.chunks_exact(du)) {
        z_prev = bundle.encode(1, &[ObsData::U8(frame)], Some((&z_prev, &u_prev)))?;
        u_prev.copy_from_slice(u_t);
        z.extend_from_slice(&z_prev);
    }
    Ok(z)
}

/// Generates `episodes` demonstrations and encodes them with `bundle`: the
/// first 80 % to fit on, the rest to calibrate on.
pub fn demonstrations(
    bundle: &mut Bundle,
    renderer: &Renderer,
    episodes: usize,
    seed: u64,
) -> Result<(Latents, Latents)> {
    let config = GenerateConfig {
        seed,
        episodes,
        render: renderer.config(),
        ..GenerateConfig::default()
    };
    let demos = generate_episodes(&config)?.episodes;
    // Episodes are drawn independently, so cutting the list splits by
    // episode: no calibration step has a near-duplicate neighbour in the
    // training set, which would make tau too small.
    let cut = demos.len() * 4 / 5;
    let train = encode(bundle, renderer, &demos[..cut])?;
    let calibration = encode(bundle, renderer, &demos[cut..])?;
    Ok((train, calibration))
}

/// Fits `surrogate` (its defaults) on `train` and calibrates it at `alphas`
/// on `calibration`, loading the plugin from `plugin_dir` only.
#[allow(clippy::too_many_arguments)]
pub fn fit_on(
    bundle: Bundle,
    plugin_dir: &Path,
    surrogate: &str,
    train: &Latents,
    calibration: &Latents,
    seed: u64,
    alphas: &[Alpha],
    options: &FilterOptions,
) -> Result<Filter> {
    // Only the given folder: a planner should know exactly which plugin
    // binary it runs.
    let registry = PluginSearch::Dirs(vec![plugin_dir.to_owned()]).registry(false);
    let lib = registry.get(surrogate).with_context(|| {
        format!(
            "looking for the {surrogate} plugin in {} (build it with `cargo build --workspace`, or pass --plugin-dir)",
            plugin_dir.display()
        )
    })?;
    let (dz, du) = (bundle.dz(), bundle.du());
    let spec = FitSpec {
        config: "{}",
        seed,
        train: train.view(dz, du)?,
        calibration: calibration.view(dz, du)?,
        alphas,
    };
    Ok(Filter::fit(bundle, lib, spec, options)?)
}

/// Generates `episodes` demonstrations, fits a kNN detector on the first
/// 80 % of them and calibrates it at `alpha` on the remaining 20 %.
pub fn fit_filter(
    mut bundle: Bundle,
    renderer: &Renderer,
    plugin_dir: &Path,
    episodes: usize,
    seed: u64,
    alpha: Alpha,
    options: &FilterOptions,
) -> Result<Filter> {
    let (train, calibration) = demonstrations(&mut bundle, renderer, episodes, seed)?;
    println!(
        "demonstrations: {episodes} episodes -> {} training, {} calibration transitions",
        train.n, calibration.n
    );
    fit_on(
        bundle,
        plugin_dir,
        "knn",
        &train,
        &calibration,
        seed,
        &[alpha],
        options,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use oodtool::world_model::encode::encode_observations;
    use oodtool::world_model::BundleOptions;
    use oodtool::NoReport;
    use oodtool_dubins::dataset::split_episodes;
    use oodtool_dubins::render::RenderConfig;
    use oodtool_dubins::write_dataset;

    /// The planner encodes its demonstrations step by step in memory; `oodtool
    /// encode` batches a file's episodes. Both must give the same latents, or a
    /// filter fitted here would not be the one the CLI calibrates.
    #[test]
    fn a_recurrent_bundle_encodes_demonstrations_as_oodtool_encode_does() {
        let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/dubins/rssm_long");
        let mut bundle = Bundle::open(&model, BundleOptions::default()).unwrap();
        assert!(bundle.is_recurrent());
        let renderer = Renderer::new(RenderConfig::default()).unwrap();
        let config = GenerateConfig {
            seed: 3,
            episodes: 10,
            render: renderer.config(),
            ..GenerateConfig::default()
        };
        let dir = tempfile::tempdir().unwrap();
        write_dataset(dir.path(), &config).unwrap();
        let drawn = generate_episodes(&config).unwrap().episodes;
        let train = &split_episodes(drawn.len(), config.seed)[0];
        let episodes: Vec<Episode> = train.iter().map(|&i| drawn[i].clone()).collect();

        let ours = encode(&mut bundle, &renderer, &episodes).unwrap();
        let (cli, _) =
            encode_observations(&mut bundle, &dir.path().join("train.npz"), &NoReport).unwrap();
        let dz = bundle.dz();
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4);
        // A file's transitions leave out each episode's last step, which has
        // no successor in it.
        let (mut row, mut k) = (0, 0);
        for e in &episodes {
            for t in 0..e.len() {
                if t + 1 < e.len() {
                    let (ours_at, cli_at) = (row * dz..(row + 1) * dz, k * dz..(k + 1) * dz);
                    assert!(
                        close(&ours.z[ours_at.clone()], &cli.z[cli_at.clone()]),
                        "z at {row}"
                    );
                    assert!(
                        close(&ours.z_pred[ours_at], &cli.z_pred[cli_at]),
                        "z_pred at {row}"
                    );
                    k += 1;
                }
                row += 1;
            }
        }
        assert_eq!((k, row), (cli.rows.len(), ours.n));
        assert!(k > 100, "{k} transitions");
    }
}
