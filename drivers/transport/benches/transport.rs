//! Events per second through ring + synchroniser on one core, beside the physical limit
//! (copying the same events once with memcpy).

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use crossbeam_utils::sync::Parker;
use events::{CameraId, Event, EventBatch, Polarity, SensorTime, StereoWindow, StreamHealth};
use transport::{Msg, OverflowPolicy, StereoSync, SyncConfig, ring};

const N: usize = 1 << 20; // events per camera
const BATCH: usize = 1 << 15;

fn events(offset: i64) -> Vec<Event> {
    // 10 Mev/s per camera: 0.1 µs apart, so ~1 M events span 105 ms of sensor time… stretch to 1 s.
    (0..N)
        .map(|i| {
            Event::new(
                offset + (i as i64 * 1_000_000) / N as i64,
                (i % 640) as u16,
                (i % 480) as u16,
                Polarity::On,
            )
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let evs = [events(0), events(3)];
    let mut g = c.benchmark_group("transport");
    g.throughput(Throughput::Elements(2 * N as u64));
    g.sample_size(20);
    g.bench_function("memcpy (physical limit)", |b| {
        let mut dst: Vec<Event> = Vec::with_capacity(N);
        b.iter(|| {
            for e in &evs {
                dst.clear();
                dst.extend_from_slice(black_box(e));
            }
            black_box(dst.len())
        })
    });
    g.bench_function("ring + sync (one core)", |b| {
        let parker = Parker::new();
        let h = [
            Arc::new(StreamHealth::default()),
            Arc::new(StreamHealth::default()),
        ];
        let mut rings: Vec<_> = CameraId::BOTH
            .iter()
            .map(|&id| {
                ring(
                    id,
                    64,
                    BATCH,
                    OverflowPolicy::Block,
                    h[id.index()].clone(),
                    parker.unparker().clone(),
                )
            })
            .collect();
        let mut win = StereoWindow::with_capacity(1 << 21);
        b.iter(|| {
            let mut sync = StereoSync::new(SyncConfig::default(), [None, None]);
            let mut delivered = 0usize;
            for start in (0..N).step_by(BATCH) {
                for (k, (p, c)) in rings.iter_mut().enumerate() {
                    let mut batch: EventBatch = p.take_empty();
                    // Each iteration replays the streams from the start: a new stream, a new clock.
                    batch.watermark = SensorTime::MIN;
                    batch
                        .events
                        .extend_from_slice(&evs[k][start..start + BATCH]);
                    batch.advance_watermark(SensorTime(evs[k][start + BATCH - 1].t));
                    p.push(Msg::Batch(batch));
                    if let Some(Msg::Batch(b)) = c.try_pop() {
                        sync.push(&b);
                        c.recycle(b);
                    }
                }
                while sync.poll(&mut win) {
                    delivered += win.events[0].len() + win.events[1].len();
                }
            }
            sync.end(CameraId::Left);
            sync.end(CameraId::Right);
            while sync.poll(&mut win) {
                delivered += win.events[0].len() + win.events[1].len();
            }
            assert_eq!(delivered, 2 * N);
            black_box(delivered)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
