//! `encode` reads observation files a chunk at a time and writes latent
//! files as it goes: across chunk boundaries it gives what the bundle gives
//! step by step (Markov and recurrent), passes every per-step array
//! through, reads zip64 files over 4 GiB, and its peak memory does not grow
//! with the file.

use std::fs::File;
use std::io::Write;
use std::path::Path;

use ndarray::{Array1, Array2, ArrayD, IxDyn, ShapeBuilder};
use ndarray_npy::{NpzReader, NpzWriter};
use oodtool::world_model::bundle::ObsData;
use oodtool::world_model::{Bundle, BundleOptions};
use oodtool_tests::{model_fixture, oodtool, stderr};
use rand::{rngs::StdRng, Rng, SeedableRng};

fn read_f32(npz: &mut NpzReader<File>, key: &str) -> Array2<f32> {
    npz.by_name(key).unwrap()
}

fn read_i64(npz: &mut NpzReader<File>, key: &str) -> Array1<i64> {
    npz.by_name(key).unwrap()
}

/// Episode ids for `n` steps in runs of seeded random lengths, one of them
/// longer than a chunk (8192 steps) so that an episode spans chunks.
fn episodes(n: usize, rng: &mut StdRng) -> Vec<i64> {
    let mut out = Vec::with_capacity(n);
    let mut id = 0i64;
    while out.len() < n {
        let len = if id == 3 { 9000 } else { rng.gen_range(1..60) };
        out.extend(std::iter::repeat_n(id * 7 + 1, len.min(n - out.len())));
        id += 1;
    }
    out
}

