//! Trajectory evaluation exactly as evo computes it (datasets.md §6): TUM trajectories,
//! evo's nearest-timestamp association, Umeyama alignment (SE(3), Sim(3), scale, origin),
//! ATE (`evo_ape`), RPE (`evo_rpe`) and the TUM RGB-D benchmark's `evaluate_rpe.py`, whose
//! mean translational error over 1 s pairs in centimetres is the "RPE [cm/s]" of the paper.
//!
//! Pure math on parsed values: no files, no clock. Typical use:
//! ```
//! use pipeline::eval::{AlignOptions, Trajectory, ate};
//! let gt = Trajectory::parse_tum("0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 1 1 0 0 0 0 1\n")?;
//! let est = Trajectory::parse_tum("0 0 0 0 0 0 0 1\n1 0 1 0 0 0 0 1\n2 -1 1 0 0 0 0 1\n")?;
//! let r = ate(&gt, &est, &AlignOptions::default())?; // SE(3) Umeyama, max_diff 0.01 s
//! assert_eq!(r.matched_poses(), 3);
//! assert!(r.stats.rmse < 1e-12); // the estimate is the ground truth rotated by 90°
//! # Ok::<(), pipeline::eval::EvalError>(())
//! ```

mod align;
mod ate;
mod geom;
mod pyrandom;
mod rpe;
mod stats;
mod sync;
mod tum;
mod tum_rpe;

pub use align::{AlignMode, Sim3, origin_alignment, umeyama};
pub use ate::{AlignOptions, Aligned, AteResult, associate_and_align, ate};
pub use geom::{Mat3, Pose, Vec3};
pub use rpe::{DeltaUnit, RpeOptions, RpeResult, rpe};
pub use stats::Stats;
pub use sync::{Association, DEFAULT_MAX_DIFF_S, associate};
pub use tum::{DuplicateStamps, Trajectory, TumOptions};
pub use tum_rpe::{TumDeltaUnit, TumRpeOptions, TumRpePair, TumRpeResult, tum_rpe};

/// Number of poses and time span of a trajectory, for error messages.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Span {
    /// Number of poses.
    pub poses: usize,
    /// First stamp (s).
    pub start_s: f64,
    /// Last stamp (s).
    pub end_s: f64,
}

impl std::fmt::Display for Span {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} poses, {:.6} .. {:.6} s",
            self.poses, self.start_s, self.end_s
        )
    }
}

/// Why an evaluation could not be done.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    /// A line of TUM text (or the N-th pushed pose) is not a valid pose.
    #[error("line {line}: {reason}")]
    Malformed {
        /// 1-based line (or pose) number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A timestamp is earlier than the one before it.
    #[error(
        "line {line}: timestamp {stamp} s is earlier than the previous pose's {previous} s; \
         TUM trajectories must be sorted by time"
    )]
    Unsorted {
        /// 1-based line.
        line: usize,
        /// The stamp (s).
        stamp: f64,
        /// The previous stamp (s).
        previous: f64,
    },
    /// A timestamp equals the previous one (and duplicates were not allowed).
    #[error(
        "line {line}: timestamp {stamp} s repeats the previous pose's (duplicates can be kept \
         as evo does with DuplicateStamps::Keep)"
    )]
    DuplicateStamp {
        /// 1-based line.
        line: usize,
        /// The stamp (s).
        stamp: f64,
    },
    /// The input holds no pose.
    #[error("no poses: the trajectory is empty (only comments or blank lines)")]
    Empty,
    /// Association found no pair of stamps within the tolerance.
    #[error(
        "no matching timestamps between the reference ({reference}) and the estimate \
         ({estimate}) with max. time difference {max_diff} s and time offset {offset} s"
    )]
    NoOverlap {
        /// The reference's size and span.
        reference: Span,
        /// The estimate's size and span.
        estimate: Span,
        /// Tolerance used (s).
        max_diff: f64,
        /// Offset added to the estimate's stamps (s).
        offset: f64,
    },
    /// Too few poses (or matched pairs) for the computation.
    #[error("{what}: needs at least {need} poses, got {got}")]
    TooFewPoses {
        /// The computation.
        what: &'static str,
        /// Minimum needed.
        need: usize,
        /// What was available.
        got: usize,
    },
    /// The alignment has no unique solution.
    #[error("Umeyama alignment is not possible: {reason}")]
    DegenerateAlignment {
        /// Why.
        reason: String,
    },
    /// An option is out of range.
    #[error("invalid option: {0}")]
    InvalidOption(String),
}
