//! Recordings: rosbag2-compatible MCAP writing and reading (ROS 2 CDR), ROS 1 bag and rosbag2
//! sqlite3 reading, single-stream event files (Prophesee RAW and DAT, AEDAT 4, ECD text), and
//! the replay driver that plays any of them through [`events::EventSource`].
#![warn(missing_docs)]

pub mod aedat;
pub mod cdr;
pub mod db3;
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
