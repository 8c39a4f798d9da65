//! The tracker without weights: an oracle front end answers the tracker's network questions from
//! the simulator's ground truth (scene ray casts and the true trajectory) — temporal corrections
//! to the true correspondence, block-matching scores peaking at the true disparity, fixed
//! confidences — while the real patch graph, motion probe, stereo association (¼-px candidates),
//! depth from disparity, bundle adjustment and keyframe removal run unchanged. On simulated
//! stereo sequences the metric trajectory must come back within 0.2 % of the path length (ATE,
//! SE(3) Umeyama alignment as evo computes it), and it must fail when the cameras are swapped or
//! the baseline is halved.
//!
//! Voxel grids are not rendered: the oracle does not look at them (the tracker only checks that
//! a window has events), which keeps each sequence to about a second in release mode.

use std::collections::HashMap;

use events::CameraId;
use pipeline::eval::umeyama;
use pipeline::net::{SplitMix64, Uniforms};
use pipeline::track::{
    EdgeRef, FeatureGrid, FrameOutcome, FrontEnd, FrontEndError, Intrinsics, PatchRef, Se3,
    StampedPose, StateSet, StereoGeometry, Tracker, TrackerConfig,
};
use sim::{SimConfig, Simulator};

/// Which physical camera plays which role.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Wiring {
    Normal,
    /// The tracker's "left" images come from the right camera and vice versa.
    Swapped,
}

struct Oracle {
    sim: Simulator,
    /// Physical cameras playing the tracker's left and right.
    left: CameraId,
    right: CameraId,
    /// `rect_from_cam` (row-major) and rectified pinhole of each physical camera.
    rect: [[[f64; 3]; 3]; 2],
    pin: [Intrinsics; 2],
    grid: FeatureGrid,
    m: usize,
    rng: SplitMix64,
    err: Errors,
    slot_t: Vec<i64>,
    points: Vec<Option<[f64; 3]>>,
    /// (source t, patch, target t, camera) → visible true ¼-res pixel.
    cache: HashMap<(i64, u32, i64, u8), Option<[f64; 2]>>,
}

fn idx(id: CameraId) -> usize {
    match id {
        CameraId::Left => 0,
        _ => 1,
    }
}

impl Oracle {
    fn new(sim: Simulator, wiring: Wiring, err: Errors) -> Oracle {
        let rig = sim.stereo_rig();
        let mut rect = [[[0.0; 3]; 3]; 2];
        let mut pin = [Intrinsics {
            fx: 0.0,
            fy: 0.0,
            cx: 0.0,
            cy: 0.0,
        }; 2];
        for id in [CameraId::Left, CameraId::Right] {
            let m = rig.rect_from_cam(id);
            rect[idx(id)] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
            let p = rig.rectified(id);
            pin[idx(id)] = Intrinsics {
                fx: p.fx,
                fy: p.fy,
                cx: p.cx,
                cy: p.cy,
            };
        }
        let (left, right) = match wiring {
            Wiring::Normal => (CameraId::Left, CameraId::Right),
            Wiring::Swapped => (CameraId::Right, CameraId::Left),
        };
        Oracle {
            sim,
            left,
            right,
            rect,
            pin,
            grid: FeatureGrid {
                h: 0,
                w: 0,
                hidden_dim: 0,
            },
            m: 0,
            rng: SplitMix64(99),
            err,
            slot_t: Vec::new(),
            points: Vec::new(),
            cache: HashMap::new(),
        }
    }

    fn gaussian(&mut self) -> f64 {
        let u = 1.0 - self.rng.next_uniform();
        let v = self.rng.next_uniform();
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }

    fn world_from_cam(&self, id: CameraId, t_us: i64) -> Se3 {
        let p = sim::to_pose(&self.sim.world_from_cam(id, t_us));
        let [x, y, z] = p.translation;
        let [qx, qy, qz, qw] = p.rotation_xyzw;
        Se3::from_array([x, y, z, qx, qy, qz, qw])
    }

    /// The world point seen at rectified ¼-res pixel `px4` of camera `id` at `t_us`.
    fn cast(&self, id: CameraId, px4: [f64; 2], t_us: i64) -> Option<[f64; 3]> {
        let (k, r) = (&self.pin[idx(id)], &self.rect[idx(id)]);
        let ray_rect = [
            (4.0 * px4[0] - k.cx) / k.fx,
            (4.0 * px4[1] - k.cy) / k.fy,
            1.0,
        ];
        // cam = Rᵀ rect.
        let ray: [f64; 3] =
            std::array::from_fn(|c| (0..3).map(|a| r[a][c] * ray_rect[a]).sum::<f64>());
        if ray[2] <= 0.0 {
            return None;
        }
        let raw = self.sim.stereo_rig().camera(id).project(ray)?;
        let z = self.sim.depth(id, raw, t_us)?;
        let p_cam = [ray[0] / ray[2] * z, ray[1] / ray[2] * z, z];
        Some(self.world_from_cam(id, t_us).act(p_cam))
    }

