//! The tracking runtime: stereo windows from the synchroniser → frames → the tracker, at a
//! fixed cadence of sensor time, with outputs and per-stage latency statistics.

pub mod frames;
pub mod sinks;
pub mod stats;
pub mod track;
