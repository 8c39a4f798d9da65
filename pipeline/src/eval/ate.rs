//! Absolute trajectory error as `evo_ape tum REF EST` computes it with the default pose
//! relation `trans_part` (datasets.md §6.3).

use super::EvalError;
use super::align::{AlignMode, Sim3, origin_alignment, umeyama};
use super::geom::{Pose, Vec3, norm3, sub3};
use super::stats::Stats;
use super::sync::{Association, DEFAULT_MAX_DIFF_S, associate};
use super::tum::Trajectory;

/// Options shared by ATE and evo-style RPE: association and alignment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlignOptions {
    /// Alignment of the estimate onto the reference (default SE(3), `evo_ape -a`).
    pub align: AlignMode,
    /// Association tolerance (s); evo's default 0.01.
    pub max_diff_s: f64,
    /// Added to the estimate's stamps before association (s); evo's `--t_offset`.
    pub offset_s: f64,
    /// Use only the first N associated pairs to estimate the alignment (evo's
    /// `--n_to_align`); `None` = all.
    pub n_to_align: Option<usize>,
}

impl Default for AlignOptions {
    fn default() -> AlignOptions {
        AlignOptions {
            align: AlignMode::Se3,
            max_diff_s: DEFAULT_MAX_DIFF_S,
            offset_s: 0.0,
            n_to_align: None,
        }
    }
}

/// Associated and aligned trajectories: what ATE and RPE are computed on.
#[derive(Clone, Debug, PartialEq)]
pub struct Aligned {
    /// The matched pairs (indices into the inputs).
    pub association: Association,
    /// Reference stamps of the pairs (s).
    pub stamps: Vec<f64>,
    /// Reference poses of the pairs.
    pub reference: Vec<Pose>,
    /// Estimate poses of the pairs after alignment.
    pub estimate: Vec<Pose>,
    /// The transform applied to the estimate (identity for [`AlignMode::None`]).
    pub alignment: Sim3,
}

/// Associates (evo's nearest-stamp rule) and aligns the estimate onto the reference.
pub fn associate_and_align(
    reference: &Trajectory,
    estimate: &Trajectory,
    options: &AlignOptions,
) -> Result<Aligned, EvalError> {
    let association = associate(reference, estimate, options.max_diff_s, options.offset_s)?;
    let ref_poses: Vec<Pose> = association
        .pairs
        .iter()
        .map(|&(r, _)| reference.poses()[r])
        .collect();
    let est_poses: Vec<Pose> = association
        .pairs
        .iter()
        .map(|&(_, e)| estimate.poses()[e])
        .collect();
    let stamps = association
        .pairs
        .iter()
        .map(|&(r, _)| reference.stamps()[r])
        .collect();
    let n_align = match options.n_to_align {
        None => est_poses.len(),
        Some(n) => {
            if n == 0 {
                return Err(EvalError::InvalidOption(
                    "n_to_align must be at least 1".into(),
                ));
            }
            n.min(est_poses.len())
        }
    };
    let alignment = match options.align {
        AlignMode::None => Sim3::IDENTITY,
        AlignMode::Origin => origin_alignment(&ref_poses[0], &est_poses[0]),
        mode => {
            let x: Vec<Vec3> = est_poses[..n_align].iter().map(|p| p.translation).collect();
            let y: Vec<Vec3> = ref_poses[..n_align].iter().map(|p| p.translation).collect();
            let sim = umeyama(&x, &y, mode != AlignMode::Se3)?;
            if mode == AlignMode::ScaleOnly {
                Sim3 {
                    scale: sim.scale,
                    ..Sim3::IDENTITY
                }
            } else {
                sim
            }
        }
    };
    let estimate = if options.align == AlignMode::None {
        est_poses
    } else {
        est_poses.iter().map(|p| alignment.act_pose(p)).collect()
    };
    Ok(Aligned {
        association,
        stamps,
        reference: ref_poses,
        estimate,
        alignment,
    })
}

/// The result of [`ate`].
#[derive(Clone, Debug, PartialEq)]
pub struct AteResult {
    /// Statistics of the position errors (m); `stats.rmse` is "the ATE".
    pub stats: Stats,
    /// Per matched pair: `‖p_est − p_ref‖` after alignment (m), in pair order.
    pub errors: Vec<f64>,
    /// Associated and aligned poses.
    pub aligned: Aligned,
}

impl AteResult {
    /// Number of matched pose pairs.
    pub fn matched_poses(&self) -> usize {
        self.errors.len()
    }
}

/// Absolute trajectory error of `estimate` against `reference`: association by nearest stamp
/// within `options.max_diff_s`, alignment by `options.align`, then per pair the distance between
/// the positions (evo's APE, pose relation `trans_part`). `ate(..).stats.rmse` equals
/// `evo_ape tum REF EST -a` (SE(3)) or `-as` (Sim(3)) "rmse".
pub fn ate(
    reference: &Trajectory,
    estimate: &Trajectory,
    options: &AlignOptions,
) -> Result<AteResult, EvalError> {
    let aligned = associate_and_align(reference, estimate, options)?;
    let errors: Vec<f64> = aligned
        .estimate
        .iter()
        .zip(&aligned.reference)
        .map(|(e, r)| norm3(sub3(e.translation, r.translation)))
        .collect();
    let stats = Stats::of(&errors).ok_or(EvalError::TooFewPoses {
        what: "ATE",
        need: 1,
        got: 0,
    })?;
    Ok(AteResult {
        stats,
        errors,
        aligned,
    })
}
