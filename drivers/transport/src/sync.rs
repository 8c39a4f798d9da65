//! The stereo synchroniser: pairs the left and right streams into fixed windows of sensor time.
//!
//! Rules (each is tested in `tests/sync_props.rs`):
//! * Windows are `[origin + k·window_us, origin + (k+1)·window_us)` in left-camera sensor time;
//!   the origin is the first left event (or a configured time). Right times are mapped onto the
//!   left clock by the [`TimeMapping`] before they are compared or emitted.
//! * Every camera carries a watermark (all its future events are later). A window is emitted
//!   only when every camera's watermark has passed its end, or the camera's stream ended.
//! * A camera that lags the other by more than `stall_timeout_us` of sensor time past a window's
//!   end is declared stalled for that window: the window is emitted with `flags.stalled` set and
//!   the stall is counted. Events of that camera that arrive later for an emitted window are
//!   dropped and counted as late. Nothing is ever padded or invented.
//! * Events are delivered exactly once, in time order. Events that arrive out of order are
//!   repaired by sorting (counted); events before the origin are counted and dropped.
//!
//! Unsynchronised rigs: `TimeMapping::Estimate` measures the right→left offset once, from the
//! first events of both cameras (error: the difference of the cameras' first-event latencies,
//! typically 0.1–10 ms, and unbounded if one camera sees no motion at first) or from a trigger
//! edge fed to both cameras (error: the trigger input latency, ≈ 1 µs). Clock drift is measured
//! from later trigger pairs and reported, but not corrected: crystal drift of 10–100 ppm gives
//! 1–10 µs of error per 100 ms window after 1 s, which exceeds the tracker's needs only on long
//! runs. Hardware-synchronised rigs use `TimeMapping::Shared` and need none of this.

// Cameras are indexed 0 (left) and 1 (right) across several parallel arrays.
#![allow(clippy::needless_range_loop)]

use std::collections::VecDeque;
use std::sync::Arc;

use events::{CameraId, Event, EventBatch, StereoWindow, StreamHealth, TickWindow, TriggerEvent};

/// How right-camera time maps onto left-camera time.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum TimeMapping {
    /// Both cameras count one clock (hardware synchronisation, or a simulator).
    Shared,
    /// `t_left = t_right + right_to_left_us`.
    Fixed {
        /// The offset in µs.
        right_to_left_us: i64,
    },
    /// Measure the offset from the data, then treat it as fixed.
    Estimate(OffsetSource),
}

/// What the offset estimate is measured from.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum OffsetSource {
    /// The first event of each camera.
    FirstEvents,
    /// The first trigger edge seen by both cameras (optionally of one channel). Falls back to
    /// the first events, with a warning in [`SyncStats`], if no trigger arrives within 2 s of
    /// sensor time.
    Triggers {
        /// Only triggers of this channel, if set.
        channel: Option<u8>,
    },
}

/// A measured right→left clock offset.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct OffsetEstimate {
    /// `t_left = t_right + offset_us`.
    pub offset_us: i64,
    /// What it was measured from.
    pub source: OffsetSource,
    /// Trigger pairs seen so far (0 for first-event estimates).
    pub trigger_pairs: usize,
    /// Relative clock-rate difference measured from trigger pairs (right vs left), parts per
    /// million; needs at least two pairs at least 1 s apart.
    pub drift_ppm: Option<f64>,
}

/// Synchroniser settings.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct SyncConfig {
    /// Window length (tick) in µs; 100 ms by default.
    pub window_us: i64,
    /// How far (µs of sensor time) one camera may run ahead of a window's end before the other
    /// is declared stalled for it. Live sources only: [`crate::StereoReceiver`] waits for a
    /// replayed camera however far behind it is.
    pub stall_timeout_us: i64,
    /// How right-camera time maps onto left-camera time.
    pub mapping: TimeMapping,
    /// Start of the first window (left sensor time); `None` = the first left event.
    pub origin_us: Option<i64>,
    /// Whether the source has a right camera (`false` for monocular sources).
    pub stereo: bool,
}