    /// Rectified ¼-res pixel of world point `p` in camera `id` at `t_us`, if it is in the image
    /// and not occluded.
    fn visible(&self, id: CameraId, p: [f64; 3], t_us: i64) -> Option<[f64; 2]> {
        let p_cam = self.world_from_cam(id, t_us).inverse().act(p);
        let raw = self.sim.stereo_rig().camera(id).project(p_cam)?;
        let (w, h) = (self.grid.w as f64 * 4.0, self.grid.h as f64 * 4.0);
        if !(raw[0] >= 0.0 && raw[1] >= 0.0 && raw[0] < w && raw[1] < h) {
            return None;
        }
        let seen = self.sim.depth(id, raw, t_us)?;
        if (seen - p_cam[2]).abs() > 0.01 + 0.01 * p_cam[2] {
            return None;
        }
        let r = &self.rect[idx(id)];
        let q: [f64; 3] = std::array::from_fn(|a| (0..3).map(|c| r[a][c] * p_cam[c]).sum::<f64>());
        let k = &self.pin[idx(id)];
        let px = [
            (k.fx * q[0] / q[2] + k.cx) / 4.0,
            (k.fy * q[1] / q[2] + k.cy) / 4.0,
        ];
        Some(px)
    }

    fn target(&mut self, slot: u32, patch: u32, t1: i64, right: bool) -> Option<[f64; 2]> {
        let t0 = self.slot_t[slot as usize];
        let key = (t0, patch, t1, right as u8);
        if let Some(v) = self.cache.get(&key) {
            return *v;
        }
        let p = self.points[slot as usize * self.m + patch as usize];
        let id = if right { self.right } else { self.left };
        let v = p.and_then(|p| self.visible(id, p, t1));
        self.cache.insert(key, v);
        v
    }
}

impl FrontEnd for Oracle {
    fn prepare(
        &mut self,
        width: usize,
        height: usize,
        patches_per_frame: usize,
        slots: usize,
    ) -> Result<FeatureGrid, FrontEndError> {
        self.grid = FeatureGrid {
            h: height / 4,
            w: width / 4,
            hidden_dim: 0,
        };
        self.m = patches_per_frame;
        self.slot_t = vec![i64::MIN; slots];
        self.points = vec![None; slots * patches_per_frame];
        Ok(self.grid)
    }

