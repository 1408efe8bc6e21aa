//! The arrays of one part of the data set, one row per step, the steps of an
//! episode consecutive.

use ndarray::{Array1, Array2, Array3, Array4, Array5};

use crate::dataset::Episode;
use crate::render::Renderer;
use crate::sim::{wrap_angle, World, U_MAX};

/// What the test part adds for the perturbation analysis.
#[derive(Debug, Clone)]
pub struct Perturbations {
    /// `[P]`, rad/s.
    pub du_levels: Array1<f32>,
    /// `[N, P, 1]`.
    pub u_perturbed: Array3<f32>,
    /// `[N, H, W, 3]`: the next observation under the applied control.
    pub image_next: Array4<u8>,
    /// `[N, P, H, W, 3]`: the next observation under each perturbed control.
    pub image_next_perturbed: Array5<u8>,
}

#[derive(Debug, Clone)]
pub struct SplitArrays {
    /// `[N, H, W, 3]`.
    pub image: Array4<u8>,
    /// `[N, 1]`, the control applied at this step.
    pub u: Array2<f32>,
    pub episode: Array1<i64>,
    pub t: Array1<i64>,
    /// `[N, 3]`: x, y and the heading wrapped into `[-pi, pi)`.
    pub state: Array2<f32>,
    pub expert: Array1<i64>,
    pub near: Array1<i64>,
    pub perturbations: Option<Perturbations>,
}

impl SplitArrays {
    pub fn steps(&self) -> usize {
        self.u.nrows()
    }
}

/// `u + d`, or `u - d` when that would leave the admissible range, so every
/// perturbed control is one the car could have been given.
pub fn perturbed_control(u: f64, d: f64) -> f64 {
    if u + d <= U_MAX {
        u + d
    } else {
        u - d
    }
}

/// Lays out the given episodes (in the order given) as rows, rendering each
/// observation; with `du_levels`, adds the test part's perturbations, each
/// perturbed successor stepped in `world`.
pub fn build(
    episodes: &[&Episode],
    world: &World,
    renderer: &Renderer,
    near_radius: f64,
    du_levels: Option<&[f64]>,
) -> SplitArrays {
    let n: usize = episodes.iter().map(|e| e.len()).sum();
    let size = renderer.size();
    let frame = renderer.frame_len();
    let mut image = vec![0u8; n * frame];
    let mut u = Vec::with_capacity(n);
    let mut episode = Vec::with_capacity(n);
    let mut t = Vec::with_capacity(n);
    let mut state = Vec::with_capacity(3 * n);
    let mut expert = Vec::with_capacity(n);
    let mut near = Vec::with_capacity(n);
    let mut row = 0;
    for e in episodes {
        for (step, (s, (&control, &by_expert))) in e
            .states
            .iter()
            .zip(e.controls.iter().zip(&e.expert))
            .enumerate()
        {
            renderer.render_into(s, &mut image[row * frame..(row + 1) * frame]);
            u.push(control as f32);
            episode.push(e.id as i64);
            t.push(step as i64);
            state.extend([s.x as f32, s.y as f32, wrap_angle(s.theta) as f32]);
            expert.push(i64::from(by_expert));
            near.push(i64::from(s.distance_to_origin() <= near_radius));
            row += 1;
        }
    }
    let perturbations = du_levels.map(|levels| perturb(episodes, world, renderer, levels, n));
    SplitArrays {
        image: Array4::from_shape_vec((n, size, size, 3), image).expect("n frames"),
        u: Array2::from_shape_vec((n, 1), u).expect("n controls"),
        episode: Array1::from(episode),
        t: Array1::from(t),
        state: Array2::from_shape_vec((n, 3), state).expect("n states"),
        expert: Array1::from(expert),
        near: Array1::from(near),
        perturbations,
    }
}

fn perturb(
    episodes: &[&Episode],
    world: &World,
    renderer: &Renderer,
    levels: &[f64],
    n: usize,
) -> Perturbations {
    let size = renderer.size();
    let frame = renderer.frame_len();
    let p = levels.len();
    let mut u_perturbed = Vec::with_capacity(n * p);
    let mut image_next = vec![0u8; n * frame];
    let mut image_next_perturbed = vec![0u8; n * p * frame];
    let mut row = 0;
    for e in episodes {
        for (i, &control) in e.controls.iter().enumerate() {
            renderer.render_into(
                &e.states[i + 1],
                &mut image_next[row * frame..(row + 1) * frame],
            );
            for (k, &d) in levels.iter().enumerate() {
                let perturbed = perturbed_control(control, d);
                u_perturbed.push(perturbed as f32);
                let at = (row * p + k) * frame;
                renderer.render_into(
                    &world.step(&e.states[i], perturbed),
                    &mut image_next_perturbed[at..at + frame],
                );
            }
            row += 1;
        }
    }
    Perturbations {
        du_levels: levels.iter().map(|&d| d as f32).collect(),
        u_perturbed: Array3::from_shape_vec((n, p, 1), u_perturbed).expect("n * p controls"),
        image_next: Array4::from_shape_vec((n, size, size, 3), image_next).expect("n frames"),
        image_next_perturbed: Array5::from_shape_vec((n, p, size, size, 3), image_next_perturbed)
            .expect("n * p frames"),
    }
}
