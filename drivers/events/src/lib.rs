//! The vocabulary every sdevo crate speaks: change-detection events, triggers, IMU samples,
//! reusable batches, sensor time, camera identities and metadata, poses, health counters and the
//! [`EventSource`] trait that USB drivers, the replay driver and the simulator implement.
//!
//! This crate is a leaf: it depends on `std` only, so the pipeline can use it without pulling in
//! USB, files or threads.
#![warn(missing_docs)]

mod batch;
mod camera;
mod event;
mod health;
mod pose;
mod source;
mod time;
mod window;

pub use batch::{BatchFlags, EventBatch};
pub use camera::{CameraId, CameraInfo, SyncRole, Vendor};
pub use event::{Event, ImuSample, Polarity, RectifiedEvent, TriggerEvent};
pub use health::{HealthSnapshot, StreamHealth};
pub use pose::{Pose, StampedPose};
pub use source::{
    CameraStream, EmbeddedCalibration, EventSource, SourceError, SourceInfo, SourceKind,
    StreamStatus,
};
pub use time::{HostTime, SensorTime, TickWindow};
pub use window::{StereoWindow, WindowFlags};
