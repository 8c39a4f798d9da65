//! Checking, after start, that the two cameras of a hardware-synchronised pair share one time
//! base: pair the trigger edges both cameras saw (one pulse wired to both trigger inputs) and
//! measure offset and drift; for iniVation also require that both saw the master's timestamp
//! reset.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use events::CameraId;

/// Thresholds of the check.
#[derive(Copy, Clone, Debug)]
pub struct SyncCheckConfig {
    /// Largest |median offset| between paired triggers, µs, for a shared clock.
    pub max_offset_us: f64,
    /// Largest |drift|, parts per million.
    pub max_drift_ppm: f64,
    /// Paired triggers needed for a verdict.
    pub min_pairs: usize,
    /// Host time after start after which the check concludes with what it has.
    pub deadline: Duration,
    /// Whether both streams must see a timestamp reset (iniVation).
    pub need_resets: bool,
}

impl Default for SyncCheckConfig {
    fn default() -> Self {
        SyncCheckConfig {
            max_offset_us: 100.0,
            max_drift_ppm: 10.0,
            min_pairs: 8,
            deadline: Duration::from_secs(3),
            need_resets: false,
        }
    }
}

/// Outcome of the check.
#[derive(Clone, Debug, PartialEq)]
pub enum SyncVerdict {
    /// Not enough evidence yet.
    Pending,
    /// Both streams count the same clock (within the thresholds).
    Synced,
    /// They do not; the reason says what was measured.
    NotSynced(String),
    /// The deadline passed without evidence either way (no triggers reached both cameras).
    Unverified(String),
}

/// What the check measured.
#[derive(Clone, Debug, PartialEq)]
pub struct SyncReport {
    /// The verdict.
    pub verdict: SyncVerdict,
    /// Trigger pairs used.
    pub pairs: usize,
    /// Median right − left trigger time, µs.
    pub offset_us: f64,
    /// Slope of (right − left) over left time, ppm.
    pub drift_ppm: f64,
    /// Timestamp resets seen per camera (left, right).
    pub resets: [u64; 2],
}

impl std::fmt::Display for SyncReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = match &self.verdict {
            SyncVerdict::Pending => "pending".to_string(),
            SyncVerdict::Synced => "shared time base".to_string(),
            SyncVerdict::NotSynced(r) => format!("NOT synchronised: {r}"),
            SyncVerdict::Unverified(r) => format!("unverified: {r}"),
        };
        write!(
            f,
            "{v} ({} trigger pairs, offset {:.1} µs, drift {:.2} ppm, resets L{} R{})",
            self.pairs, self.offset_us, self.drift_ppm, self.resets[0], self.resets[1]
        )
    }
}

const MAX_TRIGGERS: usize = 512;

struct State {
    triggers: [Vec<i64>; 2],
    resets: [u64; 2],
    started: Option<Instant>,
    decided: Option<SyncReport>,
}

/// Shared by both streams of a pair; each pushes what it decodes.
pub struct SyncMonitor {
    config: SyncCheckConfig,
    state: Mutex<State>,
}

/// Median, offset and drift of paired trigger times (right − left against left).
pub fn measure(left: &[i64], right: &[i64]) -> (usize, f64, f64) {
    let n = left.len().min(right.len());
    if n == 0 {
        return (0, 0.0, 0.0);
    }
    let mut d: Vec<f64> = (0..n).map(|i| (right[i] - left[i]) as f64).collect();
    let xs: Vec<f64> = left[..n].iter().map(|&t| t as f64).collect();
    let mx = xs.iter().sum::<f64>() / n as f64;
    let my = d.iter().sum::<f64>() / n as f64;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for i in 0..n {
        sxy += (xs[i] - mx) * (d[i] - my);
        sxx += (xs[i] - mx) * (xs[i] - mx);
    }
    let drift = if sxx > 0.0 { sxy / sxx * 1e6 } else { 0.0 };
    d.sort_by(|a, b| a.total_cmp(b));
    (n, d[n / 2], drift)
}