impl Default for SyncConfig {
    fn default() -> Self {
        SyncConfig {
            window_us: 100_000,
            stall_timeout_us: 1_000_000,
            mapping: TimeMapping::Shared,
            origin_us: None,
            stereo: true,
        }
    }
}

/// Counters of the synchroniser.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SyncStats {
    /// Windows emitted.
    pub windows: u64,
    /// Windows emitted with a stalled camera.
    pub stalled_windows: u64,
    /// Per camera: events before the first window, dropped.
    pub before_start: [u64; 2],
    /// Per camera: events that arrived after their window was emitted, dropped.
    pub late: [u64; 2],
    /// Per camera: events that arrived out of time order and were sorted into place.
    pub out_of_order: [u64; 2],
    /// The offset in use, once known (`Shared` reports none).
    pub offset: Option<OffsetEstimate>,
    /// A trigger estimate was asked for but no trigger pair arrived in time.
    pub offset_fallback: bool,
}

const TRIGGER_WAIT_US: i64 = 2_000_000;
const MAX_TRIGGER_PAIRS: usize = 100_000;

#[derive(Default)]
struct Cam {
    present: bool,
    pending: VecDeque<Event>,
    triggers: VecDeque<TriggerEvent>,
    /// Raw (unmapped) watermark.
    watermark: i64,
    last_t: i64,
    first_t: Option<i64>,
    ended: bool,
    /// Raw time of the first data after a discontinuity, until a window takes it.
    discontinuity_at: Option<i64>,
    trigger_times: Vec<i64>,
    health: Option<Arc<StreamHealth>>,
}

/// Pairs left and right batches into [`StereoWindow`]s. Pure logic: no threads, no clock.
pub struct StereoSync {
    config: SyncConfig,
    cams: [Cam; 2],
    /// Right → left offset once known.
    offset: Option<i64>,
    next_start: Option<i64>,
    emitted_until: i64,
    index: u64,
    stats: SyncStats,
}

impl StereoSync {
    /// A synchroniser. `health` (per camera, index by [`CameraId::index`]) receives stall,
    /// late and out-of-order counts when given.
    ///
    /// # Panics
    /// If `config.window_us` is not positive (a configuration bug, checked by the CLI).
    pub fn new(config: SyncConfig, health: [Option<Arc<StreamHealth>>; 2]) -> StereoSync {
        assert!(config.window_us > 0, "window length must be positive");
        let [hl, hr] = health;
        let cam = |present, health| Cam {
            present,
            watermark: i64::MIN,
            last_t: i64::MIN,
            health,
            ..Cam::default()
        };
        let offset = match (config.stereo, config.mapping) {
            (false, _) | (_, TimeMapping::Shared) => Some(0),
            (true, TimeMapping::Fixed { right_to_left_us }) => Some(right_to_left_us),
            (true, TimeMapping::Estimate(_)) => None,
        };
        StereoSync {
            config,
            cams: [cam(true, hl), cam(config.stereo, hr)],
            offset,
            next_start: config.origin_us,
            emitted_until: i64::MIN,
            index: 0,
            stats: SyncStats {
                offset: match config.mapping {
                    TimeMapping::Fixed { right_to_left_us } if config.stereo => {
                        Some(OffsetEstimate {
                            offset_us: right_to_left_us,
                            source: OffsetSource::FirstEvents,
                            trigger_pairs: 0,
                            drift_ppm: None,
                        })
                    }
                    _ => None,
                },
                ..SyncStats::default()
            },
        }
    }

