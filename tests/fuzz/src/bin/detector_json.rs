//! `detector.json` on arbitrary bytes: the reader's validation, then every
//! threshold it would give.

fn main() {
    let dir = oodtool_fuzz::scratch("detector");
    loop {
        honggfuzz::fuzz!(|data: &[u8]| {
            if std::fs::write(dir.join("detector.json"), data).is_err() {
                return;
            }
            if let Ok(meta) = oodtool::detector::read_meta(&dir) {
                let _ = meta.thresholds();
                let _ = meta.check_calibration(&dir);
                if let Some(c) = &meta.calibration {
                    let _ = c.alphas();
                }
            }
        });
    }
}