    fn encode_left(
        &mut self,
        slot: u32,
        t_us: i64,
        _voxels: &[f32],
        centres: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError> {
        let s = slot as usize;
        self.slot_t[s] = t_us;
        let (w, h) = (self.grid.w as f64, self.grid.h as f64);
        for (p, centre) in centres.iter_mut().enumerate().take(self.m) {
            // Like the learned selector, prefer patches on structure: retry sky pixels a few times.
            let mut pick = ([1.0, 1.0], None);
            for _ in 0..8 {
                let x = 1.0 + (self.rng.next_uniform() * (w - 2.0)).floor().min(w - 3.0);
                let y = 1.0 + (self.rng.next_uniform() * (h - 2.0)).floor().min(h - 3.0);
                pick = ([x, y], self.cast(self.left, [x, y], t_us));
                if pick.1.is_some() {
                    break;
                }
            }
            *centre = [pick.0[0] as f32, pick.0[1] as f32];
            self.points[s * self.m + p] = pick.1;
        }
        if self.cache.len() > 2_000_000 {
            self.cache.clear();
        }
        Ok(())
    }

    fn encode_right(&mut self, _slot: u32, _voxels: &[f32]) -> Result<(), FrontEndError> {
        Ok(())
    }

    fn remap_states(&mut self, _set: StateSet, _map: &[u32]) -> Result<(), FrontEndError> {
        Ok(()) // No recurrent state (hidden_dim 0).
    }
    fn update(
        &mut self,
        _set: StateSet,
        edges: &[EdgeRef],
        coords: &[f32],
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError> {
        for (e, edge) in edges.iter().enumerate() {
            let t1 = self.slot_t[edge.target_slot as usize];
            let c = [coords[e * 18 + 4] as f64, coords[e * 18 + 13] as f64];
            match self.target(edge.source_slot, edge.patch, t1, false) {
                Some(g) => {
                    let (nx, ny) = (
                        self.gaussian() * self.err.flow_px,
                        self.gaussian() * self.err.flow_px,
                    );
                    let gain = self.err.flow_gain;
                    // Bias towards zero flow: the answer is pulled from the truth towards the
                    // patch's own position in its source frame.
                    let b = self.err.zero_flow_bias;
                    let src = if b > 0.0 {
                        let t0 = self.slot_t[edge.source_slot as usize];
                        self.target(edge.source_slot, edge.patch, t0, false)
                            .unwrap_or(g)
                    } else {
                        g
                    };
                    let g = [g[0] + b * (src[0] - g[0]), g[1] + b * (src[1] - g[1])];
                    let (ox, oy) = if self.rng.next_uniform() < self.err.outliers {
                        (
                            8.0 * self.rng.next_uniform() - 4.0,
                            8.0 * self.rng.next_uniform() - 4.0,
                        )
                    } else {
                        (0.0, 0.0)
                    };
                    delta[2 * e] = (gain * (g[0] - c[0]) + nx + ox) as f32;
                    delta[2 * e + 1] = (gain * (g[1] - c[1]) + ny + oy) as f32;
                    weight[2 * e..2 * e + 2].fill(0.9);
                }
                None => {
                    delta[2 * e..2 * e + 2].fill(0.0);
                    weight[2 * e..2 * e + 2].fill(0.0);
                }
            }
        }
        Ok(())
    }

    fn stereo_scores(
        &mut self,
        patches: &[PatchRef],
        offsets: &[f32],
        scores: &mut [f32],
    ) -> Result<(), FrontEndError> {
        let n = offsets.len();
        for (q, pr) in patches.iter().enumerate() {
            let t = self.slot_t[pr.slot as usize];
            let g = self.target(pr.slot, pr.patch, t, true);
            let g = g.map(|g| [g[0] + self.gaussian() * self.err.stereo_px, g[1]]);
            for (s, &o) in offsets.iter().enumerate() {
                scores[q * n + s] = match g {
                    Some(g) => -((pr.centre[0] - o) as f64 - g[0]).abs() as f32,
                    None => 0.0,
                };
            }
        }
        Ok(())
    }

    fn stereo_refine(
        &mut self,
        patches: &[PatchRef],
        _first_row: usize,
        _coords: &[f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError> {
        for (q, pr) in patches.iter().enumerate() {
            let t = self.slot_t[pr.slot as usize];
            let ok = self.target(pr.slot, pr.patch, t, true).is_some();
            weight[2 * q..2 * q + 2].fill(if ok { 0.9 } else { 0.0 });
        }
        Ok(())
    }
}

/// Errors the oracle adds to the truth: Gaussian noise on each temporal correction (σ in ¼-res
/// px, per axis), a gain on the correction (1 = exact, < 1 under-predicts), and Gaussian noise on
/// the disparity at which the block-matching scores peak.
#[derive(Clone, Copy)]
struct Errors {
    flow_px: f64,
    flow_gain: f64,
    /// 0 = exact; 0.5 = the answer halfway between the truth and zero flow.
    zero_flow_bias: f64,
    /// Fraction of temporal answers off by a uniform error in ±4 ¼-res px (confidence unchanged).
    outliers: f64,
    stereo_px: f64,
}

const EXACT: Errors = Errors {
    flow_px: 0.05,
    flow_gain: 1.0,
    zero_flow_bias: 0.0,
    outliers: 0.0,
    stereo_px: 0.0,
};

struct Outcome {
    ate_m: f64,
    path_m: f64,
    /// Scale of the Sim(3) alignment (1 = metric).
    sim3_scale: f64,
    frames: usize,
    lost: usize,
    keyframes: usize,
    rejected: usize,
    initialised: bool,
}

fn run(scene: &str, trajectory: Option<&str>, wiring: Wiring, baseline_factor: f64) -> Outcome {
    let config = TrackerConfig {
        patches_per_frame: 96,
        search_range: 60,
        ..TrackerConfig::preset("mvsec").unwrap()
    };
    run_with(scene, trajectory, wiring, baseline_factor, config, EXACT)
}

fn run_with(
    scene: &str,
    trajectory: Option<&str>,
    wiring: Wiring,
    baseline_factor: f64,
    config: TrackerConfig,
    err: Errors,
) -> Outcome {
    let duration_s = 10.0;
    let sim = Simulator::new(SimConfig {
        scene: scene.into(),
        seed: 3,
        duration_s,
        camera: "davis346".into(),
        trajectory: trajectory.map(Into::into),
        ..SimConfig::default()
    })
    .unwrap();
    let rig = sim.stereo_rig();
    let (w, h) = rig.rectified_size();
    let pl = rig.rectified(CameraId::Left);
    let pr = rig.rectified(CameraId::Right);
    let to = |p: calib::Pinhole| Intrinsics {
        fx: p.fx,
        fy: p.fy,
        cx: p.cx,
        cy: p.cy,
    };
    let geometry = StereoGeometry {
        left: to(pl),
        right: to(pr),
        baseline_m: rig.baseline_m() * baseline_factor,
        width: w as usize,
        height: h as usize,
    };
    let truth_sim = sim.clone();
    let oracle = Oracle::new(sim, wiring, err);
    let mut tracker = Tracker::new(config, geometry, oracle).unwrap();
    let voxels = vec![1.0f32; 5 * w as usize * h as usize];
    let (mut lost, mut keyframes, mut rejected, mut initialised) = (0, 0, 0, false);
    let frames = (duration_s * 10.0) as i64;
    for f in 0..frames {
        let r = tracker.step(f * 100_000, &voxels, &voxels).unwrap();
        assert_ne!(r.outcome, FrameOutcome::EmptyWindow);
        lost += r.lost as usize;
        keyframes += (r.outcome == FrameOutcome::Keyframe) as usize;
        rejected += (r.outcome == FrameOutcome::ProbeRejected) as usize;
        initialised = r.initialised;
    }
    let seen = tracker
        .front_end()
        .points
        .iter()
        .filter(|p| p.is_some())
        .count();
    println!(
        "{scene}: {keyframes} keyframes, {rejected} probe-rejected, initialised {initialised}, \
         {seen} of {} stored patches see the scene",
        tracker.front_end().points.len()
    );
    let est: Vec<StampedPose> = tracker.finish();
    let gt: Vec<[f64; 3]> = est
        .iter()
        .map(|s| sim::to_pose(&truth_sim.world_from_cam(CameraId::Left, s.t_us)).translation)
        .collect();
    let xs: Vec<[f64; 3]> = est.iter().map(|s| s.world_from_cam.translation).collect();
    let Ok(a) = umeyama(&xs, &gt, false) else {
        return Outcome {
            ate_m: f64::NAN,
            path_m: f64::NAN,
            sim3_scale: f64::NAN,
            frames: est.len(),
            lost,
            keyframes,
            rejected,
            initialised,
        };
    };
    let sim3_scale = umeyama(&xs, &gt, true).map_or(f64::NAN, |s| s.scale);
    let se: f64 = xs
        .iter()
        .zip(&gt)
        .map(|(x, g)| {
            let y = a.act(*x);
            (0..3).map(|k| (y[k] - g[k]).powi(2)).sum::<f64>()
        })
        .sum();
    let path_m = gt
        .windows(2)
        .map(|p| {
            (0..3)
                .map(|k| (p[1][k] - p[0][k]).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum();
    Outcome {
        ate_m: (se / xs.len() as f64).sqrt(),
        path_m,
        sim3_scale,
        frames: est.len(),
        lost,
        keyframes,
        rejected,
        initialised,
    }
}

fn check(name: &str, o: &Outcome) {
    let ratio = o.ate_m / o.path_m;
    println!(
        "{name}: ATE {:.4} m over a {:.2} m path = {:.3} %, Sim(3) scale {:.4} ({} poses, {} keyframes, {} rejected, {} losses)",
        o.ate_m,
        o.path_m,
        100.0 * ratio,
        o.sim3_scale,
        o.frames,
        o.keyframes,
        o.rejected,
        o.lost
    );
    assert!(o.initialised, "{name}: never initialised");
    assert_eq!(o.frames, 100, "every processed frame has a pose");
    assert!(o.path_m > 0.5, "path too short to test: {} m", o.path_m);
    assert!(
        ratio <= 0.002,
        "{name}: ATE {:.3} % of the path",
        100.0 * ratio
    );
}

#[test]
fn oracle_recovers_the_room_handheld_trajectory() {
    check("room", &run("room", None, Wiring::Normal, 1.0));
}

/// Walking along the street. (The car trajectory, `driving`, never passes the motion probe
/// with this oracle: at 6–12 m/s straight ahead the patches of the first keyframe are either far
/// away, with a median flow under 2 px, or leave the image before the median reaches it.)
#[test]
fn oracle_recovers_the_street_handheld_trajectory() {
    check(
        "street",
        &run("street", Some("handheld"), Wiring::Normal, 1.0),
    );
}

#[test]
fn oracle_recovers_the_room_drone_trajectory() {
    check("drone", &run("room", Some("drone"), Wiring::Normal, 1.0));
}

#[test]
fn swapped_cameras_fail() {
    let o = run("room", None, Wiring::Swapped, 1.0);
    let ratio = o.ate_m / o.path_m;
    println!(
        "swapped: ATE {:.3} % of {:.2} m, Sim(3) scale {:.3}",
        100.0 * ratio,
        o.path_m,
        o.sim3_scale
    );
    // Far outside the 0.2 % the correct wiring meets.
    assert!(ratio > 0.01, "swapped cameras went unnoticed: {ratio}");
}

#[test]
fn halved_baseline_fails() {
    let o = run("room", None, Wiring::Normal, 0.5);
    let ratio = o.ate_m / o.path_m;
    println!(
        "half baseline: ATE {:.3} % of {:.2} m, Sim(3) scale {:.3}",
        100.0 * ratio,
        o.path_m,
        o.sim3_scale
    );
    // The trajectory comes out at half size: ATE far above 0.2 %, Sim(3) scale ≈ 2.
    assert!(ratio > 0.01, "a halved baseline went unnoticed: {ratio}");
    assert!((o.sim3_scale - 2.0).abs() < 0.2, "scale {}", o.sim3_scale);
}

/// How accurate must a front end be? The oracle with the errors of a learned front end, on the
/// three sequences, with the `sim` preset the binary uses on simulated rigs. A study, not a
/// check: `cargo test --release --test tracker_oracle -- --ignored --nocapture`.
#[test]
#[ignore = "a study that prints a table (two minutes); run by hand with --ignored --nocapture"]
fn study_tracker_tolerance_to_front_end_errors() {
    let cases: &[(&str, Errors)] = &[
        ("exact", EXACT),
        (
            "flow sigma 0.1",
            Errors {
                flow_px: 0.1,
                ..EXACT
            },
        ),
        (
            "flow sigma 0.2",
            Errors {
                flow_px: 0.2,
                ..EXACT
            },
        ),
        (
            "flow sigma 0.35",
            Errors {
                flow_px: 0.35,
                ..EXACT
            },
        ),
        (
            "flow sigma 0.5",
            Errors {
                flow_px: 0.5,
                ..EXACT
            },
        ),
        (
            "flow gain 0.5",
            Errors {
                flow_gain: 0.5,
                ..EXACT
            },
        ),
        (
            "flow gain 0.25",
            Errors {
                flow_gain: 0.25,
                ..EXACT
            },
        ),
        (
            "stereo sigma 0.2",
            Errors {
                stereo_px: 0.2,
                ..EXACT
            },
        ),
        (
            "stereo sigma 0.4",
            Errors {
                stereo_px: 0.4,
                ..EXACT
            },
        ),
        (
            "stereo sigma 0.8",
            Errors {
                stereo_px: 0.8,
                ..EXACT
            },
        ),
        (
            "zero-flow bias 0.1",
            Errors {
                zero_flow_bias: 0.1,
                ..EXACT
            },
        ),
        (
            "zero-flow bias 0.25",
            Errors {
                zero_flow_bias: 0.25,
                ..EXACT
            },
        ),
        (
            "zero-flow bias 0.5",
            Errors {
                zero_flow_bias: 0.5,
                ..EXACT
            },
        ),
        (
            "outliers 10 %",
            Errors {
                outliers: 0.1,
                ..EXACT
            },
        ),
        (
            "outliers 25 %",
            Errors {
                outliers: 0.25,
                ..EXACT
            },
        ),
        (
            "flow 0.35 + stereo 0.4",
            Errors {
                flow_px: 0.35,
                stereo_px: 0.4,
                ..EXACT
            },
        ),
    ];
    let seqs: &[(&str, Option<&str>)] = &[
        ("room", None),
        ("street", Some("handheld")),
        ("room", Some("drone")),
    ];
    println!("| errors | room hand-held ATE % | street hand-held ATE % | room drone ATE % |");
    println!("| --- | ---: | ---: | ---: |");
    for (name, err) in cases {
        let mut row = format!("| {name} |");
        for (scene, traj) in seqs {
            let o = run_with(
                scene,
                *traj,
                Wiring::Normal,
                1.0,
                TrackerConfig::preset("sim").unwrap(),
                *err,
            );
            row += &format!(" {:.3} ({} lost) |", 100.0 * o.ate_m / o.path_m, o.lost);
        }
        println!("{row}");
    }
}
