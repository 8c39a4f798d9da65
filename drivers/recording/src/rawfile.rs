//! Single-stream event files as a replay source and for `sdevo info`: Prophesee RAW (`.raw`: a
//! `% key value` header, then the camera's words; the header tells the encoding, EVT 2.0, 2.1
//! or 3.0, and usually the geometry), Prophesee DAT (`.dat`: a `%` header, then 8-byte CD
//! records), AEDAT 4.0 (`.aedat4`, its first polarity stream) and the Event Camera Dataset's
//! text (`t x y p` lines).
//! A file without geometry (ECD text, old Gen3 RAW files) gets the smallest common sensor size
//! that holds the events at its start.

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
/// The step in which [`probe_stream`] reads its first bytes.
const PROBE_STEP: usize = 64 << 10;
/// Sensor sizes to choose from when a header gives none, smallest first.
const KNOWN_SENSORS: [(u16, u16); 6] = [
    (240, 180),
    (320, 240),
    (346, 260),
    (640, 480),
    (1280, 720),
    (2048, 2048),
];

/// Whether `path` is a RAW or DAT file (starts with a `% ` header line, or is named `.dat`),
/// an AEDAT 4 file or ECD text (its first line parses as `t x y p`).
pub fn is_stream_file(path: &Path) -> bool {
    let mut head = Vec::with_capacity(512);
    let ok = File::open(path)
        .and_then(|f| f.take(512).read_to_end(&mut head))
        .is_ok();
    ok && (head.starts_with(b"% ")
        || head.starts_with(crate::aedat::MAGIC)
        || is_dat_name(path)
        || crate::ecd::looks_like_ecd(&head))
}

/// Whether the file name ends in `.dat` (any case): DAT and RAW headers look alike.
fn is_dat_name(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("dat"))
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

/// What the start of a RAW or ECD text file says.
#[derive(Clone, Debug)]
pub struct RawInfo {
    /// The parsed RAW header; `None` for the other kinds.
    pub header: Option<RawHeader>,
    /// The parsed DAT header, for a DAT file.
    pub dat: Option<formats::dat::DatHeader>,
    /// The parsed AEDAT 4 header, for an AEDAT 4 file.
    pub aedat: Option<crate::aedat::AedatHeader>,
    /// Byte offset of the first event.
    pub payload_offset: usize,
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
        if let Some(d) = &self.dat {
            let v = d.version;
            return Ok(Box::new(formats::dat::DatDecoder::new(
                self.size.0,
                self.size.1,
                v,
            )));
        }
        if let Some(a) = &self.aedat {
            return Ok(Box::new(crate::aedat::AedatDecoder::new(a)));
        }
        match &self.header {
            Some(h) => {
                let mut header = h.clone();
                header.geometry = Some(self.size);
                header.decoder()
            }
            None => Ok(Box::new(crate::ecd::EcdTextDecoder::new(
                self.size.0,
                self.size.1,
            ))),
        }
    }

    /// The payload encoding's name (`evt3`, `evt2`, `evt21`, `dat`, `aedat4` or `ecd_text`).
    pub fn encoding_name(&self) -> &'static str {
        if self.dat.is_some() {
            return "dat";
        }
        if self.aedat.is_some() {
            return "aedat4";
        }
        self.header
            .as_ref()
            .map_or("ecd_text", |h| h.encoding.name())
    }

    /// What kind of file it is, as a type name (`prophesee/raw`, `prophesee/dat`,
    /// `inivation/aedat4`, `ecd/text`).
    pub fn type_name(&self) -> &'static str {
        match (&self.header, &self.dat, &self.aedat) {
            (Some(_), _, _) => "prophesee/raw",
            (_, Some(_), _) => "prophesee/dat",
            (_, _, Some(_)) => "inivation/aedat4",
            _ => "ecd/text",
        }
    }

    /// The header's `key value` fields (none for ECD text; AEDAT 4: the event stream's
    /// `source` and `stream`).
    pub fn fields(&self) -> Vec<(String, String)> {
        if let Some(d) = &self.dat {
            return d.fields.clone();
        }
        if let Some(s) = self.aedat.as_ref().and_then(|a| a.event_stream()) {
            return vec![
                ("source".to_string(), s.source.clone()),
                ("stream".to_string(), s.id.to_string()),
            ];
        }
        self.header
            .as_ref()
            .map_or(Vec::new(), |h| h.fields.clone())
    }

    /// A field of the RAW header.
    pub fn field(&self, key: &str) -> Option<&str> {
        self.header.as_ref().and_then(|h| h.get(key))
    }

    /// The topic name used for the file's single camera.
    pub const TOPIC: &'static str = "raw";

    /// The names of the file's event streams when it has several (an AEDAT 4 file with two
    /// or more `EVTS` streams), in file order; empty for a file of one stream.
    pub fn stream_topics(&self) -> Vec<String> {
        let Some(a) = &self.aedat else {
            return Vec::new();
        };
        let topics: Vec<String> = a.event_streams().map(|s| s.topic()).collect();
        if topics.len() > 1 { topics } else { Vec::new() }
    }

    /// The topic of the stream this probe decodes: [`RawInfo::TOPIC`] for a file of one
    /// stream, else the chosen stream's name.
    pub fn topic(&self) -> String {
        match self.aedat.as_ref().and_then(|a| a.event_stream()) {
            Some(s) if !self.stream_topics().is_empty() => s.topic(),
            _ => Self::TOPIC.to_string(),
        }
    }
}

