//! Streaming through the USB path into the transport rings: exact decode, a real recording,
//! slow consumers, unplug, stall and garbage.

mod common;

use std::time::{Duration, Instant};

use events::{CameraId, EventSource, SourceError};
use formats::evt3::Evt3Decoder;
use transport::{RingConfig, TransportError};
use usb::model::{Fault, ModelCamera, ModelKind};
use usb::{StreamConfig, UsbConfig};

use common::{collect, gen_events, sorted};

fn big_rings() -> RingConfig {
    RingConfig {
        depth: 4096,
        batch_capacity: 1 << 15,
    }
}

#[test]
fn evk4_model_events_come_out_exactly() {
    let events = gen_events(200_000, 1280, 720, 1_000, 2, 7);
    let triggers = common::gen_triggers(5_000, 400_000, 10_000);
    let cam = ModelCamera::new(ModelKind::Evk4, "00ca0009")
        .with_events(events.clone(), triggers.clone())
        .with_chunks(vec![16_385, 1, 4095, 777, 131_072]);
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().unwrap();
    let n = events.len();
    let c = collect(&mut src, big_rings(), None, Duration::from_secs(30), |c| {
        c.events[0].len() >= n
    });
    assert!(c.error.is_none(), "{:?}", c.error);
    assert_eq!(sorted(c.events[0].clone()), sorted(cam.sent_events()));
    assert_eq!(c.triggers[0], cam.sent_triggers());
    let h = src.health(CameraId::Left);
    assert_eq!((h.dropped_batches, h.decode_errors), (0, 0));
    assert_eq!(h.events, n as u64);
}

#[test]
fn evk4_streams_a_real_recording_exactly() {
    let Some(path) = common::shared("expelliarmus/evt3_sample.raw") else {
        return;
    };
    let bytes = std::fs::read(path).unwrap();
    let header = formats::raw::parse_header(&bytes).unwrap();
    let payload = bytes[header.payload_offset..].to_vec();
    let want = common::decode_all(&mut Evt3Decoder::new(1280, 720), &payload);
    assert!(!want.is_empty());
    let cam = ModelCamera::new(ModelKind::Evk4, "00ca0009")
        .with_bytes(payload)
        .with_chunks(vec![3, 8191, 65_537, 1024, 99_999]);
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().unwrap();
    let n = want.len();
    let c = collect(&mut src, big_rings(), None, Duration::from_secs(30), |c| {
        c.events[0].len() >= n
    });
    assert!(c.error.is_none(), "{:?}", c.error);
    assert!(cam.drained());
    assert_eq!(c.events[0], want, "events of the file, in order");
}

#[test]
fn inivation_models_stream_exactly_the_events_sent() {
    for (kind, w, h) in [
        (ModelKind::Davis346, 346, 260),
        (ModelKind::Davis240, 240, 180),
        (ModelKind::Dvxplorer, 640, 480),
    ] {
        let events = gen_events(60_000, w, h, 10, 3, 11);
        let trig = common::gen_triggers(100, 150_000, 5_000);
        let cam = ModelCamera::new(kind, "S1")
            .with_events(events.clone(), trig.clone())
            .with_chunks(vec![511, 3, 16_384, 1000]);
        let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
        src.open().unwrap();
        let c = collect(&mut src, big_rings(), None, Duration::from_secs(30), |c| {
            c.events[0].len() >= events.len()
        });
        assert!(c.error.is_none(), "{kind:?}: {:?}", c.error);
        assert_eq!(c.events[0], events, "{kind:?}");
        assert_eq!(c.triggers[0], trig, "{kind:?}");
        assert_eq!(src.health(CameraId::Left).decode_errors, 0, "{kind:?}");
    }
}

#[test]
fn slow_consumer_loses_oldest_batches_counted_and_flagged() {
    let events = gen_events(400_000, 1280, 720, 0, 1, 3);
    let cam = ModelCamera::new(ModelKind::Evk4, "00ca0009")
        .with_events(events, Vec::new())
        .with_chunks(vec![16 * 1024]);
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().unwrap();
    let rings = RingConfig {
        depth: 4,
        batch_capacity: 4096,
    };
    let t0 = Instant::now();
    let c = collect(
        &mut src,
        rings,
        Some(Duration::from_millis(15)),
        Duration::from_secs(20),
        |_| cam.drained(),
    );
    let elapsed = t0.elapsed();
    assert!(c.error.is_none(), "{:?}", c.error);
    assert!(
        cam.drained(),
        "the USB side kept reading while the consumer slept"
    );
    let h = src.health(CameraId::Left);
    assert!(h.dropped_batches > 0 && h.dropped_events > 0, "{h:?}");
    assert!(c.discontinuities[0] > 0, "a batch after a drop is flagged");
    // The consumer took at most a few hundred batches at 15 ms each; the producer never
    // waited for it (it pushed every batch it decoded).
    assert!(
        h.batches as usize > c.batches[0],
        "{h:?} vs {}",
        c.batches[0]
    );
    assert!(elapsed < Duration::from_secs(20));
}

fn disconnect_of(c: &common::Collected) -> String {
    match &c.error {
        Some(TransportError::Source {
            camera,
            error: SourceError::Disconnected { reason, .. },
        }) => format!("{camera}: {reason}"),
        other => panic!("expected a disconnect, got {other:?}"),
    }
}

