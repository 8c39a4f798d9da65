//! The simulator as an [`EventSource`]: one [`SimStream`] per camera, each simulating its camera
//! on the thread that pulls it (the transport's pump), optionally paced to real time.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use events::{
    CameraId, CameraStream, Event, EventBatch, EventSource, HealthSnapshot, HostTime, SensorTime,
    SourceError, SourceInfo, SourceKind, StreamHealth, StreamStatus,
};

use crate::camsim::CameraSim;
use crate::{SimConfig, SimError, Simulator};

/// The virtual stereo camera as a source. `realtime = true` paces each stream so that sensor
/// time follows wall time from `start` ([`SourceKind::Live`], for hardware-in-the-loop tests);
/// `false` runs as fast as the consumer pulls ([`SourceKind::Replay`], lossless).
pub struct SimSource {
    sim: Simulator,
    realtime: bool,
    info: Option<SourceInfo>,
    running: Option<Arc<AtomicBool>>,
    health: [Arc<StreamHealth>; 2],
}

impl SimSource {
    /// Builds the simulation (validates `config`, generates the scene). No streaming yet.
    pub fn new(config: SimConfig, realtime: bool) -> Result<SimSource, SimError> {
        Ok(SimSource::from_simulator(Simulator::new(config)?, realtime))
    }

    /// Wraps an already built simulator (for example one with a custom scene).
    pub fn from_simulator(sim: Simulator, realtime: bool) -> SimSource {
        SimSource {
            sim,
            realtime,
            info: None,
            running: None,
            health: [Arc::default(), Arc::default()],
        }
    }

    /// The simulator behind the source (ground-truth depth and flow queries).
    pub fn simulator(&self) -> &Simulator {
        &self.sim
    }
}

impl EventSource for SimSource {
    fn open(&mut self) -> Result<&SourceInfo, SourceError> {
        if self.info.is_none() {
            self.info = Some(SourceInfo {
                name: format!("sim:{}", self.sim.scene().name),
                kind: if self.realtime {
                    SourceKind::Live
                } else {
                    SourceKind::Replay
                },
                cameras: CameraId::BOTH
                    .iter()
                    .map(|&id| self.sim.camera_info(id))
                    .collect(),
                shared_clock: true,
                calibration: Some(calib::to_embedded(self.sim.stereo_rig())),
                ground_truth: self.sim.ground_truth(),
            });
        }
        Ok(self.info.as_ref().expect("set above"))
    }

    fn info(&self) -> Option<&SourceInfo> {
        self.info.as_ref()
    }

    fn start(&mut self) -> Result<Vec<Box<dyn CameraStream>>, SourceError> {
        if self.info.is_none() {
            return Err(SourceError::State("start before open".into()));
        }
        if self.running.is_some() {
            return Err(SourceError::State(
                "simulator already started; call stop first".into(),
            ));
        }
        let running = Arc::new(AtomicBool::new(true));
        let started = Instant::now();
        let mut streams: Vec<Box<dyn CameraStream>> = Vec::new();
        for id in CameraId::BOTH {
            let cam = self
                .sim
                .camera_sim(id, self.sim.config().threads)
                .map_err(|e| SourceError::State(format!("simulator: {e}")))?;
            streams.push(Box::new(SimStream {
                cam,
                pending: Vec::new(),
                read: 0,
                pending_watermark: 0,
                running: running.clone(),
                pace_from: self.realtime.then_some(started),
                health: self.health[id.index()].clone(),
                seq: 0,
            }));
        }
        self.running = Some(running);
        Ok(streams)
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        if let Some(r) = self.running.take() {
            r.store(false, Ordering::Relaxed);
        }
        Ok(())
    }

    fn health(&self, id: CameraId) -> HealthSnapshot {
        self.health[id.index()].snapshot()
    }
}

/// One simulated camera's stream. Simulates on the calling thread, chunk by chunk
/// ([`crate::CHUNK_US`] of sensor time each); batches never split the order of events.
pub struct SimStream {
    cam: CameraSim,
    pending: Vec<Event>,
    read: usize,
    pending_watermark: i64,
    running: Arc<AtomicBool>,
    pace_from: Option<Instant>,
    health: Arc<StreamHealth>,
    seq: u64,
}

impl SimStream {
    fn publish(&mut self, batch: &mut EventBatch) -> StreamStatus {
        batch.seq = self.seq;
        self.seq += 1;
        batch.host_time = HostTime(
            SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64),
        );
        self.health.add_events(batch.events.len() as u64);
        self.health.add_batches(1);
        StreamStatus::Batch
    }
}

impl CameraStream for SimStream {
    fn camera(&self) -> CameraId {
        self.cam.camera()
    }

    fn next_batch(&mut self, batch: &mut EventBatch) -> Result<StreamStatus, SourceError> {
        batch.clear();
        batch.camera = self.cam.camera();
        if self.read >= self.pending.len() {
            if !self.running.load(Ordering::Relaxed) {
                return Ok(StreamStatus::End);
            }
            self.pending.clear();
            self.read = 0;
            match self.cam.next_chunk(&mut self.pending) {
                None => return Ok(StreamStatus::End),
                Some(wm) => self.pending_watermark = wm,
            }
            if let Some(start) = self.pace_from {
                // Live mode: hand out a chunk only once its sensor time has passed on the wall.
                let due = start + Duration::from_micros(self.pending_watermark.max(0) as u64);
                let now = Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
            }
        }
        let n = batch.remaining().min(self.pending.len() - self.read);
        batch
            .events
            .extend_from_slice(&self.pending[self.read..self.read + n]);
        self.read += n;
        if self.read >= self.pending.len() {
            batch.advance_watermark(SensorTime(self.pending_watermark));
        } else if let Some(last) = batch.events.last() {
            batch.advance_watermark(SensorTime(last.t));
        }
        Ok(self.publish(batch))
    }

    fn health(&self) -> Arc<StreamHealth> {
        self.health.clone()
    }
}
