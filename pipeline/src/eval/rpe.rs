//! Relative pose error as `evo_rpe tum REF EST` computes it (datasets.md §6.4).

use super::EvalError;
use super::ate::{AlignOptions, Aligned, associate_and_align};
use super::geom::{Pose, norm3, sub3};
use super::stats::Stats;
use super::tum::Trajectory;

/// The unit of evo's `--delta` (there is no seconds unit in evo).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DeltaUnit {
    /// Frames: pairs `delta` poses apart (evo's default, `f`).
    #[default]
    Frames,
    /// Metres of travelled path (`m`).
    Meters,
    /// Degrees of accumulated rotation (`d`).
    Degrees,
    /// Radians of accumulated rotation (`r`).
    Radians,
}

/// Options of [`rpe`] (evo's defaults: 1 frame, consecutive pairs, no alignment).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RpeOptions {
    /// Association and alignment (evo_rpe's default alignment is none; SE(3) alignment leaves
    /// RPE unchanged, scale alignment does not).
    pub align: AlignOptions,
    /// `--delta` (a whole number for [`DeltaUnit::Frames`]).
    pub delta: f64,
    /// `--delta_unit`.
    pub delta_unit: DeltaUnit,
    /// `--delta_tol`: relative tolerance in all-pairs mode (default 0.1).
    pub delta_tol: f64,
    /// `--all_pairs`: every start index instead of consecutive pairs.
    pub all_pairs: bool,
    /// `--pairs_from_reference`: choose the pairs on the reference instead of the estimate.
    pub pairs_from_reference: bool,
}

impl Default for RpeOptions {
    fn default() -> RpeOptions {
        RpeOptions {
            align: AlignOptions {
                align: super::AlignMode::None,
                ..AlignOptions::default()
            },
            delta: 1.0,
            delta_unit: DeltaUnit::Frames,
            delta_tol: 0.1,
            all_pairs: false,
            pairs_from_reference: false,
        }
    }
}

/// The result of [`rpe`].
#[derive(Clone, Debug, PartialEq)]
pub struct RpeResult {
    /// Translation part `‖t(E)‖` (m) statistics: `evo_rpe` with `-r trans_part`.
    pub trans: Stats,
    /// Rotation angle `|log R(E)|` (deg) statistics: `evo_rpe` with `-r angle_deg`.
    pub rot_deg: Stats,
    /// Index pairs `(i, j)` into the associated poses.
    pub pairs: Vec<(usize, usize)>,
    /// Translation error per pair (m).
    pub trans_errors: Vec<f64>,
    /// Rotation error per pair (deg).
    pub rot_errors_deg: Vec<f64>,
    /// The associated and aligned poses.
    pub aligned: Aligned,
}

/// evo's `filters.filter_pairs_by_index`.
fn pairs_by_index(n: usize, delta: usize, all_pairs: bool) -> Vec<(usize, usize)> {
    if all_pairs {
        (0..n)
            .filter(|i| i + delta < n)
            .map(|i| (i, i + delta))
            .collect()
    } else {
        let ids: Vec<usize> = (0..n).step_by(delta).collect();
        ids.windows(2).map(|w| (w[0], w[1])).collect()
    }
}

/// evo's `filters.filter_pairs_by_path`.
fn pairs_by_path(poses: &[Pose], delta: f64, tol: f64, all_pairs: bool) -> Vec<(usize, usize)> {
    let step = |a: &Pose, b: &Pose| norm3(sub3(a.translation, b.translation));
    if all_pairs {
        let mut dist = Vec::with_capacity(poses.len());
        let mut sum = 0.0;
        dist.push(0.0);
        for w in poses.windows(2) {
            sum += step(&w[0], &w[1]);
            dist.push(sum);
        }
        let mut out = Vec::new();
        for i in 0..dist.len().saturating_sub(1) {
            let mut best = i + 1;
            let mut best_err = f64::INFINITY;
            for (j, d) in dist.iter().enumerate().skip(i + 1) {
                let err = ((d - dist[i]) - delta).abs();
                if err < best_err {
                    best_err = err;
                    best = j;
                }
            }
            if best_err > tol {
                continue;
            }
            out.push((i, best));
        }
        out
    } else {
        let mut ids = vec![0];
        let mut current = 0.0;
        for i in 1..poses.len() {
            current += step(&poses[i], &poses[i - 1]);
            if current >= delta {
                ids.push(i);
                current = 0.0;
            }
        }
        ids.windows(2).map(|w| (w[0], w[1])).collect()
    }
}

