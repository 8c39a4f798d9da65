//! Recording round trips, crash recovery and bad input.

use std::path::{Path, PathBuf};

use events::{
    CameraId, CameraInfo, EmbeddedCalibration, Event, EventBatch, EventSource, Polarity, Pose,
    SensorTime, SourceInfo, SourceKind, StampedPose, StreamStatus, SyncRole, TriggerEvent, Vendor,
};
use proptest::prelude::*;
use recording::{
    ChunkCompression, ReadError, Recorder, RecorderConfig, ReplayConfig, ReplaySource, Scanner,
    inspect,
};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sdevo-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn camera(id: CameraId, vendor: Vendor) -> CameraInfo {
    CameraInfo {
        id,
        vendor,
        model: "EVK4".into(),
        serial: format!("serial-{id}"),
        width: 640,
        height: 480,
        sync_role: if id == CameraId::Left {
            SyncRole::Master
        } else {
            SyncRole::Slave
        },
        origin: "test".into(),
    }
}

fn info(vendor: Vendor) -> SourceInfo {
    SourceInfo {
        name: "test".into(),
        kind: SourceKind::Replay,
        cameras: vec![
            camera(CameraId::Left, vendor),
            camera(CameraId::Right, vendor),
        ],
        shared_clock: true,
        calibration: Some(EmbeddedCalibration {
            format: "sdevo".into(),
            text: "baseline_m: 0.1\n".into(),
        }),
        ground_truth: (0..50)
            .map(|i| StampedPose {
                t: SensorTime(1_000_000 + i * 5_000),
                pose: Pose {
                    translation: [i as f64 * 0.01, 0.5, -1.0],
                    rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
                },
            })
            .collect(),
    }
}

/// Deterministic pseudo-random stereo events: `n` per camera over ~`n·37` µs.
fn stream(cam: CameraId, n: usize, t0: i64) -> Vec<Event> {
    let mut s = 0x9E37_79B9_7F4A_7C15u64 ^ (cam.index() as u64 + 1);
    let mut t = t0;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            t += (s % 75) as i64;
            Event::new(
                t,
                (s >> 20) as u16 % 640,
                (s >> 40) as u16 % 480,
                Polarity::from_bit((s >> 7) as u32 & 1),
            )
        })
        .collect()
}

fn write(
    path: &Path,
    info: &SourceInfo,
    evs: &[Vec<Event>; 2],
    batch: usize,
    cfg: RecorderConfig,
) -> Recorder {
    let mut rec = Recorder::create(path, info, cfg).expect("create");
    // One batch per camera: a watermark belongs to its camera's clock.
    let mut bs = [
        EventBatch::with_capacity(CameraId::Left, batch),
        EventBatch::with_capacity(CameraId::Right, batch),
    ];
    let mut idx = [0usize; 2];
    while idx[0] < evs[0].len() || idx[1] < evs[1].len() {
        for c in CameraId::BOTH {
            let i = c.index();
            let end = (idx[i] + batch).min(evs[i].len());
            if idx[i] == end {
                continue;
            }
            let b = &mut bs[i];
            b.clear();
            b.events.extend_from_slice(&evs[i][idx[i]..end]);
            if i == 0 && idx[0] == 0 {
                b.triggers.push(TriggerEvent {
                    t: evs[0][0].t,
                    channel: 0,
                    rising: true,
                });
            }
            b.advance_watermark(SensorTime(evs[i][end - 1].t));
            rec.write_batch(b).expect("write");
            idx[i] = end;
        }
    }
    rec
}

fn replay_all(paths: Vec<PathBuf>) -> ([Vec<Event>; 2], SourceInfo, Vec<String>) {
    let mut src = ReplaySource::new(ReplayConfig {
        paths,
        ..ReplayConfig::default()
    });
    let info = src.open().expect("open").clone();
    let streams = src.start().expect("start");
    let mut out: [Vec<Event>; 2] = [Vec::new(), Vec::new()];
    for mut s in streams {
        let mut b = EventBatch::with_capacity(s.camera(), 1000);
        loop {
            let st = s.next_batch(&mut b).expect("next_batch");
            out[s.camera().index()].extend_from_slice(&b.events);
            if st == StreamStatus::End {
                break;
            }
        }
    }
    let w = src.warnings();
    (out, info, w)
}

