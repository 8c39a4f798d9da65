//! `sdevo info`: a full pass over a recording, decoding every event.

use std::collections::BTreeMap;
use std::path::Path;

use events::{CameraId, EventBatch};
use formats::digest::canonical_record;
use sha2::{Digest, Sha256};

use crate::packets::{PacketDecoder, parse_packet};
use crate::read::{Item, ReadError, Scanner};
use crate::ros2::{check_event_packet_schema, is_event_packet_type};

/// What one topic holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TopicSummary {
    /// Topic name.
    pub topic: String,
    /// Message type.
    pub type_name: String,
    /// Messages.
    pub messages: u64,
    /// For event topics: the payload encoding.
    pub encoding: Option<String>,
    /// Sensor width and height from the packets.
    pub width: u32,
    /// Sensor height.
    pub height: u32,
    /// CD events decoded.
    pub events: u64,
    /// ON events among them.
    pub events_on: u64,
    /// Trigger edges decoded.
    pub triggers: u64,
    /// First and last event time (µs).
    pub t_start_us: Option<i64>,
    /// Last event time (µs).
    pub t_end_us: Option<i64>,
    /// Events earlier than their predecessor.
    pub out_of_order: u64,
    /// Corrupt words skipped.
    pub decode_errors: u64,
    /// Sequence-number gaps between packets.
    pub seq_gaps: u64,
    /// Why events could not be decoded, if so (unknown encoding, schema mismatch).
    pub problem: Option<String>,
    /// SHA-256 over canonical records, if asked for.
    pub sha256_canonical: Option<String>,
}

/// What a whole file holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RecordingSummary {
    /// Topics in order of first appearance.
    pub topics: Vec<TopicSummary>,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Set when the file is cut off (everything before was read).
    pub truncated: Option<String>,
    /// File size in bytes.
    pub bytes: u64,
}

impl RecordingSummary {
    /// The event topics.
    pub fn event_topics(&self) -> impl Iterator<Item = &TopicSummary> {
        self.topics
            .iter()
            .filter(|t| t.encoding.is_some() || is_event_packet_type(&t.type_name))
    }
}

struct Acc {
    summary: TopicSummary,
    decoder: Option<PacketDecoder>,
    hasher: Option<Sha256>,
    last_t: i64,
}

/// Reads all of `path`. `digest` adds `sha256_canonical` per event topic. `progress` is called
/// with the bytes read so far now and then.
pub fn inspect(
    path: &Path,
    digest: bool,
    progress: impl FnMut(u64),
) -> Result<RecordingSummary, ReadError> {
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    if crate::rawfile::is_stream_file(path) {
        return inspect_raw(path, bytes, digest, progress);
    }
    inspect_scanner(Scanner::open(path)?, bytes, digest, progress)
}

/// [`inspect`] for a Prophesee RAW or DAT, AEDAT 4 or ECD text file: one camera, topic `raw`;
/// the header's fields go into the `raw_header` metadata entry. An AEDAT 4 file with several
/// event streams (stereo) gets one topic per stream, named as replay's `--left`/`--right` take
/// them (the first stream's fields go into `raw_header`).
fn inspect_raw(
    path: &Path,
    bytes: u64,
    digest: bool,
    mut progress: impl FnMut(u64),
) -> Result<RecordingSummary, ReadError> {
    let corrupt = |reason: String| ReadError::Corrupt {
        path: path.to_path_buf(),
        offset: 0,
        reason,
    };
    let info = crate::rawfile::probe(path).map_err(|e| corrupt(e.to_string()))?;
    let streams = info.stream_topics();
    let mut topics = vec![summarize_raw(path, &info, digest, &mut progress)?];
    for name in streams.iter().skip(1) {
        let other =
            crate::rawfile::probe_stream(path, Some(name)).map_err(|e| corrupt(e.to_string()))?;
        topics.push(summarize_raw(path, &other, digest, &mut progress)?);
    }
    let mut metadata = BTreeMap::new();
    let mut fields: BTreeMap<String, String> = info.fields().into_iter().collect();
    if info.size_inferred {
        fields.insert(
            "sdevo.geometry_inferred".to_string(),
            format!("{}x{}", info.size.0, info.size.1),
        );
    }
    metadata.insert("raw_header".to_string(), fields);
    Ok(RecordingSummary {
        topics,
        metadata,
        truncated: None,
        bytes,
    })
}

