//! Replay through the live path (pumps, rings, synchroniser) is lossless even when one camera
//! has far more data than the other, so that its reader thread runs behind.

use std::path::PathBuf;

use events::{
    CameraId, CameraInfo, Event, EventBatch, EventSource, Polarity, SensorTime, SourceInfo,
    SourceKind, StereoWindow, Vendor,
};
use recording::{Recorder, RecorderConfig, ReplayConfig, ReplaySource};
use transport::{RingConfig, StereoReceiver, SyncConfig};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sdevo-lossless-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

#[test]
fn unbalanced_stereo_replay_loses_nothing() {
    let cam = |id| CameraInfo::new(id, Vendor::Prophesee, "test", 640, 480);
    let info = SourceInfo::new(
        "test",
        SourceKind::Replay,
        vec![cam(CameraId::Left), cam(CameraId::Right)],
        true,
    );
    let path = tmp("unbalanced.mcap");
    let mut rec = Recorder::create(&path, &info, RecorderConfig::default()).expect("create");
    // Left: 4 Mev/s for 3 s; right: 2 kev/s. Batches of 5 ms each, written in time order.
    let (mut n_left, mut n_right) = (0u64, 0u64);
    let mut b = [
        EventBatch::with_capacity(CameraId::Left, 1 << 15),
        EventBatch::with_capacity(CameraId::Right, 1 << 15),
    ];
    for step in 0..600i64 {
        let t0 = step * 5_000;
        for (c, per) in [(0usize, 20_000i64), (1, 10)] {
            b[c].clear();
            for k in 0..per {
                let t = t0 + k * 5_000 / per;
                b[c].events.push(Event::new(
                    t,
                    (k % 640) as u16,
                    ((k / 640) % 480) as u16,
                    Polarity::from_bit(k as u32 & 1),
                ));
            }
            b[c].advance_watermark(SensorTime(t0 + 4_999));
            rec.write_batch(&b[c]).expect("write");
            if c == 0 {
                n_left += per as u64
            } else {
                n_right += per as u64
            }
        }
    }
    rec.finish().expect("finish");
    let mut src = ReplaySource::new(ReplayConfig {
        paths: vec![path],
        ..ReplayConfig::default()
    });
    let kind = src.open().expect("open").kind;
    let streams = src.start().expect("start");
    // A short stall timeout: only the hold-back keeps a slow reader from being declared stalled.
    let config = SyncConfig {
        stall_timeout_us: 200_000,
        ..SyncConfig::default()
    };
    let mut rx = StereoReceiver::start(
        streams,
        kind,
        config,
        RingConfig {
            depth: 4,
            batch_capacity: 4096,
        },
        None,
    )
    .expect("start");
    let mut w = StereoWindow::with_capacity(1 << 16);
    let mut got = [0u64; 2];
    while rx.next_window(&mut w).expect("window") {
        got[0] += w.events[0].len() as u64;
        got[1] += w.events[1].len() as u64;
        assert!(
            w.flags.is_complete(),
            "window {} flagged {:?}",
            w.index,
            w.flags
        );
    }
    assert_eq!(got, [n_left, n_right]);
    let s = rx.sync_stats();
    assert_eq!((s.stalled_windows, s.late), (0, [0, 0]));
    rx.shutdown();
}
