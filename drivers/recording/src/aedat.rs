//! AEDAT 4.0 files (iniVation DV; spec drivers-inivation.md §9): `#!AER-DAT4.0\r\n`, a u32 LE
//! length and an `IOHE` FlatBuffer header (compression, data-table position, XML description
//! of the streams), then packets: u32 LE stream id, u32 LE size, body. A body is compressed as
//! the header says (none, LZ4 frame, Zstd frame) and holds a size-prefixed FlatBuffer; `EVTS`
//! bodies are a table whose first field is a vector of 16-byte structs
//! `{i64 t (µs), i16 x, i16 y, bool on}`.
//!
//! [`AedatDecoder`] is sans-io like the word decoders: packet bytes in, events out, any chunking.
//! It reads the FlatBuffers with a few bounds-checked lookups (no flatbuffers crate: three
//! tables are needed). One `EVTS` stream is decoded per decoder (the first, or the one
//! [`AedatHeader::select`] picks: a stereo recording holds two); frames, IMU and triggers are
//! skipped. A corrupt or undecompressable packet is counted and skipped; a packet length over
//! 256 MiB ends the stream (nothing after it can be framed).

use std::io::Read;

use events::{Event, EventBatch, Polarity, SensorTime};
use formats::Decoder;

/// The file's first bytes.
pub const MAGIC: &[u8] = b"#!AER-DAT4.0\r\n";
const MAX_PACKET: usize = 1 << 28;

/// How packet bodies are compressed.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Compression {
    /// Stored as is.
    None,
    /// LZ4 frames (also "LZ4 high").
    Lz4,
    /// Zstd frames (also "Zstd high").
    Zstd,
}

/// One stream the header's XML declares.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AedatStream {
    /// Stream id (the packets' first field).
    pub id: u32,
    /// `typeIdentifier`: `EVTS`, `FRME`, `IMUS`, `TRIG`…
    pub type_id: String,
    /// `sizeX`/`sizeY` of the `info` node, if given.
    pub size: Option<(u16, u16)>,
    /// `source` (camera name and serial).
    pub source: String,
    /// `originalOutputName` (the DV module output it was recorded from), if given.
    pub name: String,
}

impl AedatStream {
    /// The name replay and `sdevo info` use for the stream (like a bag's topic): its output
    /// name, else `stream<id>`.
    pub fn topic(&self) -> String {
        if self.name.is_empty() {
            format!("stream{}", self.id)
        } else {
            self.name.clone()
        }
    }

    /// Whether `name` picks this stream: its [`AedatStream::topic`] or its numeric id.
    pub fn is_named(&self, name: &str) -> bool {
        self.topic() == name || self.id.to_string() == name
    }
}

/// What an AEDAT 4 header says.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AedatHeader {
    /// Packet compression.
    pub compression: Compression,
    /// File offset of the data table (index) after the packets, if any.
    pub data_table_position: Option<u64>,
    /// Streams in XML order.
    pub streams: Vec<AedatStream>,
    /// Offset of the first packet.
    pub payload_offset: usize,
    /// The event stream [`AedatHeader::event_stream`] returns (`None`: the first).
    pub chosen: Option<u32>,
}

impl AedatHeader {
    /// The polarity-event stream to decode: the one [`AedatHeader::select`] chose, else the
    /// first.
    pub fn event_stream(&self) -> Option<&AedatStream> {
        let mut evts = self.event_streams();
        match self.chosen {
            Some(id) => evts.find(|s| s.id == id),
            None => evts.next(),
        }
    }

    /// Every polarity-event stream, in XML order.
    pub fn event_streams(&self) -> impl Iterator<Item = &AedatStream> {
        self.streams.iter().filter(|s| s.type_id == "EVTS")
    }

