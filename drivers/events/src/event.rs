//! Single events: change detection (CD), external triggers and IMU samples.

/// Sign of a brightness change. `On` is an increase (Prophesee polarity 1, iniVation polarity 1).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Polarity {
    /// Brightness decrease.
    Off = 0,
    /// Brightness increase.
    On = 1,
}

impl Polarity {
    /// From a raw polarity bit (anything non-zero is `On`).
    #[inline]
    pub fn from_bit(bit: impl Into<u32>) -> Polarity {
        if bit.into() != 0 {
            Polarity::On
        } else {
            Polarity::Off
        }
    }

    /// +1.0 for `On`, −1.0 for `Off` (the voxel-grid sign).
    #[inline]
    pub fn sign(self) -> f32 {
        match self {
            Polarity::On => 1.0,
            Polarity::Off => -1.0,
        }
    }

    /// 1 for `On`, 0 for `Off`.
    #[inline]
    pub fn bit(self) -> u8 {
        self as u8
    }
}

/// One change-detection event at raw (unrectified) sensor pixel `(x, y)`, `(0, 0)` top-left.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
#[repr(C)]
pub struct Event {
    /// Sensor time in microseconds (the camera counter, extended to 64 bits).
    pub t: i64,
    /// Column, 0 ≤ x < width.
    pub x: u16,
    /// Row, 0 ≤ y < height.
    pub y: u16,
    /// Sign of the change.
    pub polarity: Polarity,
}

impl Event {
    /// Builds an event; `t` in microseconds.
    #[inline]
    pub fn new(t: i64, x: u16, y: u16, polarity: Polarity) -> Event {
        Event { t, x, y, polarity }
    }
}

/// An event moved to rectified, undistorted image coordinates (calib's per-pixel table makes
/// them; the voxel grids consume them). Pixel centres sit at integers:
/// `−0.5 ≤ x < width − 0.5`, `−0.5 ≤ y < height − 0.5`.
#[derive(Copy, Clone, Debug, PartialEq)]
#[repr(C)]
pub struct RectifiedEvent {
    /// Sensor time in microseconds (unchanged by rectification).
    pub t: i64,
    /// Rectified column in full-resolution pixels.
    pub x: f32,
    /// Rectified row in full-resolution pixels.
    pub y: f32,
    /// Sign of the change (unchanged).
    pub polarity: Polarity,
}

/// An edge on an external trigger input, timestamped on the same counter as CD events.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub struct TriggerEvent {
    /// Sensor time in microseconds.
    pub t: i64,
    /// Trigger channel id as the camera reports it (EVK4 main input = 0, EVK3 loopback = 6).
    pub channel: u8,
    /// `true` for a rising edge.
    pub rising: bool,
}

/// One inertial sample, already scaled to SI units, in the IMU's own axes.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ImuSample {
    /// Sensor time in microseconds.
    pub t: i64,
    /// Specific force in m/s².
    pub accel_mps2: [f32; 3],
    /// Angular rate in rad/s.
    pub gyro_radps: [f32; 3],
    /// Die temperature in °C (NaN when unknown).
    pub temperature_c: f32,
}
