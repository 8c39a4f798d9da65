//! Moving events from source threads to the pipeline thread.
//!
//! * [`ring`]: one bounded lock-free single-producer/single-consumer ring per camera, with an
//!   explicit overflow policy (live: drop the oldest batch and count it; replay: lossless with
//!   back-pressure) and batch recycling so steady state allocates nothing.
//! * [`pump`]: the thread that pulls a [`events::CameraStream`] into its ring, optionally paced to
//!   sensor time for replay.
//! * [`sync`]: pairs the two cameras into fixed windows of sensor time using watermarks.
//! * [`stereo`]: the consumer side that ties rings and synchroniser together.
#![warn(missing_docs)]

pub mod clock;
pub mod pump;
pub mod ring;
pub mod stereo;
pub mod sync;

pub use clock::{Clock, ManualClock, Pacer, SystemClock};
pub use pump::{PumpConfig, spawn_pump};
pub use ring::{Msg, OverflowPolicy, RingConsumer, RingProducer, ring};
pub use stereo::{BatchReceiver, Delivery, RingConfig, StereoReceiver, TransportError};
pub use sync::{OffsetEstimate, OffsetSource, StereoSync, SyncConfig, SyncStats, TimeMapping};
