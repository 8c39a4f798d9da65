//! The Stereo-DEVO tracker: patch graph, static stereo association, sliding-window stereo BA,
//! keyframes and the trajectory (tracker.md §5, §7–§11).
//!
//! ```text
//! let mut t = Tracker::new(config, geometry, front_end)?;
//! for (t_us, left, right) in frames {         // one synchronised voxel pair per window
//!     let report = t.step(t_us, &left, &right)?;   // pose of this frame, flags, timings
//! }
//! let trajectory = t.finish();                  // every processed frame, world ← left camera
//! ```
//!
//! State (bounded for any run length): the live keyframes (at most
//! `REMOVAL_WINDOW + PATCH_LIFETIME + 2`, with poses, patches, stereo results), the temporal edges,
//! and the compact [`History`] of every processed frame. The edges' recurrent states live in the
//! front end ([`StateSet`]): row `e` of [`StateSet::Temporal`] is edge `e`, row `k` of
//! [`StateSet::Stereo`] is live patch `k`, and every change to the edge or patch lists is sent as
//! a row map ([`FrontEnd::remap_states`]), so a GPU front end keeps them on the device. Keyframes
//! that no edge can reach any more are *retired*: their pose is final and only kept as 64 bytes in
//! the history. Buffers are sized in [`Tracker::new`]; a steady-state step does not allocate in
//! the tracker (the front end has its own rules).
//!
//! Reference quirks (tracker.md §14), decided here (BA quirks 1–3, 12 and 17 in [`super::ba`]):
//! * 4 — the newest frame's depths are reset to the stereo value in every `update()`: **kept**
//!   (the published runs depend on it; stereo wins over BA for the newest frame).
//! * 5 — temporal targets of a new frame's edges come from the median-depth reprojection while
//!   BA starts at the stereo depth: **kept** (it is the order of §8; the next update
//!   re-linearises).
//! * 8 — fp16 intrinsics and voxels: **fixed** (f32/f64 throughout; no weight depends on it).
//! * 9 — the principal-point difference of the right camera is ignored: **fixed** — candidates
//!   are searched at `x − Δcx/4 − s/4` and the disparity excludes `Δcx` (a bias, not learned).
//! * 10 — MVSEC 346→344 crop: **not reproduced** (our buffers take any width).
//! * 11 — the trajectory is produced for every processed frame when asked ([`Tracker::trajectory`]),
//!   not rewritten on a timer: **fixed** (the timer is a ROS artefact).
//! * 13 — 1 + 4 initial updates: **kept** as the default (`init_updates`).
//! * 14 — the keyframe test yields NaN (frame kept) when `i→j` or `j→i` has no edge: **kept**.
//! * 15 — lower median for depth initialisation, interpolated median in the motion probe:
//!   **kept** (cheap fidelity).
//! * 16 — block matching scores only the patch centre: **fixed for speed** (same result).
//! * 18 — disparity converted with slot 0's fx: the same thing here (one fixed geometry).
//! * The empty window (undefined behaviour in the reference, §2.3) is a reported skip; a NaN from
//!   the network zeroes that edge's weight (counted); a lost track (too few valid BA rows for
//!   `lost_after_frames` frames, or a failed solve) finalises the live poses and re-initialises
//!   from the last pose, so the trajectory stays continuous.

use std::time::Instant;

use super::ba::{
    BaError, BaOutcome, BaProblem, BaReport, BundleAdjuster, PatchState, StereoEdge, TemporalEdge,
};
use super::config::{ConfigError, MotionModel, TrackerConfig};
use super::frontend::{
    EdgeRef, FRESH_STATE, FeatureGrid, FrontEnd, FrontEndError, PatchRef, StateSet, StereoBest,
};
use super::history::{History, StampedPose};
use super::project::{Intrinsics, reproject_clamped};
use super::se3::Se3;
use super::stereo::{depth_from_disparity, disparity_offsets};
use crate::net::{SplitMix64, Uniforms};
use crate::voxel::{BINS, normalize_std};

/// The rectified stereo rig as the tracker sees it (full-resolution pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoGeometry {
    /// Rectified left intrinsics (the left projection matrix's fx, fy, cx, cy), full-res px.
    pub left: Intrinsics,
    /// Rectified right intrinsics, full-res px (only its cx is used: quirk 9 fixed).
    pub right: Intrinsics,
    /// Baseline, metres (`−P_r[0][3] / P_r[0][0]`); the right camera sits at `+baseline` along
    /// the left camera's x axis.
    pub baseline_m: f64,
    /// Voxel-grid width (rectified image width, px).
    pub width: usize,
    /// Voxel-grid height.
    pub height: usize,
}

/// Why a step failed. After an error the tracker is still usable and its trajectory valid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackError {
    /// A configuration value is out of range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The geometry is unusable.
    #[error("stereo geometry: {0}")]
    Geometry(String),
    /// A voxel grid has the wrong number of values.
    #[error("{camera} voxel grid has {len} values, expected {expected} (5 × {height} × {width})")]
    VoxelShape {
        /// "left" or "right".
        camera: &'static str,
        /// Values given.
        len: usize,
        /// Values expected.
        expected: usize,
        /// Geometry height.
        height: usize,
        /// Geometry width.
        width: usize,
    },
    /// Timestamps must increase.
    #[error("frame time {t_us} µs is not after the previous frame's {previous_us} µs")]
    TimeNotIncreasing {
        /// This frame's time.
        t_us: i64,
        /// The previous frame's time.
        previous_us: i64,
    },
    /// The front end (network) failed on this frame; the frame was not used.
    #[error("front end: {0}")]
    FrontEnd(#[from] FrontEndError),
    /// An internal inconsistency in the BA input (a bug); the frame's BA was skipped.
    #[error("bundle adjustment input: {0}")]
    Ba(#[from] BaError),
}

/// What happened to a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameOutcome {
    /// The frame became a keyframe (it is in the trajectory).
    Keyframe,
    /// Rejected by the motion probe during initialisation (§7.2); in the trajectory with the
    /// previous frame's pose.
    ProbeRejected,
    /// Dropped by the first-frame rule (too few events before the first keyframe); not in the
    /// trajectory.
    FirstFrameDropped,
    /// The left or right window has no events at all; skipped, not in the trajectory.
    EmptyWindow,
}

