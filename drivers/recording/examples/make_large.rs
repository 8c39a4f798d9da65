//! Writes a large synthetic stereo recording for memory and throughput checks (BENCHMARKS.md):
//! `cargo run --release -p recording --example make_large -- OUT.mcap GIGA_EVENTS`.

use std::path::PathBuf;

use events::{
    CameraId, CameraInfo, Event, EventBatch, Polarity, SensorTime, SourceInfo, SourceKind, Vendor,
};
use recording::{Recorder, RecorderConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(
        args.next()
            .ok_or("usage: make_large OUT.mcap GIGA_EVENTS")?,
    );
    let giga: f64 = args
        .next()
        .ok_or("usage: make_large OUT.mcap GIGA_EVENTS")?
        .parse()?;
    let total = (giga * 1e9) as u64;
    let cam = |id| CameraInfo::new(id, Vendor::Prophesee, "synthetic", 640, 480);
    let info = SourceInfo::new(
        "make_large",
        SourceKind::Replay,
        vec![cam(CameraId::Left), cam(CameraId::Right)],
        true,
    );
    let mut rec = Recorder::create(&out, &info, RecorderConfig::default())?;
    let mut batches = [
        EventBatch::with_capacity(CameraId::Left, 1 << 15),
        EventBatch::with_capacity(CameraId::Right, 1 << 15),
    ];
    // 10 Mev/s per camera: edge-like runs of 16 events along a row at one time.
    let mut i: u64 = 0;
    while i < total {
        for b in &mut batches {
            b.clear();
            for k in 0..(1u64 << 15) {
                let n = i / 2 + k;
                let t = (n / 10) as i64;
                let y = ((n / 16) % 480) as u16;
                let x = (((n % 16) * 3 + (n / 7680) % 500) % 640) as u16;
                b.events
                    .push(Event::new(t, x, y, Polarity::from_bit((n >> 4) as u32 & 1)));
            }
            b.advance_watermark(SensorTime(b.events[b.events.len() - 1].t));
            rec.write_batch(b)?;
        }
        i += 2 << 15;
    }
    let s = rec.finish()?;
    eprintln!(
        "{}: {} + {} events",
        s.path.display(),
        s.events[0],
        s.events[1]
    );
    Ok(())
}
