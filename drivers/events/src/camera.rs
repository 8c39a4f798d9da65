//! Camera identities and per-camera metadata.

use std::fmt;

/// Which camera of the stereo pair. A monocular source has only `Left`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CameraId {
    /// The reference camera: ticks and poses are expressed in its sensor time and frame.
    Left,
    /// The second camera of the pair.
    Right,
}

impl CameraId {
    /// Both cameras, left first.
    pub const BOTH: [CameraId; 2] = [CameraId::Left, CameraId::Right];

    /// 0 for left, 1 for right (array index).
    #[inline]
    pub fn index(self) -> usize {
        match self {
            CameraId::Left => 0,
            CameraId::Right => 1,
        }
    }

    /// The inverse of [`CameraId::index`]; `None` above 1.
    pub fn from_index(i: usize) -> Option<CameraId> {
        match i {
            0 => Some(CameraId::Left),
            1 => Some(CameraId::Right),
            _ => None,
        }
    }

    /// The other camera of the pair.
    pub fn other(self) -> CameraId {
        match self {
            CameraId::Left => CameraId::Right,
            CameraId::Right => CameraId::Left,
        }
    }

    /// `"left"` or `"right"`.
    pub fn name(self) -> &'static str {
        match self {
            CameraId::Left => "left",
            CameraId::Right => "right",
        }
    }
}

impl fmt::Display for CameraId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Who made the camera (decides the wire formats and the control protocol).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum Vendor {
    /// Prophesee EVK3/EVK4 and compatible (EVT 2/2.1/3 streams).
    Prophesee,
    /// iniVation DAVIS and DVXplorer (16-bit event words, libcaer encodings).
    Inivation,
    /// sdevo's own simulator.
    Simulator,
    /// Not known (for example a recording from another tool).
    Unknown,
}

impl Vendor {
    /// Lower-case name used in files and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Vendor::Prophesee => "prophesee",
            Vendor::Inivation => "inivation",
            Vendor::Simulator => "simulator",
            Vendor::Unknown => "unknown",
        }
    }

    /// Parses [`Vendor::name`]; anything else is `Unknown`.
    pub fn parse(s: &str) -> Vendor {
        match s {
            "prophesee" => Vendor::Prophesee,
            "inivation" => Vendor::Inivation,
            "simulator" => Vendor::Simulator,
            _ => Vendor::Unknown,
        }
    }
}

/// The camera's role in hardware synchronisation.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub enum SyncRole {
    /// Free-running own clock.
    Standalone,
    /// Drives the shared clock (Prophesee sync out / the DAVIS timestamp master).
    Master,
    /// Counts the master's clock.
    Slave,
    /// Not known (recordings from other tools).
    Unknown,
}

impl SyncRole {
    /// Lower-case name used in files and JSON.
    pub fn name(self) -> &'static str {
        match self {
            SyncRole::Standalone => "standalone",
            SyncRole::Master => "master",
            SyncRole::Slave => "slave",
            SyncRole::Unknown => "unknown",
        }
    }

    /// Parses [`SyncRole::name`]; anything else is `Unknown`.
    pub fn parse(s: &str) -> SyncRole {
        match s {
            "standalone" => SyncRole::Standalone,
            "master" => SyncRole::Master,
            "slave" => SyncRole::Slave,
            _ => SyncRole::Unknown,
        }
    }
}

/// What is known about one camera of a source. Filled at open time, never changes while streaming.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraInfo {
    /// Position in the stereo pair.
    pub id: CameraId,
    /// Maker.
    pub vendor: Vendor,
    /// Model name as the device or file reports it (for example `EVK4`, `DAVIS346`).
    pub model: String,
    /// Serial number as the device or file reports it; empty when unknown.
    pub serial: String,
    /// Sensor width in pixels.
    pub width: u16,
    /// Sensor height in pixels.
    pub height: u16,
    /// Role in hardware synchronisation.
    pub sync_role: SyncRole,
    /// Where the stream comes from: a topic name, a USB path, a file name.
    pub origin: String,
}

impl CameraInfo {
    /// A camera known only by maker, model and size: no serial, sync role unknown, no origin.
    pub fn new(id: CameraId, vendor: Vendor, model: &str, width: u16, height: u16) -> CameraInfo {
        CameraInfo {
            id,
            vendor,
            model: model.to_string(),
            serial: String::new(),
            width,
            height,
            sync_role: SyncRole::Unknown,
            origin: String::new(),
        }
    }

    /// Whether `(x, y)` is a valid pixel of this sensor.
    #[inline]
    pub fn contains(&self, x: u16, y: u16) -> bool {
        x < self.width && y < self.height
    }
}
