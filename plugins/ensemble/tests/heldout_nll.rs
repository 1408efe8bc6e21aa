//! `Ensemble::nll`, the loss the held-out benchmark reads from a fitted
//! state: it falls as training goes on, and refuses rows of another width.

use oodtool_ensemble::Ensemble;
use oodtool_sdk::{testing, Transitions};
use oodtool_tests::heldout::Data;

fn fitted(epochs: usize, d: &Data) -> Ensemble {
    let cfg = format!(r#"{{"members": 3, "width": 16, "epochs": {epochs}, "holdout": 0.0}}"#);
    testing::fit_restored::<Ensemble>(&cfg, &d.train.view(), 1).unwrap()
}

#[test]
fn the_held_out_nll_falls_with_training() {
    let d = Data::new(1024, 4, 2);
    let short = fitted(1, &d).nll(&d.held.view()).unwrap();
    let long = fitted(30, &d).nll(&d.held.view()).unwrap();
    assert!(short.is_finite() && long < short - 0.1, "{short} -> {long}");
}

#[test]
fn the_nll_refuses_rows_of_another_width() {
    let d = Data::new(256, 4, 2);
    let e = fitted(1, &d);
    let (z, u) = (vec![0.0; 5], vec![0.0; 2]);
    let wide = Transitions::new(1, 5, 2, &z, &u, &z).unwrap();
    let err = e.nll(&wide).unwrap_err();
    assert!(err.to_string().contains("fitted on Dz = 4"), "{err}");
}
