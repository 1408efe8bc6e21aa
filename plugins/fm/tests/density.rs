//! The flow-matching surrogate on data with a known density: a two-component
//! Gaussian mixture of successors, independent of (z, u).

use oodtool_fm::FlowMatching;
use oodtool_sdk::{testing, ErrorKind, Transitions};
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

const DZ: usize = 2;
const DU: usize = 1;
const CENTRES: [[f32; 2]; 2] = [[-2.0, 0.0], [2.0, 0.0]];
const SD: f32 = 0.5;

struct Set {
    n: usize,
    z: Vec<f32>,
    u: Vec<f32>,
    zp: Vec<f32>,
}

impl Set {
    fn mixture(n: usize, shift: f32, seed: u64) -> Set {
        let mut rng = StdRng::seed_from_u64(seed);
        let z = (0..n * DZ).map(|_| rng.sample(StandardNormal)).collect();
        let u = (0..n * DU).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let mut zp = Vec::with_capacity(n * DZ);
        for _ in 0..n {
            let c = CENTRES[rng.gen_range(0..2)];
            zp.push(c[0] + SD * rng.sample::<f32, _>(StandardNormal));
            zp.push(c[1] + shift + SD * rng.sample::<f32, _>(StandardNormal));
        }
        Set { n, z, u, zp }
    }

    fn view(&self) -> Transitions<'_> {
        Transitions::new(self.n, DZ, DU, &self.z, &self.u, &self.zp).unwrap()
    }

    fn concat(&self, o: &Set) -> Set {
        let cat = |a: &[f32], b: &[f32]| a.iter().chain(b).copied().collect();
        Set {
            n: self.n + o.n,
            z: cat(&self.z, &o.z),
            u: cat(&self.u, &o.u),
            zp: cat(&self.zp, &o.zp),
        }
    }

    fn true_nll(&self) -> Vec<f64> {
        let var = f64::from(SD * SD);
        (0..self.n)
            .map(|i| {
                let p: f64 = CENTRES
                    .iter()
                    .map(|c| {
                        let d2 = (0..DZ)
                            .map(|k| (f64::from(self.zp[i * DZ + k]) - f64::from(c[k])).powi(2))
                            .sum::<f64>();
                        0.5 * (-d2 / (2.0 * var)).exp() / (2.0 * std::f64::consts::PI * var)
                    })
                    .sum();
                -p.ln()
            })
            .collect()
    }
}

fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    for (rank, &i) in idx.iter().enumerate() {
        r[i] = rank as f64;
    }
    r
}

fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

fn auroc(id: &[f32], ood: &[f32]) -> f64 {
    let mut wins = 0.0;
    for &o in ood {
        for &i in id {
            wins += if o > i {
                1.0
            } else if o == i {
                0.5
            } else {
                0.0
            };
        }
    }
    wins / (id.len() * ood.len()) as f64
}

const CONFIG: &str =
    r#"{"width": 64, "depth": 3, "epochs": 40, "batch": 128, "learning_rate": 0.002"#;

fn config(extra: &str) -> String {
    format!("{CONFIG}{extra}}}")
}

#[test]
fn proxy_separates_a_shifted_set_and_log_density_ranks_like_the_truth() {
    let train = Set::mixture(3000, 0.0, 1);
    let id = Set::mixture(300, 0.0, 2);
    let ood = Set::mixture(300, 3.0, 3);
    let both = id.concat(&ood);

    let proxy =
        testing::check_roundtrip::<FlowMatching>(&config(""), &train.view(), &both.view(), 5)
            .unwrap();
    let a = auroc(&proxy.scores[..300], &proxy.scores[300..]);
    println!("proxy AUROC against the shifted set: {a:.4}");
    assert!(a > 0.9, "proxy AUROC {a}");

    let exact = testing::check_roundtrip::<FlowMatching>(
        &config(r#", "mode": "log_density""#),
        &train.view(),
        &both.view(),
        5,
    )
    .unwrap();
    let ours: Vec<f64> = exact.scores.iter().map(|&s| f64::from(s)).collect();
    let rho = spearman(&ours, &both.true_nll());
    println!("log-density mode, exact trace: Spearman with the true NLL {rho:.4}");
    assert!(
        rho > 0.9,
        "Spearman correlation of the log-density mode with the true NLL: {rho}"
    );

    let probed = testing::check_roundtrip::<FlowMatching>(
        &config(r#", "mode": "log_density", "probes": 1"#),
        &train.view(),
        &both.view(),
        5,
    )
    .unwrap();
    let ours: Vec<f64> = probed.scores.iter().map(|&s| f64::from(s)).collect();
    let rho = spearman(&ours, &both.true_nll());
    println!("log-density mode, one Hutchinson probe: Spearman {rho:.4}");
    assert!(
        rho > 0.8,
        "Spearman correlation with one Hutchinson probe: {rho}"
    );
}

#[test]
fn scores_do_not_depend_on_the_batch() {
    let train = Set::mixture(400, 0.0, 7);
    let q = Set::mixture(20, 1.0, 8);
    let lib = testing::in_process::<FlowMatching>().unwrap();
    for mode in [r#""proxy""#, r#""log_density""#] {
        let mut s = lib
            .create(&format!(
                r#"{{"width": 16, "epochs": 3, "mode": {mode}, "probes": 1}}"#
            ))
            .unwrap();
        s.fit(&train.view(), 0, &mut oodtool_sdk::NoProgress)
            .unwrap();
        let mut all = vec![0.0; q.n];
        s.score(&q.view(), &mut all).unwrap();
        for (i, &batched) in all.iter().enumerate() {
            let mut one = [0.0];
            s.score(&q.view().slice(i, i + 1), &mut one).unwrap();
            assert_eq!(one[0], batched, "{mode}: query {i}");
        }
    }
}

#[test]
fn bad_config_names_the_key() {
    let lib = testing::in_process::<FlowMatching>().unwrap();
    for (cfg, key) in [
        (r#"{"steps": 0}"#, "steps"),
        (r#"{"width": -1}"#, "width"),
        (r#"{"mode": "exact"}"#, "mode"),
        (r#"{"stepz": 3}"#, "stepz"),
    ] {
        let e = lib.create(cfg).err().unwrap();
        assert_eq!(e.kind, ErrorKind::Config, "{cfg}");
        assert!(e.message.contains(key), "{cfg}: {e}");
    }
}