/// What [`probe_stream`] learns from the file's first bytes: the RAW header, the payload
/// offset, a decoder for the payload, the DAT or AEDAT 4 header, and the geometry they give.
type ProbedHeader = (
    Option<RawHeader>,
    usize,
    Box<dyn Decoder>,
    Option<formats::dat::DatHeader>,
    Option<crate::aedat::AedatHeader>,
    Option<(u16, u16)>,
);

/// Parses the header at the start of `head` (see [`probe_stream`]).
fn probe_header(
    path: &Path,
    head: &[u8],
    aedat_stream: Option<&str>,
) -> Result<ProbedHeader, SourceError> {
    let (mut dat, mut aedat, mut known) = (None, None, None);
    let (header, payload_offset, dec): (_, _, Box<dyn Decoder>) = if head
        .starts_with(crate::aedat::MAGIC)
    {
        let mut h = crate::aedat::parse_header(head).map_err(|e| format_err(path, "header", e))?;
        if let Some(name) = aedat_stream {
            h.select(name).map_err(|e| format_err(path, "header", e))?;
        }
        let Some(stream) = h.event_stream() else {
            return Err(format_err(
                path,
                "header",
                "no polarity-event (EVTS) stream in the AEDAT 4 description",
            ));
        };
        known = stream.size.filter(|&(w, h)| w > 0 && h > 0);
        let dec = Box::new(crate::aedat::AedatDecoder::new(&h));
        let offset = h.payload_offset;
        aedat = Some(h);
        (None, offset, dec)
    } else if is_dat_name(path) {
        let h = formats::dat::parse_dat_header(head)
            .map_err(|e| format_err(path, "header", e.to_string()))?;
        known = h.geometry;
        let dec = Box::new(h.decoder());
        let offset = h.payload_offset;
        dat = Some(h);
        (None, offset, dec)
    } else if head.starts_with(b"% ") {
        let header = parse_header(head).map_err(|e| format_err(path, "header", e.to_string()))?;
        let dec = header
            .decoder()
            .map_err(|e| format_err(path, "header", e.to_string()))?;
        let offset = header.payload_offset;
        (Some(header), offset, dec)
    } else if crate::ecd::looks_like_ecd(head) {
        (None, 0, Box::new(crate::ecd::EcdTextDecoder::new(0, 0)))
    } else {
        return Err(format_err(
            path,
            "start",
            "neither a Prophesee RAW header nor `t x y p` text",
        ));
    };
    Ok((header, payload_offset, dec, dat, aedat, known))
}

/// Reads the header and the first megabyte of events (at most).
pub fn probe(path: &Path) -> Result<RawInfo, SourceError> {
    probe_stream(path, None)
}

