//! The observations carry the state: position and heading can be read back
//! off a frame, and the smallest motions a step can make change it.

use ndarray::Array3;
use oodtool_dubins::render::{
    RenderConfig, Renderer, BACKGROUND, BODY, MARKER, MARKER_OFFSET, OBSTACLE,
};
use oodtool_dubins::sim::{State, ARENA_HALF_WIDTH, DT, U_MAX};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// States whose car is whole inside the image and clear of the obstacle, so
/// every pixel it touches mixes only background, body and marker.
fn clear_states(n: usize, seed: u64) -> Vec<State> {
    let mut rng = StdRng::seed_from_u64(seed);
    let reach = MARKER_OFFSET + 0.1;
    let mut out = Vec::new();
    while out.len() < n {
        let x = rng.gen_range(-ARENA_HALF_WIDTH + reach..ARENA_HALF_WIDTH - reach);
        let y = rng.gen_range(-ARENA_HALF_WIDTH + reach..ARENA_HALF_WIDTH - reach);
        if x.hypot(y) > 0.4 + reach {
            out.push(State::new(x, y, rng.gen_range(-3.2..3.2)));
        }
    }
    out
}

/// A pixel centre `(column, row)` and a weight.
type Weighted = (f64, f64, f64);

/// Body and marker coverage of each pixel. The four colours are affinely
/// independent, so a pixel's mix of them is the solution of
/// `pixel - background = o (OBSTACLE - bg) + b (BODY - bg) + m (MARKER - bg)`.
fn unmix(image: &Array3<u8>) -> (Vec<Weighted>, Vec<Weighted>) {
    let f = |c: [u8; 3]| c.map(f64::from);
    let bg = f(BACKGROUND);
    let columns = [OBSTACLE, BODY, MARKER].map(|c| {
        let c = f(c);
        [c[0] - bg[0], c[1] - bg[1], c[2] - bg[2]]
    });
    let m = |i: usize, j: usize| columns[j][i];
    let det3 = |a: [[f64; 3]; 3]| {
        a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
    };
    let matrix = [0, 1, 2].map(|i| [0, 1, 2].map(|j| m(i, j)));
    let det = det3(matrix);
    assert!(det.abs() > 1e4, "the colours are not independent: {det}");
    let (mut bodies, mut markers) = (Vec::new(), Vec::new());
    let (rows, cols, _) = image.dim();
    for row in 0..rows {
        for column in 0..cols {
            let p = [0, 1, 2].map(|c| f64::from(image[[row, column, c]]) - bg[c]);
            // Cramer's rule for the body and marker weights.
            let weight = |k: usize| {
                let mut a = matrix;
                for i in 0..3 {
                    a[i][k] = p[i];
                }
                det3(a) / det
            };
            let (cx, cy) = (column as f64 + 0.5, row as f64 + 0.5);
            let (b, mk) = (weight(1), weight(2));
            if b > 0.02 {
                bodies.push((cx, cy, b));
            }
            if mk > 0.02 {
                markers.push((cx, cy, mk));
            }
        }
    }
    (bodies, markers)
}

fn centroid(points: &[Weighted]) -> (f64, f64) {
    let w: f64 = points.iter().map(|p| p.2).sum();
    (
        points.iter().map(|p| p.0 * p.2).sum::<f64>() / w,
        points.iter().map(|p| p.1 * p.2).sum::<f64>() / w,
    )
}

