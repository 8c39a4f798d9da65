//! EVT 2.0 decoding of real camera recordings against Prophesee's reference decoder
//! (../shared/data/real/reference/decoded_summaries.json, made with OpenEB's standalone
//! decoder), and the RAW header parser on every `.raw` file there.

use std::path::{Path, PathBuf};

use events::{CameraId, Event, EventBatch};
use formats::{
    Decoder, Encoding,
    digest::canonical_record,
    evt2::Evt2Decoder,
    raw::{RawHeader, parse_header},
};
use sha2::{Digest, Sha256};

fn shared_root() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/real");
    if p.exists() {
        Some(p)
    } else {
        eprintln!(
            "shared data absent (../shared/data/real not found next to the repository): skipping"
        );
        None
    }
}

/// A boxed decoder (as `decoder_for` and `RawHeader::decoder` give) where `impl Decoder` is wanted.
struct Boxed(Box<dyn Decoder>);

impl Decoder for Boxed {
    fn begin_packet(&mut self, t: u64) {
        self.0.begin_packet(t)
    }
    fn decode(&mut self, b: &[u8], o: &mut EventBatch) -> usize {
        self.0.decode(b, o)
    }
    fn errors(&self) -> u64 {
        self.0.errors()
    }
}

struct Decoded {
    events: Vec<Event>,
    sha: String,
    errors: u64,
}

fn decode(data: &[u8], mut d: impl Decoder, chunk: usize) -> Decoded {
    let mut batch = EventBatch::with_capacity(CameraId::Left, 1 << 15);
    let mut events = Vec::new();
    let mut hasher = Sha256::new();
    for piece in data.chunks(chunk) {
        let mut rest = piece;
        while !rest.is_empty() {
            batch.clear();
            let n = d.decode(rest, &mut batch);
            rest = &rest[n..];
            for e in &batch.events {
                hasher.update(canonical_record(e));
            }
            events.extend_from_slice(&batch.events);
        }
    }
    let sha = hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    Decoded {
        events,
        sha,
        errors: d.errors(),
    }
}

/// The first 1000 reference events (`x,y,p,t_us`).
fn head1000(root: &Path, rel: &str) -> Vec<[i64; 4]> {
    let name = format!("reference/{}.head1000.csv", rel.replace('/', "__"));
    let text = std::fs::read_to_string(root.join(name)).expect("reference head csv");
    text.lines()
        .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
        .map(|l| {
            let v: Vec<i64> = l.split(',').map(|f| f.trim().parse().unwrap()).collect();
            [v[0], v[1], v[2], v[3]]
        })
        .collect()
}

fn xypt(e: &Event) -> [i64; 4] {
    [e.x as i64, e.y as i64, e.polarity.bit() as i64, e.t]
}

fn check(rel: &str, n: usize, first: [i64; 4], last: [i64; 4], sha: &str) {
    let Some(root) = shared_root() else { return };
    let bytes = std::fs::read(root.join(rel)).expect("readable file");
    let header = parse_header(&bytes).expect("valid header");
    assert_eq!(header.encoding, Encoding::Evt2, "{rel}");
    assert_eq!(
        header.geometry,
        Some((640, 480)),
        "{rel}: system_ID 21 is Gen3 VGA"
    );
    let data = &bytes[header.payload_offset..];
    // Odd chunk sizes cut words: state must carry across. The header's own decoder too.
    for chunk in [usize::MAX, 4093, 1 << 17] {
        let d = decode(data, Evt2Decoder::new(640, 480), chunk);
        assert_eq!(d.errors, 0, "{rel}: no out-of-sensor events expected");
        assert_eq!(d.events.len(), n, "{rel}: event count");
        assert_eq!(xypt(&d.events[0]), first, "{rel}: first event");
        assert_eq!(xypt(&d.events[n - 1]), last, "{rel}: last event");
        assert_eq!(d.sha, sha, "{rel}: sha256_canonical");
        let head: Vec<[i64; 4]> = d.events[..1000].iter().map(xypt).collect();
        assert_eq!(head, head1000(&root, rel), "{rel}: first 1000 events");
    }
    let boxed = header.decoder().expect("EVT2 decoder");
    assert_eq!(
        decode(data, Boxed(boxed), 65_536).sha,
        sha,
        "{rel}: via header"
    );
}