/// evo's `filters.filter_pairs_by_angle` (`delta` and `tol` in radians).
fn pairs_by_angle(poses: &[Pose], delta: f64, tol: f64, all_pairs: bool) -> Vec<(usize, usize)> {
    let angle = |a: &Pose, b: &Pose| {
        let rel = super::geom::mat_mul(&super::geom::transpose(&a.rotation), &b.rotation);
        super::geom::rotation_angle(&rel)
    };
    let mut out = Vec::new();
    if all_pairs {
        let (lo, hi) = (delta - tol, delta + tol);
        for i in 0..poses.len().saturating_sub(1) {
            for j in i + 1..poses.len() {
                let a = angle(&poses[i], &poses[j]);
                if lo <= a && a <= hi {
                    out.push((i, j));
                }
            }
        }
    } else {
        let mut acc = 0.0;
        let mut start = 0;
        for i in 0..poses.len().saturating_sub(1) {
            acc += angle(&poses[i], &poses[i + 1]);
            if acc >= delta {
                out.push((start, i + 1));
                acc = 0.0;
                start = i + 1;
            }
        }
    }
    out
}

/// Relative pose error as `evo_rpe tum REF EST` computes it: association and (optional)
/// alignment as for ATE, then index pairs `(i, j)` chosen on the estimate by `delta` in
/// `delta_unit` (consecutive pairs by default), and per pair
/// `E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)` (Q reference, P estimate); translation error `‖t(E)‖` (m)
/// and rotation error = rotation angle of `E` (deg). evo reports each of the two with its own
/// run (`-r trans_part`, `-r angle_deg`); both come from the same pairs here.
///
/// Errors: those of association/alignment, [`EvalError::InvalidOption`] for a delta that is not
/// positive (or not whole for frames, or above 180° / π for angles), and
/// [`EvalError::TooFewPoses`] when no pair results.
pub fn rpe(
    reference: &Trajectory,
    estimate: &Trajectory,
    options: &RpeOptions,
) -> Result<RpeResult, EvalError> {
    let d = options.delta;
    if !(d > 0.0 && d.is_finite()) {
        return Err(EvalError::InvalidOption(format!(
            "RPE delta {d} must be positive"
        )));
    }
    if options.delta_unit == DeltaUnit::Frames && d.fract() != 0.0 {
        return Err(EvalError::InvalidOption(format!(
            "RPE delta {d} must be a whole number of frames"
        )));
    }
    let aligned = associate_and_align(reference, estimate, &options.align)?;
    let source = if options.pairs_from_reference {
        &aligned.reference
    } else {
        &aligned.estimate
    };
    let tol = d * options.delta_tol;
    let pairs = match options.delta_unit {
        DeltaUnit::Frames => pairs_by_index(source.len(), d as usize, options.all_pairs),
        DeltaUnit::Meters => pairs_by_path(source, d, tol, options.all_pairs),
        DeltaUnit::Degrees | DeltaUnit::Radians => {
            let (bound, to_rad) = if options.delta_unit == DeltaUnit::Degrees {
                (180.0, std::f64::consts::PI / 180.0)
            } else {
                (std::f64::consts::PI, 1.0)
            };
            if d > bound {
                return Err(EvalError::InvalidOption(format!(
                    "RPE angle delta {d} must be within [0, {bound}]"
                )));
            }
            pairs_by_angle(source, d * to_rad, tol * to_rad, options.all_pairs)
        }
    };
    if pairs.is_empty() {
        return Err(EvalError::TooFewPoses {
            what: "RPE (no pose pair spans the delta)",
            need: 2,
            got: aligned.estimate.len(),
        });
    }
    let mut trans_errors = Vec::with_capacity(pairs.len());
    let mut rot_errors_deg = Vec::with_capacity(pairs.len());
    for &(i, j) in &pairs {
        let q_rel = aligned.reference[i].relative_to(&aligned.reference[j]);
        let p_rel = aligned.estimate[i].relative_to(&aligned.estimate[j]);
        let e = q_rel.relative_to(&p_rel);
        trans_errors.push(norm3(e.translation));
        rot_errors_deg.push(e.rotation_angle().to_degrees());
    }
    let too_few = EvalError::TooFewPoses {
        what: "RPE",
        need: 2,
        got: 0,
    };
    let trans = Stats::of(&trans_errors).ok_or(too_few.clone())?;
    let rot_deg = Stats::of(&rot_errors_deg).ok_or(too_few)?;
    Ok(RpeResult {
        trans,
        rot_deg,
        pairs,
        trans_errors,
        rot_errors_deg,
        aligned,
    })
}
