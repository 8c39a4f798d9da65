//! Host clocks and replay pacing. The pipeline never reads a clock; only pumps and the binary do,
//! through [`Clock`], so tests can step a [`ManualClock`].

use std::sync::Mutex;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::{Duration, Instant};

/// A monotonic host clock.
pub trait Clock: Send + Sync {
    /// Time since an arbitrary fixed origin.
    fn now(&self) -> Duration;
    /// Blocks until [`Clock::now`] reaches `t` (returns at once if it has).
    fn sleep_until(&self, t: Duration);
}

/// The real monotonic clock.
#[derive(Debug)]
pub struct SystemClock {
    origin: Instant,
}

impl Default for SystemClock {
    fn default() -> Self {
        SystemClock {
            origin: Instant::now(),
        }
    }
}

impl Clock for SystemClock {
    fn now(&self) -> Duration {
        self.origin.elapsed()
    }

    fn sleep_until(&self, t: Duration) {
        let now = self.now();
        if t > now {
            std::thread::sleep(t - now);
        }
    }
}

/// A clock that moves only when told to; `sleep_until` jumps it forward (tests).
#[derive(Debug, Default)]
pub struct ManualClock {
    now: Mutex<Duration>,
}

impl ManualClock {
    /// Moves the clock forward by `d`.
    pub fn advance(&self, d: Duration) {
        *self.now.lock().unwrap_or_else(|e| e.into_inner()) += d;
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Duration {
        *self.now.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn sleep_until(&self, t: Duration) {
        let mut now = self.now.lock().unwrap_or_else(|e| e.into_inner());
        if t > *now {
            *now = t;
        }
    }
}

/// Paces replay to sensor time: data stamped `t` is released at host time
/// `origin_host + (t − origin_sensor) / speed`. Shared by the pumps of both cameras so that they
/// stay aligned; the first camera to ask fixes the origin.
pub struct Pacer {
    clock: Box<dyn Clock>,
    speed: f64,
    origin_sensor_us: AtomicI64,
    origin_host: Mutex<Option<Duration>>,
}

impl Pacer {
    /// Slowest and fastest speed factors accepted.
    pub const SPEED_RANGE: (f64, f64) = (0.25, 8.0);

    /// A pacer at `speed` × real time, or `None` if `speed` is outside [`Pacer::SPEED_RANGE`].
    pub fn new(clock: Box<dyn Clock>, speed: f64) -> Option<Pacer> {
        let (lo, hi) = Self::SPEED_RANGE;
        (speed.is_finite() && (lo..=hi).contains(&speed)).then(|| Pacer {
            clock,
            speed,
            origin_sensor_us: AtomicI64::new(i64::MIN),
            origin_host: Mutex::new(None),
        })
    }

    /// The host time at which data stamped `t_us` is due.
    pub fn due(&self, t_us: i64) -> Duration {
        let mut host = self.origin_host.lock().unwrap_or_else(|e| e.into_inner());
        if host.is_none() {
            *host = Some(self.clock.now());
            self.origin_sensor_us.store(t_us, Ordering::SeqCst);
        }
        let origin_t = self.origin_sensor_us.load(Ordering::SeqCst);
        let origin_h = host.unwrap_or_default();
        let dt_us = (t_us - origin_t).max(0) as f64 / self.speed;
        origin_h + Duration::from_secs_f64(dt_us * 1e-6)
    }

    /// Blocks until data stamped `t_us` is due.
    pub fn wait_for(&self, t_us: i64) {
        let due = self.due(t_us);
        self.clock.sleep_until(due);
    }

    /// The clock's current time.
    pub fn now(&self) -> Duration {
        self.clock.now()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    struct Shared(Arc<ManualClock>);
    impl Clock for Shared {
        fn now(&self) -> Duration {
            self.0.now()
        }
        fn sleep_until(&self, t: Duration) {
            self.0.sleep_until(t)
        }
    }

    #[test]
    fn pacing_follows_sensor_time_over_speed() {
        let clock = Arc::new(ManualClock::default());
        clock.advance(Duration::from_secs(7));
        let p = Pacer::new(Box::new(Shared(clock.clone())), 4.0).expect("4x is allowed");
        assert_eq!(p.due(1_000_000), Duration::from_secs(7));
        assert_eq!(
            p.due(3_000_000),
            Duration::from_secs(7) + Duration::from_millis(500)
        );
        p.wait_for(5_000_000);
        assert_eq!(clock.now(), Duration::from_secs(8));
        assert_eq!(
            p.due(0),
            Duration::from_secs(7),
            "data before the origin is due at once"
        );
    }

    #[test]
    fn speed_outside_range_is_refused() {
        assert!(Pacer::new(Box::new(ManualClock::default()), 0.1).is_none());
        assert!(Pacer::new(Box::new(ManualClock::default()), 9.0).is_none());
        assert!(Pacer::new(Box::new(ManualClock::default()), f64::NAN).is_none());
    }
}