/// The latents the bundle gives one step at a time, each episode from zero
/// state: the reference the streamed encoding must reproduce.
fn stepwise(bundle: &mut Bundle, obs: &[f32], u: &[f32], episode: &[i64]) -> Vec<f32> {
    let (dz, du) = (bundle.dz(), bundle.du());
    let per = obs.len() / episode.len();
    let mut z = vec![0.0f32; episode.len() * dz];
    for i in 0..episode.len() {
        let o = [ObsData::F32(&obs[i * per..(i + 1) * per])];
        let row = if bundle.is_recurrent() {
            let (zp, up) = if i > 0 && episode[i - 1] == episode[i] {
                (
                    z[(i - 1) * dz..i * dz].to_vec(),
                    u[(i - 1) * du..i * du].to_vec(),
                )
            } else {
                (vec![0.0; dz], vec![0.0; du])
            };
            bundle.encode(1, &o, Some((&zp, &up))).unwrap()
        } else {
            bundle.encode(1, &o, None).unwrap()
        };
        z[i * dz..(i + 1) * dz].copy_from_slice(&row);
    }
    z
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn a_streamed_encoding_matches_the_bundle_step_by_step_across_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // mlp with the default chunks (8192 steps); the recurrent rssm, whose
    // default chunk would hold the whole file, capped at 1000 steps a chunk
    // (ragged encoder batches, and the long episode across nine chunks).
    for (fixture, compressed, cap) in [("mlp", false, None), ("rssm", true, Some("1000"))] {
        let bundle_dir = model_fixture(fixture);
        let mut bundle = Bundle::open(&bundle_dir, BundleOptions::default()).unwrap();
        let (dz, du) = (bundle.dz(), bundle.du());
        let n = 20_000;
        let mut rng = StdRng::seed_from_u64(3);
        let episode = episodes(n, &mut rng);
        let obs: Vec<f32> = (0..n * 6).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let u: Vec<f32> = (0..n * du).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let label: Vec<i16> = (0..n).map(|i| (i % 1000) as i16).collect();
        let flags = ArrayD::from_shape_fn(IxDyn(&[n, 2]), |ix| (ix[0] + ix[1]) % 3 == 0);
        let obs_path = d.join(format!("{fixture}_obs.npz"));
        {
            let f = File::create(&obs_path).unwrap();
            let mut w = if compressed {
                NpzWriter::new_compressed(f)
            } else {
                NpzWriter::new(f)
            };
            w.add_array("obs", &Array2::from_shape_vec((n, 6), obs.clone()).unwrap())
                .unwrap();
            w.add_array("u", &Array2::from_shape_vec((n, du), u.clone()).unwrap())
                .unwrap();
            w.add_array("episode", &Array1::from(episode.clone()))
                .unwrap();
            w.add_array("label", &Array1::from(label.clone())).unwrap();
            w.add_array("flags", &flags).unwrap();
            w.add_array("meta.source", &oodtool::npz::meta_text("a test"))
                .unwrap();
            w.finish().unwrap();
        }
        let out = d.join(format!("{fixture}_lat.npz"));
        let mut cmd = std::process::Command::new(oodtool_tests::oodtool_bin());
        cmd.current_dir(d).args([
            "encode",
            "--model",
            bundle_dir.to_str().unwrap(),
            "--obs",
            obs_path.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        if let Some(cap) = cap {
            cmd.env("OODTOOL_ENCODE_CHUNK_STEPS", cap);
        }
        let o = cmd.output().unwrap();
        assert!(o.status.success(), "{fixture}: {}", stderr(&o));

        let want = stepwise(&mut bundle, &obs, &u, &episode);
        let rows: Vec<usize> = (0..n - 1)
            .filter(|&i| episode[i + 1] == episode[i])
            .collect();
        let pick = |v: &[f32], w: usize, shift: usize| -> Vec<f32> {
            rows.iter()
                .flat_map(|&i| v[(i + shift) * w..(i + shift + 1) * w].to_vec())
                .collect()
        };
        let mut lat = NpzReader::new(File::open(&out).unwrap()).unwrap();
        let z = read_f32(&mut lat, "z");
        assert_eq!(z.nrows(), rows.len(), "{fixture}");
        let z = z.as_slice().unwrap().to_vec();
        let tol = 1e-5;
        assert!(max_diff(&z, &pick(&want, dz, 0)) < tol, "{fixture}: z");
        let z_next = read_f32(&mut lat, "z_next");
        assert!(
            max_diff(z_next.as_slice().unwrap(), &pick(&want, dz, 1)) < tol,
            "{fixture}: z_next"
        );
        let u_out = read_f32(&mut lat, "u");
        assert_eq!(u_out.as_slice().unwrap(), &pick(&u, du, 0)[..]);
        let z_pred = read_f32(&mut lat, "z_pred");
        let mut want_pred = Vec::new();
        for c in rows.chunks(777) {
            let zs: Vec<f32> = c
                .iter()
                .flat_map(|&i| want[i * dz..(i + 1) * dz].to_vec())
                .collect();
            let us: Vec<f32> = c
                .iter()
                .flat_map(|&i| u[i * du..(i + 1) * du].to_vec())
                .collect();
            want_pred.extend(bundle.predict(c.len(), &zs, &us).unwrap());
        }
        assert!(
            max_diff(z_pred.as_slice().unwrap(), &want_pred) < tol,
            "{fixture}: z_pred"
        );

        let ep_out = read_i64(&mut lat, "episode");
        let t_out = read_i64(&mut lat, "t");
        for (k, &i) in rows.iter().enumerate() {
            assert_eq!(ep_out[k], episode[i]);
            let start = (0..=i)
                .rev()
                .take_while(|&j| episode[j] == episode[i])
                .last()
                .unwrap();
            assert_eq!(t_out[k], (i - start) as i64, "{fixture}: t of row {i}");
        }
        let label_out: Array1<i16> = lat.by_name("label").unwrap();
        assert!(rows
            .iter()
            .enumerate()
            .all(|(k, &i)| label_out[k] == label[i]));
        let flags_out: ArrayD<bool> = lat.by_name("flags").unwrap();
        assert_eq!(flags_out.shape(), &[rows.len(), 2]);
        assert!(rows.iter().enumerate().all(
            |(k, &i)| flags_out[[k, 1]] == flags[[i, 1]] && flags_out[[k, 0]] == flags[[i, 0]]
        ));
        let meta: Array1<u8> = lat.by_name("meta.source").unwrap();
        assert_eq!(meta.to_vec(), b"a test");
    }
}

#[test]
fn corrupt_and_fortran_ordered_entries_are_refused_naming_the_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mlp = model_fixture("mlp");
    // Larger than the 4 KiB of each entry that is read when the file opens.
    let n = 1024;
    let write = |path: &Path, fortran: bool| {
        let mut w = NpzWriter::new(File::create(path).unwrap());
        let obs = Array2::from_shape_fn((n, 6).set_f(fortran), |(i, j)| (i * 6 + j) as f32 * 0.01);
        w.add_array("obs", &obs).unwrap();
        w.add_array("u", &Array2::<f32>::zeros((n, 2))).unwrap();
        w.add_array("episode", &Array1::<i64>::zeros(n)).unwrap();
        w.finish().unwrap();
    };
    let encode = |name: &str| {
        oodtool(
            d,
            &[
                "encode",
                "--model",
                mlp.to_str().unwrap(),
                "--obs",
                name,
                "--out",
                "lat.npz",
            ],
        )
    };
    write(&d.join("fortran.npz"), true);
    let o = encode("fortran.npz");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("fortran.npz")
            && stderr(&o).contains("key `obs`")
            && stderr(&o).contains("Fortran order"),
        "{}",
        stderr(&o)
    );

    // One flipped bit in the observations' data: the checksum catches it.
    write(&d.join("corrupt.npz"), false);
    let mut bytes = std::fs::read(d.join("corrupt.npz")).unwrap();
    let at = bytes.windows(7).position(|w| w == b"obs.npy").unwrap();
    bytes[at + 7 + 4096] ^= 0x10;
    File::create(d.join("corrupt.npz"))
        .unwrap()
        .write_all(&bytes)
        .unwrap();
    let o = encode("corrupt.npz");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("corrupt.npz") && stderr(&o).contains("checksum"),
        "{}",
        stderr(&o)
    );
    assert!(!d.join("lat.npz").exists());
    let left: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .flatten()
        .map(|e| e.file_name())
        .collect();
    assert_eq!(left.len(), 2, "nothing else is left behind: {left:?}");
}

