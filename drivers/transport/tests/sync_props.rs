//! Property tests of the stereo synchroniser: random interleavings, gaps and stalls.

use events::{CameraId, Event, EventBatch, Polarity, SensorTime, StereoWindow, TriggerEvent};
use proptest::prelude::*;
use transport::{OffsetSource, StereoSync, SyncConfig, TimeMapping};

const W: i64 = 100_000;

/// A sorted stream with bursts and long gaps (up to 0.8 s without events).
fn arb_stream(max: usize) -> impl Strategy<Value = Vec<i64>> {
    prop::collection::vec((0i64..100, 0i64..20), 0..max).prop_map(|steps| {
        let mut t = 1_000_000;
        steps
            .into_iter()
            .map(|(gap, small)| {
                t += if gap > 97 {
                    800_000
                } else if gap > 90 {
                    50_000
                } else {
                    small * 300
                };
                t
            })
            .collect()
    })
}

fn batches(cam: CameraId, ts: &[i64], cuts: &[usize], overshoot: bool) -> Vec<EventBatch> {
    let mut out = Vec::new();
    let mut i = 0;
    let mut k = 0;
    while i < ts.len() {
        let n = cuts[k % cuts.len()].max(1).min(ts.len() - i);
        k += 1;
        let mut b = EventBatch::with_capacity(cam, n);
        for &t in &ts[i..i + n] {
            b.events.push(Event::new(
                t,
                (t % 640) as u16,
                (t % 480) as u16,
                Polarity::from_bit((t & 1) as u32),
            ));
        }
        i += n;
        // A watermark may run up to just before the next event (time passed without events).
        let wm = if overshoot && i < ts.len() {
            ts[i] - 1
        } else {
            ts[i - 1]
        };
        b.advance_watermark(SensorTime(wm));
        out.push(b);
    }
    out
}

struct Run {
    windows: Vec<StereoWindow>,
    sync: StereoSync,
}

fn run(config: SyncConfig, left: Vec<EventBatch>, right: Vec<EventBatch>, order: &[bool]) -> Run {
    let mut sync = StereoSync::new(config, [None, None]);
    let mut windows = Vec::new();
    let mut out = StereoWindow::with_capacity(16);
    let (mut li, mut ri, mut k) = (left.into_iter(), right.into_iter(), 0);
    let (mut l_done, mut r_done) = (false, false);
    let drain = |sync: &mut StereoSync, windows: &mut Vec<StereoWindow>, out: &mut StereoWindow| {
        while sync.poll(out) {
            windows.push(out.clone());
        }
    };
    while !(l_done && r_done) {
        let pick_left = if l_done {
            false
        } else if r_done {
            true
        } else {
            order[k % order.len()]
        };
        k += 1;
        if pick_left {
            match li.next() {
                Some(b) => sync.push(&b),
                None => {
                    sync.end(CameraId::Left);
                    l_done = true;
                }
            }
        } else {
            match ri.next() {
                Some(b) => sync.push(&b),
                None => {
                    sync.end(CameraId::Right);
                    r_done = true;
                }
            }
        }
        drain(&mut sync, &mut windows, &mut out);
    }
    drain(&mut sync, &mut windows, &mut out);
    Run { windows, sync }
}

