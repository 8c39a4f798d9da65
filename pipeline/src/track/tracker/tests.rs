use super::*;
use crate::track::geometric::{GeometricFrontEnd, GeometricScene, Plane};

const W: usize = 320;
const H: usize = 240;

fn intr() -> Intrinsics {
    Intrinsics {
        fx: 200.0,
        fy: 200.0,
        cx: 160.0,
        cy: 120.0,
    }
}

fn geometry(baseline_m: f64) -> StereoGeometry {
    StereoGeometry {
        left: intr(),
        right: intr(),
        baseline_m,
        width: W,
        height: H,
    }
}

fn config() -> TrackerConfig {
    TrackerConfig {
        patches_per_frame: 48,
        removal_window: 10,
        optimization_window: 8,
        patch_lifetime: 8,
        search_range: 80,
        keyframe_thresh: 6.0,
        ..TrackerConfig::default()
    }
}

/// `world_from_cam` of a camera moving forward, swaying sideways and turning slightly.
fn true_world_from_cam(t_s: f64, speed: f64) -> Se3 {
    let xi = [
        0.6 * (0.9 * t_s).sin(),
        0.1 * (1.3 * t_s).sin(),
        speed * t_s,
        0.03 * (0.7 * t_s).sin(),
        0.08 * (0.9 * t_s).sin(),
        0.02 * t_s,
    ];
    Se3 {
        translation: [xi[0], xi[1], xi[2]],
        rotation: So3::exp([xi[3], xi[4], xi[5]]),
    }
}

use crate::track::se3::So3;

fn scene(speed: f64, duration_s: f64, noise_px: f64) -> GeometricScene {
    let trajectory = (0..=(duration_s * 100.0) as i64)
        .map(|k| {
            let t_us = k * 10_000;
            (
                t_us,
                true_world_from_cam(t_us as f64 * 1e-6, speed).inverse(),
            )
        })
        .collect();
    GeometricScene {
        intrinsics: intr(),
        baseline_m: 0.2,
        planes: vec![
            // A wall 7 m ahead, a floor 1.5 m below, a side wall 3 m to the left.
            Plane {
                normal: [0.0, 0.0, 1.0],
                offset: 7.0 + speed * duration_s,
            },
            Plane {
                normal: [0.0, 1.0, 0.0],
                offset: 1.5,
            },
            Plane {
                normal: [1.0, 0.0, 0.0],
                offset: -3.0,
            },
        ],
        trajectory,
        noise_px,
        confidence: 0.9,
        seed: 7,
    }
}

fn voxels() -> Vec<f32> {
    (0..BINS * W * H)
        .map(|i| if i % 7 == 0 { 1.0 } else { 0.0 })
        .collect()
}

struct Run {
    reports: Vec<StepReport>,
    trajectory: Vec<StampedPose>,
    truth: Vec<Se3>,
}

fn run(cfg: TrackerConfig, geom: StereoGeometry, sc: GeometricScene, frames: usize) -> Run {
    let mut tr = Tracker::new(cfg, geom, GeometricFrontEnd::new(sc.clone())).unwrap();
    let v = voxels();
    let mut reports = Vec::new();
    for f in 0..frames {
        let t_us = 100_000 * f as i64;
        reports.push(tr.step(t_us, &v, &v).unwrap());
    }
    let fe = GeometricFrontEnd::new(sc);
    let trajectory = tr.finish();
    let truth = trajectory
        .iter()
        .map(|s| fe.pose_at(s.t_us).inverse())
        .collect();
    Run {
        reports,
        trajectory,
        truth,
    }
}

/// RMS position error after expressing the truth in the first frame's camera (the tracker's
/// world), and the path length.
fn position_rmse(r: &Run) -> (f64, f64) {
    let w0 = r.truth[0].inverse();
    let (mut se, mut len) = (0.0, 0.0);
    for (k, (est, gt)) in r.trajectory.iter().zip(&r.truth).enumerate() {
        let g = (w0 * *gt).translation;
        let e = est.world_from_cam.translation;
        se += (0..3).map(|a| (g[a] - e[a]).powi(2)).sum::<f64>();
        if k > 0 {
            let p = (w0 * r.truth[k - 1]).translation;
            len += (0..3).map(|a| (g[a] - p[a]).powi(2)).sum::<f64>().sqrt();
        }
    }
    ((se / r.trajectory.len() as f64).sqrt(), len)
}