/// Runs oodtool; returns its exit status, its peak resident memory in bytes
/// and its stderr. The peak is the kernel's VmHWM of the oodtool process
/// itself, polled every 10 ms while it runs. `ru_maxrss` would not do: a
/// child spawned from this process carries this process's own peak across
/// its exec, and the tests running beside this one move that.
fn run_measured(cwd: &Path, args: &[&str]) -> (std::process::ExitStatus, u64, String) {
    let mut child = std::process::Command::new(oodtool_tests::oodtool_bin())
        .current_dir(cwd)
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr_pipe = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stderr_pipe, &mut s).unwrap();
        s
    });
    let proc_status = format!("/proc/{}/status", child.id());
    let mut peak = 0u64;
    let status = loop {
        if let Ok(text) = std::fs::read_to_string(&proc_status) {
            // Only once it is oodtool: before its exec the child still
            // shares this process's memory.
            let field = |name: &str| {
                text.lines()
                    .find_map(|l| l.strip_prefix(name))
                    .map(str::trim)
            };
            if field("Name:") == Some("oodtool") {
                if let Some(kb) = field("VmHWM:")
                    .and_then(|v| v.trim_end_matches("kB").trim().parse::<u64>().ok())
                {
                    peak = peak.max(kb * 1024);
                }
            }
        }
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    assert!(peak > 0, "no reading of the child's memory");
    (status, peak, reader.join().unwrap())
}

const IMAGE: usize = 32 * 32 * 3;
const POOL: usize = 257;
const EPISODE: usize = 50;

/// An observation file for the Dubins bundles: `n` uint8 images drawn from
/// a pool of `POOL`, written with the zip crate itself (zip64 when large),
/// not with oodtool's writer.
fn write_images(path: &Path, n: usize, pool: &[u8]) {
    fn npy(descr: &str, shape: &str) -> Vec<u8> {
        let mut dict =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({shape}), }}");
        while (dict.len() + 11) % 64 != 0 {
            dict.push(' ');
        }
        dict.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend((dict.len() as u16).to_le_bytes());
        b.extend(dict.as_bytes());
        b
    }
    let mut z = zip::ZipWriter::new(std::io::BufWriter::with_capacity(
        1 << 22,
        File::create(path).unwrap(),
    ));
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .large_file(true);
    z.start_file("image.npy", opts).unwrap();
    z.write_all(&npy("|u1", &format!("{n}, 32, 32, 3")))
        .unwrap();
    for r in 0..n {
        let k = r % POOL;
        z.write_all(&pool[k * IMAGE..(k + 1) * IMAGE]).unwrap();
    }
    z.start_file("u.npy", opts).unwrap();
    z.write_all(&npy("<f4", &format!("{n}, 1"))).unwrap();
    for r in 0..n {
        z.write_all(&control(r).to_le_bytes()).unwrap();
    }
    z.start_file("episode.npy", opts).unwrap();
    z.write_all(&npy("<i8", &format!("{n},"))).unwrap();
    for r in 0..n {
        z.write_all(&((r / EPISODE) as i64).to_le_bytes()).unwrap();
    }
    z.finish().unwrap();
}

