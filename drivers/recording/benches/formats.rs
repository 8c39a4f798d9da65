//! Reading throughput (events/s) of the file formats through `inspect` (the `sdevo info`
//! path: file reads, container parsing, decompression, decoding, per-topic statistics; no
//! digest) on the real recordings in ../shared/data/real and the bundled ones in tests/data.
//! AEDAT 4 files also run the `aedat` crate (the peer: its packet reader, LZ4/Zstd and
//! FlatBuffer event vectors, counting events) in the same run. Files that are absent are
//! skipped with a message. Times are the bench thread's CPU time.

use std::path::{Path, PathBuf};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use recording::inspect;
use std::hint::black_box;

#[path = "../../../tests/common/shared_data.rs"]
mod shared_data;
use shared_data::shared;

fn bundled(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data")
        .join(rel)
}

#[path = "../../../tests/common/cpu_clock.rs"]
mod cpu_clock;
use cpu_clock::cpu_time;

fn events_of(p: &Path) -> u64 {
    let s = inspect(p, false, |_| {}).expect("readable");
    s.topics.iter().map(|t| t.events).sum()
}

/// The peer: every EVTS packet of the file's first event stream through the `aedat` crate.
fn peer_aedat(p: &Path) -> u64 {
    let d = aedat::base::Decoder::new_from_file(p).expect("peer opens");
    let id = d
        .id_to_stream
        .iter()
        .filter(|(_, s)| matches!(s.content, aedat::base::StreamContent::Events))
        .map(|(id, _)| *id)
        .min();
    let (mut n, mut sum) = (0u64, 0i64);
    for packet in d {
        let packet = packet.expect("peer packet");
        if Some(packet.stream_id) != id {
            continue;
        }
        let ev = aedat::events_generated::size_prefixed_root_as_event_packet(&packet.buffer)
            .expect("peer events");
        if let Some(v) = ev.elements() {
            // Every field read, as our decoder reads them into events.
            for e in v {
                sum = sum.wrapping_add(e.t() + e.x() as i64 + e.y() as i64 + e.on() as i64);
                n += 1;
            }
        }
    }
    black_box(sum);
    n
}

fn files(c: &mut Criterion) {
    let mut cases: Vec<(&str, PathBuf, bool)> = Vec::new();
    for (name, rel, peer) in [
        ("dat/faery-gen4", "faery-0.7.1/gen4.dat", false),
        ("aedat4/faery-davis346", "faery-0.7.1/davis346.aedat4", true),
        (
            "aedat4/aermanager-data-sample",
            "aermanager-0.3.0/data_sample.aedat4",
            true,
        ),
        (
            "aedat4/aermanager-test",
            "aermanager-0.3.0/test.aedat4",
            true,
        ),
        (
            "ros1-bag/event-camera-py",
            "event_camera_py/test_events_1.bag",
            false,
        ),
        (
            "db3/event-camera-py",
            "event_camera_py/test_events_1/test_events_1.db3",
            false,
        ),
        (
            "db3/libcaer-rollover",
            "event_camera_codecs/test_data_libcaer_rollover/libcaer_rollover_0.db3",
            false,
        ),
        (
            "mcap/event-camera-py",
            "event_camera_py/test_events_2/test_events_2_0.mcap",
            false,
        ),
    ] {
        if let Some(p) = shared(rel) {
            cases.push((name, p, peer));
        }
    }
    cases.push((
        "db3/evt3-trigger-bundled",
        bundled("formats/evt3_trigger.db3"),
        false,
    ));
    cases.push(("mcap/evk-mono-bundled", bundled("evk_mono_2s.mcap"), false));
    cases.push((
        "ros1-bag-bz2/bundled",
        bundled("formats/event_array_bz2.bag"),
        false,
    ));
    for (name, p, peer) in cases {
        let n = events_of(&p);
        let mut g = c.benchmark_group(name);
        g.throughput(Throughput::Elements(n));
        g.bench_function("sdevo", |b| {
            b.iter_custom(|it| cpu_time(it, || events_of(black_box(&p))))
        });
        if peer {
            assert_eq!(
                peer_aedat(&p),
                n,
                "{name}: peer and ours disagree on the count"
            );
            g.bench_function("aedat-crate", |b| {
                b.iter_custom(|it| cpu_time(it, || peer_aedat(black_box(&p))))
            });
        }
        g.finish();
    }
}

criterion_group!(benches, files);
criterion_main!(benches);