#[test]
fn recovers_a_metric_trajectory_from_exact_correspondences() {
    let r = run(config(), geometry(0.2), scene(0.8, 6.0, 0.05), 60);
    assert_eq!(r.trajectory.len(), 60, "every processed frame has a pose");
    assert!(r.reports.iter().any(|x| x.just_initialised));
    assert!(r.reports.iter().all(|x| !x.lost));
    let (rmse, len) = position_rmse(&r);
    assert!(len > 3.0, "path {len}");
    assert!(rmse < 0.005 * len, "rmse {rmse} m over {len} m");
}

#[test]
fn halved_baseline_halves_the_scale() {
    let r = run(config(), geometry(0.1), scene(0.8, 6.0, 0.0), 60);
    let (rmse, len) = position_rmse(&r);
    assert!(rmse > 0.1 * len, "rmse {rmse} m over {len} m");
}

#[test]
fn slow_motion_removes_keyframes_but_keeps_every_frame() {
    let cfg = TrackerConfig {
        keyframe_thresh: 30.0,
        ..config()
    };
    let r = run(cfg, geometry(0.2), scene(0.8, 6.0, 0.0), 50);
    assert_eq!(r.trajectory.len(), 50);
    let last = r.reports.last().unwrap();
    assert!(last.initialised);
    // With a high threshold a keyframe is removed every step: the window stays short.
    assert!(last.keyframes <= 8, "{} keyframes", last.keyframes);
    let (rmse, len) = position_rmse(&r);
    assert!(rmse < 0.01 * len, "rmse {rmse} m over {len} m");
}

#[test]
fn long_runs_keep_the_window_bounded() {
    let mut tr = Tracker::new(
        config(),
        geometry(0.2),
        GeometricFrontEnd::new(scene(0.8, 40.0, 0.0)),
    )
    .unwrap();
    let v = voxels();
    let mut out = Vec::new();
    let cap = tr.max_live;
    let mut max_pending = 0;
    for f in 0..300 {
        let rep = tr.step(100_000 * f as i64, &v, &v).unwrap();
        assert!(rep.keyframes <= cap);
        if f >= 100 {
            // After initialisation (whose probe-rejected frames wait for 8 keyframes).
            max_pending = max_pending.max(tr.history.pending_len());
        }
        tr.drain_final(&mut out);
    }
    println!("max pending {max_pending}, cap {cap}");
    // Pending frames: those after the oldest keyframe whose pose may still change; about 50
    // here (a keyframe is removed most steps), flat over the run.
    assert!(max_pending <= 100, "{max_pending}");
    out.extend(tr.finish());
    assert_eq!(out.len(), 300);
    assert!(out.windows(2).all(|w| w[0].t_us < w[1].t_us));
}

#[test]
fn bad_input_is_reported_not_fatal() {
    let mut tr = Tracker::new(
        config(),
        geometry(0.2),
        GeometricFrontEnd::new(scene(0.8, 6.0, 0.0)),
    )
    .unwrap();
    let v = voxels();
    let zeros = vec![0.0; v.len()];
    // First-frame rule.
    let r = tr.step(0, &zeros, &v).unwrap();
    assert_eq!(r.outcome, FrameOutcome::FirstFrameDropped);
    assert_eq!(tr.frames(), 0);
    assert!(matches!(
        tr.step(1, &v[1..], &v),
        Err(TrackError::VoxelShape { camera: "left", .. })
    ));
    let r = tr.step(100_000, &v, &v).unwrap();
    assert_eq!(r.outcome, FrameOutcome::Keyframe);
    assert!(matches!(
        tr.step(100_000, &v, &v),
        Err(TrackError::TimeNotIncreasing { .. })
    ));
    let r = tr.step(200_000, &v, &zeros).unwrap();
    assert_eq!(r.outcome, FrameOutcome::EmptyWindow);
    assert!(r.world_from_cam.is_none());
    assert_eq!(tr.frames(), 1);
    assert!(
        Tracker::new(
            config(),
            geometry(-0.2),
            GeometricFrontEnd::new(scene(0.8, 6.0, 0.0))
        )
        .is_err()
    );
    let bad = TrackerConfig {
        patches_per_frame: 7,
        ..config()
    };
    assert!(matches!(
        Tracker::new(
            bad,
            geometry(0.2),
            GeometricFrontEnd::new(scene(0.8, 6.0, 0.0))
        ),
        Err(TrackError::Config(_))
    ));
}

