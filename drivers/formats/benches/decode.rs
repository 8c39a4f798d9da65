//! Decoding throughput (events/s) on the real recordings in ../shared/data/real: EVT 3.0 beside
//! the `evt3` crate and `neuromorphic-drivers`' EVT 3 adapter (the peers, same bytes, same run),
//! and EVT 2.0. Both decoders write the whole
//! file into output allocated once; ours goes through the `Decoder` trait into an `EventBatch`.
//! Skips with a message when the shared data is absent.

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use events::{CameraId, EventBatch};
use formats::{Decoder, evt2::Evt2Decoder, evt3::Evt3Decoder, raw::parse_header};
use neuromorphic_drivers::adapters::evt3::Adapter as NdEvt3;
use neuromorphic_drivers::types::{PolarityEvent, TriggerEvent as NdTrigger};
use std::hint::black_box;

fn payload(rel: &str) -> Option<Vec<u8>> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/real")
        .join(rel);
    let Ok(bytes) = std::fs::read(&p) else {
        eprintln!("shared data absent ({rel} not found next to the repository): skipping");
        return None;
    };
    let h = parse_header(&bytes).expect("valid RAW header");
    Some(bytes[h.payload_offset..].to_vec())
}

fn ours(mut d: impl Decoder, data: &[u8], batch: &mut EventBatch) -> usize {
    batch.clear();
    let n = d.decode(data, batch);
    assert_eq!(n, data.len(), "batch sized for the whole file");
    batch.events.len()
}

#[path = "../../../tests/common/cpu_clock.rs"]
mod cpu_clock;
use cpu_clock::cpu_time;

/// Piece size of the streaming shape: 4 KiB of words (at most 24 Ki events), so the output of
/// every decoder stays in the core's L2 cache as it does when the USB and replay paths decode
/// into reused batches.
const PIECE: usize = 4 << 10;

/// Our EVT 3.0 decoder beside the `evt3` crate and `neuromorphic-drivers`' EVT 3 adapter on the
/// same bytes, in one criterion group (all must agree on the event count first). Two shapes:
/// the whole input into one output allocated once, and streaming (4 KiB pieces into a reused
/// batch / vector). Times are thread CPU time.
fn evt3_beside_peers(c: &mut Criterion, group: String, data: &[u8], batch: &mut EventBatch) {
    let (w, h) = (1280, 720);
    let kernel = Evt3Decoder::new(w, h).kernel_name();
    eprintln!("{group}: sdevo decodes EVT 3.0 with its {kernel} kernel (this CPU)");
    let n = ours(Evt3Decoder::new(w, h), data, batch);
    let (mut cd, mut trig) = (Vec::with_capacity(n), Vec::new());
    evt3_peer::Evt3Decoder::new()
        .decode_bytes(data, &mut cd, &mut trig)
        .expect("peer decodes");
    assert_eq!(
        cd.len(),
        n,
        "{group}: evt3 crate and ours disagree on the event count"
    );
    let mut nd: Vec<PolarityEvent<u64, u16, u16>> = Vec::with_capacity(n);
    let mut nd_trig: Vec<NdTrigger<u64, u8>> = Vec::new();
    NdEvt3::from_dimensions(w, h).convert(data, |e| nd.push(e), |t| nd_trig.push(t));
    assert_eq!(
        nd.len(),
        n,
        "{group}: neuromorphic-drivers and ours disagree on the event count"
    );

    let mut g = c.benchmark_group(group);
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("sdevo", |b| {
        b.iter_custom(|it| cpu_time(it, || ours(Evt3Decoder::new(w, h), black_box(data), batch)))
    });
    g.bench_function("evt3-crate", |b| {
        b.iter_custom(|it| {
            cpu_time(it, || {
                cd.clear();
                trig.clear();
                evt3_peer::Evt3Decoder::new()
                    .decode_bytes(black_box(data), &mut cd, &mut trig)
                    .expect("peer decodes");
                cd.len()
            })
        })
    });
    g.bench_function("neuromorphic-drivers", |b| {
        b.iter_custom(|it| {
            cpu_time(it, || {
                nd.clear();
                nd_trig.clear();
                NdEvt3::from_dimensions(w, h).convert(
                    black_box(data),
                    |e| nd.push(e),
                    |t| nd_trig.push(t),
                );
                nd.len()
            })
        })
    });

    let mut small = EventBatch::with_capacity(CameraId::Left, 1 << 15);
    g.bench_function("sdevo-streaming", |b| {
        b.iter_custom(|it| {
            cpu_time(it, || {
                let mut d = Evt3Decoder::new(w, h);
                let mut total = 0;
                for piece in black_box(data).chunks(PIECE) {
                    let mut rest = piece;
                    while !rest.is_empty() {
                        small.clear();
                        rest = &rest[d.decode(rest, &mut small)..];
                        total += small.events.len();
                    }
                }
                assert_eq!(total, n);
                total
            })
        })
    });
    g.bench_function("evt3-crate-streaming", |b| {
        b.iter_custom(|it| {
            cpu_time(it, || {
                let mut d = evt3_peer::Evt3Decoder::new();
                let mut total = 0;
                for piece in black_box(data).chunks(PIECE) {
                    cd.clear();
                    trig.clear();
                    d.decode_bytes(piece, &mut cd, &mut trig)
                        .expect("peer decodes");
                    total += cd.len();
                }
                assert_eq!(total, n);
                total
            })
        })
    });
    g.bench_function("neuromorphic-drivers-streaming", |b| {
        b.iter_custom(|it| {
            cpu_time(it, || {
                let mut d = NdEvt3::from_dimensions(w, h);
                let mut total = 0;
                for piece in black_box(data).chunks(PIECE) {
                    nd.clear();
                    nd_trig.clear();
                    d.convert(piece, |e| nd.push(e), |t| nd_trig.push(t));
                    total += nd.len();
                }
                assert_eq!(total, n);
                total
            })
        })
    });
    g.finish();
}

