//! Everything the report measures with one model: the control-Jacobian norm
//! over the training pairs (the heat map) and the test pairs, the one-step
//! latent prediction error E_z, and the response curves.

use serde::Serialize;

use super::data::Split;
use super::error::{ReportError, Result};
use super::model::{encode_rows, jacobian_all, predict_all, LatentModel};
use super::response::{self, squared_distances, Level, NearFar, Stats};

#[derive(Debug, Clone, Serialize)]
pub struct Measures {
    pub dz: usize,
    /// Per training transition used: position, `near` and `||J_u F||^2`,
    /// the heat map's samples.
    #[serde(skip)]
    pub train_xy: Vec<[f32; 2]>,
    #[serde(skip)]
    pub train_jac: Vec<f64>,
    pub jac_train: NearFar<Stats>,
    pub jac_test: NearFar<Stats>,
    /// `||F(enc(o_t), u_t) - enc(o_{t+1})||^2` over the test transitions:
    /// the prior against the posterior, summed over latent dimensions.
    pub ez: Option<Stats>,
    pub levels: Vec<Level>,
}

/// Every `step`-th of `rows`, so that at most `max` remain, spread over all
/// episodes rather than the first few.
pub fn thin(rows: Vec<usize>, max: Option<usize>) -> Vec<usize> {
    match max {
        Some(m) if m > 0 && rows.len() > m => {
            let step = rows.len().div_ceil(m);
            rows.into_iter().step_by(step).collect()
        }
        _ => rows,
    }
}

fn frame_len(split: &Split) -> usize {
    split.image.shape()[1..].iter().product()
}

fn contiguous<'a, D: ndarray::Dimension>(
    a: &'a ndarray::Array<u8, D>,
    split: &Split,
) -> Result<&'a [u8]> {
    a.as_slice()
        .ok_or_else(|| ReportError::input(&split.path, "an image array that is not in C order"))
}

pub fn measure(
    model: &mut dyn LatentModel,
    train: &Split,
    test: &Split,
    max_train: Option<usize>,
    progress: &mut dyn FnMut(&str),
) -> Result<Measures> {
    let dz = model.dz();
    let Some(pert) = &test.perturbed else {
        return Err(ReportError::input(
            &test.path,
            "no perturbations (du_levels, u_perturbed, image_next, image_next_perturbed)",
        ));
    };

    let rows = thin(train.transitions(), max_train);
    progress(&format!("||J_u F||^2 over {} training pairs", rows.len()));
    let z = encode_rows(
        model,
        contiguous(&train.image, train)?,
        frame_len(train),
        &rows,
    )?;
    let u: Vec<f32> = rows.iter().map(|&r| train.u[r]).collect();
    let train_jac = jacobian_all(model, &z, &u)?;
    let train_xy: Vec<[f32; 2]> = rows.iter().map(|&r| train.xy[r]).collect();
    let train_near: Vec<bool> = rows.iter().map(|&r| train.near[r]).collect();
    let jac_train = NearFar::of(&train_jac, &train_near);

    let n = test.len();
    let frame = frame_len(test);
    let all: Vec<usize> = (0..n).collect();
    progress(&format!("E_z and the response over {n} test steps"));
    let z = encode_rows(model, contiguous(&test.image, test)?, frame, &all)?;
    let f = predict_all(model, &z, &test.u)?;
    let transitions = test.transitions();
    let pick = |v: &[f32], rows: &[usize], shift: usize| -> Vec<f32> {
        rows.iter()
            .flat_map(|&r| &v[(r + shift) * dz..(r + shift + 1) * dz])
            .copied()
            .collect()
    };
    let ez = Stats::of(&squared_distances(
        &pick(&f, &transitions, 0),
        &pick(&z, &transitions, 1),
        dz,
    ));
    let z_t = pick(&z, &transitions, 0);
    let u_t: Vec<f32> = transitions.iter().map(|&r| test.u[r]).collect();
    let near_t: Vec<bool> = transitions.iter().map(|&r| test.near[r]).collect();
    let jac_test = NearFar::of(&jacobian_all(model, &z_t, &u_t)?, &near_t);

    let next = contiguous(&pert.image_next, test)?;
    let z_next = encode_rows(model, next, frame, &all)?;
    let perturbed = contiguous(&pert.image_next_perturbed, test)?;
    let p = pert.du_levels.len();
    let mut levels = Vec::with_capacity(p);
    for (k, &du) in pert.du_levels.iter().enumerate() {
        // Row i's successor under level k sits at (i * P + k) in [N, P, ...].
        let at: Vec<usize> = (0..n).map(|i| i * p + k).collect();
        let z_pert = encode_rows(model, perturbed, frame, &at)?;
        let u_pert: Vec<f32> = pert.u_perturbed.column(k).to_vec();
        let f_pert = predict_all(model, &z, &u_pert)?;
        let changed: Vec<bool> = (0..n)
            .map(|i| {
                perturbed[at[i] * frame..(at[i] + 1) * frame] != next[i * frame..(i + 1) * frame]
            })
            .collect();
        levels.push(response::level(
            f64::from(du),
            &squared_distances(&f_pert, &f, dz),
            &squared_distances(&z_pert, &z_next, dz),
            &changed,
            &test.near,
        ));
    }
    Ok(Measures {
        dz,
        train_xy,
        train_jac,
        jac_train,
        jac_test,
        ez,
        levels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_spreads_over_all_rows() {
        let rows: Vec<usize> = (0..10).collect();
        assert_eq!(thin(rows.clone(), None), rows);
        assert_eq!(thin(rows.clone(), Some(20)), rows);
        assert_eq!(thin(rows.clone(), Some(4)), vec![0, 3, 6, 9]);
        assert_eq!(thin(rows, Some(5)), vec![0, 2, 4, 6, 8]);
    }
}