/// The encoder calls of a test front end that wraps another (`self.inner`), forwarded as they are.
macro_rules! forward_encoders {
    () => {
        fn prepare(
            &mut self,
            w: usize,
            h: usize,
            m: usize,
            s: usize,
        ) -> Result<FeatureGrid, FrontEndError> {
            self.inner.prepare(w, h, m, s)
        }
        fn encode_left(
            &mut self,
            slot: u32,
            t: i64,
            v: &[f32],
            c: &mut [[f32; 2]],
        ) -> Result<(), FrontEndError> {
            self.inner.encode_left(slot, t, v, c)
        }
        fn encode_right(&mut self, slot: u32, v: &[f32]) -> Result<(), FrontEndError> {
            self.inner.encode_right(slot, v)
        }
    };
}

/// A front end that turns to NaN after `good` update calls.
struct Poisoned {
    inner: GeometricFrontEnd,
    calls: usize,
    good: usize,
}

impl FrontEnd for Poisoned {
    forward_encoders!();
    fn remap_states(&mut self, set: StateSet, map: &[u32]) -> Result<(), FrontEndError> {
        self.inner.remap_states(set, map)
    }
    fn update(
        &mut self,
        set: StateSet,
        e: &[EdgeRef],
        c: &[f32],
        d: &mut [f32],
        w: &mut [f32],
    ) -> Result<(), FrontEndError> {
        self.inner.update(set, e, c, d, w)?;
        self.calls += 1;
        if self.calls > self.good {
            d.fill(f32::NAN);
            w.fill(f32::NAN);
        }
        Ok(())
    }
    fn stereo_scores(
        &mut self,
        p: &[PatchRef],
        o: &[f32],
        s: &mut [f32],
    ) -> Result<(), FrontEndError> {
        self.inner.stereo_scores(p, o, s)
    }
    fn stereo_refine(
        &mut self,
        p: &[PatchRef],
        first_row: usize,
        c: &[f32],
        w: &mut [f32],
    ) -> Result<(), FrontEndError> {
        self.inner.stereo_refine(p, first_row, c, w)
    }
}

#[test]
fn nan_from_the_network_loses_the_track_and_reinitialises() {
    let fe = Poisoned {
        inner: GeometricFrontEnd::new(scene(0.8, 8.0, 0.0)),
        calls: 0,
        good: 40,
    };
    let mut tr = Tracker::new(config(), geometry(0.2), fe).unwrap();
    let v = voxels();
    let mut lost_at = None;
    let mut before = Vec::new();
    let mut nonfinite = 0;
    for f in 0..60 {
        let r = tr.step(100_000 * f as i64, &v, &v).unwrap();
        if r.lost && lost_at.is_none() {
            lost_at = Some(f);
            before = tr.trajectory();
            assert!(!r.initialised);
        }
        nonfinite += r.nonfinite_outputs;
    }
    let lost_at = lost_at.expect("the track was never declared lost");
    assert!(nonfinite > 0);
    let after = tr.finish();
    assert_eq!(after.len(), 60);
    // Poses produced before the loss are unchanged and finite.
    for (a, b) in before.iter().zip(&after) {
        assert_eq!(a, b);
        assert!(a.world_from_cam.translation.iter().all(|v| v.is_finite()));
    }
    assert!(before.len() as u64 >= lost_at);
}