/// Decodes the stream `info` describes from the whole of `path`.
fn summarize_raw(
    path: &Path,
    info: &crate::rawfile::RawInfo,
    digest: bool,
    progress: &mut impl FnMut(u64),
) -> Result<TopicSummary, ReadError> {
    use std::io::Read;
    let corrupt = |reason: String| ReadError::Corrupt {
        path: path.to_path_buf(),
        offset: 0,
        reason,
    };
    let mut dec = info.decoder().map_err(|e| corrupt(e.to_string()))?;
    let io = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let mut skip = vec![0u8; info.payload_offset];
    file.read_exact(&mut skip).map_err(io)?;
    let mut s = TopicSummary {
        topic: info.topic(),
        type_name: info.type_name().to_string(),
        messages: 0,
        encoding: Some(info.encoding_name().to_string()),
        width: info.size.0 as u32,
        height: info.size.1 as u32,
        ..TopicSummary::default()
    };
    let mut hasher = digest.then(Sha256::new);
    // 64 KiB each (4 Ki events, 64 KiB of bytes): below the allocator's mmap threshold, so
    // every call reuses heap memory instead of faulting in fresh pages (1 MiB each cost small
    // AEDAT 4 files a fifth of their time in page faults), and both stay in the L2 cache.
    let mut batch = EventBatch::with_capacity(CameraId::Left, 1 << 12);
    let mut buf = vec![0u8; 64 << 10];
    let (mut last_t, mut read) = (i64::MIN, info.payload_offset as u64);
    loop {
        let n = file.read(&mut buf).map_err(io)?;
        // At the end, decoders that hold decoded events (AEDAT 4 packets larger than a batch)
        // are drained with empty input until they give nothing more.
        let eof = n == 0;
        read += n as u64;
        let mut rest = &buf[..n];
        while !rest.is_empty() || eof {
            batch.clear();
            let k = dec.decode(rest, &mut batch);
            rest = &rest[k..];
            if eof && batch.events.is_empty() && batch.triggers.is_empty() {
                break;
            }
            s.events += batch.events.len() as u64;
            s.triggers += batch.triggers.len() as u64;
            for e in &batch.events {
                if e.t < last_t {
                    s.out_of_order += 1;
                }
                last_t = last_t.max(e.t);
                s.events_on += e.polarity.bit() as u64;
                if let Some(h) = hasher.as_mut() {
                    h.update(canonical_record(e));
                }
            }
            if let (Some(f), Some(l)) = (batch.events.first(), batch.events.last()) {
                s.t_start_us.get_or_insert(f.t);
                s.t_end_us = Some(s.t_end_us.map_or(l.t, |t: i64| t.max(l.t)));
            }
        }
        if eof {
            break;
        }
        progress(read);
    }
    s.decode_errors = dec.errors();
    s.sha256_canonical = hasher.map(|h| h.finalize().iter().map(|b| format!("{b:02x}")).collect());
    Ok(s)
}