fn check_bounds(windows: &[StereoWindow], origin: i64) -> Result<(), TestCaseError> {
    for (k, w) in windows.iter().enumerate() {
        prop_assert_eq!(w.index, k as u64);
        prop_assert_eq!(w.window.start.0, origin + k as i64 * W);
        prop_assert_eq!(w.window.len_us(), W);
        for evs in &w.events {
            for e in evs {
                prop_assert!(
                    w.window.contains(SensorTime(e.t)),
                    "event {} outside {:?}",
                    e.t,
                    w.window
                );
            }
            prop_assert!(
                evs.windows(2).all(|p| p[0].t <= p[1].t),
                "window not time-sorted"
            );
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn every_event_exactly_once_in_exact_windows(
        l in arb_stream(400), r in arb_stream(400),
        lc in prop::collection::vec(1usize..60, 1..8), rc in prop::collection::vec(1usize..60, 1..8),
        order in prop::collection::vec(any::<bool>(), 1..32), overshoot in any::<bool>(),
    ) {
        let config = SyncConfig { stall_timeout_us: i64::MAX / 4, ..SyncConfig::default() };
        let run = run(config, batches(CameraId::Left, &l, &lc, overshoot), batches(CameraId::Right, &r, &rc, overshoot), &order);
        let Some(&origin) = l.first().or(r.first()) else {
            prop_assert!(run.windows.is_empty());
            return Ok(());
        };
        check_bounds(&run.windows, origin)?;
        let got_l: Vec<i64> = run.windows.iter().flat_map(|w| w.events[0].iter().map(|e| e.t)).collect();
        let got_r: Vec<i64> = run.windows.iter().flat_map(|w| w.events[1].iter().map(|e| e.t)).collect();
        let want_r: Vec<i64> = r.iter().copied().filter(|&t| t >= origin).collect();
        let want_l: Vec<i64> = l.iter().copied().filter(|&t| t >= origin).collect();
        prop_assert_eq!(got_l, want_l);
        prop_assert_eq!(&got_r, &want_r);
        let stats = run.sync.stats();
        prop_assert_eq!(stats.before_start[1] as usize, r.len() - want_r.len());
        prop_assert_eq!(stats.stalled_windows, 0);
        prop_assert!(run.windows.iter().all(|w| w.flags.is_complete()));
        prop_assert!(run.sync.is_finished());
    }

    #[test]
    fn stalls_are_flagged_and_nothing_is_lost_silently(
        l in arb_stream(300), r in arb_stream(300),
        lc in prop::collection::vec(1usize..60, 1..8), rc in prop::collection::vec(1usize..60, 1..8),
        order in prop::collection::vec(any::<bool>(), 1..32), timeout in 0i64..300_000,
    ) {
        let config = SyncConfig { stall_timeout_us: timeout, ..SyncConfig::default() };
        let run = run(config, batches(CameraId::Left, &l, &lc, false), batches(CameraId::Right, &r, &rc, false), &order);
        // The origin is the first left event, or the first right one when the left camera
        // stalled from the start.
        let Some(origin) = run.windows.first().map(|w| w.window.start.0) else { return Ok(()) };
        check_bounds(&run.windows, origin)?;
        let stats = run.sync.stats();
        for (c, src) in [&l, &r].into_iter().enumerate() {
            let got: Vec<i64> = run.windows.iter().flat_map(|w| w.events[c].iter().map(|e| e.t)).collect();
            // Delivered + late + before-origin accounts for every event, and what is delivered
            // is a time-ordered sub-sequence of the source (no duplicates, no invented events).
            prop_assert_eq!(got.len() as u64 + stats.late[c] + stats.before_start[c], src.len() as u64, "camera {}", c);
            let mut it = src.iter();
            prop_assert!(got.iter().all(|t| it.any(|s| s == t)), "camera {}: not a sub-sequence", c);
        }
        let flagged = run.windows.iter().filter(|w| w.flags.stalled.iter().any(|&s| s)).count() as u64;
        prop_assert_eq!(flagged, stats.stalled_windows);
        if stats.late.iter().sum::<u64>() > 0 {
            prop_assert!(stats.stalled_windows > 0, "late events only follow a stall");
        }
    }
}

fn batch_of(cam: CameraId, ts: &[i64]) -> EventBatch {
    let mut b = EventBatch::with_capacity(cam, ts.len().max(1));
    for &t in ts {
        b.events.push(Event::new(t, 1, 1, Polarity::On));
    }
    if let Some(&l) = ts.last() {
        b.advance_watermark(SensorTime(l));
    }
    b
}

#[test]
fn stalled_camera_is_reported_not_padded() {
    let mut sync = StereoSync::new(
        SyncConfig {
            stall_timeout_us: 300_000,
            ..SyncConfig::default()
        },
        [None, None],
    );
    let mut out = StereoWindow::with_capacity(8);
    sync.push(&batch_of(CameraId::Right, &[0, 50_000]));
    sync.push(&batch_of(
        CameraId::Left,
        &[0, 10, 150_000, 250_000, 350_000],
    ));
    // Right is behind the first window's end; left is only 250 ms past it: not a stall yet.
    assert!(!sync.poll(&mut out));
    sync.push(&batch_of(CameraId::Left, &[400_000]));
    assert!(
        sync.poll(&mut out),
        "left ran 300 ms past the end: right is stalled"
    );
    assert_eq!(out.flags.stalled, [false, true]);
    assert_eq!(out.events[1].len(), 2, "right's events so far are kept");
    // Right catches up late: its events for the emitted window are dropped and counted.
    sync.push(&batch_of(CameraId::Right, &[90_000, 120_000]));
    assert_eq!(sync.stats().late[1], 1);
    assert_eq!(sync.stats().stalled_windows, 1);
}

#[test]
fn out_of_order_events_are_sorted_and_counted() {
    let mut sync = StereoSync::new(
        SyncConfig {
            stereo: false,
            ..SyncConfig::default()
        },
        [None, None],
    );
    let mut out = StereoWindow::with_capacity(8);
    sync.push(&batch_of(CameraId::Left, &[0, 30, 20, 40]));
    sync.push(&batch_of(CameraId::Left, &[35, 100_001]));
    assert!(sync.poll(&mut out));
    let ts: Vec<i64> = out.events[0].iter().map(|e| e.t).collect();
    assert_eq!(ts, vec![0, 20, 30, 35, 40]);
    assert_eq!(sync.stats().out_of_order[0], 2);
    assert!(
        out.flags.ended[1],
        "a monocular source reports no right camera"
    );
}

#[test]
fn offset_from_triggers_maps_right_onto_left() {
    let config = SyncConfig {
        mapping: TimeMapping::Estimate(OffsetSource::Triggers { channel: None }),
        ..SyncConfig::default()
    };
    let mut sync = StereoSync::new(config, [None, None]);
    let mut out = StereoWindow::with_capacity(8);
    // The right camera's clock is 5 s behind; the same trigger pulse reaches both.
    let mut l = batch_of(CameraId::Left, &[1_000_000, 1_050_000, 1_200_000]);
    l.triggers.push(TriggerEvent {
        t: 1_010_000,
        channel: 0,
        rising: true,
    });
    let mut r = batch_of(CameraId::Right, &[-4_000_000 + 5, -3_960_000, -3_800_000]);
    r.triggers.push(TriggerEvent {
        t: -3_990_000,
        channel: 0,
        rising: true,
    });
    sync.push(&l);
    sync.push(&r);
    assert!(sync.poll(&mut out));
    assert_eq!(sync.stats().offset.map(|o| o.offset_us), Some(5_000_000));
    let right: Vec<i64> = out.events[1].iter().map(|e| e.t).collect();
    assert_eq!(right, vec![1_000_005, 1_040_000]);
    assert_eq!(out.triggers[1][0].t, out.triggers[0][0].t);
}

#[test]
fn offset_falls_back_to_first_events_without_triggers() {
    let config = SyncConfig {
        mapping: TimeMapping::Estimate(OffsetSource::Triggers { channel: None }),
        ..SyncConfig::default()
    };
    let mut sync = StereoSync::new(config, [None, None]);
    let mut out = StereoWindow::with_capacity(8);
    sync.push(&batch_of(CameraId::Left, &[0, 1_000_000, 2_500_000]));
    sync.push(&batch_of(CameraId::Right, &[700, 1_000_700, 2_500_700]));
    assert!(sync.poll(&mut out));
    let s = sync.stats();
    assert!(s.offset_fallback);
    assert_eq!(s.offset.map(|o| o.offset_us), Some(-700));
}
