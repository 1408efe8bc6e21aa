//! The members' Gaussian NLL on held-out rows after the surrogates
//! benchmark's training (the defaults: 10 members, width 64 x 2; 3 epochs
//! of 4096 at batch 256, AdamW 1e-3), beside the JAX reference trained the
//! same way (`oodtool_tests::heldout` says how). `make bench` runs it.

use oodtool_ensemble::Ensemble;
use oodtool_sdk::testing;
use oodtool_tests::heldout;

const CONFIG: &str = r#"{"epochs": 3, "batch": 256, "holdout": 0.0}"#;

fn main() {
    let data = heldout::Data::new(4096, 64, 2);
    let result = heldout::compare(
        &data,
        |d, seed| {
            // Fitted through the ABI, as the host fits it; the loss is read
            // from the saved state.
            let e = testing::fit_restored::<Ensemble>(CONFIG, &d.train.view(), seed).unwrap();
            e.nll(&d.held.view()).unwrap()
        },
        |file, seed| {
            [
                "ensemble-heldout",
                file,
                &seed.to_string(),
                "64",
                "2",
                "10",
                "3",
                "256",
            ]
            .map(String::from)
            .to_vec()
        },
    );
    println!("ensemble held-out NLL, 3 seeds: {result}");
}
