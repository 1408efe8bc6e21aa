//! The flow-matching loss on held-out rows after the surrogates benchmark's
//! training (width 256 x 3, 3 epochs of 4096 at batch 256, AdamW 1e-3),
//! beside the JAX reference trained the same way (`oodtool_tests::heldout`
//! says how). `make bench` runs it.

use oodtool_fm::FlowMatching;
use oodtool_sdk::testing;
use oodtool_tests::heldout;

const CONFIG: &str =
    r#"{"width": 256, "depth": 3, "steps": 10, "epochs": 3, "batch": 256, "holdout": 0.0}"#;

fn main() {
    let data = heldout::Data::new(4096, 64, 2);
    let result = heldout::compare(
        &data,
        |d, seed| {
            // Fitted through the ABI, as the host fits it; the loss is read
            // from the saved state.
            let f = testing::fit_restored::<FlowMatching>(CONFIG, &d.train.view(), seed).unwrap();
            f.regression_loss(&d.held.view(), &d.s, &d.eps).unwrap()
        },
        |file, seed| {
            [
                "fm-heldout",
                file,
                &seed.to_string(),
                "256",
                "3",
                "3",
                "256",
            ]
            .map(String::from)
            .to_vec()
        },
    );
    println!("fm held-out loss, 3 seeds: {result}");
}
