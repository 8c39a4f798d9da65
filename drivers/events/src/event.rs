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
///
/// 16 bytes: the time and the polarity share one word (`t · 2 + polarity bit`), so the
/// rectification kernel writes one event with two 8-byte stores and a stream of them is a
/// third smaller than with a separate polarity byte and its padding. Read them with
/// [`RectifiedEvent::t`] and [`RectifiedEvent::polarity`]; `x` and `y` are plain fields.
#[derive(Copy, Clone, PartialEq)]
#[repr(C, align(16))]
pub struct RectifiedEvent {
    /// `t << 1 | polarity bit`.
    t_polarity: i64,
    /// Rectified column in full-resolution pixels.
    pub x: f32,
    /// Rectified row in full-resolution pixels.
    pub y: f32,
}

impl RectifiedEvent {
    /// Times this large or larger in magnitude (2⁶² µs, about 146 000 years) do not fit beside
    /// the polarity bit.
    pub const T_LIMIT: i64 = 1 << 62;

    /// An event at sensor time `t` (µs, `|t| < T_LIMIT`: the top bit of a larger magnitude is
    /// lost), rectified position `(x, y)` in full-resolution pixels, and `polarity`.
    #[inline(always)]
    pub fn new(t: i64, x: f32, y: f32, polarity: Polarity) -> RectifiedEvent {
        RectifiedEvent {
            t_polarity: Self::pack(t, polarity),
            x,
            y,
        }
    }

    /// The combined time/polarity word of [`RectifiedEvent::new`] (for kernels that build the
    /// 16 bytes themselves).
    #[inline(always)]
    pub fn pack(t: i64, polarity: Polarity) -> i64 {
        t.wrapping_shl(1) | polarity as i64
    }

    /// Sensor time in microseconds (unchanged by rectification).
    #[inline(always)]
    pub fn t(&self) -> i64 {
        self.t_polarity >> 1
    }

    /// Sign of the change (unchanged by rectification).
    #[inline(always)]
    pub fn polarity(&self) -> Polarity {
        if self.t_polarity & 1 != 0 {
            Polarity::On
        } else {
            Polarity::Off
        }
    }

    /// +1.0 for `On`, −1.0 for `Off` (the voxel-grid sign), without a branch.
    #[inline(always)]
    pub fn sign(&self) -> f32 {
        (self.t_polarity & 1) as f32 * 2.0 - 1.0
    }
}

impl std::fmt::Debug for RectifiedEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RectifiedEvent")
            .field("t", &self.t())
            .field("x", &self.x)
            .field("y", &self.y)
            .field("polarity", &self.polarity())
            .finish()
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rectified_event_is_16_bytes_and_keeps_time_and_polarity() {
        assert_eq!(std::mem::size_of::<RectifiedEvent>(), 16);
        let lim = RectifiedEvent::T_LIMIT;
        for t in [0, 1, -1, 20, -20, 1_700_000_000_000_000, lim - 1, -lim] {
            for p in [Polarity::Off, Polarity::On] {
                let e = RectifiedEvent::new(t, -0.5, 479.25, p);
                assert_eq!((e.t(), e.polarity(), e.x, e.y), (t, p, -0.5, 479.25));
                assert_eq!(e.sign(), p.sign());
            }
        }
        let e = RectifiedEvent::new(7, 1.0, 2.0, Polarity::On);
        assert_eq!(
            format!("{e:?}"),
            "RectifiedEvent { t: 7, x: 1.0, y: 2.0, polarity: On }"
        );
    }
}
