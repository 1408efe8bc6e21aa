//! Shared pieces of the fuzz targets.

use std::path::{Path, PathBuf};

/// A scratch folder for one target, in memory where the machine has
/// `/dev/shm`, reused for every input.
pub fn scratch(target: &str) -> PathBuf {
    let base = if Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("oodtool-fuzz-{target}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// The repository's model fixtures.
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../models/fixtures")
        .join(name)
}

use oodtool::scoring::{nonfinite_rows, score_all};
use oodtool::NoReport;
use oodtool_sdk::{NoProgress, PluginLibrary, SurrogateInstance, Transitions};

/// The plugin's `load(state)` on every input, under `config` (a state is
/// read against the config it was saved under); a state that loads is
/// then scored. One plugin per target: each links one plugin crate.
pub fn fuzz_state(lib: &PluginLibrary, config: &str) -> ! {
    let (z, u) = (vec![0.5f32; 3 * 4], vec![0.1f32; 3 * 2]);
    loop {
        honggfuzz::fuzz!(|data: &[u8]| {
            let Ok(mut inst) = lib.create(config) else {
                return;
            };
            if inst.load(data).is_ok() {
                if let Ok(t) = Transitions::new(3, 4, 2, &z, &u, &z) {
                    let mut out = [0.0f32; 3];
                    let _ = inst.score(&t, &mut out);
                }
            }
        });
    }
}

const DZ: usize = 4;
const DU: usize = 2;

fn fitted(lib: &PluginLibrary, config: &str) -> SurrogateInstance {
    let n = 256;
    let z: Vec<f32> = (0..n * DZ)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    let u: Vec<f32> = (0..n * DU)
        .map(|i| ((i * 13 % 17) as f32 / 8.5) - 1.0)
        .collect();
    let t = Transitions::new(n, DZ, DU, &z, &u, &z).expect("train");
    let mut inst = lib.create(config).expect("config");
    inst.fit(&t, 0, &mut NoProgress).expect("fit");
    inst
}

/// `score_all` on a fitted instance with arbitrary f32 rows (little-endian,
/// Dz = 4, Du = 2, z then u then z_pred): every row scores a number or is
/// marked failed, never NaN unmarked, never a panic.
pub fn fuzz_score(lib: &PluginLibrary, config: &str) -> ! {
    let mut inst = fitted(lib, config);
    let width = 2 * DZ + DU;
    loop {
        honggfuzz::fuzz!(|data: &[u8]| {
            let values: Vec<f32> = data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            let n = (values.len() / width).min(64);
            if n == 0 {
                return;
            }
            let rows = &values[..n * width];
            let part = |a: usize, b: usize| -> Vec<f32> {
                rows.chunks_exact(width)
                    .flat_map(|r| r[a..b].to_vec())
                    .collect()
            };
            let (z, u, zp) = (part(0, DZ), part(DZ, DZ + DU), part(DZ + DU, width));
            let t = Transitions::new(n, DZ, DU, &z, &u, &zp).expect("shapes");
            let scored = score_all(&mut inst, &t, &nonfinite_rows(&t), &NoReport);
            for (k, s) in scored.scores.iter().enumerate() {
                assert!(
                    scored.failed[k] || !s.is_nan(),
                    "row {k} scored NaN without failing"
                );
            }
        });
    }
}

/// The configs of the seed states in `corpus/state_*`.
pub const FM_CONFIG: &str = r#"{"width": 16, "depth": 1, "epochs": 2, "threads": 1}"#;
pub const ENSEMBLE_CONFIG: &str =
    r#"{"width": 16, "depth": 1, "epochs": 2, "members": 2, "threads": 1}"#;
