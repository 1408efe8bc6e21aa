//! Generates the C header from this crate's source into OUT_DIR, where the
//! header test compares it with the committed `include/oodtool.h`.
//! cbindgen is a build dependency so that its features never mix with the
//! workspace's normal dependencies.

use std::path::PathBuf;

fn main() {
    let dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    println!("cargo:rerun-if-changed=src/lib.rs");
    println!("cargo:rerun-if-changed=src/filter.rs");
    println!("cargo:rerun-if-changed=src/observer.rs");
    println!("cargo:rerun-if-changed=src/monitor.rs");
    println!("cargo:rerun-if-changed=cbindgen.toml");
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets it")).join("oodtool.h");
    cbindgen::Builder::new()
        // lib.rs and the modules it declares.
        .with_src(dir.join("src/lib.rs"))
        .with_config(config)
        .generate()
        .expect("cbindgen reads the crate's source")
        .write_to_file(out);
}