impl SyncMonitor {
    /// A monitor with `config`; the deadline counts from [`SyncMonitor::started`].
    pub fn new(config: SyncCheckConfig) -> SyncMonitor {
        SyncMonitor {
            config,
            state: Mutex::new(State {
                triggers: [
                    Vec::with_capacity(MAX_TRIGGERS),
                    Vec::with_capacity(MAX_TRIGGERS),
                ],
                resets: [0, 0],
                started: None,
                decided: None,
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Marks the moment both cameras were started.
    pub fn started(&self, now: Instant) {
        self.lock().started = Some(now);
    }

    /// Records rising trigger edges of `camera` (times in its sensor µs).
    pub fn push_triggers(&self, camera: CameraId, rising_times: impl Iterator<Item = i64>) {
        let mut s = self.lock();
        if s.decided.is_some() {
            return;
        }
        let v = &mut s.triggers[camera.index()];
        for t in rising_times {
            if v.len() < MAX_TRIGGERS {
                v.push(t);
            }
        }
    }

    /// Records the number of timestamp resets `camera` has seen.
    pub fn set_resets(&self, camera: CameraId, n: u64) {
        self.lock().resets[camera.index()] = n;
    }

    /// The report now; once a verdict other than `Pending` is reached it stays.
    pub fn report(&self, now: Instant) -> SyncReport {
        let mut s = self.lock();
        if let Some(r) = &s.decided {
            return r.clone();
        }
        let c = &self.config;
        let (pairs, offset, drift) = measure(&s.triggers[0], &s.triggers[1]);
        let late = s
            .started
            .is_some_and(|t0| now.duration_since(t0) >= c.deadline);
        let resets_ok = !c.need_resets || (s.resets[0] > 0 && s.resets[1] > 0);
        let verdict = if c.need_resets && late && !resets_ok {
            SyncVerdict::NotSynced(format!(
                "the master's timestamp reset did not reach both cameras (resets seen: left {}, \
                 right {}); check the sync cable",
                s.resets[0], s.resets[1]
            ))
        } else if pairs >= c.min_pairs && resets_ok {
            if offset.abs() > c.max_offset_us || drift.abs() > c.max_drift_ppm {
                SyncVerdict::NotSynced(format!(
                    "paired triggers differ by {offset:.1} µs (limit {}) and drift {drift:.2} ppm \
                     (limit {}); check the sync cable and that the slave was configured",
                    c.max_offset_us, c.max_drift_ppm
                ))
            } else {
                SyncVerdict::Synced
            }
        } else if late {
            if c.need_resets && resets_ok && pairs == 0 {
                SyncVerdict::Synced
            } else {
                SyncVerdict::Unverified(format!(
                    "only {pairs} trigger pairs within {:?}; wire one trigger pulse to both \
                     cameras' trigger inputs to measure offset and drift",
                    c.deadline
                ))
            }
        } else {
            SyncVerdict::Pending
        };
        let report = SyncReport {
            verdict: verdict.clone(),
            pairs,
            offset_us: offset,
            drift_ppm: drift,
            resets: s.resets,
        };
        if verdict != SyncVerdict::Pending {
            s.decided = Some(report.clone());
        }
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_and_drift_are_measured() {
        let l: Vec<i64> = (0..50).map(|i| i * 10_000).collect();
        let r: Vec<i64> = l.iter().map(|&t| t + 37_000 + t / 10_000).collect();
        let (n, off, drift) = measure(&l, &r);
        assert_eq!(n, 50);
        assert!((off - 37_025.0).abs() < 30.0, "{off}");
        assert!((drift - 100.0).abs() < 0.5, "{drift}");
    }

    #[test]
    fn verdicts() {
        let t0 = Instant::now();
        let m = SyncMonitor::new(SyncCheckConfig::default());
        m.started(t0);
        assert_eq!(m.report(t0).verdict, SyncVerdict::Pending);
        m.push_triggers(CameraId::Left, (0..10).map(|i| i * 1000));
        m.push_triggers(CameraId::Right, (0..10).map(|i| i * 1000 + 2));
        assert_eq!(m.report(t0).verdict, SyncVerdict::Synced);
        let m = SyncMonitor::new(SyncCheckConfig::default());
        m.started(t0);
        let late = t0 + Duration::from_secs(5);
        assert!(matches!(m.report(late).verdict, SyncVerdict::Unverified(_)));
    }
}