/// [`probe`] for one event stream of an AEDAT 4 file, named as [`AedatStream::is_named`] says
/// (`None`: the first); other kinds of files have one stream and ignore it.
///
/// [`AedatStream::is_named`]: crate::aedat::AedatStream::is_named
pub fn probe_stream(path: &Path, aedat_stream: Option<&str>) -> Result<RawInfo, SourceError> {
    let mut file = File::open(path).map_err(|e| io_err(path, e))?;
    // The file is read in 64 KiB steps, up to CHUNK, only as far as the probe needs: a header
    // that gives the geometry needs the header and the first event, which on small files is a
    // fraction of the megabyte (reading and faulting in a fresh megabyte cost small AEDAT 4
    // files about a fifth of `inspect`).
    let mut head = Vec::with_capacity(PROBE_STEP);
    let mut more = |head: &mut Vec<u8>| -> Result<bool, SourceError> {
        let want = PROBE_STEP.min(CHUNK.saturating_sub(head.len()));
        let n = (&mut file)
            .take(want as u64)
            .read_to_end(head)
            .map_err(|e| io_err(path, e))?;
        Ok(n > 0)
    };
    more(&mut head)?;
    // A header cut off by a step (an error, or a header that takes every byte read so far, as
    // a RAW header cut at a line end does) is parsed again with more bytes.
    let (header, payload_offset, mut dec, dat, aedat, known) = loop {
        match probe_header(path, &head, aedat_stream) {
            Ok(h) if h.1 < head.len() => break h,
            Ok(h) => {
                if !more(&mut head)? {
                    break h;
                }
            }
            Err(e) => {
                if !more(&mut head)? {
                    return Err(e);
                }
            }
        }
    };
    let mut batch = EventBatch::with_capacity(CameraId::Left, 1 << 12);
    let mut pos = payload_offset.min(head.len());
    let (mut first, mut max_x, mut max_y) = (None, 0u16, 0u16);
    // With the geometry in the header only the first event's time is needed: stop there
    // instead of decoding the whole first megabyte again.
    let geometry_known = header.as_ref().and_then(|h| h.geometry).or(known).is_some();
    loop {
        if geometry_known && first.is_some() {
            break;
        }
        if pos >= head.len() {
            if !more(&mut head)? {
                break;
            }
            continue;
        }
        batch.clear();
        let n = dec.decode(&head[pos..], &mut batch);
        pos += n;
        for e in &batch.events {
            first.get_or_insert(e.t);
            max_x = max_x.max(e.x);
            max_y = max_y.max(e.y);
        }
    }
    let (size, size_inferred) = match header.as_ref().and_then(|h| h.geometry).or(known) {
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
        dat,
        aedat,
        payload_offset,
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
        let mut skip = vec![0u8; info.payload_offset];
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
                // Events the decoder still holds (an AEDAT 4 packet larger than the batch).
                self.decoder.decode(&[], batch);
                if batch.events.is_empty() && batch.triggers.is_empty() {
                    self.done = true;
                    return Ok(StreamStatus::End);
                }
                if crate::replay::clip(batch, self.start_us, self.end_us) {
                    self.done = true;
                    return Ok(StreamStatus::End);
                }
                return Ok(StreamStatus::Batch);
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

#[cfg(test)]
mod tests {
    use super::*;
    use events::{Event, Polarity};
    use formats::evt3::Evt3Encoder;

    /// A RAW file whose header is `comment_lines` lines long, then EVT 3.0 words of two events.
    fn raw_file(name: &str, comment_lines: usize, geometry: bool) -> PathBuf {
        let mut bytes = Vec::new();
        for i in 0..comment_lines {
            bytes.extend_from_slice(format!("% comment_{i:06} {}\n", "x".repeat(40)).as_bytes());
        }
        bytes.extend_from_slice(b"% evt 3.0\n");
        if geometry {
            bytes.extend_from_slice(b"% geometry 1280x720\n");
        }
        bytes.extend_from_slice(b"% end\n");
        let header_len = bytes.len();
        let evs = [
            Event::new(5_000, 10, 20, Polarity::On),
            Event::new(9_000, 700, 400, Polarity::Off),
        ];
        Evt3Encoder::new().encode(&evs, &mut bytes);
        let dir = std::env::temp_dir().join(format!("sdevo-probe-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let p = dir.join(name);
        std::fs::write(&p, &bytes).expect("write");
        assert!(header_len > 0);
        p
    }

    /// Headers shorter and longer than the probe's first 64 KiB step, with and without the
    /// geometry: the same payload offset, geometry and first event time.
    #[test]
    fn probe_reads_long_headers_in_steps() {
        for (lines, geometry) in [(0, true), (0, false), (3_000, true), (3_000, false)] {
            let p = raw_file(&format!("h{lines}-{geometry}.raw"), lines, geometry);
            let bytes = std::fs::read(&p).expect("read");
            let want = parse_header(&bytes).expect("header").payload_offset;
            let info = probe(&p).expect("probe");
            assert_eq!(info.payload_offset, want, "{lines} lines");
            assert!(lines == 0 || want > PROBE_STEP, "header spans a step");
            assert_eq!(info.first_us, Some(5_000), "{lines} lines");
            assert_eq!(info.size, (1280, 720), "{lines} lines, geometry {geometry}");
            assert_eq!(info.size_inferred, !geometry);
            std::fs::remove_file(&p).ok();
        }
    }
}