    /// Picks the event stream named `name` (see [`AedatStream::is_named`]); the error lists
    /// the event streams there are.
    pub fn select(&mut self, name: &str) -> Result<(), String> {
        let id = self
            .event_streams()
            .find(|s| s.is_named(name))
            .map(|s| s.id);
        match id {
            Some(id) => {
                self.chosen = Some(id);
                Ok(())
            }
            None => Err(format!(
                "no event stream {name:?} (event streams: {})",
                self.event_streams()
                    .map(|s| s.topic())
                    .collect::<Vec<_>>()
                    .join(", ")
            )),
        }
    }
}

/// Bounds-checked little-endian FlatBuffer lookups.
struct Fb<'a>(&'a [u8]);

impl<'a> Fb<'a> {
    fn u32(&self, at: usize) -> Option<u32> {
        Some(u32::from_le_bytes(
            self.0.get(at..at.checked_add(4)?)?.try_into().ok()?,
        ))
    }
    fn u16(&self, at: usize) -> Option<u16> {
        Some(u16::from_le_bytes(
            self.0.get(at..at.checked_add(2)?)?.try_into().ok()?,
        ))
    }
    fn i64(&self, at: usize) -> Option<i64> {
        Some(i64::from_le_bytes(
            self.0.get(at..at.checked_add(8)?)?.try_into().ok()?,
        ))
    }
    /// The root table's position.
    fn root(&self) -> Option<usize> {
        Some(self.u32(0)? as usize)
    }
    /// The vtable of the table at `table` and its length, if both lie inside the buffer.
    fn vtable(&self, table: usize) -> Option<(usize, usize)> {
        let soff = self.u32(table)? as i32 as i64;
        let vt = usize::try_from(table as i64 - soff).ok()?;
        let len = self.u16(vt)? as usize;
        (len >= 4 && vt + len <= self.0.len()).then_some((vt, len))
    }
    /// Absolute position of field `i` of the table at `table`, if present.
    fn field(&self, table: usize, i: usize) -> Option<usize> {
        let (vt, vt_len) = self.vtable(table)?;
        let slot = 4 + 2 * i;
        if slot + 2 > vt_len {
            return None;
        }
        let off = self.u16(vt + slot)? as usize;
        (off != 0).then_some(table + off)
    }
    /// Follows a uoffset at `at`.
    fn deref(&self, at: usize) -> Option<usize> {
        at.checked_add(self.u32(at)? as usize)
    }
    /// A vector at `at` (after deref): (first element, length).
    fn vector(&self, at: usize) -> Option<(usize, usize)> {
        let v = self.deref(at)?;
        Some((v + 4, self.u32(v)? as usize))
    }
    fn string(&self, at: usize) -> Option<&'a str> {
        let (start, n) = self.vector(at)?;
        std::str::from_utf8(self.0.get(start..start.checked_add(n)?)?).ok()
    }
}

fn xml_attr<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let key = format!("{name}=\"");
    let i = tag.find(&key)? + key.len();
    let j = tag[i..].find('"')?;
    Some(&tag[i..i + j])
}

/// The streams of the `outInfo` node: each numeric child node with its `typeIdentifier` and
/// `info` sizes.
fn parse_streams(xml: &str) -> Vec<AedatStream> {
    let mut out: Vec<AedatStream> = Vec::new();
    let Some(start) = xml.find("name=\"outInfo\"") else {
        return out;
    };
    for piece in xml[start..].split('<').skip(1) {
        let tag = piece.split('>').next().unwrap_or("");
        let text = piece.split_once('>').map_or("", |(_, t)| t).trim();
        if tag.starts_with("node ") {
            let name = xml_attr(tag, "name").unwrap_or("");
            let path = xml_attr(tag, "path").unwrap_or("");
            if let Ok(id) = name.parse::<u32>()
                && path.contains("outInfo/")
            {
                out.push(AedatStream {
                    id,
                    type_id: String::new(),
                    size: None,
                    source: String::new(),
                    name: String::new(),
                });
            }
        } else if tag.starts_with("attr ")
            && let Some(s) = out.last_mut()
        {
            match xml_attr(tag, "key").unwrap_or("") {
                "typeIdentifier" => s.type_id = text.to_string(),
                "source" => s.source = text.to_string(),
                "originalOutputName" => s.name = text.to_string(),
                "sizeX" | "sizeY" => {
                    let v = text.parse::<u16>().unwrap_or(0);
                    let (w, h) = s.size.unwrap_or((0, 0));
                    s.size = Some(if tag.contains("sizeX") {
                        (v, h)
                    } else {
                        (w, v)
                    });
                }
                _ => {}
            }
        }
    }
    out
}