fn control(r: usize) -> f32 {
    ((r * 37) % 251) as f32 / 100.0 - 1.25
}

#[test]
fn encode_reads_a_zip64_file_over_4_gib_in_the_memory_of_a_1_gib_one() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let model = oodtool_tests::workspace_root().join("models/dubins/lam10_zu4");
    let mut rng = StdRng::seed_from_u64(11);
    let pool: Vec<u8> = (0..POOL * IMAGE).map(|_| rng.gen()).collect();
    let mut bundle = Bundle::open(&model, BundleOptions::default()).unwrap();
    let pool_z = bundle.encode(POOL, &[ObsData::U8(&pool)], None).unwrap();
    let dz = bundle.dz();

    let mut peaks = Vec::new();
    // 1.0 GiB and 4.4 GiB of images.
    for n in [350_000usize, 1_540_000] {
        let obs = d.join("obs.npz");
        write_images(&obs, n, &pool);
        let size = std::fs::metadata(&obs).unwrap().len();
        let (status, peak, err) = run_measured(
            d,
            &[
                "encode",
                "--model",
                model.to_str().unwrap(),
                "--obs",
                "obs.npz",
                "--out",
                "lat.npz",
            ],
        );
        assert!(status.success(), "{n} steps: {err}");
        peaks.push((size, peak));

        // Every latent is its pool image's, wherever its chunk began.
        let mut lat = NpzReader::new(File::open(d.join("lat.npz")).unwrap()).unwrap();
        let z = read_f32(&mut lat, "z");
        let z_next = read_f32(&mut lat, "z_next");
        let u = read_f32(&mut lat, "u");
        let t = read_i64(&mut lat, "t");
        let episodes = n.div_ceil(EPISODE);
        assert_eq!(z.nrows(), n - episodes);
        let mut worst = 0.0f32;
        for (k, row) in z.outer_iter().enumerate() {
            let r = (k / (EPISODE - 1)) * EPISODE + k % (EPISODE - 1);
            assert_eq!(t[k] as usize, r % EPISODE);
            assert_eq!(u[[k, 0]], control(r));
            let (a, b) = (r % POOL, (r + 1) % POOL);
            worst = worst
                .max(max_diff(
                    row.as_slice().unwrap(),
                    &pool_z[a * dz..(a + 1) * dz],
                ))
                .max(max_diff(
                    z_next.row(k).as_slice().unwrap(),
                    &pool_z[b * dz..(b + 1) * dz],
                ));
        }
        assert!(worst < 1e-5, "{n} steps: latents differ by {worst}");
        std::fs::remove_file(obs).unwrap();
        std::fs::remove_file(d.join("lat.npz")).unwrap();
    }
    let (small, big) = (peaks[0], peaks[1]);
    assert!(
        big.0 > 1 << 32,
        "the large file is over 4 GiB: {} bytes",
        big.0
    );
    let ratio = big.1 as f64 / small.1 as f64;
    eprintln!(
        "peak RSS: {:.0} MB for {:.2} GB, {:.0} MB for {:.2} GB (ratio {ratio:.3})",
        small.1 as f64 / 1e6,
        small.0 as f64 / 1e9,
        big.1 as f64 / 1e6,
        big.0 as f64 / 1e9
    );
    assert!(
        (ratio - 1.0).abs() <= 0.10,
        "peak RSS {small:?} against {big:?}"
    );
}