#[test]
fn unplug_mid_stream_ends_with_a_clear_error_and_keeps_what_was_delivered() {
    let events = gen_events(100_000, 1280, 720, 0, 2, 5);
    let mut enc = formats::evt3::Evt3Encoder::new();
    let mut bytes = Vec::new();
    enc.encode(&events, &mut bytes);
    let cut = (bytes.len() / 2) as u64 | 1; // odd: the cut falls inside a word
    let cam = ModelCamera::new(ModelKind::Evk4, "00ca0009")
        .with_bytes(bytes.clone())
        .with_chunks(vec![10_001, 333])
        .with_fault(Fault::UnplugAfterBytes(cut));
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().unwrap();
    let c = collect(&mut src, big_rings(), None, Duration::from_secs(20), |_| {
        false
    });
    let msg = disconnect_of(&c);
    assert!(msg.contains("disconnected"), "{msg}");
    let want = common::decode_all(&mut Evt3Decoder::new(1280, 720), &bytes[..cut as usize]);
    assert_eq!(
        c.events[0], want,
        "everything before the unplug was delivered"
    );
    // Stopping a vanished camera is not a panic; opening it again says it is gone.
    let _ = src.stop();
    let mut again = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    assert!(again.open().is_err());
}

#[test]
fn stalled_endpoint_and_garbage_transfers() {
    let events = gen_events(50_000, 346, 260, 0, 3, 9);
    let cam = ModelCamera::new(ModelKind::Davis346, "S")
        .with_events(events.clone(), Vec::new())
        .with_chunks(vec![4096])
        .with_fault(Fault::StallAtTransfer(10));
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().unwrap();
    let c = collect(&mut src, big_rings(), None, Duration::from_secs(20), |_| {
        false
    });
    let msg = disconnect_of(&c);
    assert!(msg.contains("stalled"), "{msg}");
    assert!(!c.events[0].is_empty() && c.events[0].len() < events.len());
    assert_eq!(c.events[0], events[..c.events[0].len()]);

    let cam = ModelCamera::new(ModelKind::Davis346, "S")
        .with_events(events.clone(), Vec::new())
        .with_chunks(vec![4096])
        .with_fault(Fault::GarbageAtTransfer { at: 5, len: 2048 });
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().unwrap();
    let c = collect(&mut src, big_rings(), None, Duration::from_secs(20), |_| {
        cam.drained()
    });
    assert!(c.error.is_none(), "garbage is not fatal: {:?}", c.error);
    let h = src.health(CameraId::Left);
    assert!(h.decode_errors > 0, "{h:?}");
    assert!(c.events[0].iter().all(|e| e.x < 346 && e.y < 260));
    // Everything after the garbage still arrives: the words are stateful, so time and row may
    // stay corrupted after garbage, but every real X word still yields its event.
    assert!(c.events[0].len() >= events.len());
    let tail = |v: &[events::Event]| -> Vec<(u16, events::Polarity)> {
        v[v.len() - 1000..]
            .iter()
            .map(|e| (e.x, e.polarity))
            .collect()
    };
    assert_eq!(tail(&c.events[0]), tail(&events));
}

#[test]
fn stop_ends_the_streams_and_start_twice_is_refused() {
    let cam = ModelCamera::new(ModelKind::Evk4, "01")
        .with_events(gen_events(1000, 1280, 720, 0, 5, 1), Vec::new());
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().unwrap();
    let mut streams = src.start().unwrap();
    assert!(src.start().is_err());
    src.stop().unwrap();
    let mut b = events::EventBatch::with_capacity(CameraId::Left, 1 << 14);
    let t0 = Instant::now();
    loop {
        b.clear();
        match streams[0].next_batch(&mut b).unwrap() {
            events::StreamStatus::End => break,
            events::StreamStatus::Batch => assert!(t0.elapsed() < Duration::from_secs(5)),
        }
    }
    assert!(cam.log().contains(&usb::model::BusOp::StreamCancel));
}

#[test]
fn transfers_use_the_configured_queue() {
    let cam = ModelCamera::new(ModelKind::Evk4, "01");
    let cfg = StreamConfig {
        transfer_len: 64 * 1024,
        in_flight: 32,
        poll: Duration::from_millis(50),
    };
    let mut src = common::source(
        std::slice::from_ref(&cam),
        UsbConfig {
            stream: Some(cfg),
            ..UsbConfig::default()
        },
    );
    src.open().unwrap();
    let _s = src.start().unwrap();
    assert!(
        cam.log()
            .contains(&usb::model::BusOp::StreamOpen(0x81, 64 * 1024, 32))
    );
}

#[test]
fn davis_time_runs_past_2_31_us_through_the_usb_path() {
    // Long runs: the 2^31 µs overflow (35.8 min) is carried in 64 bits end to end.
    let t0 = (1i64 << 31) - 50_000;
    let events = gen_events(20_000, 346, 260, t0, 5, 2);
    let cam = ModelCamera::new(ModelKind::Davis346, "S").with_events(events.clone(), Vec::new());
    let mut src = common::source(std::slice::from_ref(&cam), UsbConfig::default());
    src.open().unwrap();
    let c = collect(&mut src, big_rings(), None, Duration::from_secs(20), |c| {
        c.events[0].len() >= events.len()
    });
    assert_eq!(c.events[0], events);
}
