//! The fixed-cadence tracking loop: one tracker step per synchroniser window (100 ms of sensor
//! time by default).
//!
//! - **Replay** is lossless: every window is processed, however long a step takes.
//! - **Live**: a step that overruns its window drops the windows that became due meanwhile
//!   (`overrun_dropped`), so the tracker stays at the head of the stream instead of falling
//!   behind; the drops are counted and reported.
//!
//! Errors of a step (a bad frame, a front-end failure) are counted and reported; the loop goes
//! on and the tracker re-initialises by itself after a loss. Poses already produced stay valid.

use std::time::Instant;

use anyhow::Result;
use calib::StereoRig;
use events::{CameraId, Pose, SensorTime, StampedPose, StereoWindow};
use pipeline::track::{
    FrameOutcome, FrontEnd, Intrinsics, Se3, StepReport, StereoGeometry, Tracker,
};

use super::frames::{FrameBuilder, FrameInfo};
use super::stats::StageStats;

/// The tracker's view of a calibrated rig.
pub fn geometry(rig: &StereoRig) -> StereoGeometry {
    let (w, h) = rig.rectified_size();
    let pin = |id| {
        let p = rig.rectified(id);
        Intrinsics {
            fx: p.fx,
            fy: p.fy,
            cx: p.cx,
            cy: p.cy,
        }
    };
    StereoGeometry {
        left: pin(CameraId::Left),
        right: pin(CameraId::Right),
        baseline_m: rig.baseline_m(),
        width: w as usize,
        height: h as usize,
    }
}

/// A tracker pose as the vocabulary crate's stamped pose.
pub fn stamped(t_us: i64, world_from_cam: &Se3) -> StampedPose {
    let a = world_from_cam.to_array();
    StampedPose {
        t: SensorTime(t_us),
        pose: Pose {
            translation: [a[0], a[1], a[2]],
            rotation_xyzw: [a[3], a[4], a[5], a[6]],
        },
    }
}

/// Counts of one run.
#[derive(Clone, Debug, Default)]
pub struct LoopSummary {
    /// Windows received from the synchroniser.
    pub windows: u64,
    /// Windows stepped through the tracker.
    pub stepped: u64,
    /// Live only: windows dropped because a step overran.
    pub overrun_dropped: u64,
    /// Windows where a camera had no event in the voxel window.
    pub empty: u64,
    /// Windows with a stalled camera or lost data (still stepped).
    pub incomplete: u64,
    /// Steps that returned an error (frame not used).
    pub errors: u64,
    /// The first few error messages (frame index: message).
    pub first_errors: Vec<String>,
    /// Times the track was lost and re-initialised.
    pub lost: u64,
    /// Network outputs that were not finite (zeroed by the tracker).
    pub nonfinite: u64,
    /// Steps after which the tracker was initialised.
    pub initialised: u64,
    /// Frames rejected by the initialisation's motion probe.
    pub probe_rejected: u64,
    /// Per-stage latencies.
    pub stages: StageStats,
    /// Processing wall time of the loop, seconds.
    pub wall_s: f64,
}

/// What the loop hands to its observer after every stepped window.
pub struct StepEvent<'a> {
    /// The window as the synchroniser delivered it.
    pub window: &'a StereoWindow,
    /// The frame built from it.
    pub frame: &'a FrameInfo,
    /// The tracker's report, or the step's error message.
    pub report: std::result::Result<&'a StepReport, &'a str>,
}

