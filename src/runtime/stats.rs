//! Per-stage latency statistics with bounded memory (a log-spaced histogram), for runs of any
//! length.

use serde_json::{Value, json};

/// Bucket growth factor: percentiles are exact to within 2 %.
const GROWTH: f64 = 1.02;
/// Buckets cover 1 µs to about 10⁴ s.
const BUCKETS: usize = 1200;

/// Latency samples of one stage, in microseconds.
#[derive(Clone, Debug)]
pub struct Latency {
    count: u64,
    sum_us: f64,
    min_us: f64,
    max_us: f64,
    buckets: Box<[u32; BUCKETS]>,
}

impl Default for Latency {
    fn default() -> Latency {
        Latency {
            count: 0,
            sum_us: 0.0,
            min_us: f64::INFINITY,
            max_us: 0.0,
            buckets: Box::new([0; BUCKETS]),
        }
    }
}

fn bucket_of(us: f64) -> usize {
    if us <= 1.0 {
        return 0;
    }
    ((us.ln() / GROWTH.ln()) as usize + 1).min(BUCKETS - 1)
}

/// The upper edge of bucket `b`.
fn bucket_top(b: usize) -> f64 {
    GROWTH.powi(b as i32)
}

impl Latency {
    /// Adds one sample (negative or non-finite samples count as 0).
    pub fn add(&mut self, us: f64) {
        let us = if us.is_finite() && us > 0.0 { us } else { 0.0 };
        self.count += 1;
        self.sum_us += us;
        self.min_us = self.min_us.min(us);
        self.max_us = self.max_us.max(us);
        let b = bucket_of(us);
        self.buckets[b] = self.buckets[b].saturating_add(1);
    }

    /// Number of samples.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Mean in µs (0 without samples).
    pub fn mean_us(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum_us / self.count as f64
        }
    }

    /// The `q`-quantile (0..=1) in µs, within 2 %, clamped to the observed range.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        if rank == 1 {
            return self.min_us;
        }
        if rank >= self.count {
            return self.max_us;
        }
        let mut seen = 0u64;
        for (b, &n) in self.buckets.iter().enumerate() {
            seen += n as u64;
            if seen >= rank {
                return bucket_top(b).clamp(self.min_us, self.max_us);
            }
        }
        self.max_us
    }

    /// `{count, mean_ms, p50_ms, p95_ms, max_ms}`.
    pub fn to_json(&self) -> Value {
        let ms = |us: f64| (us / 1e3 * 1e4).round() / 1e4;
        json!({"count": self.count(), "mean_ms": ms(self.mean_us()),
               "p50_ms": ms(self.quantile_us(0.5)), "p95_ms": ms(self.quantile_us(0.95)),
               "max_ms": ms(if self.count == 0 { 0.0 } else { self.max_us })})
    }
}

/// The stages the tracking loop times.
pub const STAGES: [&str; 6] = ["voxels", "encoders", "update", "ba", "other", "step"];

/// Latencies of every stage.
#[derive(Clone, Debug, Default)]
pub struct StageStats {
    stages: [Latency; 6],
}

impl StageStats {
    /// Adds a sample to stage `name` (one of [`STAGES`]; others are ignored).
    pub fn add(&mut self, name: &str, us: f64) {
        if let Some(i) = STAGES.iter().position(|s| *s == name) {
            self.stages[i].add(us);
        }
    }

    /// `{stage: {count, mean_ms, …}}` for stages with samples.
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        for (name, l) in STAGES.iter().zip(&self.stages) {
            if l.count > 0 {
                m.insert(name.to_string(), l.to_json());
            }
        }
        Value::Object(m)
    }

    /// A human-readable table, one line per stage with samples.
    pub fn table(&self) -> String {
        let mut s = String::from("stage        frames   mean ms    p50 ms    p95 ms    max ms\n");
        for (name, l) in STAGES.iter().zip(&self.stages) {
            if l.count == 0 {
                continue;
            }
            s.push_str(&format!(
                "{name:<10} {:>8} {:>9.2} {:>9.2} {:>9.2} {:>9.2}\n",
                l.count,
                l.mean_us() / 1e3,
                l.quantile_us(0.5) / 1e3,
                l.quantile_us(0.95) / 1e3,
                l.max_us / 1e3
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_within_two_percent() {
        let mut l = Latency::default();
        for i in 1..=1000 {
            l.add(i as f64 * 100.0);
        }
        assert_eq!(l.count(), 1000);
        assert!((l.mean_us() - 50_050.0).abs() < 1e-6);
        let p50 = l.quantile_us(0.5);
        assert!((p50 / 50_000.0 - 1.0).abs() < 0.02, "p50 {p50}");
        let p95 = l.quantile_us(0.95);
        assert!((p95 / 95_000.0 - 1.0).abs() < 0.02, "p95 {p95}");
        assert_eq!(l.quantile_us(1.0), 100_000.0);
        assert_eq!(l.quantile_us(0.0), 100.0);
    }

    #[test]
    fn empty_and_odd_samples() {
        let mut l = Latency::default();
        assert_eq!(l.quantile_us(0.5), 0.0);
        assert_eq!(l.to_json()["max_ms"], 0.0);
        l.add(f64::NAN);
        l.add(-5.0);
        l.add(1e12);
        assert_eq!(l.count(), 3);
        assert!(l.quantile_us(0.5) <= 1.0, "the first bucket holds 0..=1 µs");
        assert_eq!(l.quantile_us(1.0), 1e12);
        let mut s = StageStats::default();
        s.add("ba", 1500.0);
        s.add("nonsense", 1.0);
        assert_eq!(s.to_json()["ba"]["count"], 1);
        assert!(s.to_json().get("ba").is_some());
        assert!(s.to_json().get("voxels").is_none());
        assert!(s.table().contains("ba"));
    }
}
