//! The consumer side: rings of both cameras feeding the synchroniser, on the pipeline thread.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_utils::sync::Parker;
use events::{
    CameraId, CameraStream, EventBatch, HealthSnapshot, SourceError, SourceKind, StereoWindow,
    StreamHealth,
};

use crate::{
    Msg, OverflowPolicy, Pacer, PumpConfig, RingConsumer, StereoSync, SyncConfig, SyncStats, ring,
    spawn_pump,
};

/// Why the stream of windows stopped early.
#[derive(Debug)]
pub enum TransportError {
    /// A camera's stream failed; the pair is useless with one side missing, so both stop.
    Source {
        /// Which camera.
        camera: CameraId,
        /// What the source said.
        error: SourceError,
    },
    /// A pump thread could not be started.
    Spawn(std::io::Error),
    /// The streams handed over do not form a left (+ right) pair.
    Cameras(String),
}

impl std::fmt::Display for TransportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TransportError::Source { camera, error } => write!(f, "{camera} camera: {error}"),
            TransportError::Spawn(e) => write!(f, "starting a source thread: {e}"),
            TransportError::Cameras(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for TransportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            TransportError::Source { error, .. } => Some(error),
            TransportError::Spawn(e) => Some(e),
            TransportError::Cameras(_) => None,
        }
    }
}

/// Ring sizing.
#[derive(Copy, Clone, Debug)]
pub struct RingConfig {
    /// Batches per ring.
    pub depth: usize,
    /// CD events per batch.
    pub batch_capacity: usize,
}

impl Default for RingConfig {
    fn default() -> Self {
        // 64 batches of 32 Ki events: ≈ 2 M events (≈ 0.2 s at a busy 10 Mev/s) of slack per
        // camera, 32 MiB of batches in all for a pair.
        RingConfig {
            depth: 64,
            batch_capacity: 1 << 15,
        }
    }
}

/// What [`BatchReceiver::poll`] hands over.
pub enum Delivery<'a> {
    /// A batch of one camera (recycled right after the callback).
    Batch(&'a EventBatch),
    /// The camera's stream ended.
    End(CameraId),
}

/// Receives the batches of every camera as they arrive, in per-camera order (no pairing).
/// Used directly by the recorder; [`StereoReceiver`] adds the synchroniser on top.
pub struct BatchReceiver {
    rings: Vec<(CameraId, RingConsumer, bool)>,
    health: [Option<Arc<StreamHealth>>; 2],
    parker: Parker,
    stop: Arc<AtomicBool>,
    pumps: Vec<JoinHandle<()>>,
    lossless: bool,
}

impl BatchReceiver {
    /// Starts one pump thread per stream. `kind` picks the overflow policy (live: drop oldest;
    /// replay: lossless). `pacer` paces replay to sensor time.
    pub fn start(
        streams: Vec<Box<dyn CameraStream>>,
        kind: SourceKind,
        rings: RingConfig,
        pacer: Option<Arc<Pacer>>,
    ) -> Result<BatchReceiver, TransportError> {
        let ids: Vec<CameraId> = streams.iter().map(|s| s.camera()).collect();
        if !matches!(
            ids.as_slice(),
            [CameraId::Left] | [CameraId::Left, CameraId::Right]
        ) {
            return Err(TransportError::Cameras(format!(
                "expected streams [left] or [left, right], got {ids:?}"
            )));
        }
        let policy = match kind {
            SourceKind::Live => OverflowPolicy::DropOldest,
            SourceKind::Replay => OverflowPolicy::Block,
        };
        let parker = Parker::new();
        let stop = Arc::new(AtomicBool::new(false));
        let mut health: [Option<Arc<StreamHealth>>; 2] = [None, None];
        let mut consumers = Vec::new();
        let mut pumps = Vec::new();
        for stream in streams {
            let id = stream.camera();
            let h = stream.health();
            health[id.index()] = Some(h.clone());
            let (p, c) = ring(
                id,
                rings.depth,
                rings.batch_capacity,
                policy,
                h,
                parker.unparker().clone(),
            );
            let cfg = PumpConfig {
                pacer: pacer.clone(),
                stop: stop.clone(),
            };
            pumps.push(spawn_pump(stream, p, cfg).map_err(TransportError::Spawn)?);
            consumers.push((id, c, false));
        }
        Ok(BatchReceiver {
            rings: consumers,
            health,
            parker,
            stop,
            pumps,
            lossless: policy == OverflowPolicy::Block,
        })
    }

