//! MCAP write and read throughput with EVT 3.0 payloads (events/s), beside the `mcap` crate's
//! own message iteration over the same file in memory (container cost without decoding).

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use events::{
    CameraId, CameraInfo, Event, EventBatch, Polarity, SensorTime, SourceInfo, SourceKind, Vendor,
};
use recording::{ChunkCompression, Recorder, RecorderConfig, inspect};

const N: usize = 2_000_000;

fn info() -> SourceInfo {
    let left = CameraInfo::new(CameraId::Left, Vendor::Prophesee, "bench", 640, 480);
    SourceInfo::new("bench", SourceKind::Replay, vec![left], true)
}

/// Edge-like events: runs along rows at one time (as real sensors emit them), 5 Mev/s.
fn events() -> Vec<Event> {
    let mut s = 1u64;
    (0..N)
        .map(|i| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let t = i as i64 / 5;
            let y = ((i / 16) % 480) as u16;
            let x = ((i % 16) as u16 * 3 + (s % 3) as u16 + ((i / 7680) % 500) as u16) % 640;
            Event::new(t, x, y, Polarity::from_bit((s >> 9) as u32 & 1))
        })
        .collect()
}

fn write(path: &std::path::Path, evs: &[Event], compression: ChunkCompression) {
    let mut rec = Recorder::create(
        path,
        &info(),
        RecorderConfig {
            compression,
            ..RecorderConfig::default()
        },
    )
    .expect("create");
    let mut b = EventBatch::with_capacity(CameraId::Left, 1 << 15);
    for chunk in evs.chunks(1 << 13) {
        b.clear();
        b.events.extend_from_slice(chunk);
        b.advance_watermark(SensorTime(chunk[chunk.len() - 1].t));
        rec.write_batch(&b).expect("write");
    }
    rec.finish().expect("finish");
}

fn bench(c: &mut Criterion) {
    let evs = events();
    let dir = std::env::temp_dir().join(format!("sdevo-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let mut g = c.benchmark_group("mcap");
    g.throughput(Throughput::Elements(N as u64));
    g.sample_size(10);
    for (name, comp) in [
        ("none", ChunkCompression::None),
        ("lz4", ChunkCompression::Lz4),
        ("zstd", ChunkCompression::Zstd),
    ] {
        let path = dir.join(format!("b-{name}.mcap"));
        g.bench_function(format!("write evt3 ({name})"), |b| {
            b.iter(|| write(&path, &evs, comp))
        });
        // Peer: the `mcap` crate alone writing as many messages of the same size (payload made
        // once), i.e. the container, compression and disk without our encoding.
        let messages = N.div_ceil(1 << 13);
        let size = std::fs::metadata(&path)
            .map(|m| m.len() as usize)
            .unwrap_or(0)
            / messages;
        let payload: Vec<u8> = {
            let mut enc = formats::evt3::Evt3Encoder::new();
            let mut p = Vec::new();
            enc.encode(&evs[..1 << 13], &mut p);
            // Real EVT 3.0 bytes (so compression sees what it sees in our files), to length.
            p.iter().copied().cycle().take(size).collect()
        };
        let peer = dir.join(format!("peer-{name}.mcap"));
        g.bench_function(
            format!("peer: mcap crate writing pre-encoded messages ({name})"),
            |b| {
                b.iter(|| {
                    let file =
                        std::io::BufWriter::new(std::fs::File::create(&peer).expect("create"));
                    let compression = match comp {
                        ChunkCompression::None => None,
                        ChunkCompression::Lz4 => Some(mcap::Compression::Lz4),
                        ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
                    };
                    let mut w = mcap::WriteOptions::new()
                        .compression(compression)
                        .chunk_size(Some(1 << 20))
                        .create(file)
                        .expect("writer");
                    let ch = w
                        .add_channel(0, "/left/events", "cdr", &Default::default())
                        .expect("channel");
                    for k in 0..messages as u64 {
                        let h = mcap::records::MessageHeader {
                            channel_id: ch,
                            sequence: k as u32,
                            log_time: k,
                            publish_time: k,
                        };
                        w.write_to_known_channel(&h, &payload).expect("write");
                    }
                    w.finish().expect("finish");
                })
            },
        );
        g.bench_function(format!("read + decode evt3 ({name})"), |b| {
            b.iter(|| black_box(inspect(&path, false, |_| {}).expect("read").topics.len()))
        });
        let bytes = std::fs::read(&path).expect("bytes");
        g.bench_function(
            format!("peer: mcap crate message iteration, in memory ({name})"),
            |b| b.iter(|| black_box(mcap::MessageStream::new(&bytes).expect("stream").count())),
        );
        eprintln!("{name}: {} bytes for {N} events", bytes.len());
    }
    g.finish();
    let _ = std::fs::remove_dir_all(dir);
}

criterion_group!(benches, bench);
criterion_main!(benches);
