//! Decoding throughput (events/s) on the real recordings in ../shared/data/real: EVT 3.0 beside
//! the `evt3` crate (the peer, same bytes, same run), and EVT 2.0. Both decoders write the whole
//! file into output allocated once; ours goes through the `Decoder` trait into an `EventBatch`.
//! Skips with a message when the shared data is absent.

use std::path::PathBuf;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use events::{CameraId, EventBatch};
use formats::{Decoder, evt2::Evt2Decoder, evt3::Evt3Decoder, raw::parse_header};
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

fn evt3(c: &mut Criterion) {
    for rel in ["faery-0.7.1/evt3.raw", "expelliarmus/evt3_sample.raw"] {
        let Some(data) = payload(rel) else { return };
        let mut batch = EventBatch::with_capacity(CameraId::Left, 2_000_000);
        let n = ours(Evt3Decoder::new(1280, 720), &data, &mut batch);
        let (mut cd, mut trig) = (Vec::with_capacity(2_000_000), Vec::new());
        evt3_peer::Evt3Decoder::new()
            .decode_bytes(&data, &mut cd, &mut trig)
            .expect("peer decodes");
        assert_eq!(
            cd.len(),
            n,
            "{rel}: peer and ours disagree on the event count"
        );

        let mut g = c.benchmark_group(format!("evt3/{rel}"));
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function("sdevo", |b| {
            b.iter(|| ours(Evt3Decoder::new(1280, 720), black_box(&data), &mut batch))
        });
        g.bench_function("evt3-crate", |b| {
            b.iter(|| {
                cd.clear();
                trig.clear();
                evt3_peer::Evt3Decoder::new()
                    .decode_bytes(black_box(&data), &mut cd, &mut trig)
                    .expect("peer decodes");
                cd.len()
            })
        });
        g.finish();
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

criterion_group!(benches, evt3, evt2);
criterion_main!(benches);
