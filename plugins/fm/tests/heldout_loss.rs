//! `FlowMatching::regression_loss`, the loss the held-out benchmark reads
//! from a fitted state: it falls as training goes on, and refuses inputs of
//! the wrong shape.

use oodtool_fm::FlowMatching;
use oodtool_sdk::{testing, Surrogate};
use oodtool_tests::heldout::Data;

fn loss_after(epochs: usize, d: &Data) -> f64 {
    let cfg = format!(r#"{{"width": 32, "depth": 2, "epochs": {epochs}, "holdout": 0.0}}"#);
    let f = testing::fit_restored::<FlowMatching>(&cfg, &d.train.view(), 1).unwrap();
    f.regression_loss(&d.held.view(), &d.s, &d.eps).unwrap()
}

#[test]
fn the_held_out_loss_falls_with_training() {
    let d = Data::new(1024, 4, 2);
    let (short, long) = (loss_after(1, &d), loss_after(20, &d));
    // Untrained, the loss is near E (eps - y)^2 = 2 per value.
    assert!(short.is_finite() && long < 0.9 * short, "{short} -> {long}");
}

#[test]
fn a_loss_needs_one_time_and_dz_noise_values_a_row() {
    let d = Data::new(256, 4, 2);
    let cfg = r#"{"width": 8, "depth": 1, "epochs": 1}"#;
    let unfitted = FlowMatching::new(oodtool_sdk::parse_config(cfg).unwrap()).unwrap();
    let e = unfitted
        .regression_loss(&d.held.view(), &d.s, &d.eps)
        .unwrap_err();
    assert!(e.to_string().contains("not been fitted"), "{e}");
    let f = testing::fit_restored::<FlowMatching>(cfg, &d.train.view(), 0).unwrap();
    let e = f
        .regression_loss(&d.held.view(), &d.s[1..], &d.eps)
        .unwrap_err();
    assert!(
        e.to_string().contains("one time and Dz noise values a row"),
        "{e}"
    );
    assert!(f.regression_loss(&d.held.view(), &d.s, &d.eps).is_ok());
}
