//! Hardware-synchronised stereo on model pairs: master/slave configuration, start order, and
//! the after-start check with a correctly and an incorrectly synchronised slave.

mod common;

use std::time::Duration;

use events::{CameraId, EventSource, SourceError, SyncRole};
use transport::{RingConfig, TransportError};
use usb::model::{BusOp, Cable, ModelCamera, ModelKind};
use usb::{SyncCheckConfig, SyncVerdict, UsbConfig};

use common::{collect, gen_events, gen_triggers, sorted};

fn rings() -> RingConfig {
    RingConfig {
        depth: 4096,
        batch_capacity: 1 << 15,
    }
}

fn config(require: bool) -> UsbConfig {
    UsbConfig {
        require_sync: require,
        sync_check: SyncCheckConfig {
            deadline: Duration::from_millis(400),
            ..SyncCheckConfig::default()
        },
        ..UsbConfig::default()
    }
}

/// Two EVK4s sharing triggers every 5 ms; the right one has its own clock 37 ms ahead and
/// 100 ppm fast whenever it does not count the master's clock.
fn evk4_pair(connected: bool) -> (ModelCamera, ModelCamera) {
    let cable = Cable::new(connected);
    let trig = gen_triggers(2_000, 600_000, 5_000);
    let l = ModelCamera::new(ModelKind::Evk4, "0000000a")
        .with_events(gen_events(50_000, 1280, 720, 0, 10, 1), trig.clone())
        .with_cable(cable.clone());
    let r = ModelCamera::new(ModelKind::Evk4, "0000000b")
        .with_events(gen_events(50_000, 1280, 720, 0, 10, 2), trig)
        .with_cable(cable)
        .with_own_clock(37_000, 100.0);
    (l, r)
}

fn first_start_write(cam: &ModelCamera) -> u64 {
    // ISSD start begins with mipi_control ← 0x2F9 right after the stream is opened.
    let log = cam.log_stamped();
    let open = log
        .iter()
        .position(|(_, o)| matches!(o, BusOp::StreamOpen(..)))
        .expect("stream opened");
    log[open].0
}

#[test]
fn prophesee_pair_synced_slave_shares_the_time_base() {
    let (l, r) = evk4_pair(true);
    let mut src = common::source(&[l.clone(), r.clone()], config(true));
    let info = src.open().unwrap().clone();
    assert!(info.shared_clock);
    assert_eq!(info.cameras[0].sync_role, SyncRole::Master);
    assert_eq!(info.cameras[1].sync_role, SyncRole::Slave);
    let c = collect(&mut src, rings(), None, Duration::from_secs(20), |c| {
        c.events[0].len() >= 50_000 && c.events[1].len() >= 50_000
    });
    assert!(c.error.is_none(), "{:?}", c.error);
    assert!(
        first_start_write(&r) < first_start_write(&l),
        "slave started before master"
    );
    let report = src.sync_report().unwrap();
    assert_eq!(report.verdict, SyncVerdict::Synced, "{report}");
    assert!(
        report.offset_us.abs() < 1.0 && report.drift_ppm.abs() < 0.1,
        "{report}"
    );
    assert_eq!(c.triggers[0], c.triggers[1], "one pulse, one time on both");
    assert_eq!(sorted(c.events[1].clone()), sorted(r.sent_events()));
    assert!(src.warnings().is_empty(), "{:?}", src.warnings());
}

#[test]
fn prophesee_pair_unsynced_slave_is_measured_and_warned() {
    let (l, r) = evk4_pair(false);
    let mut src = common::source(&[l, r], config(false));
    src.open().unwrap();
    let c = collect(&mut src, rings(), None, Duration::from_secs(20), |c| {
        c.events[0].len() >= 50_000 && c.events[1].len() >= 50_000
    });
    assert!(
        c.error.is_none(),
        "without --require-sync it streams: {:?}",
        c.error
    );
    let report = src.sync_report().unwrap();
    assert!(
        matches!(report.verdict, SyncVerdict::NotSynced(_)),
        "{report}"
    );
    assert!((report.offset_us - 37_000.0).abs() < 100.0, "{report}");
    assert!((report.drift_ppm - 100.0).abs() < 5.0, "{report}");
    let w = src.warnings();
    assert!(w.iter().any(|m| m.contains("NOT synchronised")), "{w:?}");
}

