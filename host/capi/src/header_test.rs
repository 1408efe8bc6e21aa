//! The committed header is what cbindgen makes of the source today (the
//! build script writes it to OUT_DIR). `OODTOOL_BLESS=1 cargo test -p
//! oodtool-capi` rewrites the committed one.

#[test]
fn the_committed_header_is_current() {
    let generated = include_str!(concat!(env!("OUT_DIR"), "/oodtool.h"));
    let header = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("include/oodtool.h");
    if std::env::var_os("OODTOOL_BLESS").is_some() {
        std::fs::write(&header, generated).unwrap();
    }
    let committed = std::fs::read_to_string(&header).unwrap_or_default();
    assert!(
        committed == generated,
        "include/oodtool.h is stale: run `OODTOOL_BLESS=1 cargo test -p oodtool-capi` and commit it"
    );
}
