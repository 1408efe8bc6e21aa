//! State-conditional thresholds, measured before they are built into the
//! library: the calibration transitions are grouped by their state's
//! support (the lowest score over a fixed grid of controls at that state,
//! binned at its quantiles), and each group gets its own tau at alpha.

use anyhow::Result;
use oodtool::calibration::Calibration;
use oodtool::{Alpha, Candidates, Filter};

use crate::demos::Latents;

const SUPPORT_GRID: usize = 16;

pub struct Groups {
    /// Upper edges of the support bins but the last.
    edges: Vec<f32>,
    pub taus: Vec<f32>,
    pub counts: Vec<usize>,
}

fn grid(filter: &Filter) -> Vec<f32> {
    let c = &filter.info().control;
    let (lo, hi) = (c.low[0], c.high[0]);
    (0..SUPPORT_GRID)
        .map(|i| lo + (hi - lo) * i as f32 / (SUPPORT_GRID - 1) as f32)
        .collect()
}

/// The state's support: its lowest score over the grid.
pub fn support(filter: &Filter, z: &[f32], alpha: Alpha) -> Result<f32> {
    let g = grid(filter);
    let s = filter.score_controls(z, &Candidates::Explicit(&g), alpha)?;
    Ok(s.scores.iter().copied().fold(f32::INFINITY, f32::min))
}

impl Groups {
    pub fn build(filter: &Filter, cal: &Latents, bins: usize, alpha: Alpha) -> Result<Groups> {
        let dz = filter.info().dz;
        let mut rows = Vec::with_capacity(cal.n);
        for i in 0..cal.n {
            let z = &cal.z[i * dz..(i + 1) * dz];
            let u = &cal.u[i..i + 1];
            let s = filter.score_controls(z, &Candidates::Explicit(u), alpha)?;
            rows.push((support(filter, z, alpha)?, s.scores[0]));
        }
        let mut sup: Vec<f32> = rows.iter().map(|r| r.0).collect();
        sup.sort_by(f32::total_cmp);
        let edges: Vec<f32> = (1..bins).map(|b| sup[b * sup.len() / bins]).collect();
        let mut per: Vec<Vec<f32>> = vec![Vec::new(); bins];
        for (s, score) in rows {
            per[Self::bin(&edges, s)].push(score);
        }
        let taus = per
            .iter()
            .map(|scores| Ok(Calibration::new(scores)?.threshold(alpha).tau))
            .collect::<Result<_>>()?;
        Ok(Groups {
            edges,
            taus,
            counts: per.iter().map(Vec::len).collect(),
        })
    }

    fn bin(edges: &[f32], support: f32) -> usize {
        edges.iter().take_while(|e| support >= **e).count()
    }

    pub fn tau(&self, filter: &Filter, z: &[f32], alpha: Alpha) -> Result<f32> {
        Ok(self.taus[Self::bin(&self.edges, support(filter, z, alpha)?)])
    }
}
