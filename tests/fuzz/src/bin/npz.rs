//! The npz reader and the transition-file loader on arbitrary bytes.

use oodtool::npz::Npz;
use oodtool::TransitionSet;

fn main() {
    let dir = oodtool_fuzz::scratch("npz");
    let path = dir.join("data.npz");
    loop {
        honggfuzz::fuzz!(|data: &[u8]| {
            if std::fs::write(&path, data).is_err() {
                return;
            }
            if let Ok(mut npz) = Npz::open(&path) {
                for name in npz.names().to_vec() {
                    let _ = npz.matrix_f32(&name);
                    let _ = npz.vector_i64(&name);
                    let _ = npz.meta(&name);
                }
            }
            let _ = TransitionSet::load(&path);
        });
    }
}
