//! One camera's [`CameraStream`]: bulk transfers in, decoded batches out.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use events::{
    CameraId, CameraStream, EventBatch, HostTime, SourceError, StreamHealth, StreamStatus,
};
use formats::Decoder;
use formats::evt3::Evt3Decoder;

use crate::inivation::words::InivDecoder;
use crate::link::BulkStream;
use crate::sync::{SyncMonitor, SyncVerdict};

/// The decoder of a stream (concrete, so the iniVation reset count can be read).
pub enum StreamDecoder {
    /// Prophesee EVT 3.0.
    Evt3(Evt3Decoder),
    /// iniVation words.
    Iniv(InivDecoder),
}

impl StreamDecoder {
    fn as_decoder(&mut self) -> &mut dyn Decoder {
        match self {
            StreamDecoder::Evt3(d) => d,
            StreamDecoder::Iniv(d) => d,
        }
    }

    fn resets(&self) -> u64 {
        match self {
            StreamDecoder::Evt3(_) => 0,
            StreamDecoder::Iniv(d) => d.resets(),
        }
    }
}

/// Sync checking attached to a stream of a stereo pair.
#[derive(Clone)]
pub struct SyncHook {
    /// Shared by both streams.
    pub monitor: Arc<SyncMonitor>,
    /// Fail the stream when the verdict is not `Synced` (`--require-sync`).
    pub require: bool,
    /// Where warnings go (the source's list).
    pub warnings: Arc<Mutex<Vec<String>>>,
}

/// A live USB camera stream.
pub struct UsbStream {
    camera: CameraId,
    name: String,
    bulk: Box<dyn BulkStream>,
    decoder: StreamDecoder,
    pos: usize,
    health: Arc<StreamHealth>,
    stop: Arc<AtomicBool>,
    failed: Option<SourceError>,
    finished: bool,
    sync: Option<SyncHook>,
    sync_done: bool,
    errors_seen: u64,
    resets_seen: u64,
}

fn host_now() -> HostTime {
    HostTime(
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0),
    )
}

impl UsbStream {
    /// A stream of `camera` (named `name` in errors) reading `bulk` through `decoder`; it ends
    /// when `stop` is set.
    pub fn new(
        camera: CameraId,
        name: String,
        bulk: Box<dyn BulkStream>,
        decoder: StreamDecoder,
        stop: Arc<AtomicBool>,
        sync: Option<SyncHook>,
    ) -> UsbStream {
        UsbStream {
            camera,
            name,
            bulk,
            decoder,
            pos: 0,
            health: Arc::new(StreamHealth::default()),
            stop,
            failed: None,
            finished: false,
            sync,
            sync_done: false,
            errors_seen: 0,
            resets_seen: 0,
        }
    }

    /// Bookkeeping after a decode call; returns a terminal error if `--require-sync` failed.
    fn after_decode(
        &mut self,
        batch: &mut EventBatch,
        triggers_before: usize,
    ) -> Option<SourceError> {
        let errors = self.decoder.as_decoder().errors();
        if errors > self.errors_seen {
            self.health.add_decode_errors(errors - self.errors_seen);
            self.errors_seen = errors;
        }
        let resets = self.decoder.resets();
        if resets > self.resets_seen {
            if self.resets_seen > 0 {
                // A reset after the first one makes time restart: a discontinuity.
                self.health.add_gaps(resets - self.resets_seen);
                batch.flags.discontinuity = true;
            }
            self.resets_seen = resets;
        }
        let hook = self.sync.as_ref()?;
        if self.sync_done {
            return None;
        }
        hook.monitor.set_resets(self.camera, resets);
        hook.monitor.push_triggers(
            self.camera,
            batch.triggers[triggers_before..]
                .iter()
                .filter(|t| t.rising)
                .map(|t| t.t),
        );
        let report = hook.monitor.report(Instant::now());
        match &report.verdict {
            SyncVerdict::Pending => None,
            SyncVerdict::Synced => {
                self.sync_done = true;
                None
            }
            SyncVerdict::NotSynced(_) | SyncVerdict::Unverified(_) => {
                self.sync_done = true;
                let msg = format!("stereo sync check: {report}");
                if hook.require {
                    return Some(SourceError::State(format!(
                        "{msg}; refusing to stream (--require-sync)"
                    )));
                }
                let mut w = hook.warnings.lock().unwrap_or_else(|p| p.into_inner());
                if !w.contains(&msg) {
                    eprintln!("warning: {msg}");
                    w.push(msg);
                }
                None
            }
        }
    }
}

impl CameraStream for UsbStream {
    fn camera(&self) -> CameraId {
        self.camera
    }

    fn next_batch(&mut self, batch: &mut EventBatch) -> Result<StreamStatus, SourceError> {
        loop {
            if let Some(e) = self.failed.take() {
                self.finished = true;
                return Err(e);
            }
            if self.finished {
                return Ok(StreamStatus::End);
            }
            let len = self.bulk.current().len();
            if self.pos < len {
                let before = batch.triggers.len();
                let n = {
                    let data = &self.bulk.current()[self.pos..];
                    self.decoder.as_decoder().decode(data, batch)
                };
                self.pos += n;
                if let Some(e) = self.after_decode(batch, before) {
                    if batch.is_empty() {
                        self.finished = true;
                        return Err(e);
                    }
                    self.failed = Some(e);
                    return Ok(StreamStatus::Batch);
                }
                if self.pos < len || !batch.is_empty() {
                    return Ok(StreamStatus::Batch);
                }
            }
            if self.stop.load(Ordering::Acquire) {
                self.bulk.cancel();
                self.finished = true;
                return Ok(StreamStatus::End);
            }
            match self.bulk.advance() {
                Ok(true) => {
                    self.pos = 0;
                    batch.host_time = host_now();
                }
                // Idle camera: hand back an empty batch so the pump can see its stop flag
                // (the sync check's deadline still runs).
                Ok(false) => {
                    let n = batch.triggers.len();
                    if let Some(e) = self.after_decode(batch, n) {
                        self.finished = true;
                        return Err(e);
                    }
                    return Ok(StreamStatus::Batch);
                }
                Err(e) => {
                    let err = SourceError::Disconnected {
                        camera: self.camera,
                        reason: format!("{}: {e}", self.name),
                    };
                    self.bulk.cancel();
                    if batch.is_empty() {
                        self.finished = true;
                        return Err(err);
                    }
                    self.failed = Some(err);
                    return Ok(StreamStatus::Batch);
                }
            }
        }
    }

    fn health(&self) -> Arc<StreamHealth> {
        self.health.clone()
    }
}

impl Drop for UsbStream {
    fn drop(&mut self) {
        self.bulk.cancel();
    }
}