#[test]
fn write_then_replay_gives_identical_events_poses_and_metadata() {
    for (vendor, compression) in [
        (Vendor::Prophesee, ChunkCompression::Lz4),
        (Vendor::Inivation, ChunkCompression::Zstd),
        (Vendor::Simulator, ChunkCompression::None),
    ] {
        let path = tmp(&format!("rt-{}.mcap", vendor.name()));
        let inf = info(vendor);
        let evs = [
            stream(CameraId::Left, 20_000, 1_000_000),
            stream(CameraId::Right, 15_000, 1_000_123),
        ];
        let mut rec = write(
            &path,
            &inf,
            &evs,
            777,
            RecorderConfig {
                compression,
                ..RecorderConfig::default()
            },
        );
        rec.write_pose(&StampedPose {
            t: SensorTime(1_100_000),
            pose: Pose::IDENTITY,
        })
        .expect("pose");
        let summary = rec.finish().expect("finish");
        assert_eq!(summary.events, [20_000, 15_000]);
        assert_eq!(summary.clamped, 0);
        assert!(
            !tmp(&format!("rt-{}.mcap.partial", vendor.name())).exists(),
            "partial renamed away"
        );
        let (got, got_info, warnings) = replay_all(vec![path.clone()]);
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!(got[0].len(), evs[0].len(), "{vendor:?}: left count");
        assert_eq!(got[1].len(), evs[1].len(), "{vendor:?}: right count");
        assert!(got[0] == evs[0], "{vendor:?}: left events differ");
        let k = got[1].iter().zip(&evs[1]).position(|(a, b)| a != b);
        assert!(
            k.is_none(),
            "{vendor:?}: right events differ at {k:?}: {:?} vs {:?}",
            k.map(|k| &got[1][k.saturating_sub(2)..k + 2]),
            k.map(|k| &evs[1][k.saturating_sub(2)..k + 2])
        );
        assert_eq!(got_info.cameras[0].serial, "serial-left");
        assert_eq!(got_info.cameras[1].sync_role, SyncRole::Slave);
        assert_eq!(got_info.cameras[1].vendor, vendor);
        assert!(got_info.shared_clock);
        assert_eq!(got_info.calibration, inf.calibration);
        assert_eq!(got_info.ground_truth, inf.ground_truth);
        // The estimated pose comes back bit for bit.
        let mut sc = Scanner::open(&path).expect("scanner");
        let mut poses = Vec::new();
        while let Some(()) = sc
            .next_with(|item| {
                if let recording::read::Item::Message { topic, data, .. } = item
                    && topic.topic == "/pose"
                {
                    poses.push(recording::ros2::PoseStampedMsg::from_cdr(data).expect("pose"));
                }
            })
            .expect("read")
        {}
        assert_eq!(poses.len(), 1);
        assert_eq!(
            (poses[0].t_us, poses[0].pose, poses[0].frame_id.as_str()),
            (1_100_000, Pose::IDENTITY, "world")
        );
        let s = inspect(&path, false, |_| {}).expect("inspect");
        let pose = s
            .topics
            .iter()
            .find(|t| t.topic == "/pose")
            .expect("pose topic");
        assert_eq!(pose.messages, 1);
        let left = s
            .topics
            .iter()
            .find(|t| t.topic == "/left/events")
            .expect("left topic");
        assert_eq!(left.events, 20_000);
        if vendor != Vendor::Inivation {
            assert_eq!(left.triggers, 1);
        }
        assert!(s.metadata.contains_key("rosbag2"));
    }
}

#[test]
fn cut_off_files_yield_every_complete_chunk() {
    let path = tmp("full.mcap");
    let evs = [
        stream(CameraId::Left, 60_000, 0),
        stream(CameraId::Right, 60_000, 0),
    ];
    let cfg = RecorderConfig {
        chunk_size: 16 << 10,
        compression: ChunkCompression::Lz4,
        ..RecorderConfig::default()
    };
    write(&path, &info(Vendor::Prophesee), &evs, 500, cfg)
        .finish()
        .expect("finish");
    let bytes = std::fs::read(&path).expect("read back");
    // Per chunk of the complete file (in file order): its end offset and how many events all
    // chunks up to and including it hold.
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("has summary");
    let mut chunks = summary.chunk_indexes.clone();
    chunks.sort_by_key(|c| c.chunk_start_offset);
    let mut decoders: std::collections::HashMap<String, recording::packets::PacketDecoder> =
        Default::default();
    let mut batch = EventBatch::with_capacity(CameraId::Left, 1 << 16);
    let mut cumulative = Vec::new();
    let mut total = 0usize;
    for c in &chunks {
        for m in summary.stream_chunk(&bytes, c).expect("chunk") {
            let m = m.expect("message");
            if !m.channel.topic.ends_with("/events") {
                continue;
            }
            let p = recording::ros2::EventPacket::from_cdr(&m.data).expect("packet");
            let d = decoders.entry(m.channel.topic.clone()).or_insert_with(|| {
                recording::packets::PacketDecoder::new(p.encoding, 640, 480).expect("decoder")
            });
            d.begin(&p).expect("begin");
            let mut rest = p.events;
            while !rest.is_empty() {
                batch.clear();
                let n = d.decode(rest, &mut batch);
                rest = &rest[n..];
                total += batch.events.len();
            }
        }
        cumulative.push(((c.chunk_start_offset + c.chunk_length) as usize, total));
    }
    assert_eq!(total, 120_000);
    let mut rng = 12345u64;
    let mut cuts: Vec<usize> = (0..40)
        .map(|_| {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng >> 33) as usize % bytes.len()
        })
        .collect();
    cuts.extend([0, 1, 7, 8, 100, bytes.len() - 1]);
    cuts.extend(cumulative.iter().take(6).map(|c| c.0));
    for cut in cuts {
        let p = tmp("cut.mcap");
        std::fs::write(&p, &bytes[..cut]).expect("write cut");
        let in_complete = cumulative
            .iter()
            .take_while(|c| c.0 <= cut)
            .last()
            .map_or(0, |c| c.1);
        if let Err(e) = ReplaySource::new(ReplayConfig {
            paths: vec![p.clone()],
            ..ReplayConfig::default()
        })
        .open()
        {
            // Opening needs both cameras' first events: a cut before the right camera's first
            // message is a clear error, never a panic.
            let s = inspect(&p, false, |_| {});
            let right = s
                .ok()
                .and_then(|s| {
                    s.topics
                        .iter()
                        .find(|t| t.topic == "/right/events")
                        .map(|t| t.events)
                })
                .unwrap_or(0);
            assert_eq!(
                right, 0,
                "cut {cut}: right events are there but open failed: {e}"
            );
            continue;
        }
        let (got, _, warnings) = replay_all(vec![p.clone()]);
        assert!(
            !warnings.is_empty(),
            "cut {cut}: truncation must be reported"
        );
        for c in 0..2 {
            assert!(
                got[c][..] == evs[c][..got[c].len()],
                "cut {cut}: camera {c} is not a prefix of the stream"
            );
        }
        let recovered = got[0].len() + got[1].len();
        assert!(
            recovered >= in_complete,
            "cut {cut}: {recovered} events back, complete chunks hold {in_complete}"
        );
    }
}