    /// The counters so far.
    pub fn stats(&self) -> SyncStats {
        let mut s = self.stats.clone();
        if let (Some(o), TimeMapping::Estimate(OffsetSource::Triggers { .. })) =
            (&mut s.offset, self.config.mapping)
        {
            let (l, r) = (&self.cams[0].trigger_times, &self.cams[1].trigger_times);
            o.trigger_pairs = l.len().min(r.len());
            o.drift_ppm = drift_ppm(l, r);
        }
        s
    }

    /// The configuration.
    pub fn config(&self) -> &SyncConfig {
        &self.config
    }

    fn offset_of(&self, c: usize) -> i64 {
        if c == 0 { 0 } else { self.offset.unwrap_or(0) }
    }

    /// Takes in one batch (copies its events; the batch can be recycled right after).
    pub fn push(&mut self, batch: &EventBatch) {
        let c = batch.camera.index();
        if !self.cams[c].present {
            return;
        }
        let late_bound = self.emitted_until.saturating_sub(self.offset_of(c));
        let origin_raw = self
            .next_start
            .map(|s| s - self.offset_of(c))
            .filter(|_| self.index == 0);
        let cam = &mut self.cams[c];
        if batch.flags.discontinuity {
            let at = batch
                .events
                .first()
                .map(|e| e.t)
                .unwrap_or(batch.watermark.0);
            cam.discontinuity_at.get_or_insert(at);
        }
        let want_channel = match self.config.mapping {
            TimeMapping::Estimate(OffsetSource::Triggers { channel }) => Some(channel),
            _ => None,
        };
        for t in &batch.triggers {
            if t.t < late_bound {
                continue;
            }
            if let Some(ch) = want_channel
                && ch.is_none_or(|ch| ch == t.channel)
                && cam.trigger_times.len() < MAX_TRIGGER_PAIRS
            {
                cam.trigger_times.push(t.t);
            }
            cam.triggers.push_back(*t);
        }
        if let Some(first) = batch.events.first() {
            cam.first_t.get_or_insert(first.t);
        }
        let evs = &batch.events[..];
        let sorted = evs.first().is_none_or(|f| f.t >= cam.last_t)
            && evs.windows(2).all(|w| w[0].t <= w[1].t);
        let floor = late_bound.max(origin_raw.unwrap_or(i64::MIN));
        if sorted && evs.first().is_none_or(|f| f.t >= floor) {
            cam.pending.extend(evs.iter());
        } else {
            Self::push_slow(cam, evs, late_bound, origin_raw, &mut self.stats, c);
        }
        if let Some(l) = evs.last() {
            cam.last_t = cam.last_t.max(l.t);
        }
        cam.watermark = cam.watermark.max(batch.watermark.0).max(cam.last_t);
    }

    /// Drops late and pre-origin events, counts disorder and sorts the new events into place.
    fn push_slow(
        cam: &mut Cam,
        evs: &[Event],
        late_bound: i64,
        origin_raw: Option<i64>,
        stats: &mut SyncStats,
        c: usize,
    ) {
        let mut running = cam.last_t;
        let mut late = 0u64;
        let mut before = 0u64;
        let mut disorder = 0u64;
        let mut min_new = i64::MAX;
        for e in evs {
            if e.t < late_bound {
                late += 1;
                continue;
            }
            if origin_raw.is_some_and(|o| e.t < o) {
                before += 1;
                continue;
            }
            if e.t < running {
                disorder += 1;
            }
            running = running.max(e.t);
            min_new = min_new.min(e.t);
            cam.pending.push_back(*e);
        }
        if disorder > 0 {
            // Sort only the tail that the new events can reach (insertion from the back, as
            // SDEVO's voxel node does); a stable sort keeps equal-time events in arrival order.
            let slice = cam.pending.make_contiguous();
            let from = slice.partition_point(|e| e.t <= min_new);
            slice[from..].sort_by_key(|e| e.t);
        }
        stats.late[c] += late;
        stats.before_start[c] += before;
        stats.out_of_order[c] += disorder;
        if let Some(h) = &cam.health {
            h.add_late_events(late);
            h.add_out_of_order(disorder);
        }
    }