/// Parses the magic and `IOHE` header at the start of `bytes`.
pub fn parse_header(bytes: &[u8]) -> Result<AedatHeader, String> {
    if !bytes.starts_with(MAGIC) {
        return Err("not an AEDAT 4.0 file (no `#!AER-DAT4.0` magic)".into());
    }
    let at = MAGIC.len();
    let len = Fb(bytes)
        .u32(at)
        .ok_or_else(|| format!("header length cut off at byte {}", bytes.len()))?
        as usize;
    let body = bytes
        .get(at + 4..at + 4 + len)
        .ok_or_else(|| format!("header of {len} bytes cut off at byte {}", bytes.len()))?;
    let fb = Fb(body);
    let bad = |what: &str| format!("IOHeader FlatBuffer: bad {what} (byte {})", at + 4);
    let root = fb
        .root()
        .filter(|&r| fb.vtable(r).is_some())
        .ok_or_else(|| bad("root table"))?;
    let compression = match fb.field(root, 0).map(|p| fb.u32(p)) {
        None => 0,
        Some(Some(v)) => v,
        Some(None) => return Err(bad("compression")),
    };
    let compression = match compression {
        0 => Compression::None,
        1 | 2 => Compression::Lz4,
        3 | 4 => Compression::Zstd,
        other => return Err(format!("unknown AEDAT compression type {other}")),
    };
    let data_table_position = match fb.field(root, 1) {
        None => None,
        Some(p) => {
            let v = fb.i64(p).ok_or_else(|| bad("data table position"))?;
            u64::try_from(v).ok()
        }
    };
    let xml = match fb.field(root, 2) {
        None => "",
        Some(p) => fb.string(p).ok_or_else(|| bad("description"))?,
    };
    Ok(AedatHeader {
        compression,
        data_table_position,
        streams: parse_streams(xml),
        payload_offset: at + 4 + len,
        chosen: None,
    })
}

enum State {
    Head { buf: [u8; 8], have: usize },
    Body { stream: u32, left: usize },
    Done,
}

