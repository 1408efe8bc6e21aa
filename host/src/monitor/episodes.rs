//! Monitoring by episode. Transitions within an episode are not
//! exchangeable with each other (a car near the obstacle stays near it for
//! a dozen steps, and so do its scores): a run of correlated small p-values
//! pumps a step-by-step martingale up on an unchanged world, and Ville's
//! guarantee, which needs exchangeable observations, does not hold for it.
//! Episodes are what a data set's ICP split treats as exchangeable. One
//! statistic per episode (its largest or mean score), ranked against the
//! same statistic of the calibration episodes, restores the guarantee at the
//! price of one bet an episode.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EpisodeStatistic {
    /// The episode's largest score: did it go anywhere the data never were.
    Max,
    /// Its mean score.
    Mean,
}

/// One statistic per run of equal `episode` ids, in order. An unscorable
/// transition (NaN or +inf) makes its episode's statistic +inf.
pub fn statistics(scores: &[f32], episode: &[i64], stat: EpisodeStatistic) -> Result<Vec<f32>> {
    if scores.len() != episode.len() {
        return Err(Error::Usage(format!(
            "{} scores and {} episode ids: one id per transition",
            scores.len(),
            episode.len()
        )));
    }
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=scores.len() {
        if i == scores.len() || episode[i] != episode[start] {
            let run = &scores[start..i];
            let v = if run.iter().any(|s| !s.is_finite()) {
                f32::INFINITY
            } else {
                match stat {
                    EpisodeStatistic::Max => run.iter().copied().fold(f32::NEG_INFINITY, f32::max),
                    EpisodeStatistic::Mean => run.iter().sum::<f32>() / run.len() as f32,
                }
            };
            out.push(v);
            start = i;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_of_equal_ids_become_one_statistic_each() {
        let s = [1.0, 3.0, 2.0, 5.0, f32::NAN, 0.5];
        let e = [7, 7, 7, 2, 2, 7];
        assert_eq!(
            statistics(&s, &e, EpisodeStatistic::Max).unwrap(),
            vec![3.0, f32::INFINITY, 0.5]
        );
        assert_eq!(
            statistics(&s[..3], &e[..3], EpisodeStatistic::Mean).unwrap(),
            vec![2.0]
        );
        assert!(statistics(&s, &e[..2], EpisodeStatistic::Max).is_err());
        assert!(statistics(&[], &[], EpisodeStatistic::Max)
            .unwrap()
            .is_empty());
    }
}