    /// How far camera `id`'s data is complete, on the left clock (`i64::MAX` once ended,
    /// `i64::MIN` before any data). Right times use the offset once it is known.
    pub fn watermark(&self, id: CameraId) -> i64 {
        let cam = &self.cams[id.index()];
        if cam.ended || !cam.present {
            i64::MAX
        } else {
            cam.watermark.saturating_add(self.offset_of(id.index()))
        }
    }

    /// The camera's stream ended: its data is complete.
    pub fn end(&mut self, camera: CameraId) {
        self.cams[camera.index()].ended = true;
    }

    /// Whether every stream ended and every event went out in a window.
    pub fn is_finished(&self) -> bool {
        self.cams
            .iter()
            .all(|c| !c.present || (c.ended && c.pending.is_empty()))
    }

    fn resolve_offset(&mut self) -> bool {
        if self.offset.is_some() {
            return true;
        }
        let TimeMapping::Estimate(source) = self.config.mapping else {
            return true;
        };
        let (l, r) = (&self.cams[0], &self.cams[1]);
        let from_first = |l: &Cam, r: &Cam| Some(l.first_t? - r.first_t?);
        let estimate = match source {
            OffsetSource::FirstEvents => from_first(l, r),
            OffsetSource::Triggers { .. } => {
                if let (Some(a), Some(b)) = (l.trigger_times.first(), r.trigger_times.first()) {
                    Some(a - b)
                } else {
                    let waited =
                        |c: &Cam| c.first_t.is_some_and(|f| c.watermark - f > TRIGGER_WAIT_US);
                    if (waited(l) || l.ended) && (waited(r) || r.ended) {
                        self.stats.offset_fallback = true;
                        from_first(l, r)
                    } else {
                        None
                    }
                }
            }
        };
        let estimate = estimate.or_else(|| {
            // One camera never produced an event: nothing to measure; proceed without an offset.
            ((l.ended && l.first_t.is_none()) || (r.ended && r.first_t.is_none())).then_some(0)
        });
        if let Some(offset_us) = estimate {
            self.offset = Some(offset_us);
            let source = if self.stats.offset_fallback {
                OffsetSource::FirstEvents
            } else {
                source
            };
            self.stats.offset = Some(OffsetEstimate {
                offset_us,
                source,
                trigger_pairs: 0,
                drift_ppm: None,
            });
        }
        self.offset.is_some()
    }

    fn resolve_origin(&mut self) -> Option<i64> {
        if self.next_start.is_none() {
            let off = self.offset_of(1);
            let (l, r) = (&self.cams[0], &self.cams[1]);
            self.next_start = match (l.first_t, r.first_t) {
                (Some(t), _) => Some(t),
                // The left camera has shown nothing while the right one ran for a stall timeout
                // (or the left stream ended empty): start from the right camera's first event.
                (None, Some(tr))
                    if r.present
                        && (l.ended
                            || r.watermark + off - (tr + off) > self.config.stall_timeout_us) =>
                {
                    Some(tr + off)
                }
                _ => None,
            };
            if let Some(start) = self.next_start {
                // Drop what came before the origin.
                for c in 0..2 {
                    let o = start - self.offset_of(c);
                    let cam = &mut self.cams[c];
                    let n = count_before(&cam.pending, o);
                    cam.pending.drain(..n);
                    self.stats.before_start[c] += n as u64;
                    while cam.triggers.front().is_some_and(|t| t.t < o) {
                        cam.triggers.pop_front();
                    }
                }
            }
        }
        self.next_start
    }

