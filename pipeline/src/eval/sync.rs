//! Timestamp association exactly as evo's `sync.associate_trajectories` with the default
//! `nearest_time` method (datasets.md §6.2; evo 1.38).

use super::EvalError;
use super::tum::Trajectory;

/// evo's default `--t_max_diff` (s).
pub const DEFAULT_MAX_DIFF_S: f64 = 0.01;

/// Matched pose pairs: `pairs[k] = (reference index, estimate index)`, in increasing order of
/// the shorter trajectory's index. An index of the longer trajectory may appear twice.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Association {
    /// `(reference index, estimate index)` per matched pair.
    pub pairs: Vec<(usize, usize)>,
}

impl Association {
    /// Number of matched pairs.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// True when nothing matched.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// The reference indices, in pair order.
    pub fn reference_indices(&self) -> Vec<usize> {
        self.pairs.iter().map(|p| p.0).collect()
    }

    /// The estimate indices, in pair order.
    pub fn estimate_indices(&self) -> Vec<usize> {
        self.pairs.iter().map(|p| p.1).collect()
    }
}

/// evo's `matching_time_indices` for sorted `stamps_2` (our trajectories always are): for each
/// stamp of `stamps_1`, the nearest of `stamps_2 + offset_2` (ties go to the earlier one) if it
/// lies within `max_diff`.
fn matching_time_indices(
    stamps_1: &[f64],
    stamps_2: &[f64],
    max_diff: f64,
    offset_2: f64,
    out: &mut Vec<(usize, usize)>,
) {
    let shifted: Vec<f64> = stamps_2.iter().map(|s| s + offset_2).collect();
    let (Some(&first), Some(&last)) = (shifted.first(), shifted.last()) else {
        return;
    };
    for (index_1, &stamp_1) in stamps_1.iter().enumerate() {
        if stamp_1 < first - max_diff || stamp_1 > last + max_diff {
            continue;
        }
        // numpy.searchsorted(side="right"): first index whose stamp is > stamp_1.
        let mut index_2 = shifted.partition_point(|&s| s <= stamp_1);
        if index_2 >= shifted.len() {
            index_2 = shifted.len() - 1;
        }
        let diff_ub = shifted[index_2] - stamp_1;
        let diff_lb = if index_2 > 0 {
            stamp_1 - shifted[index_2 - 1]
        } else {
            f64::INFINITY
        };
        let best = if diff_ub <= max_diff && diff_ub < diff_lb {
            index_2
        } else if diff_lb <= max_diff && diff_lb <= diff_ub {
            index_2 - 1
        } else {
            continue;
        };
        out.push((index_1, best));
    }
}

/// Associates `estimate` with `reference` by nearest timestamp, as evo does for
/// `evo_ape/evo_rpe tum REF EST --t_max_diff max_diff --t_offset offset`: starting from the
/// trajectory with fewer poses (the estimate when both have the same number), each of its
/// stamps is paired with the nearest stamp of the other (`offset` is added to the estimate's
/// stamps) if they differ by at most `max_diff` seconds. No interpolation.
///
/// Errors: [`EvalError::NoOverlap`] when no pair matches, [`EvalError::InvalidOption`] for a
/// negative or non-finite `max_diff` or a non-finite `offset`.
pub fn associate(
    reference: &Trajectory,
    estimate: &Trajectory,
    max_diff: f64,
    offset: f64,
) -> Result<Association, EvalError> {
    if !(max_diff >= 0.0 && max_diff.is_finite()) {
        return Err(EvalError::InvalidOption(format!(
            "max_diff {max_diff} s must be finite and non-negative"
        )));
    }
    if !offset.is_finite() {
        return Err(EvalError::InvalidOption(format!(
            "time offset {offset} s must be finite"
        )));
    }
    let second_longer = estimate.len() > reference.len();
    let mut raw = Vec::new();
    if second_longer {
        matching_time_indices(
            reference.stamps(),
            estimate.stamps(),
            max_diff,
            offset,
            &mut raw,
        );
    } else {
        matching_time_indices(
            estimate.stamps(),
            reference.stamps(),
            max_diff,
            -offset,
            &mut raw,
        );
    }
    if raw.is_empty() {
        return Err(EvalError::NoOverlap {
            reference: span(reference),
            estimate: span(estimate),
            max_diff,
            offset,
        });
    }
    let pairs = if second_longer {
        raw
    } else {
        raw.into_iter().map(|(e, r)| (r, e)).collect()
    };
    Ok(Association { pairs })
}

fn span(t: &Trajectory) -> super::Span {
    super::Span {
        poses: t.len(),
        start_s: t.stamps().first().copied().unwrap_or(f64::NAN),
        end_s: t.stamps().last().copied().unwrap_or(f64::NAN),
    }
}
