//! Recordings: rosbag2-compatible MCAP writing and reading (ROS 2 CDR), ROS 1 bag reading, and
//! the replay driver that plays any of them through [`events::EventSource`].
#![warn(missing_docs)]

pub mod cdr;
pub mod ecd;
pub mod inspect;
pub mod packets;
pub mod rawfile;
pub mod read;
pub mod replay;
pub mod ros2;
pub mod write;

pub use inspect::{RecordingSummary, TopicSummary, inspect, inspect_scanner};
pub use read::{ReadError, Scanner};
pub use replay::{ReplayConfig, ReplaySource};
pub use write::{ChunkCompression, RecordError, RecordSummary, Recorder, RecorderConfig};
