//! The tracker's geometric core: SE(3) (tracker.md §6.1), patch reprojection (§6.2) and the
//! sliding-window bundle adjustment (§9). All f64; the reference runs this in f32 on the GPU.

pub mod ba;
pub mod project;
pub mod se3;
pub mod synthetic;

pub use ba::{
    BaConfig, BaError, BaOutcome, BaProblem, BaReport, BundleAdjuster, JacobianGate, PatchState,
    StereoEdge, StereoWeighting, TemporalEdge,
};
pub use project::{Intrinsics, Reprojection, ReprojectionJacobians};
pub use se3::{Se3, So3};