    /// Hands every queued message to `f` (a bounded burst per camera, so both interleave);
    /// waits up to `wait` for data when nothing is queued. Returns whether anything was
    /// delivered. On a failed stream the other camera is stopped and the error returned.
    pub fn poll(
        &mut self,
        wait: Duration,
        f: impl FnMut(Delivery<'_>),
    ) -> Result<bool, TransportError> {
        self.poll_cameras(wait, [true, true], f)
    }

    /// [`BatchReceiver::poll`] taking only from the cameras with `take[index]` set; the others'
    /// batches stay in their rings (which, for replay, holds their producers back).
    pub fn poll_cameras(
        &mut self,
        wait: Duration,
        take: [bool; 2],
        mut f: impl FnMut(Delivery<'_>),
    ) -> Result<bool, TransportError> {
        // Batches taken per ring per call: enough to amortise, few enough to interleave.
        const BURST: usize = 8;
        let mut got = false;
        for (id, ring, ended) in &mut self.rings {
            if !take[id.index()] {
                continue;
            }
            for _ in 0..BURST {
                match ring.try_pop() {
                    Some(Msg::Batch(b)) => {
                        got = true;
                        f(Delivery::Batch(&b));
                        ring.recycle(b);
                    }
                    Some(Msg::End) => {
                        got = true;
                        *ended = true;
                        f(Delivery::End(*id));
                        break;
                    }
                    Some(Msg::Failed(error)) => {
                        self.stop.store(true, Ordering::Relaxed);
                        *ended = true;
                        return Err(TransportError::Source { camera: *id, error });
                    }
                    None => break,
                }
            }
        }
        if !got && !self.all_ended() {
            self.parker.park_timeout(wait);
        }
        Ok(got)
    }

    /// Whether every stream has ended (or failed).
    pub fn all_ended(&self) -> bool {
        self.rings.iter().all(|r| r.2)
    }

    /// The health counters of camera `id` (zeros if absent).
    pub fn health(&self, id: CameraId) -> HealthSnapshot {
        self.health[id.index()]
            .as_ref()
            .map(|h| h.snapshot())
            .unwrap_or_default()
    }

    /// The shared health counters (for the synchroniser).
    pub fn health_handles(&self) -> [Option<Arc<StreamHealth>>; 2] {
        self.health.clone()
    }

    /// Whether the source has a right camera.
    pub fn is_stereo(&self) -> bool {
        self.rings.len() == 2
    }

    /// Batches queued per camera right now.
    pub fn depths(&self) -> Vec<(CameraId, usize)> {
        self.rings
            .iter()
            .map(|(id, r, _)| (*id, r.depth()))
            .collect()
    }

    /// Asks the pumps to stop and waits for them (each finishes its current batch).
    pub fn shutdown(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        let pumps = std::mem::take(&mut self.pumps);
        for p in pumps {
            // Keep draining so a pump blocked on a full ring can finish.
            while !p.is_finished() {
                for (_, ring, _) in &mut self.rings {
                    while let Some(m) = ring.try_pop() {
                        if let Msg::Batch(b) = m {
                            ring.recycle(b);
                        }
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            let _ = p.join();
        }
    }
}

impl Drop for BatchReceiver {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Receives synchronised stereo windows from the source threads.
pub struct StereoReceiver {
    batches: BatchReceiver,
    sync: StereoSync,
    idle_polls: u32,
}

impl StereoReceiver {
    /// Starts the pumps (see [`BatchReceiver::start`]) and the synchroniser. `stereo` in
    /// `sync_config` is set from the streams given.
    pub fn start(
        streams: Vec<Box<dyn CameraStream>>,
        kind: SourceKind,
        mut sync_config: SyncConfig,
        rings: RingConfig,
        pacer: Option<Arc<Pacer>>,
    ) -> Result<StereoReceiver, TransportError> {
        let batches = BatchReceiver::start(streams, kind, rings, pacer)?;
        sync_config.stereo = batches.is_stereo();
        if kind == SourceKind::Replay {
            // A replayed camera that lags only ran later on the CPU: it is waited for, never
            // declared stalled (replay is lossless; stalls are a live-source condition).
            sync_config.stall_timeout_us = i64::MAX / 4;
        }
        let sync = StereoSync::new(sync_config, batches.health_handles());
        Ok(StereoReceiver {
            batches,
            sync,
            idle_polls: 0,
        })
    }

    /// Blocks until the next window is ready and fills `out`. `Ok(false)` when all streams
    /// ended and every event was delivered. On `Err` the other camera is stopped too.
    pub fn next_window(&mut self, out: &mut StereoWindow) -> Result<bool, TransportError> {
        loop {
            if self.sync.poll(out) {
                return Ok(true);
            }
            if self.sync.is_finished() && self.batches.all_ended() {
                return Ok(false);
            }
            // Replay is lossless: a camera whose thread runs ahead is held back in its ring
            // (back-pressure reaches its reader) instead of piling up here, so the other one is
            // never declared stalled just because it was scheduled later.
            let mut take = [true, true];
            // A source whose cameras share one producer could deadlock on a held-back ring;
            // after 0.5 s without any progress the hold is released (stall rules then apply).
            if self.batches.lossless && self.sync.config().stereo && self.idle_polls < 25 {
                let max_lead = 2 * self.sync.config().window_us;
                let wm = [
                    self.sync.watermark(CameraId::Left),
                    self.sync.watermark(CameraId::Right),
                ];
                for c in 0..2 {
                    take[c] = wm[c].saturating_sub(wm[1 - c]) <= max_lead;
                }
            }
            let sync = &mut self.sync;
            let got = self
                .batches
                .poll_cameras(Duration::from_millis(20), take, |d| match d {
                    Delivery::Batch(b) => sync.push(b),
                    Delivery::End(id) => sync.end(id),
                })?;
            self.idle_polls = if got { 0 } else { self.idle_polls + 1 };
        }
    }

    /// The synchroniser's counters.
    pub fn sync_stats(&self) -> SyncStats {
        self.sync.stats()
    }

    /// The health counters of camera `id` (zeros if absent).
    pub fn health(&self, id: CameraId) -> HealthSnapshot {
        self.batches.health(id)
    }

    /// Batches queued per camera right now.
    pub fn depths(&self) -> Vec<(CameraId, usize)> {
        self.batches.depths()
    }

    /// Whether the source has a right camera.
    pub fn is_stereo(&self) -> bool {
        self.sync.config().stereo
    }

    /// Asks the pumps to stop and waits for them.
    pub fn shutdown(self) {
        self.batches.shutdown();
    }
}
