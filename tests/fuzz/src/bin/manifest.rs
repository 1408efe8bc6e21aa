//! A bundle's manifest on arbitrary bytes, with the linear fixture's graphs
//! beside it: the manifest's own checks, then its checks against the graphs.

use oodtool::world_model::{Bundle, BundleOptions};

fn main() {
    let dir = oodtool_fuzz::scratch("manifest");
    for f in ["encoder.onnx", "dynamics.onnx", "jvp.onnx"] {
        std::fs::copy(oodtool_fuzz::fixture("linear").join(f), dir.join(f))
            .expect("fixture graphs");
    }
    loop {
        honggfuzz::fuzz!(|data: &[u8]| {
            if std::fs::write(dir.join("bundle.json"), data).is_err() {
                return;
            }
            let _ = Bundle::open(&dir, BundleOptions::default());
        });
    }
}