    /// Emits the next complete window into `out` (cleared first). Returns `false` when no window
    /// is ready yet (or ever again, see [`StereoSync::is_finished`]).
    pub fn poll(&mut self, out: &mut StereoWindow) -> bool {
        if !self.resolve_offset() {
            return false;
        }
        let Some(start) = self.resolve_origin() else {
            return false;
        };
        if self.is_finished() {
            return false;
        }
        let end = start + self.config.window_us;
        let mapped_wm = |s: &Self, c: usize| {
            let cam = &s.cams[c];
            if cam.ended {
                i64::MAX
            } else {
                cam.watermark.saturating_add(s.offset_of(c))
            }
        };
        let mut stalled = [false; 2];
        for c in 0..2 {
            if self.cams[c].present && mapped_wm(self, c) < end {
                stalled[c] = true;
            }
        }
        if stalled.iter().any(|&s| s) {
            // Only a camera that ran a stall timeout past the end can declare the other stalled.
            let leader = (0..2).any(|c| {
                let cam = &self.cams[c];
                cam.present
                    && !cam.ended
                    && !stalled[c]
                    && mapped_wm(self, c) >= end + self.config.stall_timeout_us
            });
            if !leader {
                return false;
            }
        }
        out.clear();
        out.index = self.index;
        out.window = TickWindow {
            start: events::SensorTime(start),
            end: events::SensorTime(end),
        };
        for c in 0..2 {
            let off = self.offset_of(c);
            let cam = &mut self.cams[c];
            if !cam.present {
                out.flags.ended[c] = true;
                continue;
            }
            let end_raw = end - off;
            let n = count_before(&cam.pending, end_raw);
            let (a, b) = cam.pending.as_slices();
            let (a, b) = if n <= a.len() {
                (&a[..n], &b[..0])
            } else {
                (a, &b[..n - a.len()])
            };
            let dst = &mut out.events[c];
            if off == 0 {
                dst.extend_from_slice(a);
                dst.extend_from_slice(b);
            } else {
                dst.extend(a.iter().chain(b).map(|e| Event { t: e.t + off, ..*e }));
            }
            cam.pending.drain(..n);
            while let Some(t) = cam.triggers.front().copied().filter(|t| t.t < end_raw) {
                out.triggers[c].push(TriggerEvent { t: t.t + off, ..t });
                cam.triggers.pop_front();
            }
            if cam.discontinuity_at.is_some_and(|t| t < end_raw) {
                out.flags.discontinuity[c] = true;
                cam.discontinuity_at = None;
            }
            out.flags.ended[c] = cam.ended && cam.pending.is_empty();
            out.flags.stalled[c] = stalled[c];
            if stalled[c]
                && let Some(h) = &cam.health
            {
                h.add_stalls(1);
            }
        }
        if stalled.iter().any(|&s| s) {
            self.stats.stalled_windows += 1;
        }
        self.stats.windows += 1;
        self.index += 1;
        self.next_start = Some(end);
        self.emitted_until = end;
        true
    }
}

/// Events at the front of a time-sorted deque with `t < before`.
fn count_before(q: &VecDeque<Event>, before: i64) -> usize {
    let (a, b) = q.as_slices();
    if a.last().is_some_and(|e| e.t < before) {
        a.len() + b.partition_point(|e| e.t < before)
    } else {
        a.partition_point(|e| e.t < before)
    }
}

/// Least-squares slope of (right − left) trigger differences against left time, in ppm.
fn drift_ppm(left: &[i64], right: &[i64]) -> Option<f64> {
    let n = left.len().min(right.len());
    if n < 2 || left[n - 1] - left[0] < 1_000_000 {
        return None;
    }
    let xs: Vec<f64> = left[..n].iter().map(|&t| (t - left[0]) as f64).collect();
    let ys: Vec<f64> = (0..n).map(|i| (right[i] - left[i]) as f64).collect();
    let mx = xs.iter().sum::<f64>() / n as f64;
    let my = ys.iter().sum::<f64>() / n as f64;
    let sxy: f64 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = xs.iter().map(|x| (x - mx) * (x - mx)).sum();
    (sxx > 0.0).then(|| sxy / sxx * 1e6)
}
