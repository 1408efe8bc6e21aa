//! Detection metrics, with OOD as the positive class and a higher score
//! meaning "more OOD".

/// Area under the ROC curve; ties count one half.
pub fn auroc(id: &[f32], ood: &[f32]) -> f64 {
    if id.is_empty() || ood.is_empty() {
        return f64::NAN;
    }
    // Rank-sum (Mann-Whitney U) with average ranks for ties.
    let mut all: Vec<(f32, bool)> = id
        .iter()
        .map(|&s| (s, false))
        .chain(ood.iter().map(|&s| (s, true)))
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut rank_sum_ood = 0.0f64;
    let mut i = 0;
    while i < all.len() {
        let mut j = i;
        while j + 1 < all.len() && all[j + 1].0.total_cmp(&all[i].0).is_eq() {
            j += 1;
        }
        let avg_rank = (i + j) as f64 / 2.0 + 1.0;
        rank_sum_ood += all[i..=j].iter().filter(|x| x.1).count() as f64 * avg_rank;
        i = j + 1;
    }
    let (n_id, n_ood) = (id.len() as f64, ood.len() as f64);
    (rank_sum_ood - n_ood * (n_ood + 1.0) / 2.0) / (n_id * n_ood)
}

/// The fraction of in-distribution scores at or above the threshold that
/// detects `tpr` of the OOD scores.
pub fn fpr_at_tpr(id: &[f32], ood: &[f32], tpr: f64) -> f64 {
    if id.is_empty() || ood.is_empty() {
        return f64::NAN;
    }
    let mut sorted = ood.to_vec();
    sorted.sort_by(|a, b| b.total_cmp(a));
    let needed = ((tpr * ood.len() as f64).ceil() as usize).clamp(1, ood.len());
    let threshold = sorted[needed - 1];
    id.iter().filter(|&&s| s >= threshold).count() as f64 / id.len() as f64
}

/// Fraction of scores strictly above `tau` (NaN counts as above).
pub fn rate_above(scores: &[f32], tau: f32) -> f64 {
    if scores.is_empty() {
        return f64::NAN;
    }
    scores.iter().filter(|&&s| s.is_nan() || s > tau).count() as f64 / scores.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auroc_of_separated_tied_and_reversed_sets() {
        assert_eq!(auroc(&[0.0, 1.0], &[2.0, 3.0]), 1.0);
        assert_eq!(auroc(&[2.0, 3.0], &[0.0, 1.0]), 0.0);
        assert_eq!(auroc(&[1.0, 1.0], &[1.0, 1.0]), 0.5);
        assert_eq!(auroc(&[0.0, 2.0], &[1.0, 3.0]), 0.75);
    }

    #[test]
    fn fpr_at_95_tpr() {
        let ood: Vec<f32> = (0..100).map(|i| i as f32).collect();
        // The threshold detecting 95 of 100 is 5.0.
        assert_eq!(fpr_at_tpr(&[4.0, 5.0, 6.0, 1.0], &ood, 0.95), 0.5);
    }
}