#[test]
fn runs_end_to_end_on_the_cpu_network_with_random_weights() {
    use crate::net::{DevoNet, NetDims, StateDict, Threads};
    use crate::track::frontend::DevoFrontEnd;
    let net = DevoNet::from_state_dict(&StateDict::random(NetDims::OFFICIAL, 5)).unwrap();
    let (w, h) = (96usize, 64usize);
    let geom = StereoGeometry {
        left: Intrinsics {
            fx: 60.0,
            fy: 60.0,
            cx: 48.0,
            cy: 32.0,
        },
        right: Intrinsics {
            fx: 60.0,
            fy: 60.0,
            cx: 47.0,
            cy: 32.0,
        },
        baseline_m: 0.1,
        width: w,
        height: h,
    };
    let cfg = TrackerConfig {
        patches_per_frame: 8,
        removal_window: 4,
        optimization_window: 3,
        patch_lifetime: 3,
        search_range: 12,
        init_frames: 3,
        init_updates: 2,
        // Random weights give arbitrary deltas; accept every frame.
        motion_probe_thresh: 0.0,
        ..TrackerConfig::default()
    };
    let fe = DevoFrontEnd::new(net, Threads::Single, 1234);
    let mut tr = Tracker::new(cfg, geom, fe).unwrap();
    let mut rng = SplitMix64(3);
    let n = 5 * w * h;
    for f in 0..10 {
        let mut l = vec![0.0f32; n];
        let mut r = vec![0.0f32; n];
        for v in l.iter_mut().chain(r.iter_mut()) {
            let u = rng.next_uniform();
            if u < 0.2 {
                *v = (u * 10.0 - 1.0) as f32;
            }
        }
        let rep = tr.step(f * 100_000, &l, &r).unwrap();
        assert_eq!(rep.outcome, FrameOutcome::Keyframe);
        if f >= 2 {
            assert!(rep.initialised || rep.lost);
        }
    }
    let traj = tr.finish();
    assert_eq!(traj.len(), 10);
    for s in &traj {
        let p = s.world_from_cam;
        assert!(
            p.translation
                .iter()
                .chain(&p.rotation.quat_xyzw)
                .all(|v| v.is_finite())
        );
    }
}

/// The tracker with the two-core front end (`Threads::All`: stereo encode halves side by side,
/// the right pass of motion-probe frames speculative, both grids normalised in parallel) gives
/// the trajectory and the frame outcomes of the single-threaded one, bit for bit, with probe
/// rejections (default threshold) and without.
#[test]
fn two_core_tracker_matches_the_single_threaded_one() {
    use crate::net::{DevoNet, NetDims, StateDict, Threads};
    use crate::track::frontend::DevoFrontEnd;
    let lite = NetDims {
        dim: 16,
        dim_fnet: 32,
        dim_inet: 64,
        ..NetDims::OFFICIAL
    };
    let net = DevoNet::from_state_dict(&StateDict::random(lite, 5)).unwrap();
    let (w, h) = (96usize, 64usize);
    let geom = StereoGeometry {
        left: Intrinsics {
            fx: 60.0,
            fy: 60.0,
            cx: 48.0,
            cy: 32.0,
        },
        right: Intrinsics {
            fx: 60.0,
            fy: 60.0,
            cx: 47.0,
            cy: 32.0,
        },
        baseline_m: 0.1,
        width: w,
        height: h,
    };
    let mut rejected = 0;
    for thresh in [0.0, 2.0] {
        let cfg = TrackerConfig {
            patches_per_frame: 8,
            removal_window: 4,
            optimization_window: 3,
            patch_lifetime: 3,
            search_range: 12,
            init_frames: 3,
            init_updates: 2,
            motion_probe_thresh: thresh,
            ..TrackerConfig::default()
        };
        let run = |threads: Threads| {
            let fe = DevoFrontEnd::new(net.clone(), threads, 1234);
            let mut tr = Tracker::new(cfg.clone(), geom, fe).unwrap();
            let mut rng = SplitMix64(3);
            let n = 5 * w * h;
            let mut outcomes = Vec::new();
            for f in 0..12 {
                let mut l = vec![0.0f32; n];
                let mut r = vec![0.0f32; n];
                for v in l.iter_mut().chain(r.iter_mut()) {
                    let u = rng.next_uniform();
                    if u < 0.2 {
                        *v = (u * 10.0 - 1.0) as f32;
                    }
                }
                let rep = tr.step(f * 100_000, &l, &r).unwrap();
                outcomes.push((rep.outcome, rep.initialised, rep.lost));
            }
            (outcomes, tr.finish())
        };
        let (o1, t1) = run(Threads::Single);
        let (o2, t2) = run(Threads::All);
        assert_eq!(o1, o2, "threshold {thresh}");
        assert_eq!(t1, t2, "threshold {thresh}");
        assert_eq!(t1.len(), 12);
        rejected += o1
            .iter()
            .filter(|o| o.0 == FrameOutcome::ProbeRejected)
            .count();
    }
    assert!(
        rejected > 0,
        "no probe frame was rejected: the speculative path went untested"
    );
}