/// Pulls windows from `next` (`Ok(false)` at the end) and steps `tracker` once per window.
/// `observe` sees every stepped window and the tracker after it (print a line, write a pose,
/// checkpoint the trajectory); its error stops the loop.
pub fn run_loop<F: FrontEnd>(
    mut next: impl FnMut(&mut StereoWindow) -> Result<bool>,
    builder: &mut FrameBuilder,
    tracker: &mut Tracker<F>,
    live: bool,
    window_us: i64,
    mut observe: impl FnMut(StepEvent<'_>, &Tracker<F>) -> Result<()>,
) -> Result<LoopSummary> {
    let mut sum = LoopSummary::default();
    let mut win = StereoWindow::with_capacity(1 << 16);
    let started = Instant::now();
    let mut skip = 0u64;
    while next(&mut win)? {
        sum.windows += 1;
        if skip > 0 {
            skip -= 1;
            sum.overrun_dropped += 1;
            continue;
        }
        let t0 = Instant::now();
        // The two cameras' grids side by side when the network runs on two cores too.
        let frame = builder.build_with(&win, tracker.front_end().parallel_stereo());
        let voxel_us = t0.elapsed().as_secs_f64() * 1e6;
        if !win.flags.is_complete() {
            sum.incomplete += 1;
        }
        if frame.empty() {
            sum.empty += 1;
        }
        let (l, r) = builder.grids();
        let result = tracker.step(frame.t_us, l.data(), r.data());
        let step_us = t0.elapsed().as_secs_f64() * 1e6;
        sum.stepped += 1;
        let msg;
        let report = match &result {
            Ok(rep) => {
                let tm = &rep.timings;
                sum.stages.add("voxels", voxel_us + tm.voxels_us as f64);
                sum.stages.add("encoders", tm.encoders_us as f64);
                sum.stages.add("update", tm.update_us as f64);
                sum.stages.add("ba", tm.ba_us as f64);
                let parts = tm.voxels_us + tm.encoders_us + tm.update_us + tm.ba_us;
                sum.stages
                    .add("other", tm.total_us.saturating_sub(parts) as f64);
                sum.stages.add("step", step_us);
                sum.lost += rep.lost as u64;
                sum.initialised += rep.initialised as u64;
                sum.probe_rejected += (rep.outcome == FrameOutcome::ProbeRejected) as u64;
                sum.nonfinite += rep.nonfinite_outputs as u64;
                Ok(rep)
            }
            Err(e) => {
                sum.errors += 1;
                msg = e.to_string();
                if sum.first_errors.len() < 5 {
                    sum.first_errors
                        .push(format!("window {}: {msg}", win.index));
                }
                Err(msg.as_str())
            }
        };
        observe(
            StepEvent {
                window: &win,
                frame: &frame,
                report,
            },
            tracker,
        )?;
        if live && window_us > 0 {
            // Windows that became due while this one was processed are stale: drop them.
            skip = (t0.elapsed().as_secs_f64() * 1e6 / window_us as f64) as u64;
        }
    }
    sum.wall_s = started.elapsed().as_secs_f64();
    Ok(sum)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::frames::FrameOptions;
    use events::{Event, Polarity, TickWindow};
    use pipeline::track::{GeometricFrontEnd, GeometricScene, Plane, TrackerConfig};

    /// A 64×48 pinhole pair, 0.1 m baseline (ROS camera_info files).
    fn rig() -> StereoRig {
        let left = "image_width: 64\nimage_height: 48\ncamera_name: left\n\
            camera_matrix: {rows: 3, cols: 3, data: [50, 0, 32, 0, 50, 24, 0, 0, 1]}\n\
            distortion_model: plumb_bob\n\
            distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n\
            rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}\n\
            projection_matrix: {rows: 3, cols: 4, data: [50, 0, 32, 0, 0, 50, 24, 0, 0, 0, 1, 0]}\n";
        let right = left
            .replace("left", "right")
            .replace("[50, 0, 32, 0, 0, 50", "[50, 0, 32, -5, 0, 50");
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("sdevo-loop-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (l, r) = (dir.join("left.yaml"), dir.join("right.yaml"));
        std::fs::write(&l, left).unwrap();
        std::fs::write(&r, right).unwrap();
        let rig = calib::load_pair(&l, &r).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        rig
    }

    fn tracker(rig: &StereoRig) -> Tracker<GeometricFrontEnd> {
        let g = geometry(rig);
        let scene = GeometricScene {
            intrinsics: g.left,
            baseline_m: g.baseline_m,
            planes: vec![Plane {
                normal: [0.0, 0.0, 1.0],
                offset: 3.0,
            }],
            trajectory: vec![(0, Se3::IDENTITY), (10_000_000, Se3::IDENTITY)],
            noise_px: 0.0,
            confidence: 0.9,
            seed: 1,
        };
        let cfg = TrackerConfig {
            patches_per_frame: 16,
            ..TrackerConfig::default()
        };
        Tracker::new(cfg, g, GeometricFrontEnd::new(scene)).unwrap()
    }

    /// `n` windows of 100 ms with a few events per camera.
    fn windows(n: u64) -> impl FnMut(&mut StereoWindow) -> Result<bool> {
        let mut i = 0u64;
        move |w: &mut StereoWindow| {
            if i == n {
                return Ok(false);
            }
            w.clear();
            w.index = i;
            let t0 = i as i64 * 100_000;
            w.window = TickWindow {
                start: SensorTime(t0),
                end: SensorTime(t0 + 100_000),
            };
            for k in 0..200i64 {
                let e = Event::new(t0 + k * 200, (k % 60) as u16, (k % 40) as u16, Polarity::On);
                w.events[0].push(e);
                w.events[1].push(e);
            }
            i += 1;
            Ok(true)
        }
    }

    #[test]
    fn replay_steps_every_window() {
        let rig = rig();
        let mut b = FrameBuilder::new(&rig, FrameOptions::default()).unwrap();
        let mut t = tracker(&rig);
        let mut seen = 0;
        let s = run_loop(windows(6), &mut b, &mut t, false, 1, |_, _| {
            seen += 1;
            Ok(())
        })
        .unwrap();
        assert_eq!((s.windows, s.stepped, s.overrun_dropped), (6, 6, 0));
        assert_eq!(seen, 6);
        assert_eq!(s.stages.to_json()["step"]["count"], 6);
        assert!(s.initialised + s.probe_rejected > 0, "{s:?}");
    }

    #[test]
    fn live_drops_the_windows_an_overrunning_step_missed() {
        let rig = rig();
        let mut b = FrameBuilder::new(&rig, FrameOptions::default()).unwrap();
        let mut t = tracker(&rig);
        // A 1 µs window: every step overruns by far more than the rest of the stream.
        let s = run_loop(windows(6), &mut b, &mut t, true, 1, |_, _| Ok(())).unwrap();
        assert_eq!((s.windows, s.stepped, s.overrun_dropped), (6, 1, 5));
        // With a window far longer than a step nothing is dropped.
        let mut t = tracker(&rig);
        let s = run_loop(windows(6), &mut b, &mut t, true, 3_600_000_000, |_, _| {
            Ok(())
        })
        .unwrap();
        assert_eq!((s.stepped, s.overrun_dropped), (6, 0));
    }

    #[test]
    fn an_observer_error_stops_the_loop() {
        let rig = rig();
        let mut b = FrameBuilder::new(&rig, FrameOptions::default()).unwrap();
        let mut t = tracker(&rig);
        let r = run_loop(windows(6), &mut b, &mut t, false, 100_000, |ev, _| {
            if ev.frame.index == 2 {
                anyhow::bail!("disk full")
            }
            Ok(())
        });
        assert!(format!("{:#}", r.unwrap_err()).contains("disk full"));
    }
}