/// [`inspect`] over an open scanner of a stream of `bytes` bytes (0 if unknown).
pub fn inspect_scanner(
    mut scanner: Scanner,
    bytes: u64,
    digest: bool,
    mut progress: impl FnMut(u64),
) -> Result<RecordingSummary, ReadError> {
    let mut out = RecordingSummary {
        bytes,
        ..RecordingSummary::default()
    };
    let mut accs: Vec<Acc> = Vec::new();
    let mut batch = EventBatch::with_capacity(CameraId::Left, 1 << 16);
    let mut n = 0u64;
    loop {
        let r = scanner.next_with(|item| match item {
            Item::Metadata { name, values } => {
                out.metadata.insert(name.to_string(), values.clone());
            }
            Item::Message { topic, data, .. } => {
                let i = match accs.iter().position(|a| a.summary.topic == topic.topic) {
                    Some(i) => i,
                    None => {
                        let mut s = TopicSummary {
                            topic: topic.topic.clone(),
                            type_name: topic.type_name.clone(),
                            ..TopicSummary::default()
                        };
                        if is_event_packet_type(&topic.type_name)
                            && !topic.schema.is_empty()
                            && let Err(e) = check_event_packet_schema(
                                &topic.type_name,
                                &topic.schema_encoding,
                                &topic.schema,
                            )
                        {
                            s.problem = Some(e.to_string());
                        }
                        accs.push(Acc {
                            summary: s,
                            decoder: None,
                            hasher: digest.then(Sha256::new),
                            last_t: i64::MIN,
                        });
                        accs.len() - 1
                    }
                };
                let acc = &mut accs[i];
                acc.summary.messages += 1;
                if !is_event_packet_type(&topic.type_name) || acc.summary.problem.is_some() {
                    return;
                }
                let packet = match parse_packet(topic, data) {
                    Ok(p) => p,
                    Err(e) => {
                        acc.summary.problem =
                            Some(format!("message {}: {e}", acc.summary.messages));
                        return;
                    }
                };
                if acc.decoder.is_none() {
                    acc.summary.encoding = Some(packet.encoding.to_ascii_lowercase());
                    acc.summary.width = packet.width;
                    acc.summary.height = packet.height;
                    let (w, h) = (
                        packet.width.min(65535) as u16,
                        packet.height.min(65535) as u16,
                    );
                    match PacketDecoder::new(packet.encoding, w, h) {
                        Ok(d) => acc.decoder = Some(d),
                        Err(e) => {
                            acc.summary.problem = Some(e.to_string());
                            return;
                        }
                    }
                }
                let Some(dec) = acc.decoder.as_mut() else {
                    return;
                };
                if let Err(e) = dec.begin(&packet) {
                    acc.summary.problem = Some(format!("message {}: {e}", acc.summary.messages));
                    return;
                }
                let mut rest = packet.events;
                while !rest.is_empty() {
                    batch.clear();
                    let k = dec.decode(rest, &mut batch);
                    rest = &rest[k..];
                    let s = &mut acc.summary;
                    s.events += batch.events.len() as u64;
                    s.triggers += batch.triggers.len() as u64;
                    for e in &batch.events {
                        if e.t < acc.last_t {
                            s.out_of_order += 1;
                        }
                        acc.last_t = acc.last_t.max(e.t);
                        s.events_on += e.polarity.bit() as u64;
                    }
                    if let (Some(f), Some(l)) = (batch.events.first(), batch.events.last()) {
                        s.t_start_us.get_or_insert(f.t);
                        s.t_end_us = Some(s.t_end_us.map_or(l.t, |t: i64| t.max(l.t)));
                    }
                    if let Some(h) = acc.hasher.as_mut() {
                        for e in &batch.events {
                            h.update(canonical_record(e));
                        }
                    }
                }
                acc.summary.decode_errors = dec.errors();
                acc.summary.seq_gaps = dec.gaps;
            }
        });
        match r {
            Ok(Some(())) => {}
            Ok(None) => break,
            Err(ReadError::Truncated { offset, .. }) => {
                out.truncated = Some(format!("cut off at byte {offset} of {bytes}"));
                break;
            }
            Err(e) => return Err(e),
        }
        n += 1;
        if n.is_multiple_of(4096) {
            progress(scanner.position());
        }
    }
    progress(scanner.position());
    out.topics = accs
        .into_iter()
        .map(|mut a| {
            if let Some(h) = a
                .hasher
                .filter(|_| a.summary.encoding.is_some() && a.summary.problem.is_none())
            {
                a.summary.sha256_canonical =
                    Some(h.finalize().iter().map(|b| format!("{b:02x}")).collect());
            }
            a.summary
        })
        .collect();
    Ok(out)
}