/// Per-stage wall time of one step, µs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepTimings {
    /// Voxel checks and normalisation.
    pub voxels_us: u64,
    /// Encoders (left, and right if kept) and patch selection.
    pub encoders_us: u64,
    /// Update operator, motion probe, stereo association (network side) and graph bookkeeping.
    pub update_us: u64,
    /// Bundle adjustment.
    pub ba_us: u64,
    /// Whole step.
    pub total_us: u64,
}

/// The result of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// The frame's timestamp.
    pub t_us: i64,
    /// What happened to it.
    pub outcome: FrameOutcome,
    /// The frame's pose estimate (world ← left camera) if it is in the trajectory. During
    /// initialisation this is the segment's starting pose.
    pub world_from_cam: Option<Se3>,
    /// Whether the tracker is initialised after this step.
    pub initialised: bool,
    /// This step completed initialisation (the 1 + 4 updates ran).
    pub just_initialised: bool,
    /// The track was declared lost in this step: the live poses were finalised and the tracker
    /// starts a new initialisation from the last pose.
    pub lost: bool,
    /// Live keyframes after the step.
    pub keyframes: usize,
    /// Temporal edges after the step.
    pub edges: usize,
    /// Network outputs (delta or weight) that were not finite and were zeroed in this step.
    pub nonfinite_outputs: usize,
    /// The last BA call of this step, if any.
    pub ba: Option<BaReport>,
    /// Stage timings.
    pub timings: StepTimings,
}

/// A temporal edge of the graph: patch `k` (live id `slot·M + p`) of keyframe slot `i` seen in
/// keyframe slot `j`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct GEdge {
    i: u32,
    j: u32,
    k: u32,
}

/// One live keyframe.
#[derive(Clone, Copy, Debug)]
struct KeyFrame {
    /// Frame index in the trajectory (also the update operator's frame id).
    frame: u64,
    /// Its pose can no longer change and the history has it as final.
    fixed: bool,
    /// Front-end feature slot.
    feat: u32,
}

/// The tracker. See the module docs.
pub struct Tracker<F: FrontEnd> {
    cfg: TrackerConfig,
    geom: StereoGeometry,
    /// ¼-res left intrinsics.
    intr: Intrinsics,
    /// `baseline · fx / 4`.
    bf4: f64,
    /// `(cx_l − cx_r) / 4`.
    cx_shift4: f64,
    grid: FeatureGrid,
    fe: F,
    m: usize,

    kfs: Vec<KeyFrame>,
    /// `cam_from_world` per live keyframe.
    poses: Vec<Se3>,
    /// Per live patch (`slot·M + p`).
    patches: Vec<PatchState>,
    stereo_target: Vec<[f64; 2]>,
    stereo_weight: Vec<[f64; 2]>,
    edges: Vec<GEdge>,
    free_slots: Vec<u32>,
    /// The first failure to remap the front end's states in this step (the step reports it and
    /// starts over, as after a lost track: the states may no longer match the edges).
    state_error: Option<TrackError>,
    max_live: usize,

    initialised: bool,
    /// Pose a new segment starts from (identity, or the last pose before a loss).
    segment_start: Se3,
    low_valid_frames: usize,
    last_t_us: Option<i64>,
    next_frame: u64,
    history: History,
    ba: BundleAdjuster,
    rng: SplitMix64,

    // Scratch.
    norm_left: Vec<f32>,
    norm_right: Vec<f32>,
    centres: Vec<[f32; 2]>,
    edge_refs: Vec<EdgeRef>,
    coords: Vec<f32>,
    delta: Vec<f32>,
    weight: Vec<f32>,
    /// Edges or patches whose network outputs were not finite in this update.
    bad_rows: Vec<u32>,
    /// Row map for [`FrontEnd::remap_states`].
    state_map: Vec<u32>,
    /// `M` × [`FRESH_STATE`]: the motion probe's fresh states.
    probe_map: Vec<u32>,
    norms: Vec<f32>,
    offsets: Vec<f32>,
    patch_refs: Vec<PatchRef>,
    scores: Vec<f32>,
    bm_best: Vec<StereoBest>,
    lr_coords: Vec<f32>,
    lr_weight: Vec<f32>,
    disp: Vec<f64>,
    ba_temporal: Vec<TemporalEdge>,
    ba_stereo: Vec<StereoEdge>,
    depths: Vec<f64>,
}

fn us(t: Instant) -> u64 {
    t.elapsed().as_micros() as u64
}