#[test]
fn fast_patch_reprojection_matches_the_per_pixel_one() {
    let mut tr = Tracker::new(
        config(),
        geometry(0.2),
        GeometricFrontEnd::new(scene(0.8, 6.0, 0.0)),
    )
    .unwrap();
    let v = voxels();
    for f in 0..45 {
        tr.step(100_000 * f, &v, &v).unwrap();
    }
    assert!(tr.is_initialised());
    let m = tr.m;
    for g in tr.edges.iter().step_by(97) {
        let rel = tr.poses[g.j as usize] * tr.poses[g.i as usize].inverse();
        let mut fast = [0.0f32; 18];
        tr.reproject_patch(&rel, g.k as usize, &mut fast);
        let p = tr.patches[g.k as usize];
        assert!(g.k as usize / m == g.i as usize);
        for a in 0..3 {
            for b in 0..3 {
                let px = [
                    p.centre_px[0] + b as f64 - 1.0,
                    p.centre_px[1] + a as f64 - 1.0,
                ];
                let q = reproject_clamped(&tr.intr, &rel, px, p.inv_depth);
                assert!((fast[a * 3 + b] as f64 - q[0]).abs() < 1e-3);
                assert!((fast[9 + a * 3 + b] as f64 - q[1]).abs() < 1e-3);
            }
        }
    }
}

/// A front end that keeps real per-edge states ([`HostStates`], 4 values a row) and writes into
/// each fresh row the identity of the edge that first uses it (`[1, ii, patch, jj]`, stereo
/// `[1, frame, patch, 0]`); later calls check that every row still names its edge, i.e. that
/// the tracker's row maps follow its edge and patch lists through appends, removal of old edges,
/// keyframe removal and retirement.
struct Tagging {
    inner: GeometricFrontEnd,
    states: crate::track::HostStates,
    /// Rows checked against an earlier tag (survivors), per set.
    checked: [usize; 3],
    /// Rows whose tag named another edge, and calls whose row counts did not fit.
    mismatches: usize,
    /// Remaps that dropped or moved rows, per set.
    compactions: [usize; 3],
}

impl Tagging {
    fn visit(&mut self, set: StateSet, row: usize, tag: [f32; 4]) {
        let r = &mut self.states.rows_mut(set, row, 1).unwrap()[..];
        if r == [0.0; 4] {
            r.copy_from_slice(&tag);
        } else {
            self.checked[set.index()] += 1;
            if r != tag {
                self.mismatches += 1;
            }
        }
    }
}

