//! The [`EventSource`] trait: one interface for USB cameras, recordings and the simulator.

use std::fmt;
use std::sync::Arc;

use crate::{CameraId, CameraInfo, EventBatch, HealthSnapshot, StampedPose, StreamHealth};

/// Whether a source is live (its data keeps coming whether or not we keep up) or replayed (it
/// waits for us). Decides the transport's overflow policy: live sources drop the oldest batch
/// and count it; replayed sources are lossless and feel back-pressure.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum SourceKind {
    /// Cameras on USB, the simulator in real-time mode.
    Live,
    /// Recordings, the simulator as fast as possible.
    Replay,
}

/// A calibration carried inside a recording, kept as text so that `calib` can parse it with the
/// same code as a file on disk.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EmbeddedCalibration {
    /// The format of `text`: `kalibr`, `camera_info` (then `text` holds the left file, a line
    /// `---`, and the right file), `dsec` or `sdevo`.
    pub format: String,
    /// The calibration file contents.
    pub text: String,
}

/// What a source knows after it opened.
#[derive(Clone, Debug, PartialEq)]
pub struct SourceInfo {
    /// Human-readable name (a file path, `EVK4 00ca0009 + EVK4 00ca000a`, `sim:room`).
    pub name: String,
    /// Live or replayed.
    pub kind: SourceKind,
    /// One entry per camera, left first; a monocular source has one.
    pub cameras: Vec<CameraInfo>,
    /// Whether both cameras count one shared clock (hardware synchronisation).
    pub shared_clock: bool,
    /// Calibration stored with the data, if any.
    pub calibration: Option<EmbeddedCalibration>,
    /// Ground-truth `world_from_cam_left` poses stored with the data, if any.
    pub ground_truth: Vec<StampedPose>,
}

impl SourceInfo {
    /// A source with these cameras and nothing stored with it (no calibration, no ground truth).
    pub fn new(
        name: &str,
        kind: SourceKind,
        cameras: Vec<CameraInfo>,
        shared_clock: bool,
    ) -> SourceInfo {
        SourceInfo {
            name: name.to_string(),
            kind,
            cameras,
            shared_clock,
            calibration: None,
            ground_truth: Vec::new(),
        }
    }

    /// The info of camera `id`, if the source has it.
    pub fn camera(&self, id: CameraId) -> Option<&CameraInfo> {
        self.cameras.iter().find(|c| c.id == id)
    }

    /// Whether the source has both cameras.
    pub fn is_stereo(&self) -> bool {
        self.camera(CameraId::Left).is_some() && self.camera(CameraId::Right).is_some()
    }
}

/// What [`CameraStream::next_batch`] produced.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum StreamStatus {
    /// The batch holds new data (or only a watermark advance); call again.
    Batch,
    /// The stream ended normally (end of file, `stop()` was called); the batch may still hold a
    /// last bit of data.
    End,
}

/// Why a source failed. Carries what a user needs to find the problem; hot paths never build it
/// (decoder errors are counted in [`StreamHealth`]).
#[derive(Debug)]
pub enum SourceError {
    /// Reading a file or device failed.
    Io {
        /// The file or device.
        what: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The data is not what it claims to be.
    Format {
        /// The file, topic or device.
        what: String,
        /// Where in it (offset, message index, time).
        at: String,
        /// What is wrong.
        reason: String,
    },
    /// The camera went away while streaming (unplugged, USB error): terminal for the pair.
    Disconnected {
        /// The camera.
        camera: CameraId,
        /// What the transport said.
        reason: String,
    },
    /// The operation is not possible in the current state (start twice, streams taken).
    State(String),
    /// Not supported on this platform or by this device.
    Unsupported(String),
}

impl fmt::Display for SourceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SourceError::Io { what, source } => write!(f, "{what}: {source}"),
            SourceError::Format { what, at, reason } => write!(f, "{what} at {at}: {reason}"),
            SourceError::Disconnected { camera, reason } => {
                write!(f, "{camera} camera disconnected: {reason}")
            }
            SourceError::State(s) => write!(f, "source state: {s}"),
            SourceError::Unsupported(s) => write!(f, "unsupported: {s}"),
        }
    }
}

impl std::error::Error for SourceError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SourceError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// One camera's stream of batches. Runs on a thread of its own (the transport's pump), so it
/// may block: a USB stream waits for the next bulk completion, a replay stream reads the file.
pub trait CameraStream: Send {
    /// Which camera this is.
    fn camera(&self) -> CameraId;

    /// Fills `batch` (after clearing it) with the next data, up to its capacity, and raises its
    /// watermark. Blocks until data is there or the stream ends.
    ///
    /// Decoding problems inside the stream are counted in [`CameraStream::health`], not
    /// returned; an `Err` is terminal (the file is unreadable, the camera is gone).
    fn next_batch(&mut self, batch: &mut EventBatch) -> Result<StreamStatus, SourceError>;

    /// The counters this stream updates.
    fn health(&self) -> Arc<StreamHealth>;
}

/// A stereo (or monocular) event source: USB cameras, a recording, or the simulator.
///
/// Life cycle: construct (cheap, no I/O) → [`EventSource::open`] (claims devices, reads file
/// headers, fills [`SourceInfo`]) → [`EventSource::start`] (starts streaming, hands out one
/// [`CameraStream`] per camera) → [`EventSource::stop`]. Downstream code sees only this trait,
/// so it cannot tell a replayed recording from a live rig.
pub trait EventSource: Send {
    /// Opens the devices or files and learns their metadata. Idempotent.
    fn open(&mut self) -> Result<&SourceInfo, SourceError>;

    /// The metadata; `None` before a successful [`EventSource::open`].
    fn info(&self) -> Option<&SourceInfo>;

    /// Starts streaming and returns one stream per camera, left first. For a hardware rig this
    /// starts the slave before the master. Calling it twice without `stop` is a `State` error.
    fn start(&mut self) -> Result<Vec<Box<dyn CameraStream>>, SourceError>;

    /// Stops streaming; the streams handed out by `start` then end with [`StreamStatus::End`].
    fn stop(&mut self) -> Result<(), SourceError>;

    /// Current counters of camera `id` (zeros for a camera the source lacks).
    fn health(&self, id: CameraId) -> HealthSnapshot;
}