#[test]
fn require_sync_refuses_an_unsynced_pair() {
    let (l, r) = evk4_pair(false);
    let mut src = common::source(&[l, r], config(true));
    src.open().unwrap();
    let c = collect(&mut src, rings(), None, Duration::from_secs(20), |_| false);
    match &c.error {
        Some(TransportError::Source {
            error: SourceError::State(msg),
            ..
        }) => assert!(
            msg.contains("--require-sync") && msg.contains("37"),
            "{msg}"
        ),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

fn davis_pair(connected: bool) -> (ModelCamera, ModelCamera) {
    let cable = Cable::new(connected);
    let trig = gen_triggers(1_000, 300_000, 5_000);
    // The left camera reports slave, the right one master: roles come from the hardware.
    let l = ModelCamera::new(ModelKind::Davis346, "DAV0000L")
        .with_hw_master(false)
        .with_events(gen_events(20_000, 346, 260, 0, 10, 3), trig.clone())
        .with_cable(cable.clone());
    let r = ModelCamera::new(ModelKind::Davis346, "DAV0000R")
        .with_hw_master(true)
        .with_events(gen_events(20_000, 346, 260, 0, 10, 4), trig)
        .with_cable(cable);
    (l, r)
}

#[test]
fn davis_pair_reset_from_the_master_gives_one_time_base() {
    let (l, r) = davis_pair(true);
    let mut src = common::source(&[l.clone(), r.clone()], config(true));
    let info = src.open().unwrap().clone();
    assert_eq!(info.cameras[0].sync_role, SyncRole::Slave);
    assert_eq!(info.cameras[1].sync_role, SyncRole::Master);
    let c = collect(&mut src, rings(), None, Duration::from_secs(20), |c| {
        c.events[0].len() >= 20_000 && c.events[1].len() >= 20_000
    });
    assert!(c.error.is_none(), "{:?}", c.error);
    // Slave (left) first; the timestamp reset goes to the master only.
    assert!(first_start_write(&l) < first_start_write(&r));
    assert!(r.log().contains(&BusOp::ParamWrite(0, 2, 1)));
    assert!(!l.log().contains(&BusOp::ParamWrite(0, 2, 1)));
    assert_eq!(c.events[0], l.sent_events());
    assert_eq!(c.events[1], r.sent_events());
    let report = src.sync_report().unwrap();
    assert_eq!(report.verdict, SyncVerdict::Synced, "{report}");
    assert_eq!(report.resets, [1, 1]);
    assert_eq!(src.health(CameraId::Left).gaps, 0);
}

#[test]
fn davis_pair_without_the_reset_reaching_the_slave_is_refused() {
    let (l, r) = davis_pair(false);
    let mut src = common::source(&[l, r], config(true));
    src.open().unwrap();
    let c = collect(&mut src, rings(), None, Duration::from_secs(20), |_| false);
    match &c.error {
        Some(TransportError::Source {
            error: SourceError::State(msg),
            ..
        }) => assert!(msg.contains("timestamp reset did not reach"), "{msg}"),
        other => panic!("expected a refusal, got {other:?}"),
    }
}

#[test]
fn davis_pair_both_reporting_master_is_refused_or_warned() {
    let a = ModelCamera::new(ModelKind::Davis346, "A").with_hw_master(true);
    let b = ModelCamera::new(ModelKind::Davis346, "B").with_hw_master(true);
    let e = common::source(&[a.clone(), b.clone()], config(true))
        .open()
        .unwrap_err()
        .to_string();
    assert!(e.contains("both iniVation cameras report master"), "{e}");
    let mut src = common::source(&[a, b], config(false));
    let info = src.open().unwrap().clone();
    assert!(!info.shared_clock);
    assert!(src.warnings().iter().any(|w| w.contains("sync cable")));
}