#[test]
fn a_dropped_recorder_leaves_a_readable_partial_file() {
    let path = tmp("dropped.mcap");
    let evs = [
        stream(CameraId::Left, 5_000, 0),
        stream(CameraId::Right, 5_000, 0),
    ];
    let rec = write(
        &path,
        &info(Vendor::Prophesee),
        &evs,
        500,
        RecorderConfig::default(),
    );
    let partial = rec.partial_path().to_path_buf();
    drop(rec);
    assert!(
        !path.exists(),
        "an unfinished recording never takes the final name"
    );
    let (got, _, _) = replay_all(vec![partial]);
    assert_eq!(got[0], evs[0]);
}

#[test]
fn bad_input_gives_clear_errors() {
    let empty = tmp("empty.mcap");
    std::fs::write(&empty, b"").expect("write");
    assert!(matches!(
        Scanner::open(&empty),
        Err(ReadError::Empty { .. })
    ));
    let text = tmp("text.mcap");
    std::fs::write(&text, b"hello, not a recording").expect("write");
    let e = Scanner::open(&text).err().expect("not a recording");
    assert!(
        e.to_string()
            .contains("not an MCAP file, ROS 1 bag or rosbag2 sqlite3 file"),
        "{e}"
    );
    // An MCAP without event topics.
    let none = tmp("none.mcap");
    let mut inf = info(Vendor::Prophesee);
    inf.cameras.clear();
    Recorder::create(&none, &inf, RecorderConfig::default())
        .expect("create")
        .finish()
        .expect("finish");
    let e = ReplaySource::new(ReplayConfig {
        paths: vec![none.clone()],
        ..ReplayConfig::default()
    })
    .open()
    .expect_err("no topics");
    assert!(e.to_string().contains("no event topics"), "{e}");
    // Asking for a topic that is not there names the topics that are.
    let path = tmp("two.mcap");
    let evs = [
        stream(CameraId::Left, 100, 0),
        stream(CameraId::Right, 100, 0),
    ];
    write(
        &path,
        &info(Vendor::Prophesee),
        &evs,
        50,
        RecorderConfig::default(),
    )
    .finish()
    .expect("finish");
    let e = ReplaySource::new(ReplayConfig {
        paths: vec![path],
        left_topic: Some("/nope".into()),
        ..ReplayConfig::default()
    })
    .open()
    .expect_err("missing topic");
    assert!(e.to_string().contains("/left/events"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]
    #[test]
    fn any_batching_round_trips(n in 1usize..3000, batch in 1usize..400, t0 in 0i64..40_000_000) {
        let path = tmp(&format!("prop-{n}-{batch}.mcap"));
        let evs = [stream(CameraId::Left, n, t0), stream(CameraId::Right, n / 2 + 1, t0 + 17)];
        write(&path, &info(Vendor::Prophesee), &evs, batch, RecorderConfig::default()).finish().expect("finish");
        let (got, _, _) = replay_all(vec![path.clone()]);
        prop_assert_eq!(got[0].len(), evs[0].len());
        prop_assert_eq!(got[1].len(), evs[1].len());
        prop_assert!(got[0] == evs[0] && got[1] == evs[1]);
        let _ = std::fs::remove_file(path);
    }
}
