//! The tracker (tracker.md §5–§14): SE(3) (§6.1), patch reprojection (§6.2), the sliding-window
//! bundle adjustment (§9), and around them the Stereo-DEVO tracker itself ([`Tracker`]): patch
//! graph, motion model, initialisation, static stereo association, keyframes and the trajectory.
//! Geometry is f64; the reference runs it in f32 on the GPU.
//!
//! # Public API for a runtime
//! * [`TrackerConfig`] (every key of §4.1, §4.3 tunables, `TrackerConfig::preset(name)` for §4.2,
//!   serde `Deserialize` with unknown keys rejected).
//! * [`StereoGeometry`] (rectified left/right intrinsics in full-res px, baseline in m, size).
//! * [`FrontEnd`]: what the tracker asks of the network; [`DevoFrontEnd`] runs the CPU network,
//!   [`GeometricFrontEnd`] answers from known geometry (tests, benchmarks).
//! * [`Tracker::new`]`(config, geometry, front_end)`, [`Tracker::step`]`(t_us, left, right)` →
//!   [`StepReport`] (pose, outcome, flags, [`StepTimings`]), [`Tracker::trajectory`],
//!   [`Tracker::drain_final`], [`Tracker::finish`] → `Vec<`[`StampedPose`]`>` (world ← left
//!   camera, every processed frame).
//! * Errors: [`TrackError`]; the tracker stays usable after any of them.

pub mod ba;
pub mod config;
pub mod frontend;
pub mod geometric;
pub mod history;
pub mod project;
pub mod se3;
pub mod stereo;
pub mod synthetic;
pub mod tracker;

pub use ba::{
    BaConfig, BaError, BaOutcome, BaProblem, BaReport, BundleAdjuster, JacobianGate, PatchState,
    StereoEdge, StereoWeighting, TemporalEdge,
};
pub use config::{
    ConfigError, JacobianGateKey, MotionModel, PRESET_NAMES, StereoWeightingKey, TrackerConfig,
    UnknownPreset,
};
pub use frontend::{
    DevoFrontEnd, EdgeRef, FRESH_STATE, FeatureGrid, FrontEnd, FrontEndError, HostStates, PatchRef,
    StateSet, StereoBest, check_state_map,
};
pub use geometric::{GeometricFrontEnd, GeometricScene, Plane};
pub use history::{History, StampedPose};
pub use project::{Intrinsics, Reprojection, ReprojectionJacobians};
pub use se3::{Se3, So3};
pub use tracker::{FrameOutcome, StepReport, StepTimings, StereoGeometry, TrackError, Tracker};
