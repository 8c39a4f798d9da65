//! Prophesee RAW files (`.raw`: a `% key value` header, then the camera's words) as a replay
//! source and for `sdevo info`. The header tells the encoding (EVT 2.0, 2.1, 3.0) and, usually,
//! the geometry; a header without geometry (old Gen3 files) gets the smallest common sensor size
//! that holds the events at the start of the file.

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use events::{CameraId, CameraStream, EventBatch, SourceError, StreamHealth, StreamStatus};
use formats::Decoder;
use formats::raw::{RawHeader, parse_header};

/// Bytes read at a time (and the most a header may take).
const CHUNK: usize = 1 << 20;
/// Sensor sizes to choose from when a header gives none, smallest first.
const KNOWN_SENSORS: [(u16, u16); 6] = [
    (240, 180),
    (320, 240),
    (346, 260),
    (640, 480),
    (1280, 720),
    (2048, 2048),
];

/// Whether `path` starts like a RAW file (`% ` header line).
pub fn is_raw(path: &Path) -> bool {
    let mut head = [0u8; 2];
    File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok()
        && &head == b"% "
}

fn io_err(path: &Path, source: std::io::Error) -> SourceError {
    SourceError::Io {
        what: path.display().to_string(),
        source,
    }
}

fn format_err(path: &Path, at: impl Into<String>, reason: impl Into<String>) -> SourceError {
    SourceError::Format {
        what: path.display().to_string(),
        at: at.into(),
        reason: reason.into(),
    }
}

/// What the start of a RAW file says.
#[derive(Clone, Debug)]
pub struct RawInfo {
    /// The parsed header.
    pub header: RawHeader,
    /// Sensor width and height (from the header, or inferred).
    pub size: (u16, u16),
    /// Whether `size` was inferred from the events rather than read from the header.
    pub size_inferred: bool,
    /// Time of the first event, if the first megabyte holds one.
    pub first_us: Option<i64>,
}

impl RawInfo {
    /// A decoder for the payload, sized to [`RawInfo::size`].
    pub fn decoder(&self) -> Result<Box<dyn Decoder>, formats::DecoderError> {
        let mut header = self.header.clone();
        header.geometry = Some(self.size);
        header.decoder()
    }

    /// The topic name used for the file's single camera.
    pub const TOPIC: &'static str = "raw";
}

/// Reads the header and the first megabyte of events.
pub fn probe(path: &Path) -> Result<RawInfo, SourceError> {
    let mut file = File::open(path).map_err(|e| io_err(path, e))?;
    let mut head = Vec::with_capacity(CHUNK);
    (&mut file)
        .take(CHUNK as u64)
        .read_to_end(&mut head)
        .map_err(|e| io_err(path, e))?;
    let header = parse_header(&head).map_err(|e| format_err(path, "header", e.to_string()))?;
    let mut dec = header
        .decoder()
        .map_err(|e| format_err(path, "header", e.to_string()))?;
    let mut batch = EventBatch::with_capacity(CameraId::Left, 1 << 16);
    let mut rest = &head[header.payload_offset.min(head.len())..];
    let (mut first, mut max_x, mut max_y) = (None, 0u16, 0u16);
    while !rest.is_empty() {
        batch.clear();
        let n = dec.decode(rest, &mut batch);
        rest = &rest[n..];
        for e in &batch.events {
            first.get_or_insert(e.t);
            max_x = max_x.max(e.x);
            max_y = max_y.max(e.y);
        }
    }
    let (size, size_inferred) = match header.geometry {
        Some(g) => (g, false),
        None => {
            let fit = KNOWN_SENSORS
                .iter()
                .find(|(w, h)| max_x < *w && max_y < *h)
                .copied();
            (
                fit.unwrap_or((max_x.saturating_add(1), max_y.saturating_add(1))),
                true,
            )
        }
    };
    Ok(RawInfo {
        header,
        size,
        size_inferred,
        first_us: first,
    })
}

/// One camera read from a RAW file.
pub struct RawStream {
    id: CameraId,
    path: PathBuf,
    file: File,
    buf: Vec<u8>,
    pos: usize,
    len: usize,
    decoder: Box<dyn Decoder>,
    health: Arc<StreamHealth>,
    stop: Arc<AtomicBool>,
    start_us: i64,
    end_us: Option<i64>,
    done: bool,
}

impl RawStream {
    /// Opens `path` positioned at its payload; `window` is the replay's start and end (µs).
    pub(crate) fn open(
        id: CameraId,
        path: &Path,
        info: &RawInfo,
        window: (i64, Option<i64>),
        health: Arc<StreamHealth>,
        stop: Arc<AtomicBool>,
    ) -> Result<RawStream, SourceError> {
        let mut file = File::open(path).map_err(|e| io_err(path, e))?;
        let mut skip = vec![0u8; info.header.payload_offset];
        file.read_exact(&mut skip).map_err(|e| io_err(path, e))?;
        let decoder = info
            .decoder()
            .map_err(|e| format_err(path, "header", e.to_string()))?;
        Ok(RawStream {
            id,
            path: path.to_path_buf(),
            file,
            buf: vec![0; CHUNK],
            pos: 0,
            len: 0,
            decoder,
            health,
            stop,
            start_us: window.0,
            end_us: window.1,
            done: false,
        })
    }
}

impl CameraStream for RawStream {
    fn camera(&self) -> CameraId {
        self.id
    }

    fn health(&self) -> Arc<StreamHealth> {
        self.health.clone()
    }

    fn next_batch(&mut self, batch: &mut EventBatch) -> Result<StreamStatus, SourceError> {
        batch.clear();
        if self.done || self.stop.load(Ordering::Relaxed) {
            self.done = true;
            return Ok(StreamStatus::End);
        }
        if self.pos == self.len {
            self.len = loop {
                match self.file.read(&mut self.buf) {
                    Ok(n) => break n,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(io_err(&self.path, e)),
                }
            };
            self.pos = 0;
            if self.len == 0 {
                self.done = true;
                return Ok(StreamStatus::End);
            }
        }
        let errors = self.decoder.errors();
        let n = self.decoder.decode(&self.buf[self.pos..self.len], batch);
        self.pos += n;
        self.health
            .add_decode_errors(self.decoder.errors() - errors);
        if crate::replay::clip(batch, self.start_us, self.end_us) {
            self.done = true;
            return Ok(StreamStatus::End);
        }
        Ok(StreamStatus::Batch)
    }
}
