//! Two time types that are never mixed: sensor time (the camera's own counter) and host time.

/// Microseconds on one camera's own counter (or the shared counter of a hardware-synchronised
/// rig). Signed so that offsets between unsynchronised cameras can be applied without wrapping.
/// Never compared with [`HostTime`].
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct SensorTime(pub i64);

impl SensorTime {
    /// The earliest representable time; used as "nothing seen yet".
    pub const MIN: SensorTime = SensorTime(i64::MIN);
    /// The latest representable time; a stream that ended has this watermark.
    pub const MAX: SensorTime = SensorTime(i64::MAX);

    /// Microseconds as a plain integer.
    pub fn as_us(self) -> i64 {
        self.0
    }

    /// Seconds as a float (for TUM files and printing).
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-6
    }

    /// `self + us`, saturating at the ends of the range.
    pub fn saturating_add_us(self, us: i64) -> SensorTime {
        SensorTime(self.0.saturating_add(us))
    }
}

/// Nanoseconds since the Unix epoch on the host's wall clock, as stamped into ROS headers.
/// Only the binary reads the clock; everything else receives host times as values.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct HostTime(pub u64);

impl HostTime {
    /// Splits into ROS `builtin_interfaces/Time` (seconds, nanoseconds). Times past 2106 saturate.
    pub fn to_ros(self) -> (i32, u32) {
        let sec = (self.0 / 1_000_000_000).min(i32::MAX as u64) as i32;
        (sec, (self.0 % 1_000_000_000) as u32)
    }

    /// Builds from ROS `(sec, nanosec)`; negative seconds clamp to zero.
    pub fn from_ros(sec: i32, nanosec: u32) -> HostTime {
        HostTime((sec.max(0) as u64) * 1_000_000_000 + nanosec as u64)
    }
}

/// A half-open window `[start, end)` of sensor time: one tracker tick (100 ms by default).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash)]
pub struct TickWindow {
    /// First microsecond inside the window.
    pub start: SensorTime,
    /// First microsecond after the window.
    pub end: SensorTime,
}

impl TickWindow {
    /// Window length in microseconds.
    pub fn len_us(&self) -> i64 {
        self.end.0 - self.start.0
    }

    /// Whether `t` lies in `[start, end)`.
    pub fn contains(&self, t: SensorTime) -> bool {
        self.start <= t && t < self.end
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_time_round_trip() {
        let t = HostTime(1_744_227_144_744_197_147);
        let (s, ns) = t.to_ros();
        assert_eq!(HostTime::from_ros(s, ns), t);
    }

    #[test]
    fn window_is_half_open() {
        let w = TickWindow {
            start: SensorTime(100),
            end: SensorTime(200),
        };
        assert!(w.contains(SensorTime(100)));
        assert!(!w.contains(SensorTime(200)));
        assert_eq!(w.len_us(), 100);
    }
}