fn angle_between(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

#[test]
fn position_and_heading_can_be_read_off_a_frame() {
    for size in [32, 64] {
        let r = Renderer::new(RenderConfig {
            size,
            ..RenderConfig::default()
        })
        .unwrap();
        let (mut worst_px, mut worst_deg) = (0.0f64, 0.0f64);
        for s in clear_states(300, size as u64) {
            let (bodies, markers) = unmix(&r.render(&s));
            let (bc, br) = centroid(&bodies);
            let (mc, mr) = centroid(&markers);
            let (tc, tr) = r.world_to_image(s.x, s.y);
            let error_px = (bc - tc).hypot(br - tr);
            // Rows grow downwards, y upwards.
            let heading = (-(mr - br)).atan2(mc - bc);
            let error_deg = angle_between(heading, s.theta).to_degrees();
            assert!(
                error_px < 0.5,
                "{size} px, {s:?}: position off by {error_px} px"
            );
            assert!(
                error_deg < 5.0,
                "{size} px, {s:?}: heading off by {error_deg} deg"
            );
            worst_px = worst_px.max(error_px);
            worst_deg = worst_deg.max(error_deg);
        }
        eprintln!("{size} px: worst position error {worst_px:.3} px, heading {worst_deg:.2} deg");
    }
}

#[test]
fn the_frame_is_laid_out_top_down() {
    let r = Renderer::new(RenderConfig::default()).unwrap();
    let image = r.render(&State::new(0.0, 1.2, 0.0));
    assert_eq!(image.shape(), &[32, 32, 3]);
    let pixel = |row: usize, column: usize| [0, 1, 2].map(|c| image[[row, column, c]]);
    assert_eq!(pixel(15, 15), OBSTACLE);
    assert_eq!(pixel(31, 0), BACKGROUND);
    // y = 1.2 m is 0.3 m below the top edge: rows 3.2 around, column 16.
    let (bodies, _) = unmix(&image);
    let (c, row) = centroid(&bodies);
    assert!(
        (row - 3.2).abs() < 0.3 && (c - 16.0).abs() < 0.3,
        "{c} {row}"
    );
}

/// Pixels that differ, and the largest difference of a channel.
fn difference(a: &Array3<u8>, b: &Array3<u8>) -> (usize, u8) {
    let mut changed = 0;
    let mut largest = 0;
    let (a, b) = (a.as_slice().unwrap(), b.as_slice().unwrap());
    for (pa, pb) in a.chunks(3).zip(b.chunks(3)) {
        let d = pa
            .iter()
            .zip(pb)
            .map(|(x, y)| x.abs_diff(*y))
            .max()
            .unwrap();
        if d > 0 {
            changed += 1;
            largest = largest.max(d);
        }
    }
    (changed, largest)
}

#[test]
fn the_smallest_step_changes_the_frame() {
    let r = Renderer::new(RenderConfig::default()).unwrap();
    let turn = U_MAX * DT;
    let (mut pixels, mut moved) = (Vec::new(), Vec::new());
    for s in clear_states(500, 9) {
        let before = r.render(&s);
        let turned = r.render(&State {
            theta: s.theta + turn,
            ..s
        });
        let (changed, _) = difference(&before, &turned);
        assert!(
            changed > 0,
            "{s:?}: a turn of {turn} rad left the frame unchanged"
        );
        pixels.push(changed);
        let (changed, _) = difference(&before, &r.render(&s.step(0.0)));
        assert!(changed > 0, "{s:?}: a step left the frame unchanged");
        moved.push(changed);
    }
    for (what, p) in [
        ("a 0.0625 rad turn", &mut pixels),
        ("a 0.05 m step", &mut moved),
    ] {
        p.sort_unstable();
        eprintln!(
            "{what} changes {}..{} pixels (median {})",
            p[0],
            p[p.len() - 1],
            p[p.len() / 2]
        );
    }
}

/// The test part perturbs controls by as little as 0.05 rad/s, a heading
/// change of 0.0025 rad in one step: at 32 px that moves the marker by a
/// hundredth of a pixel, so the smallest levels often leave the next frame
/// unchanged. From 0.25 rad/s on, the default supersampling shows them.
#[test]
fn perturbed_controls_show_in_the_next_frame() {
    let r = Renderer::new(RenderConfig::default()).unwrap();
    let states = clear_states(500, 10);
    for d in [0.05, 0.1, 0.25, 0.5, 1.0] {
        let mut unchanged = 0;
        let mut pixels = Vec::new();
        for s in &states {
            let (changed, _) = difference(&r.render(&s.step(0.0)), &r.render(&s.step(d)));
            unchanged += usize::from(changed == 0);
            pixels.push(changed);
        }
        pixels.sort_unstable();
        eprintln!(
            "du {d} rad/s: next frame unchanged for {unchanged}/500 states, median {} pixels changed",
            pixels[250]
        );
        if d >= 0.25 {
            assert!(
                unchanged <= 5,
                "du {d}: {unchanged} of 500 next frames unchanged"
            );
        }
    }
}