/// Reads `r` to its end (at most `limit` bytes) into `buf` from its start; returns the bytes
/// read. Unlike `read_to_end` after a `clear`, the buffer keeps its length between packets, so
/// its bytes are zeroed once when it grows, not again for every packet.
fn read_all(mut r: impl Read, buf: &mut Vec<u8>, limit: usize) -> std::io::Result<usize> {
    let mut filled = 0;
    loop {
        if filled == buf.len() {
            if buf.len() >= limit {
                return Ok(filled);
            }
            let grow = buf.len().max(64 << 10).min(limit - buf.len());
            buf.resize(buf.len() + grow, 0);
        }
        match r.read(&mut buf[filled..]) {
            Ok(0) => return Ok(filled),
            Ok(n) => filled += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
}

/// Decodes the packet stream of one AEDAT 4 file (bytes after the header).
pub struct AedatDecoder {
    compression: Compression,
    stream: Option<u32>,
    width: u16,
    height: u16,
    /// Payload bytes until the data table (None: to the end).
    left_until_table: Option<u64>,
    state: State,
    body: Vec<u8>,
    plain: Vec<u8>,
    /// Bytes of `plain` that hold the current packet (the rest is left over from larger ones).
    plain_len: usize,
    /// Pending event structs in `plain`: next index, end index (byte offsets).
    next: usize,
    end: usize,
    errors: u64,
    last_t: Option<i64>,
}

impl AedatDecoder {
    /// A decoder for the packets after `header`, for its [`AedatHeader::event_stream`].
    pub fn new(header: &AedatHeader) -> AedatDecoder {
        let ev = header.event_stream();
        let (width, height) = ev.and_then(|s| s.size).unwrap_or((0, 0));
        AedatDecoder {
            compression: header.compression,
            stream: ev.map(|s| s.id),
            width,
            height,
            left_until_table: header
                .data_table_position
                .map(|p| p.saturating_sub(header.payload_offset as u64)),
            state: State::Head {
                buf: [0; 8],
                have: 0,
            },
            body: Vec::new(),
            plain: Vec::new(),
            plain_len: 0,
            next: 0,
            end: 0,
            errors: 0,
            last_t: None,
        }
    }

    fn packet_done(&mut self) {
        let ok = match self.compression {
            Compression::None => {
                std::mem::swap(&mut self.plain, &mut self.body);
                self.plain_len = self.plain.len();
                true
            }
            Compression::Lz4 => lz4::Decoder::new(&self.body[..])
                .and_then(|d| read_all(d, &mut self.plain, MAX_PACKET))
                .map(|n| self.plain_len = n)
                .is_ok(),
            Compression::Zstd => zstd::stream::read::Decoder::with_buffer(&self.body[..])
                .and_then(|d| read_all(d, &mut self.plain, MAX_PACKET))
                .map(|n| self.plain_len = n)
                .is_ok(),
        };
        self.body.clear();
        let parsed = ok.then(|| {
            // Size prefix, then the FlatBuffer.
            let fb = Fb(self.plain.get(4..self.plain_len)?);
            let root = fb.root()?;
            let (first, n) = fb.vector(fb.field(root, 0)?)?;
            let bytes = n.checked_mul(16)?;
            (first.checked_add(bytes)? <= fb.0.len()).then_some((first + 4, first + 4 + bytes))
        });
        match parsed.flatten() {
            Some((a, b)) => (self.next, self.end) = (a, b),
            None => self.errors += 1,
        }
    }

    /// Moves pending event structs into `out`, as many as it has room for. Every record is
    /// written into the next free slot and the slot index moves on only for an event inside the
    /// sensor (no branch per event); records outside are counted as errors.
    fn drain(&mut self, out: &mut EventBatch) {
        let k = ((self.end - self.next) / 16).min(out.remaining());
        if k == 0 {
            return;
        }
        // A negative i16 coordinate is 0x8000 or more as u16: outside either limit.
        let lim = |d: u16| if d == 0 { 0x8000 } else { d as u32 };
        let (lx, ly) = (lim(self.width), lim(self.height));
        let records = &self.plain[self.next..self.next + 16 * k];
        self.next += 16 * k;
        out.events.reserve(k);
        let len0 = out.events.len();
        let spare = &mut out.events.spare_capacity_mut()[..k];
        let (mut n, mut errors) = (0usize, 0u64);
        let mut last_t = self.last_t.unwrap_or(i64::MIN);
        for r in records.as_chunks::<16>().0 {
            let t = i64::from_le_bytes([r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7]]);
            let x = u16::from_le_bytes([r[8], r[9]]);
            let y = u16::from_le_bytes([r[10], r[11]]);
            let inside = ((x as u32) < lx) & ((y as u32) < ly);
            spare[n].write(Event {
                t,
                x,
                y,
                polarity: Polarity::from_bit(r[12]),
            });
            n += inside as usize;
            errors += !inside as u64;
            last_t = if inside { last_t.max(t) } else { last_t };
        }
        // SAFETY: the first `n` slots of the spare capacity were written above (each slot below
        // `n` was written before `n` moved past it), and `n <= k <= spare capacity`.
        unsafe { out.events.set_len(len0 + n) };
        self.errors += errors;
        if n > 0 {
            self.last_t = Some(last_t);
        }
    }
}

impl Decoder for AedatDecoder {
    fn begin_packet(&mut self, _time_base_ns: u64) {}

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        let mut pos = 0;
        loop {
            self.drain(out);
            if self.next < self.end {
                break;
            }
            let mut avail = bytes.len() - pos;
            if let Some(left) = self.left_until_table {
                if left == 0 {
                    self.state = State::Done;
                }
                avail = avail.min(left.min(usize::MAX as u64) as usize);
            }
            if avail == 0 {
                if matches!(self.state, State::Done) {
                    pos = bytes.len();
                }
                break;
            }
            let before = pos;
            match &mut self.state {
                State::Done => pos = bytes.len(),
                State::Head { buf, have } => {
                    let k = (8 - *have).min(avail);
                    buf[*have..*have + k].copy_from_slice(&bytes[pos..pos + k]);
                    *have += k;
                    pos += k;
                    if *have == 8 {
                        let stream = u32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]);
                        let size = u32::from_le_bytes([buf[4], buf[5], buf[6], buf[7]]) as usize;
                        if size > MAX_PACKET {
                            self.errors += 1;
                            self.state = State::Done;
                        } else {
                            self.state = State::Body { stream, left: size };
                        }
                    }
                }
                State::Body { stream, left } => {
                    let k = (*left).min(avail);
                    let keep = Some(*stream) == self.stream;
                    if keep {
                        self.body.extend_from_slice(&bytes[pos..pos + k]);
                    }
                    *left -= k;
                    pos += k;
                    if *left == 0 {
                        self.state = State::Head {
                            buf: [0; 8],
                            have: 0,
                        };
                        if keep {
                            self.packet_done();
                        }
                    }
                }
            }
            if let Some(left) = self.left_until_table.as_mut() {
                *left -= (pos - before).min(*left as usize) as u64;
            }
        }
        if let Some(t) = self.last_t {
            out.advance_watermark(SensorTime(t));
        }
        pos
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use events::CameraId;

    /// A minimal FlatBuffer table with one uoffset field pointing to `payload` (a vector or
    /// string), as DV writes them: root offset, [ident], vtable, table, payload.
    fn table_with_vector(ident: &[u8; 4], elems: &[u8], n: u32) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(&16u32.to_le_bytes()); // root at 16
        b.extend_from_slice(ident);
        b.extend_from_slice(&[6, 0, 8, 0, 4, 0, 0, 0]); // vtable at 8: len 6, table 8, field0 +4
        b.extend_from_slice(&8i32.to_le_bytes()); // table at 16 -> vtable at 8
        b.extend_from_slice(&4u32.to_le_bytes()); // field0 at 20 -> vector at 24
        b.extend_from_slice(&n.to_le_bytes());
        b.extend_from_slice(elems);
        b
    }

    /// An AEDAT 4 file with `packets` of events on stream 0, uncompressed or LZ4.
    pub(crate) fn file(packets: &[Vec<Event>], lz4: bool, size: (u16, u16)) -> Vec<u8> {
        let xml = format!(
            "<dv version=\"2.0\"><node name=\"outInfo\" path=\"/r/outInfo/\"><node name=\"0\" path=\"/r/outInfo/0/\"><attr key=\"typeIdentifier\" type=\"string\">EVTS</attr><node name=\"info\" path=\"/r/outInfo/0/info/\"><attr key=\"sizeX\" type=\"int\">{}</attr><attr key=\"sizeY\" type=\"int\">{}</attr><attr key=\"source\" type=\"string\">TEST_1</attr></node></node></node></dv>",
            size.0, size.1
        );
        // IOHeader: compression (field 0), description (field 2), no data table.
        let mut h = Vec::new();
        h.extend_from_slice(&20u32.to_le_bytes()); // root at 20
        h.extend_from_slice(b"IOHE");
        h.extend_from_slice(&[10, 0, 12, 0, 4, 0, 0, 0, 8, 0, 0, 0]); // vtable at 8
        h.extend_from_slice(&12i32.to_le_bytes()); // table at 20
        h.extend_from_slice(&(lz4 as u32).to_le_bytes()); // compression at 24
        h.extend_from_slice(&4u32.to_le_bytes()); // description at 28 -> 32
        h.extend_from_slice(&(xml.len() as u32).to_le_bytes());
        h.extend_from_slice(xml.as_bytes());
        h.push(0);
        let mut f = MAGIC.to_vec();
        f.extend_from_slice(&(h.len() as u32).to_le_bytes());
        f.extend_from_slice(&h);
        for p in packets {
            let mut elems = Vec::new();
            for e in p {
                elems.extend_from_slice(&e.t.to_le_bytes());
                elems.extend_from_slice(&(e.x as i16).to_le_bytes());
                elems.extend_from_slice(&(e.y as i16).to_le_bytes());
                elems.extend_from_slice(&[e.polarity.bit(), 0, 0, 0]);
            }
            let fb = table_with_vector(b"EVTS", &elems, p.len() as u32);
            let mut plain = (fb.len() as u32).to_le_bytes().to_vec();
            plain.extend_from_slice(&fb);
            let body = if lz4 {
                let mut enc = lz4::EncoderBuilder::new().build(Vec::new()).expect("lz4");
                std::io::Write::write_all(&mut enc, &plain).expect("lz4");
                enc.finish().0
            } else {
                plain
            };
            // A packet of another stream between, to be skipped.
            f.extend_from_slice(&3u32.to_le_bytes());
            f.extend_from_slice(&5u32.to_le_bytes());
            f.extend_from_slice(b"xxxxx");
            f.extend_from_slice(&0u32.to_le_bytes());
            f.extend_from_slice(&(body.len() as u32).to_le_bytes());
            f.extend_from_slice(&body);
        }
        f
    }

    fn events(n: usize, t0: i64) -> Vec<Event> {
        (0..n)
            .map(|i| {
                Event::new(
                    t0 + i as i64 * 3,
                    (i % 346) as u16,
                    (i % 260) as u16,
                    Polarity::from_bit(i as u32 & 1),
                )
            })
            .collect()
    }

    fn decode_all(bytes: &[u8], chunk: usize, cap: usize) -> (Vec<Event>, u64) {
        let h = parse_header(bytes).expect("header");
        let mut d = AedatDecoder::new(&h);
        let mut b = EventBatch::with_capacity(CameraId::Left, cap);
        let mut got = Vec::new();
        for piece in bytes[h.payload_offset..].chunks(chunk) {
            let mut p = piece;
            loop {
                b.clear();
                let n = d.decode(p, &mut b);
                got.extend_from_slice(&b.events);
                p = &p[n..];
                if p.is_empty() && b.events.is_empty() {
                    break;
                }
            }
        }
        (got, d.errors())
    }

    #[test]
    fn packets_decode_in_any_chunking() {
        let packets = vec![
            events(40, 1_600_000_000_000_000),
            events(7, 1_600_000_000_001_000),
        ];
        let all: Vec<Event> = packets.concat();
        for lz4 in [false, true] {
            let f = file(&packets, lz4, (346, 260));
            let h = parse_header(&f).expect("header");
            assert_eq!(
                h.compression,
                if lz4 {
                    Compression::Lz4
                } else {
                    Compression::None
                }
            );
            assert_eq!(
                h.event_stream().map(|s| (s.id, s.size)),
                Some((0, Some((346, 260))))
            );
            for (chunk, cap) in [(1, 1), (7, 5), (4096, 100)] {
                assert_eq!(
                    decode_all(&f, chunk, cap),
                    (all.clone(), 0),
                    "lz4 {lz4} chunk {chunk}"
                );
            }
        }
    }

    #[test]
    fn corrupt_packets_and_headers_are_reported() {
        let mut f = file(&[events(5, 10), events(5, 100)], true, (346, 260));
        // Break the first event packet's LZ4 frame magic.
        let h = parse_header(&f).expect("header");
        let first_ev = h.payload_offset + 13 + 8;
        f[first_ev] ^= 0xFF;
        let (got, errors) = decode_all(&f, 64, 64);
        assert_eq!(got, events(5, 100));
        assert_eq!(errors, 1);
        assert!(
            parse_header(b"#!AER-DAT4.0\r\n\x10")
                .unwrap_err()
                .contains("cut off")
        );
        assert!(parse_header(b"#!AER-DAT3.1\r\n").is_err());
        let mut bad = MAGIC.to_vec();
        bad.extend_from_slice(&4u32.to_le_bytes());
        bad.extend_from_slice(&[0xFF, 0xFF, 0, 0]);
        assert!(parse_header(&bad).unwrap_err().contains("FlatBuffer"));
    }

    /// A stereo AEDAT 4 file: event streams 0 and 2 (a frame stream 1 between them in the XML),
    /// their packets interleaved, LZ4; `names` become the streams' `originalOutputName`s.
    fn stereo_file(left: &[Vec<Event>], right: &[Vec<Event>], names: [&str; 2]) -> Vec<u8> {
        let one = file(left, true, (346, 260));
        let xml_of = |id: u32, ty: &str, name: &str| {
            format!(
                "<node name=\"{id}\" path=\"/r/outInfo/{id}/\"><attr key=\"typeIdentifier\" type=\"string\">{ty}</attr>{}<node name=\"info\" path=\"/r/outInfo/{id}/info/\"><attr key=\"sizeX\" type=\"int\">346</attr><attr key=\"sizeY\" type=\"int\">260</attr><attr key=\"source\" type=\"string\">DAVIS346_{id}</attr></node></node>",
                if name.is_empty() {
                    String::new()
                } else {
                    format!("<attr key=\"originalOutputName\" type=\"string\">{name}</attr>")
                }
            )
        };
        let xml = format!(
            "<dv version=\"2.0\"><node name=\"outInfo\" path=\"/r/outInfo/\">{}{}{}</node></dv>",
            xml_of(0, "EVTS", names[0]),
            xml_of(1, "FRME", ""),
            xml_of(2, "EVTS", names[1])
        );
        let mut h = Vec::new();
        h.extend_from_slice(&20u32.to_le_bytes());
        h.extend_from_slice(b"IOHE");
        h.extend_from_slice(&[10, 0, 12, 0, 4, 0, 0, 0, 8, 0, 0, 0]);
        h.extend_from_slice(&12i32.to_le_bytes());
        h.extend_from_slice(&1u32.to_le_bytes());
        h.extend_from_slice(&4u32.to_le_bytes());
        h.extend_from_slice(&(xml.len() as u32).to_le_bytes());
        h.extend_from_slice(xml.as_bytes());
        h.push(0);
        let mut f = MAGIC.to_vec();
        f.extend_from_slice(&(h.len() as u32).to_le_bytes());
        f.extend_from_slice(&h);
        // The packets of `file` (stream 0, with a stream-3 filler before each), and the same
        // packets of the right events renumbered to stream 2, one after each left one.
        let packets = |bytes: &[u8]| {
            let hdr = parse_header(bytes).expect("header");
            let mut at = hdr.payload_offset;
            let mut out = Vec::new();
            while at + 8 <= bytes.len() {
                let id = u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4"));
                let n = u32::from_le_bytes(bytes[at + 4..at + 8].try_into().expect("4")) as usize;
                if id == 0 {
                    out.push(bytes[at + 8..at + 8 + n].to_vec());
                }
                at += 8 + n;
            }
            out
        };
        let (lp, rp) = (packets(&one), packets(&file(right, true, (346, 260))));
        for k in 0..lp.len().max(rp.len()) {
            for (id, p) in [(0u32, lp.get(k)), (2, rp.get(k))] {
                if let Some(p) = p {
                    f.extend_from_slice(&id.to_le_bytes());
                    f.extend_from_slice(&(p.len() as u32).to_le_bytes());
                    f.extend_from_slice(p);
                }
            }
        }
        f
    }

    fn replay(
        path: &std::path::Path,
        left: Option<&str>,
        right: Option<&str>,
    ) -> Result<Vec<Vec<Event>>, events::SourceError> {
        use events::{EventSource, StreamStatus};
        let mut src = crate::ReplaySource::new(crate::ReplayConfig {
            paths: vec![path.to_path_buf()],
            left_topic: left.map(str::to_string),
            right_topic: right.map(str::to_string),
            ..crate::ReplayConfig::default()
        });
        let info = src.open()?;
        assert_eq!(info.cameras.len(), 2, "a stereo source");
        let mut out = Vec::new();
        for mut s in src.start()? {
            let mut b = EventBatch::with_capacity(CameraId::Left, 300);
            let mut got = Vec::new();
            while s.next_batch(&mut b)? != StreamStatus::End {
                got.extend_from_slice(&b.events);
            }
            got.extend_from_slice(&b.events);
            out.push(got);
        }
        Ok(out)
    }

    #[test]
    fn two_event_streams_are_a_stereo_source() {
        let dir = std::env::temp_dir().join(format!("sdevo-aedat-stereo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let (l, r) = (events(2500, 1_000), events(1800, 1_001));
        let split = |e: &[Event]| e.chunks(400).map(<[Event]>::to_vec).collect::<Vec<_>>();
        // Unnamed streams: `stream0` and `stream2`, left and right in declared order.
        let p = dir.join("stereo.aedat4");
        std::fs::write(&p, stereo_file(&split(&l), &split(&r), ["", ""])).expect("write");
        let s = crate::inspect(&p, true, |_| {}).expect("info");
        let topics: Vec<_> = s
            .topics
            .iter()
            .map(|t| (t.topic.as_str(), t.events))
            .collect();
        assert_eq!(topics, [("stream0", 2500), ("stream2", 1800)]);
        let digest = |e: &[Event]| {
            use sha2::Digest;
            let mut h = sha2::Sha256::new();
            for e in e {
                h.update(formats::digest::canonical_record(e));
            }
            h.finalize()
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect::<String>()
        };
        assert_eq!(s.topics[0].sha256_canonical, Some(digest(&l)));
        assert_eq!(s.topics[1].sha256_canonical, Some(digest(&r)));
        // Batches (300) smaller than the packets (400): the last packet is drained at the end.
        let got = replay(&p, None, None).expect("replay");
        let lens: Vec<_> = got.iter().map(Vec::len).collect();
        assert!(
            got == [l.clone(), r.clone()],
            "left and right replayed: {lens:?}"
        );
        // --left/--right by name or id swap them.
        let got = replay(&p, Some("2"), Some("stream0")).expect("replay");
        assert!(got == [r.clone(), l.clone()], "swapped by --left/--right");
        let e = replay(&p, Some("stream7"), None)
            .expect_err("no such stream")
            .to_string();
        assert!(
            e.contains("stereo.aedat4") && e.contains("stream7") && e.contains("stream0, stream2"),
            "{e}"
        );
        // Named streams: the names say which side is which, whatever the order.
        let p = dir.join("named.aedat4");
        std::fs::write(
            &p,
            stereo_file(&split(&l), &split(&r), ["events_right", "events_left"]),
        )
        .expect("write");
        let s = crate::inspect(&p, false, |_| {}).expect("info");
        let topics: Vec<_> = s.topics.iter().map(|t| t.topic.as_str()).collect();
        assert_eq!(topics, ["events_right", "events_left"]);
        let got = replay(&p, None, None).expect("replay");
        assert!(got == [r, l], "sides by name");
    }
}