impl<F: FrontEnd> Tracker<F> {
    /// A tracker for `geometry` with `front_end` (prepared here for the image size).
    pub fn new(
        config: TrackerConfig,
        geometry: StereoGeometry,
        mut front_end: F,
    ) -> Result<Tracker<F>, TrackError> {
        config.validate()?;
        let g = geometry;
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !(ok(g.left.fx) && ok(g.left.fy) && g.left.cx.is_finite() && g.left.cy.is_finite()) {
            return Err(TrackError::Geometry(format!(
                "left intrinsics {:?} are not a valid pinhole",
                g.left
            )));
        }
        if !g.right.cx.is_finite() {
            return Err(TrackError::Geometry("right cx is not finite".into()));
        }
        if !ok(g.baseline_m) {
            return Err(TrackError::Geometry(format!(
                "baseline {} m must be positive (is the right camera on the left?)",
                g.baseline_m
            )));
        }
        if g.width < 16 || g.height < 16 {
            return Err(TrackError::Geometry(format!(
                "image {}×{} too small",
                g.width, g.height
            )));
        }
        let m = config.patches_per_frame;
        // Live keyframes: the graph spans RW + r frames; one more for the incoming frame.
        let max_live = (config.removal_window + config.patch_lifetime)
            .max(config.optimization_window + 1)
            .max(config.keyframe_index + 2)
            .max(config.init_frames)
            .max(3)
            + 1;
        let slots = max_live + 1;
        let grid = front_end.prepare(g.width, g.height, m, slots)?;
        let r = config.patch_lifetime;
        let max_edges = m * (max_live + 1) * 2 * r;
        let intr = Intrinsics {
            fx: g.left.fx / 4.0,
            fy: g.left.fy / 4.0,
            cx: g.left.cx / 4.0,
            cy: g.left.cy / 4.0,
        };
        let ba = BundleAdjuster::with_capacity(
            config.ba_config(),
            config.optimization_window,
            max_live * m,
            max_live,
        );
        let sr = config.search_range;
        let seed = config.seed;
        Ok(Tracker {
            intr,
            bf4: g.baseline_m * g.left.fx / 4.0,
            cx_shift4: (g.left.cx - g.right.cx) / 4.0,
            grid,
            fe: front_end,
            m,
            kfs: Vec::with_capacity(max_live + 1),
            poses: Vec::with_capacity(max_live + 1),
            patches: Vec::with_capacity((max_live + 1) * m),
            stereo_target: Vec::with_capacity((max_live + 1) * m),
            stereo_weight: Vec::with_capacity((max_live + 1) * m),
            edges: Vec::with_capacity(max_edges),
            free_slots: (0..slots as u32).rev().collect(),
            max_live,
            state_error: None,
            initialised: false,
            segment_start: Se3::IDENTITY,
            low_valid_frames: 0,
            last_t_us: None,
            next_frame: 0,
            history: History::new(),
            ba,
            rng: SplitMix64(seed ^ 0x5EED_DE97),
            norm_left: vec![0.0; BINS * g.width * g.height],
            norm_right: vec![0.0; BINS * g.width * g.height],
            centres: vec![[0.0; 2]; m],
            edge_refs: Vec::with_capacity(max_edges),
            coords: Vec::with_capacity(max_edges * 18),
            delta: Vec::with_capacity(max_edges * 2),
            weight: Vec::with_capacity(max_edges * 2),
            state_map: Vec::with_capacity(max_edges.max((max_live + 1) * m)),
            probe_map: vec![FRESH_STATE; m],
            bad_rows: Vec::with_capacity(max_edges.max((max_live + 1) * m)),
            norms: Vec::with_capacity(m),
            offsets: Vec::with_capacity(sr),
            patch_refs: Vec::with_capacity(config.init_frames.max(1) * m),
            scores: Vec::with_capacity(config.init_frames.max(1) * m * sr),
            bm_best: Vec::with_capacity(config.init_frames.max(1) * m),
            lr_coords: Vec::with_capacity(config.init_frames.max(1) * m * 18),
            lr_weight: Vec::with_capacity(config.init_frames.max(1) * m * 2),
            disp: Vec::with_capacity(config.init_frames.max(1) * m),
            ba_temporal: Vec::with_capacity(max_edges),
            ba_stereo: Vec::with_capacity((max_live + 1) * m),
            depths: Vec::with_capacity(3 * m),
            geom: g,
            cfg: config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// The geometry.
    pub fn geometry(&self) -> &StereoGeometry {
        &self.geom
    }

    /// The front end.
    pub fn front_end(&self) -> &F {
        &self.fe
    }

    /// The front end's grid sizes.
    pub fn feature_grid(&self) -> FeatureGrid {
        self.grid
    }

    /// Whether the tracker is initialised.
    pub fn is_initialised(&self) -> bool {
        self.initialised
    }

    /// Live keyframes.
    pub fn keyframes(&self) -> usize {
        self.kfs.len()
    }

    /// Temporal edges.
    pub fn edges(&self) -> usize {
        self.edges.len()
    }

    /// Frames recorded in the trajectory so far.
    pub fn frames(&self) -> u64 {
        self.history.frames()
    }

    fn live_pose(&self, frame: u64) -> Option<Se3> {
        self.kfs
            .iter()
            .position(|k| k.frame == frame)
            .map(|s| self.poses[s])
    }

    /// Every processed frame's pose (world ← left camera), in time order, that has not been
    /// drained: final ones and the current estimates of the live window (removed keyframes and
    /// rejected frames follow their reference keyframe, §11).
    pub fn trajectory(&self) -> Vec<StampedPose> {
        let mut out = Vec::with_capacity(self.history.finals().len() + self.history.pending_len());
        self.history.resolve(|f| self.live_pose(f), &mut out);
        out
    }

    /// Moves the poses that can no longer change into `out` (for a runtime that streams the
    /// trajectory and keeps memory flat). [`Tracker::trajectory`] then starts after them.
    pub fn drain_final(&mut self, out: &mut Vec<StampedPose>) {
        self.history.drain_final(out);
    }

    /// Ends the run: returns the remaining trajectory (as [`Tracker::trajectory`]). The
    /// reference's offline variant runs 12 more updates first (§12); the ROS node, which we
    /// follow, does not.
    pub fn finish(self) -> Vec<StampedPose> {
        self.trajectory()
    }

    fn check_voxels(&self, camera: &'static str, v: &[f32]) -> Result<(), TrackError> {
        let expected = BINS * self.geom.width * self.geom.height;
        if v.len() != expected {
            return Err(TrackError::VoxelShape {
                camera,
                len: v.len(),
                expected,
                height: self.geom.height,
                width: self.geom.width,
            });
        }
        Ok(())
    }

    /// Copies and normalises both grids; returns their non-zero counts (normalisation keeps
    /// zeros and non-zeros apart, so this is the raw grids' count too).
    /// The two grids are done side by side when the front end runs its stereo encode on two
    /// cores ([`FrontEnd::parallel_stereo`]); each grid's result does not depend on it.
    fn normalise(&mut self, left: &[f32], right: &[f32]) -> (usize, usize) {
        if self.cfg.norm == "std" {
            let (mut nl, mut nr) = (0, 0);
            let (dl, dr) = (&mut self.norm_left, &mut self.norm_right);
            crate::join(
                self.fe.parallel_stereo(),
                || {
                    dl.copy_from_slice(left);
                    nl = normalize_std(dl).nonzero;
                },
                || {
                    dr.copy_from_slice(right);
                    nr = normalize_std(dr).nonzero;
                },
            );
            (nl, nr)
        } else {
            self.norm_left.copy_from_slice(left);
            self.norm_right.copy_from_slice(right);
            let nonzero = |v: &[f32]| v.iter().filter(|&&x| x != 0.0).count();
            (nonzero(left), nonzero(right))
        }
    }

    /// Processes one synchronised stereo pair of raw (un-normalised) `[5][H][W]` voxel grids
    /// stamped `t_us` (tracker.md §7).
    pub fn step(
        &mut self,
        t_us: i64,
        voxel_left: &[f32],
        voxel_right: &[f32],
    ) -> Result<StepReport, TrackError> {
        let t_start = Instant::now();
        let mut timings = StepTimings::default();
        self.check_voxels("left", voxel_left)?;
        self.check_voxels("right", voxel_right)?;
        if let Some(p) = self.last_t_us
            && t_us <= p
        {
            return Err(TrackError::TimeNotIncreasing {
                t_us,
                previous_us: p,
            });
        }
        let mut report = StepReport {
            t_us,
            outcome: FrameOutcome::Keyframe,
            world_from_cam: None,
            initialised: self.initialised,
            just_initialised: false,
            lost: false,
            keyframes: self.kfs.len(),
            edges: self.edges.len(),
            nonfinite_outputs: 0,
            ba: None,
            timings,
        };
        let t0 = Instant::now();
        let (nz_left, nz_right) = self.normalise(voxel_left, voxel_right);
        timings.voxels_us = us(t0);
        // §7 step 2: the first-frame rule.
        if self.kfs.is_empty()
            && (nz_left as f64) < self.cfg.first_frame_min_nonzero * voxel_left.len() as f64
        {
            report.outcome = FrameOutcome::FirstFrameDropped;
            report.timings.total_us = us(t_start);
            return Ok(report);
        }
        if nz_left == 0 || nz_right == 0 {
            report.outcome = FrameOutcome::EmptyWindow;
            report.timings.total_us = us(t_start);
            return Ok(report);
        }

        // §7 step 4: the left pass.
        let t0 = Instant::now();
        let Some(slot) = self.free_slots.pop() else {
            return Err(TrackError::FrontEnd(FrontEndError::Other(
                "no free feature slot (tracker bug)".into(),
            )));
        };
        // The frame is kept unless the motion probe rejects it (initialisation, not the first
        // frame); its right grid is encoded with the left one when that is certain, or when the
        // front end runs the two side by side (the right pass of a rejected frame then only cost
        // the other core's time), and otherwise once the frame is kept (step 12).
        let kept = self.kfs.is_empty() || self.initialised;
        let both = kept || self.fe.parallel_stereo();
        let mut centres = std::mem::take(&mut self.centres);
        let enc = if both {
            self.fe
                .encode_stereo(slot, t_us, &self.norm_left, &self.norm_right, &mut centres)
        } else {
            self.fe
                .encode_left(slot, t_us, &self.norm_left, &mut centres)
        };
        self.centres = centres;
        if let Err(e) = enc {
            self.free_slots.push(slot);
            return Err(e.into());
        }
        timings.encoders_us += us(t0);
        self.last_t_us = Some(t_us);

        // Steps 5–7: pose from the motion model, depths.
        let t0 = Instant::now();
        let n = self.kfs.len();
        let pose = if n == 0 {
            self.segment_start
        } else if n == 1 || self.cfg.motion_model == MotionModel::Static {
            self.poses[n - 1]
        } else {
            let (a, b) = (self.poses[n - 1], self.poses[n - 2]);
            let mut xi = (a * b.inverse()).log();
            xi.iter_mut().for_each(|v| *v *= self.cfg.motion_damping);
            Se3::exp(xi) * a
        };
        let init_depth = if self.initialised {
            Some(self.median_recent_depth())
        } else {
            None
        };
        let frame = self.next_frame;
        self.next_frame += 1;

        // Step 10: the motion probe during initialisation.
        if n > 0 && !self.initialised {
            let accepted = match self.motion_probe(slot, frame, &pose) {
                Ok(a) => a,
                Err(e) => {
                    self.free_slots.push(slot);
                    self.next_frame -= 1;
                    return Err(e);
                }
            };
            if !accepted {
                self.free_slots.push(slot);
                let prev = frame - 1;
                let fallback = self.poses[n - 1];
                self.history.push_rejected(frame, t_us, prev, fallback);
                report.outcome = FrameOutcome::ProbeRejected;
                report.world_from_cam = self
                    .history
                    .pose_of(frame, |f| self.live_pose(f))
                    .map(|p| p.inverse());
                timings.update_us += us(t0);
                timings.total_us = us(t_start);
                report.timings = timings;
                return Ok(report);
            }
        }
        timings.update_us += us(t0);

        // Steps 11–12: keep the frame, right pass.
        let t0 = Instant::now();
        if !both && let Err(e) = self.fe.encode_right(slot, &self.norm_right) {
            self.free_slots.push(slot);
            self.next_frame -= 1;
            return Err(e.into());
        }
        timings.encoders_us += us(t0);
        let t0 = Instant::now();
        self.push_keyframe(slot, frame, pose, init_depth);
        self.history.push_keyframe(frame, t_us);
        // Step 13.
        self.append_edges();

        // Steps 14–15.
        let n = self.kfs.len();
        let mut ba_us = 0;
        let mut result = Ok(());
        if !self.initialised && n >= self.cfg.init_frames {
            self.initialised = true;
            report.just_initialised = true;
            for u in 0..self.cfg.init_updates {
                let first = if u == 0 { 0 } else { n - 1 };
                match self.update(first, &mut report, &mut ba_us) {
                    Ok(()) => {}
                    Err(e) => {
                        result = Err(e);
                        break;
                    }
                }
            }
        } else if self.initialised {
            for _ in 0..self.cfg.updates_per_frame {
                result = self.update(n - 1, &mut report, &mut ba_us);
                if result.is_err() {
                    break;
                }
            }
            if result.is_ok() {
                self.keyframe();
            }
        }
        if report.just_initialised {
            // Frames rejected by the probe get interpolated poses (History docs).
            let (kfs, poses) = (&self.kfs, &self.poses);
            let live = |f: u64| kfs.iter().position(|k| k.frame == f).map(|s| poses[s]);
            self.history.interpolate_rejected(live);
        }
        // Removal window (every frame), then retirement.
        self.remove_old_edges();
        self.fix_old_poses();
        self.retire();
        // A failed state remap leaves the front end's states out of step with the edges: report
        // it and start over, as after a lost track.
        let state_failed = self.state_error.take();
        let lost = match &result {
            _ if state_failed.is_some() => true,
            Ok(()) => self.check_lost(&report),
            Err(TrackError::Ba(_)) => true,
            Err(_) => false,
        };
        timings.ba_us = ba_us;
        timings.update_us += us(t0).saturating_sub(ba_us);
        report.world_from_cam = self
            .history
            .pose_of(frame, |f| self.live_pose(f))
            .map(|p| p.inverse());
        if lost {
            self.reset_after_loss();
            self.state_error = None;
            report.lost = true;
        }
        if let (Ok(()), Some(e)) = (&result, state_failed) {
            result = Err(e);
        }
        result?;
        report.initialised = self.initialised;
        report.keyframes = self.kfs.len();
        report.edges = self.edges.len();
        timings.total_us = us(t_start);
        report.timings = timings;
        Ok(report)
    }

    /// Lower median of the inverse depths of the last three keyframes (§7 step 7, quirk 15).
    fn median_recent_depth(&mut self) -> f64 {
        let n = self.kfs.len();
        let m = self.m;
        self.depths.clear();
        for s in n.saturating_sub(3)..n {
            self.depths
                .extend(self.patches[s * m..(s + 1) * m].iter().map(|p| p.inv_depth));
        }
        if self.depths.is_empty() {
            return 1.0;
        }
        // All 9 pixels share a depth, so the lower median over pixels is the element at
        // (9·P − 1)/2 of the 9-fold repeated list, i.e. index ((9·P − 1)/2)/9 here.
        let idx = ((9 * self.depths.len() - 1) / 2) / 9;
        let (_, v, _) = self
            .depths
            .select_nth_unstable_by(idx, |a, b| a.total_cmp(b));
        *v
    }

    fn push_keyframe(&mut self, slot: u32, frame: u64, pose: Se3, init_depth: Option<f64>) {
        self.kfs.push(KeyFrame {
            frame,
            fixed: false,
            feat: slot,
        });
        self.poses.push(pose);
        for p in 0..self.m {
            let c = self.centres[p];
            let d = init_depth.unwrap_or_else(|| self.rng.next_uniform());
            self.patches.push(PatchState {
                centre_px: [c[0] as f64, c[1] as f64],
                inv_depth: d,
            });
            self.stereo_target.push([c[0] as f64, c[1] as f64]);
            self.stereo_weight.push([0.0, 0.0]);
        }
        // The new patches' stereo states start at zero.
        let rows = self.patches.len() - self.m;
        self.state_map.clear();
        self.state_map.extend(0..rows as u32);
        self.state_map
            .extend(std::iter::repeat_n(FRESH_STATE, self.m));
        self.remap_states(StateSet::Stereo);
    }

    /// Sends `self.state_map` as the new-from-old row map of `set` to the front end; a failure
    /// is kept in `state_error` for [`Tracker::step`].
    fn remap_states(&mut self, set: StateSet) {
        if let Err(e) = self.fe.remap_states(set, &self.state_map)
            && self.state_error.is_none()
        {
            self.state_error = Some(e.into());
        }
    }

    /// Zeroes the states of `rows` (sorted) of a set of `len` rows (non-finite network outputs).
    fn reset_state_rows(&mut self, set: StateSet, len: usize, rows: &[u32]) {
        self.state_map.clear();
        self.state_map.extend(0..len as u32);
        for &r in rows {
            self.state_map[r as usize] = FRESH_STATE;
        }
        self.remap_states(set);
    }

    /// §6.4: forward edges into the new frame, backward edges from it, zero hidden state.
    fn append_edges(&mut self) {
        let old = self.edges.len();
        let n = self.kfs.len();
        let (m, r) = (self.m, self.cfg.patch_lifetime);
        let lo = n.saturating_sub(r);
        let j = (n - 1) as u32;
        for i in lo..n - 1 {
            for p in 0..m {
                self.edges.push(GEdge {
                    i: i as u32,
                    j,
                    k: (i * m + p) as u32,
                });
            }
        }
        for p in 0..m {
            for t in lo..n {
                self.edges.push(GEdge {
                    i: j,
                    j: t as u32,
                    k: ((n - 1) * m + p) as u32,
                });
            }
        }
        self.state_map.clear();
        self.state_map.extend(0..old as u32);
        self.state_map
            .extend(std::iter::repeat_n(FRESH_STATE, self.edges.len() - old));
        self.remap_states(StateSet::Temporal);
    }

    /// The 9 reprojected pixels of patch `k` (slot `i`) into slot `j`, `[x0..x8, y0..y8]`
    /// (network-side, depth clamp `Z ≥ 0.1`, §6.2).
    fn reproject_patch(&self, rel: &Se3, k: usize, out: &mut [f32]) {
        self.reproject_patch_m(&(rel.rotation.matrix(), rel.translation), k, out);
    }

    /// [`Self::reproject_patch`] with the rotation as a matrix (computed once per frame pair):
    /// the homogeneous point is linear in the pixel, so the 9 pixels are the centre's point
    /// plus multiples of two rotated offsets. Same result as `reproject_clamped` per pixel.
    fn reproject_patch_m(&self, rt: &([[f64; 3]; 3], [f64; 3]), k: usize, out: &mut [f32]) {
        let (r, t) = rt;
        let p = self.patches[k];
        let i = &self.intr;
        let u = (p.centre_px[0] - i.cx) / i.fx;
        let v = (p.centre_px[1] - i.cy) / i.fy;
        let d = p.inv_depth;
        let c: [f64; 3] = std::array::from_fn(|a| r[a][0] * u + r[a][1] * v + r[a][2] + t[a] * d);
        let dx: [f64; 3] = std::array::from_fn(|a| r[a][0] / i.fx);
        let dy: [f64; 3] = std::array::from_fn(|a| r[a][1] / i.fy);
        for a in 0..3 {
            let oy = a as f64 - 1.0;
            for b in 0..3 {
                let ox = b as f64 - 1.0;
                let x = c[0] + ox * dx[0] + oy * dy[0];
                let y = c[1] + ox * dx[1] + oy * dy[1];
                let z = (c[2] + ox * dx[2] + oy * dy[2]).max(0.1);
                out[a * 3 + b] = (i.fx * x / z + i.cx) as f32;
                out[9 + a * 3 + b] = (i.fy * y / z + i.cy) as f32;
            }
        }
    }

    fn motion_probe(&mut self, slot: u32, frame: u64, pose: &Se3) -> Result<bool, TrackError> {
        let n = self.kfs.len();
        let m = self.m;
        let prev = self.kfs[n - 1];
        let rel = *pose * self.poses[n - 1].inverse();
        self.edge_refs.clear();
        self.coords.resize(m * 18, 0.0);
        for p in 0..m {
            self.edge_refs.push(EdgeRef {
                source_slot: prev.feat,
                patch: p as u32,
                target_slot: slot,
                ii: prev.frame as i64,
                jj: frame as i64,
            });
            let mut c = [0.0f32; 18];
            self.reproject_patch(&rel, (n - 1) * m + p, &mut c);
            self.coords[p * 18..(p + 1) * 18].copy_from_slice(&c);
        }
        self.fe.remap_states(StateSet::Probe, &self.probe_map)?;
        self.delta.resize(2 * m, 0.0);
        self.weight.resize(2 * m, 0.0);
        self.fe.update(
            StateSet::Probe,
            &self.edge_refs,
            &self.coords[..m * 18],
            &mut self.delta[..2 * m],
            &mut self.weight[..2 * m],
        )?;
        self.norms.clear();
        for p in 0..m {
            let (dx, dy) = (self.delta[2 * p], self.delta[2 * p + 1]);
            let v = (dx * dx + dy * dy).sqrt();
            self.norms.push(if v.is_finite() { v } else { 0.0 });
        }
        // torch.quantile(·, 0.5): the mean of the two middle values for even M (quirk 15).
        self.norms.sort_unstable_by(|a, b| a.total_cmp(b));
        let med = if m % 2 == 1 {
            self.norms[m / 2] as f64
        } else {
            0.5 * (self.norms[m / 2 - 1] as f64 + self.norms[m / 2] as f64)
        };
        Ok(med >= self.cfg.motion_probe_thresh)
    }

    /// One `update()` (§8): temporal edges through the front end, stereo for the patches of
    /// slots `first_stereo_slot..n`, depth from disparity, BA.
    fn update(
        &mut self,
        first_stereo_slot: usize,
        report: &mut StepReport,
        ba_us: &mut u64,
    ) -> Result<(), TrackError> {
        let e = self.edges.len();
        let m = self.m;
        // 1. Reprojection.
        self.coords.resize(e * 18, 0.0);
        self.edge_refs.clear();
        let mut last_pair = (u32::MAX, u32::MAX);
        let mut rt = ([[0.0; 3]; 3], [0.0; 3]);
        for idx in 0..e {
            let g = self.edges[idx];
            if (g.i, g.j) != last_pair {
                let rel = self.poses[g.j as usize] * self.poses[g.i as usize].inverse();
                rt = (rel.rotation.matrix(), rel.translation);
                last_pair = (g.i, g.j);
            }
            let mut c = [0.0f32; 18];
            self.reproject_patch_m(&rt, g.k as usize, &mut c);
            self.coords[idx * 18..(idx + 1) * 18].copy_from_slice(&c);
            let (si, sj) = (self.kfs[g.i as usize], self.kfs[g.j as usize]);
            self.edge_refs.push(EdgeRef {
                source_slot: si.feat,
                patch: g.k % m as u32,
                target_slot: sj.feat,
                ii: si.frame as i64,
                jj: sj.frame as i64,
            });
        }
        // 2–3. Update operator.
        self.delta.resize(e * 2, 0.0);
        self.weight.resize(e * 2, 0.0);
        self.fe.update(
            StateSet::Temporal,
            &self.edge_refs,
            &self.coords,
            &mut self.delta,
            &mut self.weight,
        )?;
        let mut bad = std::mem::take(&mut self.bad_rows);
        bad.clear();
        for idx in 0..e {
            let ok = self.delta[2 * idx..2 * idx + 2]
                .iter()
                .chain(&self.weight[2 * idx..2 * idx + 2])
                .all(|v| v.is_finite());
            if !ok {
                report.nonfinite_outputs += 1;
                self.delta[2 * idx..2 * idx + 2].fill(0.0);
                self.weight[2 * idx..2 * idx + 2].fill(0.0);
                bad.push(idx as u32);
            }
        }
        if !bad.is_empty() {
            self.reset_state_rows(StateSet::Temporal, e, &bad);
        }
        self.bad_rows = bad;
        // 4, 6, 7. Stereo association + depth from disparity.
        self.stereo(first_stereo_slot, report)?;
        // 5. Temporal targets: reprojected centre + delta.
        self.ba_temporal.clear();
        for idx in 0..e {
            let g = self.edges[idx];
            let c = &self.coords[idx * 18..];
            self.ba_temporal.push(TemporalEdge {
                source_frame: g.i,
                target_frame: g.j,
                patch: g.k,
                target_px: [
                    (c[4] + self.delta[2 * idx]) as f64,
                    (c[13] + self.delta[2 * idx + 1]) as f64,
                ],
                weight: [
                    self.weight[2 * idx].max(0.0) as f64,
                    self.weight[2 * idx + 1].max(0.0) as f64,
                ],
            });
        }
        // Stereo edges live as long as their patch's temporal edges (frames ≥ n − RW, §10).
        self.ba_stereo.clear();
        let k_lo = self.kfs.len().saturating_sub(self.cfg.removal_window) * m;
        for k in k_lo..self.patches.len() {
            self.ba_stereo.push(StereoEdge {
                patch: k as u32,
                target_px: self.stereo_target[k],
                weight: self.stereo_weight[k],
            });
        }
        // 8. BA.
        let t0 = Instant::now();
        let n = self.kfs.len();
        let problem = BaProblem {
            intrinsics: self.intr,
            cam_right_from_cam_left: BaProblem::rectified_rig(self.geom.baseline_m),
            temporal: &self.ba_temporal,
            stereo: &self.ba_stereo,
            optimised_poses: n.saturating_sub(self.cfg.optimization_window).max(1).min(n)..n,
        };
        let r = self.ba.solve(&problem, &mut self.poses, &mut self.patches);
        *ba_us += us(t0);
        let r = r?;
        report.ba = Some(r);
        Ok(())
    }

    fn stereo(&mut self, first_slot: usize, report: &mut StepReport) -> Result<(), TrackError> {
        let n = self.kfs.len();
        let m = self.m;
        let (k0, k1) = (first_slot * m, n * m);
        let np = k1 - k0;
        if np == 0 {
            return Ok(());
        }
        self.patch_refs.clear();
        for k in k0..k1 {
            let kf = self.kfs[k / m];
            let c = self.patches[k].centre_px;
            self.patch_refs.push(PatchRef {
                slot: kf.feat,
                patch: (k % m) as u32,
                frame_id: kf.frame as i64,
                centre: [c[0] as f32, c[1] as f32],
            });
        }
        // §8.1 block matching.
        disparity_offsets(
            self.cfg.search_range,
            self.cx_shift4 as f32,
            &mut self.offsets,
        );
        // Candidates are ¼ px apart: the neighbours one ¼-res px away (sub-pixel) are 4 steps off.
        self.bm_best.resize(np, StereoBest::NONE);
        self.fe.stereo_best(
            &self.patch_refs,
            &self.offsets,
            4,
            &mut self.scores,
            &mut self.bm_best,
        )?;
        self.disp.clear();
        self.lr_coords.resize(np * 18, 0.0);
        for q in 0..np {
            let b = self.bm_best[q];
            let mut d0 = b.best.unwrap_or(0) as f64 * 0.25;
            if self.cfg.stereo_subpixel {
                d0 += b.subpixel();
            }
            self.disp.push(d0);
            let c = self.patches[k0 + q].centre_px;
            let shift = d0 + self.cx_shift4;
            for a in 0..3 {
                for b in 0..3 {
                    self.lr_coords[q * 18 + a * 3 + b] = (c[0] + b as f64 - 1.0 - shift) as f32;
                    self.lr_coords[q * 18 + 9 + a * 3 + b] = (c[1] + a as f64 - 1.0) as f32;
                }
            }
        }
        // §8.2 refinement: confidences from two operator passes (states: stereo rows k0..k1).
        self.lr_weight.resize(np * 2, 0.0);
        self.fe
            .stereo_refine(&self.patch_refs, k0, &self.lr_coords, &mut self.lr_weight)?;
        let mut bad = std::mem::take(&mut self.bad_rows);
        bad.clear();
        // §8.3 depth from disparity; the stereo target excludes Δcx (quirk 9 fixed).
        for q in 0..np {
            let k = k0 + q;
            let (d, inv) = depth_from_disparity(
                self.disp[q],
                self.bf4,
                self.cfg.min_depth,
                self.cfg.max_depth,
            );
            let c = self.patches[k].centre_px;
            self.patches[k].inv_depth = inv;
            self.stereo_target[k] = [c[0] - d, c[1]];
            let w = [self.lr_weight[2 * q], self.lr_weight[2 * q + 1]];
            if w.iter().all(|v| v.is_finite()) {
                self.stereo_weight[k] = [w[0].max(0.0) as f64, w[1].max(0.0) as f64];
            } else {
                report.nonfinite_outputs += 1;
                self.stereo_weight[k] = [0.0, 0.0];
                bad.push(k as u32);
            }
        }
        if !bad.is_empty() {
            self.reset_state_rows(StateSet::Stereo, self.patches.len(), &bad);
        }
        self.bad_rows = bad;
        Ok(())
    }

    /// Mean blended flow (§6.3) over the edges `i → j` of the graph; NaN when there are none.
    fn flow_mean(&self, i: u32, j: u32) -> f64 {
        let rel = self.poses[j as usize] * self.poses[i as usize].inverse();
        let rel_t = Se3::from_translation(rel.translation);
        let beta = self.cfg.keyframe_flow_beta;
        let (mut sum, mut count) = (0.0, 0usize);
        for g in self.edges.iter().filter(|g| g.i == i && g.j == j) {
            let p = self.patches[g.k as usize];
            for a in 0..3 {
                for b in 0..3 {
                    let px = [
                        p.centre_px[0] + b as f64 - 1.0,
                        p.centre_px[1] + a as f64 - 1.0,
                    ];
                    let q1 = reproject_clamped(&self.intr, &rel, px, p.inv_depth);
                    let q2 = reproject_clamped(&self.intr, &rel_t, px, p.inv_depth);
                    let f1 = (q1[0] - px[0]).hypot(q1[1] - px[1]);
                    let f2 = (q2[0] - px[0]).hypot(q2[1] - px[1]);
                    sum += beta * f1 + (1.0 - beta) * f2;
                    count += 1;
                }
            }
        }
        if count == 0 {
            f64::NAN
        } else {
            sum / count as f64
        }
    }

    /// §10: remove keyframe `n − KI` if the mean flow between its neighbours is small.
    fn keyframe(&mut self) {
        let n = self.kfs.len();
        let ki = self.cfg.keyframe_index;
        if n < ki + 2 {
            return;
        }
        let (i, k, j) = ((n - ki - 1) as u32, (n - ki) as u32, (n - ki + 1) as u32);
        let m2 = self.flow_mean(i, j) + self.flow_mean(j, i);
        // NaN (no edges one way) keeps the frame (quirk 14).
        if m2 / 2.0 < self.cfg.keyframe_thresh {
            self.remove_keyframe(k as usize);
        }
    }

    /// Deletes live keyframe slot `k` (k ≥ 1): its pose becomes relative to slot `k − 1`.
    fn remove_keyframe(&mut self, k: usize) {
        let m = self.m;
        let rel = self.poses[k] * self.poses[k - 1].inverse();
        self.history
            .remove_keyframe(self.kfs[k].frame, self.kfs[k - 1].frame, rel);
        self.free_slots.push(self.kfs[k].feat);
        let ku = k as u32;
        self.retain_edges(|g| g.i != ku && g.j != ku);
        for g in self.edges.iter_mut() {
            if g.i > ku {
                g.i -= 1;
                g.k -= m as u32;
            }
            if g.j > ku {
                g.j -= 1;
            }
        }
        self.kfs.remove(k);
        self.poses.remove(k);
        self.patches.drain(k * m..(k + 1) * m);
        self.stereo_target.drain(k * m..(k + 1) * m);
        self.stereo_weight.drain(k * m..(k + 1) * m);
        self.drop_stereo_rows(k * m..(k + 1) * m);
    }

    /// Drops the stereo states of live patches `rows` (their keyframe left the window); called
    /// after `self.patches` lost them.
    fn drop_stereo_rows(&mut self, rows: std::ops::Range<usize>) {
        let len = self.patches.len() + rows.len();
        self.state_map.clear();
        self.state_map.extend(0..rows.start as u32);
        self.state_map.extend(rows.end as u32..len as u32);
        self.remap_states(StateSet::Stereo);
    }

    /// Keeps the edges for which `keep` holds (in place), and their states in the front end.
    fn retain_edges(&mut self, keep: impl Fn(&GEdge) -> bool) {
        let mut w = 0;
        self.state_map.clear();
        for r in 0..self.edges.len() {
            let g = self.edges[r];
            if keep(&g) {
                self.edges[w] = g;
                self.state_map.push(r as u32);
                w += 1;
            }
        }
        if w != self.edges.len() {
            self.edges.truncate(w);
            self.remap_states(StateSet::Temporal);
        }
    }

    /// §10 last paragraph: drop edges whose patch frame is older than `n − RW`.
    fn remove_old_edges(&mut self) {
        let n = self.kfs.len();
        let rw = self.cfg.removal_window;
        if n > rw {
            let lo = (n - rw) as u32;
            self.retain_edges(|g| g.i >= lo);
        }
    }

    /// Marks keyframes whose pose can no longer change as final in the history, so the runtime
    /// can write them even while they still serve as edge targets. The BA window
    /// `[n − OW, n)` never moves back (each step appends one keyframe and removes at most one,
    /// at `n − KI`), so a slot below `n − max(OW, KI + 1)` is fixed for good.
    fn fix_old_poses(&mut self) {
        if !self.initialised {
            return;
        }
        let n = self.kfs.len();
        let keep = self
            .cfg
            .optimization_window
            .max(self.cfg.keyframe_index + 1);
        for s in 0..n.saturating_sub(keep) {
            if !self.kfs[s].fixed {
                self.kfs[s].fixed = true;
                self.history
                    .retire_keyframe(self.kfs[s].frame, self.poses[s]);
            }
        }
    }

    /// Retires the oldest live keyframes once the window is full and no edge reaches them.
    fn retire(&mut self) {
        let m = self.m;
        while self.kfs.len() > self.max_live - 1 {
            // Edges to slot 0 would be lost; with max_live ≥ RW + r + 1 there are none.
            self.retain_edges(|g| g.i != 0 && g.j != 0);
            let kf = self.kfs.remove(0);
            let pose = self.poses.remove(0);
            if !kf.fixed {
                self.history.retire_keyframe(kf.frame, pose);
            }
            self.free_slots.push(kf.feat);
            self.patches.drain(..m);
            self.stereo_target.drain(..m);
            self.stereo_weight.drain(..m);
            self.drop_stereo_rows(0..m);
            for g in self.edges.iter_mut() {
                g.i -= 1;
                g.j -= 1;
                g.k -= m as u32;
            }
        }
    }

    fn check_lost(&mut self, report: &StepReport) -> bool {
        if !self.initialised {
            return false;
        }
        let Some(ba) = report.ba else {
            return false;
        };
        let failed = !matches!(ba.outcome, BaOutcome::Solved);
        let non_self = self
            .ba_temporal
            .iter()
            .filter(|e| e.source_frame != e.target_frame)
            .count();
        let usable = self
            .ba_temporal
            .iter()
            .filter(|e| e.source_frame != e.target_frame && e.weight[0] + e.weight[1] > 0.0)
            .count();
        let frac = if non_self == 0 {
            0.0
        } else {
            ba.valid_temporal_edges.min(usable) as f64 / non_self as f64
        };
        let poses_ok = self.poses.iter().all(|p| {
            p.translation
                .iter()
                .chain(&p.rotation.quat_xyzw)
                .all(|v| v.is_finite())
        });
        if failed || frac < self.cfg.lost_min_valid_fraction || !poses_ok {
            self.low_valid_frames += 1;
        } else {
            self.low_valid_frames = 0;
        }
        !poses_ok || self.low_valid_frames >= self.cfg.lost_after_frames
    }

    /// Finalises every live keyframe at its current pose and starts a new initialisation from
    /// the newest finite pose.
    fn reset_after_loss(&mut self) {
        let last = self
            .poses
            .iter()
            .rev()
            .find(|p| {
                p.translation
                    .iter()
                    .chain(&p.rotation.quat_xyzw)
                    .all(|v| v.is_finite())
            })
            .copied()
            .unwrap_or(self.segment_start);
        let kfs = std::mem::take(&mut self.kfs);
        for (kf, pose) in kfs.iter().zip(&self.poses) {
            if kf.fixed {
                self.free_slots.push(kf.feat);
                continue;
            }
            let ok = pose
                .translation
                .iter()
                .chain(&pose.rotation.quat_xyzw)
                .all(|v| v.is_finite());
            self.history
                .retire_keyframe(kf.frame, if ok { *pose } else { last });
            self.free_slots.push(kf.feat);
        }
        self.kfs = kfs;
        self.kfs.clear();
        self.poses.clear();
        self.patches.clear();
        self.stereo_target.clear();
        self.stereo_weight.clear();
        self.edges.clear();
        self.state_map.clear();
        self.remap_states(StateSet::Stereo);
        self.remap_states(StateSet::Temporal);
        self.initialised = false;
        self.low_valid_frames = 0;
        self.segment_start = last;
    }
}

#[cfg(test)]
mod tests;