impl FrontEnd for Tagging {
    forward_encoders!();
    fn remap_states(&mut self, set: StateSet, map: &[u32]) -> Result<(), FrontEndError> {
        let rows = self.states.rows(set);
        let keeps_all = map.len() >= rows
            && map[..rows]
                .iter()
                .enumerate()
                .all(|(w, &r)| r as usize == w);
        if !keeps_all {
            self.compactions[set.index()] += 1;
        }
        self.states.remap(set, map)
    }
    fn update(
        &mut self,
        set: StateSet,
        e: &[EdgeRef],
        c: &[f32],
        d: &mut [f32],
        w: &mut [f32],
    ) -> Result<(), FrontEndError> {
        if self.states.rows(set) != e.len() {
            self.mismatches += 1;
        }
        for (row, edge) in e.iter().enumerate() {
            if set == StateSet::Probe && self.states.get(set)[4 * row..4 * row + 4] != [0.0; 4] {
                self.mismatches += 1; // The probe must start from fresh states.
            }
            let tag = [1.0, edge.ii as f32, edge.patch as f32, edge.jj as f32];
            self.visit(set, row, tag);
        }
        self.inner.update(set, e, c, d, w)
    }
    fn stereo_scores(
        &mut self,
        p: &[PatchRef],
        o: &[f32],
        s: &mut [f32],
    ) -> Result<(), FrontEndError> {
        self.inner.stereo_scores(p, o, s)
    }
    fn stereo_refine(
        &mut self,
        p: &[PatchRef],
        first_row: usize,
        c: &[f32],
        w: &mut [f32],
    ) -> Result<(), FrontEndError> {
        // The stereo pass covers the newest patches, up to the last live one.
        if first_row + p.len() != self.states.rows(StateSet::Stereo) {
            self.mismatches += 1;
        }
        for (q, pr) in p.iter().enumerate() {
            let tag = [1.0, pr.frame_id as f32, pr.patch as f32, 0.0];
            self.visit(StateSet::Stereo, first_row + q, tag);
        }
        self.inner.stereo_refine(p, first_row, c, w)
    }
}

#[test]
fn front_end_states_follow_the_edges_through_removals() {
    // A high keyframe threshold removes a keyframe most steps; 120 frames retire old ones.
    for keyframe_thresh in [30.0, 6.0] {
        let cfg = TrackerConfig {
            keyframe_thresh,
            ..config()
        };
        let fe = Tagging {
            inner: GeometricFrontEnd::new(scene(0.8, 14.0, 0.0)),
            states: crate::track::HostStates::new(4),
            checked: [0; 3],
            mismatches: 0,
            compactions: [0; 3],
        };
        let mut tr = Tracker::new(cfg, geometry(0.2), fe).unwrap();
        let v = voxels();
        let mut after_step = [0usize; 2];
        for f in 0..120 {
            let r = tr.step(100_000 * f as i64, &v, &v).unwrap();
            assert!(!r.lost, "frame {f}");
            let fe = tr.front_end();
            assert_eq!(fe.mismatches, 0, "frame {f}");
            assert_eq!(fe.states.rows(StateSet::Temporal), tr.edges.len());
            assert_eq!(fe.states.rows(StateSet::Stereo), tr.patches.len());
            // After the step's removals, every tagged row still names its edge or patch.
            let m = tr.m;
            let t = fe.states.get(StateSet::Temporal);
            for (e, g) in tr.edges.iter().enumerate() {
                let (ii, jj) = (tr.kfs[g.i as usize].frame, tr.kfs[g.j as usize].frame);
                let tag = [1.0, ii as f32, (g.k as usize % m) as f32, jj as f32];
                let row = &t[4 * e..4 * e + 4];
                assert!(
                    row == [0.0; 4] || row == tag,
                    "frame {f}, edge {e}: {row:?} vs {tag:?}"
                );
                after_step[0] += usize::from(row == tag);
            }
            let st = fe.states.get(StateSet::Stereo);
            for k in 0..tr.patches.len() {
                let tag = [1.0, tr.kfs[k / m].frame as f32, (k % m) as f32, 0.0];
                let row = &st[4 * k..4 * k + 4];
                assert!(
                    row == [0.0; 4] || row == tag,
                    "frame {f}, patch {k}: {row:?} vs {tag:?}"
                );
                after_step[1] += usize::from(row == tag);
            }
        }
        let fe = tr.front_end();
        println!(
            "threshold {keyframe_thresh}: checked in calls {:?}, after steps {after_step:?}, \
             compactions {:?}",
            fe.checked, fe.compactions
        );
        // Survivors were checked in both sets after rows were dropped from the middle.
        assert!(fe.checked[0] > 10_000, "{:?}", fe.checked);
        assert!(
            after_step[0] > 10_000 && after_step[1] > 10_000,
            "{after_step:?}"
        );
        assert!(
            fe.compactions[0] > 50 && fe.compactions[1] > 50,
            "{:?}",
            fe.compactions
        );
    }
}