/// An observation file for a float-observation fixture: `n` steps in one
/// episode, an int64 `label` per step, and whatever else `extra` adds.
fn float_obs(path: &Path, n: usize, extra: impl FnOnce(&mut NpzWriter<File>)) {
    let mut w = NpzWriter::new(File::create(path).unwrap());
    w.add_array(
        "obs",
        &Array2::from_shape_fn((n, 6), |(i, j)| ((i * 6 + j) % 97) as f32 * 0.02),
    )
    .unwrap();
    w.add_array("u", &Array2::<f32>::zeros((n, 2))).unwrap();
    w.add_array("episode", &Array1::<i64>::zeros(n)).unwrap();
    w.add_array("label", &Array1::from_shape_fn(n, |i| i as i64 * 3))
        .unwrap();
    extra(&mut w);
    w.finish().unwrap();
}

#[test]
fn sampled_successors_carry_their_rows_and_a_passthrough_entry_is_checksummed_to_its_end() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let noisy = model_fixture("noisy");
    // 4097 steps in one episode: the last transition is row 4095, so the
    // passthrough rows picked end a row before the entry does.
    let n = 4097;
    float_obs(&d.join("obs.npz"), n, |_| {});
    let encode = |obs: &str| {
        oodtool(
            d,
            &[
                "encode",
                "--model",
                noisy.to_str().unwrap(),
                "--obs",
                obs,
                "--out",
                "lat.npz",
                "--samples",
                "3",
            ],
        )
    };
    let o = encode("obs.npz");
    assert!(o.status.success(), "{}", stderr(&o));
    let mut lat = NpzReader::new(File::open(d.join("lat.npz")).unwrap()).unwrap();
    let label = read_i64(&mut lat, "label");
    let sample = read_i64(&mut lat, "sample");
    assert_eq!(label.len(), (n - 1) * 3);
    for (k, (&l, &s)) in label.iter().zip(&sample).enumerate() {
        assert_eq!((l, s), ((k / 3) as i64 * 3, (k % 3) as i64));
    }

    // A flipped bit in the label entry's last row, which no transition uses.
    let mut bytes = std::fs::read(d.join("obs.npz")).unwrap();
    let at = bytes.windows(9).position(|w| w == b"label.npy").unwrap();
    let last = at + 9 + 128 + (n - 1) * 8;
    bytes[last] ^= 0x01;
    File::create(d.join("bad.npz"))
        .unwrap()
        .write_all(&bytes)
        .unwrap();
    std::fs::remove_file(d.join("lat.npz")).unwrap();
    let o = encode("bad.npz");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("key `label`") && stderr(&o).contains("checksum"),
        "{}",
        stderr(&o)
    );
    assert!(!d.join("lat.npz").exists());
}

#[test]
fn shapes_pass_through_whole_and_what_is_not_per_step_is_left_out_whatever_its_order() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let mlp = model_fixture("mlp");
    let n = 300;
    float_obs(&d.join("obs.npz"), n, |w| {
        w.add_array("empty", &Array2::<f32>::zeros((n, 0))).unwrap();
        // Not per step, and Fortran-ordered: left out, as before.
        w.add_array(
            "calib",
            &Array2::from_shape_fn((3, 4).f(), |(i, j)| (i + j) as f64),
        )
        .unwrap();
        w.add_array("meta.scalar", &ndarray::arr0(7u8)).unwrap();
        w.add_array("meta.grid", &Array2::<u8>::zeros((3, 0)))
            .unwrap();
    });
    let o = oodtool(
        d,
        &[
            "encode",
            "--model",
            mlp.to_str().unwrap(),
            "--obs",
            "obs.npz",
            "--out",
            "lat.npz",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let mut lat = NpzReader::new(File::open(d.join("lat.npz")).unwrap()).unwrap();
    let names = lat.names().unwrap();
    assert!(!names.iter().any(|k| k == "calib"), "{names:?}");
    let empty: ArrayD<f32> = lat.by_name("empty").unwrap();
    assert_eq!(empty.shape(), &[n - 1, 0]);
    let scalar: ArrayD<u8> = lat.by_name("meta.scalar").unwrap();
    assert_eq!((scalar.shape(), scalar.iter().next()), (&[][..], Some(&7)));
    let grid: ArrayD<u8> = lat.by_name("meta.grid").unwrap();
    assert_eq!(grid.shape(), &[3, 0]);
}