#[test]
fn gen3_vga_sample_matches_openeb() {
    check(
        "expelliarmus/evt2_sample.raw",
        539_481,
        [237, 121, 1, 1_317_888],
        [210, 142, 1, 1_367_888],
        "287b2e8dc0ad960d233d0fc63ef5fe9bb900e55960a816fefff0a55153756309",
    );
}

#[test]
fn gen3_vga_faery_sample_matches_openeb() {
    check(
        "faery-0.7.1/evt2.raw",
        521_252,
        [35, 443, 1, 913_716_224],
        [12, 471, 0, 913_812_095],
        "58773c06cd3098d13e0f2781e1134449d2f01ed498d4975aabc2c4e5ec81d44b",
    );
}

/// Skips `% …` lines the way OpenEB's standalone decoders do.
fn standalone_payload_offset(bytes: &[u8]) -> usize {
    let mut pos = 0;
    while bytes.get(pos) == Some(&b'%') {
        let n = bytes[pos..].iter().position(|&b| b == b'\n').unwrap();
        let line = &bytes[pos..pos + n];
        pos += n + 1;
        if line == b"% end" {
            break;
        }
    }
    pos
}

fn raw_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("readable dir") {
        let p = entry.expect("dir entry").path();
        if p.is_dir() {
            raw_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "raw") {
            out.push(p);
        }
    }
}

#[test]
fn every_real_raw_header_parses() {
    let Some(root) = shared_root() else { return };
    let mut files = Vec::new();
    raw_files(&root, &mut files);
    files.sort();
    // (file, encoding, geometry, `% end` present, CD events in decoded_summaries.json)
    type Want = (&'static str, Encoding, (u16, u16), bool, usize);
    let want: &[Want] = &[
        (
            "expelliarmus/evt2_sample.raw",
            Encoding::Evt2,
            (640, 480),
            false,
            539_481,
        ),
        (
            "expelliarmus/evt3_sample.raw",
            Encoding::Evt3,
            (1280, 720),
            false,
            219_596,
        ),
        (
            "faery-0.7.1/evt2.raw",
            Encoding::Evt2,
            (640, 480),
            false,
            521_252,
        ),
        (
            "faery-0.7.1/evt3.raw",
            Encoding::Evt3,
            (1280, 720),
            false,
            1_218_618,
        ),
    ];
    assert_eq!(
        files.len(),
        want.len(),
        "the .raw files in shared data: {files:?}"
    );
    for (rel, enc, geometry, end, n_events) in want {
        let bytes = std::fs::read(root.join(rel)).expect("readable file");
        let h: RawHeader = parse_header(&bytes).unwrap_or_else(|e| panic!("{rel}: {e}"));
        assert_eq!(h.encoding, *enc, "{rel}");
        assert_eq!(h.geometry, Some(*geometry), "{rel}");
        assert_eq!(h.has_end_marker, *end, "{rel}");
        assert_eq!(h.payload_offset, standalone_payload_offset(&bytes), "{rel}");
        assert!(h.get("serial_number").is_some(), "{rel}");
        // The decoder the header picks decodes the reference's event count, none out of sensor.
        let d = decode(
            &bytes[h.payload_offset..],
            Boxed(h.decoder().expect("decoder")),
            1 << 16,
        );
        assert_eq!((d.events.len(), d.errors), (*n_events, 0), "{rel}");
        // A header cut anywhere is an error, never a panic or a wrong offset.
        for n in 0..h.payload_offset {
            if let Ok(cut) = parse_header(&bytes[..n]) {
                assert!(cut.payload_offset <= n, "{rel}: cut at {n}");
            }
        }
    }
}