fn evt3(c: &mut Criterion) {
    for rel in ["faery-0.7.1/evt3.raw", "expelliarmus/evt3_sample.raw"] {
        let Some(data) = payload(rel) else { return };
        let mut batch = EventBatch::with_capacity(CameraId::Left, 2_000_000);
        evt3_beside_peers(c, format!("evt3/{rel}"), &data, &mut batch);
    }
}

fn evt2(c: &mut Criterion) {
    for rel in ["faery-0.7.1/evt2.raw", "expelliarmus/evt2_sample.raw"] {
        let Some(data) = payload(rel) else { return };
        let mut batch = EventBatch::with_capacity(CameraId::Left, 1_000_000);
        let n = ours(Evt2Decoder::new(640, 480), &data, &mut batch);
        let mut g = c.benchmark_group(format!("evt2/{rel}"));
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function("sdevo", |b| {
            b.iter(|| ours(Evt2Decoder::new(640, 480), black_box(&data), &mut batch))
        });
        // The streaming shape the USB and replay paths use: 128 KiB pieces, 32 Ki-event batches.
        let mut small = EventBatch::with_capacity(CameraId::Left, 1 << 15);
        g.bench_function("sdevo-streaming", |b| {
            b.iter(|| {
                let mut d = Evt2Decoder::new(640, 480);
                let mut total = 0;
                for piece in black_box(&data).chunks(128 << 10) {
                    let mut rest = piece;
                    while !rest.is_empty() {
                        small.clear();
                        rest = &rest[d.decode(rest, &mut small)..];
                        total += small.events.len();
                    }
                }
                total
            })
        });
        g.finish();
    }
}

/// A synthetic EVT 3.0 stream dense in vector words: per time step one TIME_LOW, then rows of
/// ADDR_Y + VECT_BASE_X + five VECT_12 words (60 columns). `full` sets all 12 bits of every
/// vector word; otherwise the masks come from a fixed xorshift (about 6 of 12 bits set).
fn vector_stream(full: bool) -> Vec<u8> {
    let mut words: Vec<u16> = vec![0x8000];
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    let mut time_high = 0u16;
    for step in 0..20_000u32 {
        if step % 64 == 63 {
            time_high = (time_high + 1) & 0xFFF;
            words.push(0x8000 | time_high);
        }
        words.push(0x6000 | (step & 0xFFF) as u16);
        for row in 0..4u16 {
            words.push((step as u16 * 7 + row * 97) % 720);
            words.push(0x3000 | (((step & 1) as u16) << 11) | ((row * 131) % 1200));
            for _ in 0..5 {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                let mask = if full {
                    0xFFF
                } else {
                    (s >> 20) as u16 & 0xFFF
                };
                words.push(0x4000 | mask);
            }
        }
    }
    words.iter().flat_map(|w| w.to_le_bytes()).collect()
}

fn evt3_vectors(c: &mut Criterion) {
    for (name, full) in [("full-masks", true), ("random-masks", false)] {
        let data = vector_stream(full);
        let mut batch = EventBatch::with_capacity(CameraId::Left, data.len() * 6 + 16);
        evt3_beside_peers(c, format!("evt3-vectors/{name}"), &data, &mut batch);
    }
}

criterion_group!(benches, evt3, evt3_vectors, evt2);
criterion_main!(benches);
