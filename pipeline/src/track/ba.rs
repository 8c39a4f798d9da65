//! Sliding-window bundle adjustment over world→camera poses and per-patch inverse depths
//! (tracker.md §9; the reference is `fastba` / `ba_cuda.cu`).
//!
//! Each Gauss–Newton iteration linearises every temporal edge (two rows: x and y reprojection
//! residuals, weighted by the network's per-edge confidences and the validity mask of §9.5) and
//! every stereo edge (two rows constraining the patch's inverse depth only), eliminates the inverse
//! depths with the Schur complement (their block of the normal equations is diagonal: one
//! unknown per patch), damps and solves the reduced pose system with a dense Cholesky factorisation
//! (faer), back-substitutes the depths and retracts: `T ← Exp(Δξ) · T`, `d ← d + Δd` with the
//! reference's depth safeguards.
//!
//! Allocation: all scratch lives in [`BundleAdjuster`] and grows only when a problem is larger
//! than every earlier one (or than [`BundleAdjuster::with_capacity`]); a steady-state call does not
//! allocate.
//!
//! Reference quirks (tracker.md §14) and what we do:
//! * quirk 1 (stereo rows weighted by `2 × weight_lr[1]`): **kept** as the default
//!   ([`StereoWeighting::DoubledY`]); the published results depend on it, and no weight was trained
//!   for stereo rows either way. [`StereoWeighting::PerAxis`] is the alternative.
//! * quirk 2 (a gated Jacobian keeps constant rotation entries): **fixed** by default —
//!   [`JacobianGate::WholeRow`] drops a gated row entirely. The network was trained with the Python
//!   BA (gate `|Z| > 0.2`, no such artefact), so no weight depends on it.
//!   [`JacobianGate::Reference`] reproduces it.
//! * quirk 3 (stereo depth columns indexed by the rank of `unique(kk_lr)`): **fixed** — temporal
//!   and stereo rows share one patch→column map; identical whenever the §6.4 invariant holds, and
//!   a patch with only a stereo edge still gets its depth refined.
//! * quirk 12 (BA exceptions swallowed, quaternions never re-normalised): a failed Cholesky is
//!   reported as [`BaOutcome::CholeskyFailed`] (state as after the last completed iteration), and
//!   the retraction re-normalises the quaternion.
//! * The depth retraction `d > 20 → 1.0`, then `d ≥ 1e-4` (§9.4) is kept (configurable).

// Fixed-size 6×6 block arithmetic reads best as explicit index loops.
#![allow(clippy::needless_range_loop)]

use std::ops::Range;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::cholesky::llt::solve::solve_in_place;
use faer::linalg::matmul::matmul;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, MatMut, MatRef, Par};

use super::project::{Intrinsics, point_jacobians};
use super::se3::{Mat3, Se3, Vec3, row_times_adjoint};

/// A temporal edge: the centre of patch `patch` (on frame `source_frame`) observed in the left
/// image of `target_frame` at `target_px`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TemporalEdge {
    /// Keyframe slot `i` of the patch (index into the pose slice).
    pub source_frame: u32,
    /// Keyframe slot `j` the patch is observed in. `i == j` (self-edges) contribute nothing.
    pub target_frame: u32,
    /// Global patch id `k` (index into the patch slice).
    pub patch: u32,
    /// Observed centre in frame `j` (¼-res px): reprojection + the network's delta.
    pub target_px: [f64; 2],
    /// The network's confidences for the x and y rows (≥ 0).
    pub weight: [f64; 2],
}

/// A stereo edge: the centre of patch `patch` observed in the right image of its own frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoEdge {
    /// Global patch id `k` (index into the patch slice).
    pub patch: u32,
    /// Observed centre in the right image (¼-res px), `(x − disparity, y)`.
    pub target_px: [f64; 2],
    /// The network's x and y confidences of the stereo refinement (`weight_lr`).
    pub weight: [f64; 2],
}

/// The BA's view of one patch: its centre and its (shared) inverse depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchState {
    /// Centre pixel `(x, y)` on its source frame (¼-res px); fixed during BA.
    pub centre_px: [f64; 2],
    /// Inverse depth (1/m) on its source frame; optimised. The reference reads pixel (0, 0)'s
    /// depth (all 9 pixels share it) and writes the result back to all 9; so does the tracker.
    pub inv_depth: f64,
}

/// What happens to a temporal row whose depth ratio `Z` fails the Jacobian gate (§9.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JacobianGate {
    /// The reference: `g = 0`, so the row keeps its weight and residual with the degenerate
    /// Jacobian `(0,0,0,0,fx,0)` / `(0,0,0,−fy,0,0)` (quirk 2).
    Reference,
    /// The row is dropped (zero Jacobian; no contribution to the normal equations).
    WholeRow,
}

/// How the stereo rows are weighted from the network's `weight_lr` (§9.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StereoWeighting {
    /// The reference: `2 × weight[1]` (the y confidence, doubled) on both rows (quirk 1).
    DoubledY,
    /// `weight[0]` on the x row, `weight[1]` on the y row.
    PerAxis,
}

/// Solver settings; [`Default`] is our choice, [`BaConfig::reference`] the reference's behaviour.
/// Pixel quantities in ¼-res px, inverse depths in 1/m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BaConfig {
    /// Gauss–Newton iterations per call (§8 step 8: 2).
    pub iterations: usize,
    /// `λ` added to each depth's normal-equation entry: `Q = 1/(C + λ)` (§9.4: 1e-4).
    pub depth_damping: f64,
    /// Relative pose damping: `S_ii += rel·S_ii + abs` (§9.4: 1e-4).
    pub pose_damping_relative: f64,
    /// Absolute pose damping (§9.4: 1.0).
    pub pose_damping_absolute: f64,
    /// A row pair is valid only if `‖r‖ <` this (§9.5: 128 px).
    pub max_residual_px: f64,
    /// ... and the depth ratio `Z >` this (§9.5: 0.2).
    pub min_depth_ratio: f64,
    /// ... and `−margin < x̂ < 2cx + margin`, same for y (§9.5: 64 px; quirk 17: `2c` stands in
    /// for the image size).
    pub bounds_margin_px: f64,
    /// Jacobian gate: `g = 1/Z` only if `gate_min ≤ Z < gate_max` (§9.2: 0.02, 2.0).
    pub gate_min_depth_ratio: f64,
    /// See `gate_min_depth_ratio`.
    pub gate_max_depth_ratio: f64,
    /// What a gated row does.
    pub gate: JacobianGate,
    /// Stereo row weights.
    pub stereo_weighting: StereoWeighting,
    /// After the update an inverse depth above this is reset (§9.4: 20 1/m) ...
    pub inv_depth_reset_above: f64,
    /// ... to this value (§9.4: 1.0 1/m),
    pub inv_depth_reset_to: f64,
    /// and then clamped from below to this (§9.4: 1e-4 1/m).
    pub min_inv_depth: f64,
}

impl BaConfig {
    /// Exactly the reference kernel's constants and quirks (§4.3, §9).
    pub fn reference() -> BaConfig {
        BaConfig {
            iterations: 2,
            depth_damping: 1e-4,
            pose_damping_relative: 1e-4,
            pose_damping_absolute: 1.0,
            max_residual_px: 128.0,
            min_depth_ratio: 0.2,
            bounds_margin_px: 64.0,
            gate_min_depth_ratio: 0.02,
            gate_max_depth_ratio: 2.0,
            gate: JacobianGate::Reference,
            stereo_weighting: StereoWeighting::DoubledY,
            inv_depth_reset_above: 20.0,
            inv_depth_reset_to: 1.0,
            min_inv_depth: 1e-4,
        }
    }
}

impl Default for BaConfig {
    /// The reference's constants with quirk 2 fixed ([`JacobianGate::WholeRow`]).
    fn default() -> BaConfig {
        BaConfig {
            gate: JacobianGate::WholeRow,
            ..BaConfig::reference()
        }
    }
}

/// One BA problem: the fixed inputs of a call.
#[derive(Clone, Debug)]
pub struct BaProblem<'a> {
    /// Left-camera ¼-res intrinsics, used for every edge (the reference uses frame 0's).
    pub intrinsics: Intrinsics,
    /// The stereo extrinsic; the reference's is `(t = (−baseline_m, 0, 0), R = I)`.
    pub cam_right_from_cam_left: Se3,
    /// Temporal edges.
    pub temporal: &'a [TemporalEdge],
    /// Stereo edges (at most one per patch is expected, not required).
    pub stereo: &'a [StereoEdge],
    /// Pose slots optimised, `t0..t1`; every other pose is held fixed (the gauge: the reference
    /// uses `max(n − OW, 1)..n`, so pose 0 never moves).
    pub optimised_poses: Range<usize>,
}

impl BaProblem<'_> {
    /// The reference's stereo extrinsic for a rectified rig: the right camera sits `baseline_m`
    /// along the left camera's +x axis, so `cam_right_from_cam_left = (−baseline_m, 0, 0)`.
    pub fn rectified_rig(baseline_m: f64) -> Se3 {
        Se3::from_translation([-baseline_m, 0.0, 0.0])
    }
}

/// How a call ended. A numeric failure is a value, not an error: the tracker keeps going.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BaOutcome {
    /// Every iteration solved and was applied.
    Solved,
    /// The damped reduced system was not positive definite in iteration `iteration` (0-based);
    /// that iteration's step was not applied (earlier ones were).
    CholeskyFailed {
        /// The iteration that failed.
        iteration: usize,
        /// Index of the first non-positive pivot.
        pivot: usize,
    },
    /// A residual, Jacobian or step was not finite in iteration `iteration`; not applied.
    NonFinite {
        /// The iteration that failed.
        iteration: usize,
    },
}

/// The result of one call.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BaReport {
    /// How it ended.
    pub outcome: BaOutcome,
    /// Iterations whose step was applied.
    pub iterations_applied: usize,
    /// `Σ w r²` (px², weighted, masked) at the state the call started from.
    pub initial_cost: f64,
    /// `Σ w r²` at the linearisation point of the last iteration run.
    pub last_cost: f64,
    /// Temporal row pairs that passed the mask in the last iteration run.
    pub valid_temporal_edges: usize,
    /// Stereo row pairs that passed the mask in the last iteration run.
    pub valid_stereo_edges: usize,
}

/// Invalid input (a caller bug, not a numeric failure).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum BaError {
    /// An edge names a pose slot outside the pose slice.
    #[error("edge {edge} names frame {frame}, but only {poses} poses were given")]
    FrameOutOfRange {
        /// Edge index (temporal).
        edge: usize,
        /// The frame it names.
        frame: u32,
        /// Pose slice length.
        poses: usize,
    },
    /// An edge names a patch outside the patch slice.
    #[error("edge {edge} names patch {patch}, but only {patches} patches were given")]
    PatchOutOfRange {
        /// Edge index (temporal first, then stereo numbered from `temporal.len()`).
        edge: usize,
        /// The patch it names.
        patch: u32,
        /// Patch slice length.
        patches: usize,
    },
    /// `optimised_poses` does not lie inside the pose slice.
    #[error("optimised poses {start}..{end} outside the {poses} given")]
    WindowOutOfRange {
        /// Window start.
        start: usize,
        /// Window end.
        end: usize,
        /// Pose slice length.
        poses: usize,
    },
    /// The temporal edges span more frames than the solver's pair table supports.
    #[error("edges span {span} frames (at most {max})")]
    FrameSpanTooLarge {
        /// `max frame − min frame + 1` over the temporal edges.
        span: usize,
        /// The supported maximum.
        max: usize,
    },
}

/// The largest frame span of one problem's temporal edges. The reference's graph spans at most
/// `REMOVAL_WINDOW + 1` frames (23 for MVSEC, tracker.md §4.2); the pair table is `span²`.
const MAX_FRAME_SPAN: usize = 128;
const NO_COLUMN: u32 = u32::MAX;

/// Per frame pair `(i, j)` accumulators: `Σ w Jjᵀ Jj` and `Σ w Jjᵀ r` of its edges, and the pair's
/// relative transform `cam_j_from_cam_i`, computed once per iteration.
#[derive(Clone, Copy)]
struct PairBlock {
    rotation: Mat3,
    translation: Vec3,
    hessian: [[f64; 6]; 6],
    gradient: [f64; 6],
    ready: bool,
}

impl PairBlock {
    const EMPTY: PairBlock = PairBlock {
        rotation: [[0.0; 3]; 3],
        translation: [0.0; 3],
        hessian: [[0.0; 6]; 6],
        gradient: [0.0; 6],
        ready: false,
    };
}

/// Whether a projected pixel passes §9.5.
#[inline(always)]
fn passes_mask(c: &BaConfig, intr: &Intrinsics, r: [f64; 2], z: f64, px: [f64; 2]) -> bool {
    let m = c.bounds_margin_px;
    // ‖r‖ < max as ‖r‖² < max² (no square root on the per-edge critical path).
    r[0] * r[0] + r[1] * r[1] < c.max_residual_px * c.max_residual_px
        && z > c.min_depth_ratio
        && px[0] > -m
        && px[0] < 2.0 * intr.cx + m
        && px[1] > -m
        && px[1] < 2.0 * intr.cy + m
}

/// The solver and its scratch. Create once; call [`BundleAdjuster::solve`] per tracker update.
pub struct BundleAdjuster {
    config: BaConfig,
    col_of_patch: Vec<u32>,
    patch_of_col: Vec<u32>,
    depth_hessian: Vec<f64>,
    depth_gradient: Vec<f64>,
    sqrt_q: Vec<f64>,
    depth_step: Vec<f64>,
    pose_depth: Vec<f64>,
    pose_hessian: Vec<f64>,
    pose_gradient: Vec<f64>,
    pairs: Vec<PairBlock>,
    touched_pairs: Vec<u32>,
    stack: MemBuffer,
    stack_dim: usize,
}

impl BundleAdjuster {
    /// A solver with no scratch reserved yet (the first calls allocate).
    pub fn new(config: BaConfig) -> BundleAdjuster {
        BundleAdjuster::with_capacity(config, 0, 0, 0)
    }

    /// A solver with scratch for up to `max_window_poses` optimised poses, `max_patches` patches
    /// (the length of the patch slice passed to `solve`) and temporal edges spanning
    /// `max_frame_span` frames, so that calls within these bounds never allocate.
    pub fn with_capacity(
        config: BaConfig,
        max_window_poses: usize,
        max_patches: usize,
        max_frame_span: usize,
    ) -> BundleAdjuster {
        let n6 = 6 * max_window_poses;
        let span = max_frame_span.min(MAX_FRAME_SPAN);
        let mut ba = BundleAdjuster {
            config,
            col_of_patch: vec![NO_COLUMN; max_patches],
            patch_of_col: Vec::with_capacity(max_patches),
            depth_hessian: Vec::with_capacity(max_patches),
            depth_gradient: Vec::with_capacity(max_patches),
            sqrt_q: Vec::with_capacity(max_patches),
            depth_step: Vec::with_capacity(max_patches),
            pose_depth: Vec::with_capacity(n6 * max_patches),
            pose_hessian: Vec::with_capacity(n6 * n6),
            pose_gradient: Vec::with_capacity(n6),
            pairs: vec![PairBlock::EMPTY; span * span],
            touched_pairs: Vec::with_capacity(span * span),
            stack: MemBuffer::new(cholesky_in_place_scratch::<f64>(
                0,
                Par::Seq,
                Default::default(),
            )),
            stack_dim: 0,
        };
        ba.reserve_stack(n6);
        ba
    }

    /// The configuration.
    pub fn config(&self) -> &BaConfig {
        &self.config
    }

    fn reserve_stack(&mut self, n6: usize) {
        if n6 > self.stack_dim {
            self.stack = MemBuffer::new(cholesky_in_place_scratch::<f64>(
                n6,
                Par::Seq,
                Default::default(),
            ));
            self.stack_dim = n6;
        }
    }

    /// Runs `config.iterations` Gauss–Newton iterations on `cam_from_world` (world→left-camera
    /// pose per keyframe slot; only `problem.optimised_poses` change) and `patches` (indexed by
    /// global patch id; only patches named by an edge change).
    ///
    /// Returns `Err` only for inconsistent input (nothing is changed then); a numeric failure is
    /// reported in [`BaReport::outcome`]. With no edges at all the call changes nothing.
    pub fn solve(
        &mut self,
        problem: &BaProblem<'_>,
        cam_from_world: &mut [Se3],
        patches: &mut [PatchState],
    ) -> Result<BaReport, BaError> {
        let (frame_lo, span) = self.prepare(problem, cam_from_world.len(), patches.len())?;
        let window = problem.optimised_poses.clone();
        let n6 = 6 * window.len();
        let cols = self.patch_of_col.len();

        let mut report = BaReport {
            outcome: BaOutcome::Solved,
            iterations_applied: 0,
            initial_cost: 0.0,
            last_cost: 0.0,
            valid_temporal_edges: 0,
            valid_stereo_edges: 0,
        };
        for iteration in 0..self.config.iterations {
            let (cost, valid_t, valid_s) =
                self.linearise(problem, cam_from_world, patches, frame_lo, span);
            if iteration == 0 {
                report.initial_cost = cost;
            }
            report.last_cost = cost;
            report.valid_temporal_edges = valid_t;
            report.valid_stereo_edges = valid_s;
            if let Err(outcome) = self.solve_reduced(n6, cols, iteration) {
                report.outcome = outcome;
                break;
            }
            self.apply_step(window.clone(), cam_from_world, patches);
            report.iterations_applied += 1;
        }
        self.release_columns();
        Ok(report)
    }

    /// Validates the input, assigns depth columns and sizes the scratch; returns
    /// `(lowest frame, frame span)` of the temporal edges.
    fn prepare(
        &mut self,
        problem: &BaProblem<'_>,
        poses: usize,
        patches: usize,
    ) -> Result<(usize, usize), BaError> {
        let (frame_lo, span) = self.validate(problem, poses, patches)?;
        self.assign_columns(problem, patches);
        self.reserve_stack(6 * problem.optimised_poses.len());
        if self.pairs.len() < span * span {
            self.pairs.resize(span * span, PairBlock::EMPTY);
        }
        Ok((frame_lo, span))
    }

    fn validate(
        &self,
        problem: &BaProblem<'_>,
        poses: usize,
        patches: usize,
    ) -> Result<(usize, usize), BaError> {
        let w = &problem.optimised_poses;
        if w.start > w.end || w.end > poses {
            return Err(BaError::WindowOutOfRange {
                start: w.start,
                end: w.end,
                poses,
            });
        }
        let (mut lo, mut hi) = (u32::MAX, 0u32);
        for (edge, e) in problem.temporal.iter().enumerate() {
            for frame in [e.source_frame, e.target_frame] {
                if frame as usize >= poses {
                    return Err(BaError::FrameOutOfRange { edge, frame, poses });
                }
                lo = lo.min(frame);
                hi = hi.max(frame);
            }
            if e.patch as usize >= patches {
                return Err(BaError::PatchOutOfRange {
                    edge,
                    patch: e.patch,
                    patches,
                });
            }
        }
        for (s, e) in problem.stereo.iter().enumerate() {
            if e.patch as usize >= patches {
                return Err(BaError::PatchOutOfRange {
                    edge: problem.temporal.len() + s,
                    patch: e.patch,
                    patches,
                });
            }
        }
        if problem.temporal.is_empty() {
            return Ok((0, 0));
        }
        let span = (hi - lo) as usize + 1;
        if span > MAX_FRAME_SPAN {
            return Err(BaError::FrameSpanTooLarge {
                span,
                max: MAX_FRAME_SPAN,
            });
        }
        Ok((lo as usize, span))
    }

    /// One depth column per distinct patch named by any edge (temporal or stereo; quirk 3).
    fn assign_columns(&mut self, problem: &BaProblem<'_>, patches: usize) {
        if self.col_of_patch.len() < patches {
            self.col_of_patch.resize(patches, NO_COLUMN);
        }
        self.patch_of_col.clear();
        let patch_ids = problem
            .temporal
            .iter()
            .map(|e| e.patch)
            .chain(problem.stereo.iter().map(|e| e.patch));
        for k in patch_ids {
            let slot = &mut self.col_of_patch[k as usize];
            if *slot == NO_COLUMN {
                *slot = self.patch_of_col.len() as u32;
                self.patch_of_col.push(k);
            }
        }
    }

    fn release_columns(&mut self) {
        for &k in &self.patch_of_col {
            self.col_of_patch[k as usize] = NO_COLUMN;
        }
    }

    /// Fills the normal equations at the current state; returns (cost, valid temporal, valid
    /// stereo).
    fn linearise(
        &mut self,
        problem: &BaProblem<'_>,
        poses: &[Se3],
        patches: &[PatchState],
        frame_lo: usize,
        span: usize,
    ) -> (f64, usize, usize) {
        let window = problem.optimised_poses.clone();
        let n6 = 6 * window.len();
        let cols = self.patch_of_col.len();
        let intr = problem.intrinsics;
        let cfg = self.config;

        self.depth_hessian.clear();
        self.depth_hessian.resize(cols, 0.0);
        self.depth_gradient.clear();
        self.depth_gradient.resize(cols, 0.0);
        self.pose_depth.clear();
        self.pose_depth.resize(n6 * cols, 0.0);
        self.pose_hessian.clear();
        self.pose_hessian.resize(n6 * n6, 0.0);
        self.pose_gradient.clear();
        self.pose_gradient.resize(n6, 0.0);
        for &p in &self.touched_pairs {
            self.pairs[p as usize] = PairBlock::EMPTY;
        }
        self.touched_pairs.clear();

        let slot = |frame: usize| -> Option<usize> {
            window.contains(&frame).then(|| frame - window.start)
        };
        let (mut cost, mut valid_t, mut valid_s) = (0.0, 0usize, 0usize);
        let (inv_fx, inv_fy) = (1.0 / intr.fx, 1.0 / intr.fy);

        for e in problem.temporal {
            let (i, j) = (e.source_frame as usize, e.target_frame as usize);
            if i == j {
                // T_ii = I: zero Jacobians (§6.4), and the residual does not depend on the state.
                continue;
            }
            let (slot_i, slot_j) = (slot(i), slot(j));
            let pair_index = (i - frame_lo) * span + (j - frame_lo);
            let pair = &mut self.pairs[pair_index];
            if !pair.ready {
                let j_from_i = poses[j] * poses[i].inverse();
                pair.rotation = j_from_i.rotation.matrix();
                pair.translation = j_from_i.translation;
                pair.ready = true;
                self.touched_pairs.push(pair_index as u32);
            }
            let col = self.col_of_patch[e.patch as usize] as usize;
            let patch = &patches[e.patch as usize];
            let d = patch.inv_depth;
            let xi = [
                (patch.centre_px[0] - intr.cx) * inv_fx,
                (patch.centre_px[1] - intr.cy) * inv_fy,
                1.0,
            ];
            let (rot, t) = (&pair.rotation, pair.translation);
            let point = [
                rot[0][0] * xi[0] + rot[0][1] * xi[1] + rot[0][2] + t[0] * d,
                rot[1][0] * xi[0] + rot[1][1] * xi[1] + rot[1][2] + t[1] * d,
                rot[2][0] * xi[0] + rot[2][1] * xi[1] + rot[2][2] + t[2] * d,
                d,
            ];
            let z = point[2];
            let inv_z = 1.0 / z;
            let px = [
                intr.fx * point[0] * inv_z + intr.cx,
                intr.fy * point[1] * inv_z + intr.cy,
            ];
            let r = [e.target_px[0] - px[0], e.target_px[1] - px[1]];
            if !passes_mask(&cfg, &intr, r, z, px) {
                continue;
            }
            valid_t += 1;
            let w = e.weight;
            cost += w[0] * r[0] * r[0] + w[1] * r[1] * r[1];
            let gated_in = (cfg.gate_min_depth_ratio..cfg.gate_max_depth_ratio).contains(&z);
            if !gated_in && cfg.gate == JacobianGate::WholeRow {
                continue;
            }
            let g = if gated_in { inv_z } else { 0.0 };
            let (jj, jz) = point_jacobians(&intr, &point, &t, g);

            self.depth_hessian[col] += w[0] * jz[0] * jz[0] + w[1] * jz[1] * jz[1];
            self.depth_gradient[col] += w[0] * r[0] * jz[0] + w[1] * r[1] * jz[1];
            if slot_i.is_none() && slot_j.is_none() {
                continue;
            }
            let (a0, a1) = (w[0] * jz[0], w[1] * jz[1]);
            let mut e_j = [0.0; 6];
            let (b0, b1) = (w[0] * r[0], w[1] * r[1]);
            for c in 0..6 {
                e_j[c] = a0 * jj[0][c] + a1 * jj[1][c];
                pair.gradient[c] += b0 * jj[0][c] + b1 * jj[1][c];
                let (wj0, wj1) = (w[0] * jj[0][c], w[1] * jj[1][c]);
                // The full block (not a triangle): 6-wide rows vectorise, a triangle does not.
                for c2 in 0..6 {
                    pair.hessian[c][c2] += wj0 * jj[0][c2] + wj1 * jj[1][c2];
                }
            }
            if let Some(sj) = slot_j {
                let dst = &mut self.pose_depth[col * n6 + 6 * sj..][..6];
                for c in 0..6 {
                    dst[c] += e_j[c];
                }
            }
            if let Some(si) = slot_i {
                let e_i = row_times_adjoint(rot, t, &e_j);
                let dst = &mut self.pose_depth[col * n6 + 6 * si..][..6];
                for c in 0..6 {
                    dst[c] -= e_i[c];
                }
            }
        }

        // Pair blocks → pose blocks, with Ji = Jj · Adj(T_ij) (row form), A = Adj(T_ij):
        // B_jj += H, B_ii += Aᵀ H A, B_ij −= Aᵀ H, B_ji −= H A, v_j += g, v_i −= Aᵀ g.
        for &p in &self.touched_pairs {
            let p = p as usize;
            let (i, j) = (frame_lo + p / span, frame_lo + p % span);
            let (slot_i, slot_j) = (slot(i), slot(j));
            if slot_i.is_none() && slot_j.is_none() {
                continue;
            }
            let pair = &self.pairs[p];
            let (h, g) = (&pair.hessian, &pair.gradient);
            let b = &mut self.pose_hessian;
            let v = &mut self.pose_gradient;
            // H A: row c of H times A.
            let mut h_a = [[0.0; 6]; 6];
            for c in 0..6 {
                h_a[c] = row_times_adjoint(&pair.rotation, pair.translation, &h[c]);
            }
            if let Some(sj) = slot_j {
                for c in 0..6 {
                    v[6 * sj + c] += g[c];
                    for c2 in 0..6 {
                        b[(6 * sj + c2) * n6 + 6 * sj + c] += h[c][c2];
                    }
                }
            }
            if let Some(si) = slot_i {
                let at_g = row_times_adjoint(&pair.rotation, pair.translation, g);
                // Aᵀ H A = (Aᵀ (H A)); column c2 of H A, transposed, times A gives row c2 of it.
                for c2 in 0..6 {
                    let col = [
                        h_a[0][c2], h_a[1][c2], h_a[2][c2], h_a[3][c2], h_a[4][c2], h_a[5][c2],
                    ];
                    let row = row_times_adjoint(&pair.rotation, pair.translation, &col);
                    // row[c] = (Aᵀ H A)[c][c2]
                    for c in 0..6 {
                        b[(6 * si + c2) * n6 + 6 * si + c] += row[c];
                    }
                }
                for c in 0..6 {
                    v[6 * si + c] -= at_g[c];
                }
                if let Some(sj) = slot_j {
                    for c in 0..6 {
                        for c2 in 0..6 {
                            // B_ji[c][c2] −= (H A)[c][c2]; B_ij is its transpose.
                            b[(6 * si + c2) * n6 + 6 * sj + c] -= h_a[c][c2];
                            b[(6 * sj + c) * n6 + 6 * si + c2] -= h_a[c][c2];
                        }
                    }
                }
            }
        }

        // Stereo rows: depth only (§9.3).
        let rig = problem.cam_right_from_cam_left;
        for e in problem.stereo {
            let col = self.col_of_patch[e.patch as usize] as usize;
            let patch = &patches[e.patch as usize];
            let point = rig.act_homogeneous(intr.unproject(patch.centre_px, patch.inv_depth));
            let z = point[2];
            let px = [
                intr.fx * point[0] / z + intr.cx,
                intr.fy * point[1] / z + intr.cy,
            ];
            let r = [e.target_px[0] - px[0], e.target_px[1] - px[1]];
            if !passes_mask(&cfg, &intr, r, z, px) {
                continue;
            }
            valid_s += 1;
            let w = match cfg.stereo_weighting {
                StereoWeighting::DoubledY => [2.0 * e.weight[1]; 2],
                StereoWeighting::PerAxis => e.weight,
            };
            cost += w[0] * r[0] * r[0] + w[1] * r[1] * r[1];
            let gated_in = (cfg.gate_min_depth_ratio..cfg.gate_max_depth_ratio).contains(&z);
            let g = if gated_in { 1.0 / z } else { 0.0 };
            let (_, jz) = point_jacobians(&intr, &point, &rig.translation, g);
            self.depth_hessian[col] += w[0] * jz[0] * jz[0] + w[1] * jz[1] * jz[1];
            self.depth_gradient[col] += w[0] * r[0] * jz[0] + w[1] * r[1] * jz[1];
        }
        (cost, valid_t, valid_s)
    }

    /// Schur complement, damping, Cholesky, back-substitution into `pose_gradient` (Δξ) and
    /// `depth_step` (Δd).
    fn solve_reduced(&mut self, n6: usize, cols: usize, iteration: usize) -> Result<(), BaOutcome> {
        let cfg = self.config;
        self.sqrt_q.clear();
        self.depth_step.clear();
        for c in 0..cols {
            let q = 1.0 / (self.depth_hessian[c] + cfg.depth_damping);
            self.sqrt_q.push(q.sqrt());
            // Δd starts as Q ⊙ u; the pose part is subtracted below.
            self.depth_step.push(q * self.depth_gradient[c]);
        }
        if n6 > 0 {
            // F = E diag(√Q) in place; S = B − F Fᵀ; y = v − F (√Q ⊙ u).
            for c in 0..cols {
                let s = self.sqrt_q[c];
                for v in &mut self.pose_depth[c * n6..(c + 1) * n6] {
                    *v *= s;
                }
                // Reuse depth_gradient as √Q ⊙ u (u itself is no longer needed).
                self.depth_gradient[c] *= s;
            }
            let f = MatRef::from_column_major_slice(&self.pose_depth, n6, cols);
            let su = MatRef::from_column_major_slice(&self.depth_gradient, cols, 1);
            let mut s = MatMut::from_column_major_slice_mut(&mut self.pose_hessian, n6, n6);
            matmul(s.rb_mut(), Accum::Add, f, f.transpose(), -1.0, Par::Seq);
            let mut y = MatMut::from_column_major_slice_mut(&mut self.pose_gradient, n6, 1);
            matmul(y.rb_mut(), Accum::Add, f, su, -1.0, Par::Seq);
            for d in 0..n6 {
                let sii = s[(d, d)];
                s[(d, d)] = sii + cfg.pose_damping_relative * sii + cfg.pose_damping_absolute;
            }
            let stack = MemStack::new(&mut self.stack);
            if let Err(faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index }) =
                cholesky_in_place(
                    s.rb_mut(),
                    Default::default(),
                    Par::Seq,
                    stack,
                    Default::default(),
                )
            {
                return Err(BaOutcome::CholeskyFailed {
                    iteration,
                    pivot: index,
                });
            }
            solve_in_place(s.rb(), y.rb_mut(), Par::Seq, stack);
            // Δd = Q ⊙ (u − Eᵀ Δξ) = Q ⊙ u − √Q ⊙ (Fᵀ Δξ).
            for c in 0..cols {
                let fc = &self.pose_depth[c * n6..(c + 1) * n6];
                let dot: f64 = fc.iter().zip(&self.pose_gradient).map(|(a, b)| a * b).sum();
                self.depth_step[c] -= self.sqrt_q[c] * dot;
            }
        }
        let finite = self.pose_gradient[..n6].iter().all(|v| v.is_finite())
            && self.depth_step.iter().all(|v| v.is_finite());
        if !finite {
            return Err(BaOutcome::NonFinite { iteration });
        }
        Ok(())
    }

    fn apply_step(&self, window: Range<usize>, poses: &mut [Se3], patches: &mut [PatchState]) {
        let cfg = &self.config;
        for (s, t) in window.enumerate() {
            let v = &self.pose_gradient[6 * s..6 * s + 6];
            poses[t] = poses[t].retract_left([v[0], v[1], v[2], v[3], v[4], v[5]]);
        }
        for (c, &k) in self.patch_of_col.iter().enumerate() {
            let p = &mut patches[k as usize];
            let mut d = p.inv_depth + self.depth_step[c];
            if d > cfg.inv_depth_reset_above {
                d = cfg.inv_depth_reset_to;
            }
            p.inv_depth = d.max(cfg.min_inv_depth);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::se3::tests::se3_distance;
    use crate::track::synthetic::{SyntheticConfig, SyntheticProblem};

    fn config(iterations: usize) -> BaConfig {
        BaConfig {
            iterations,
            ..BaConfig::default()
        }
    }

    /// (max pose error over the window, max relative inverse-depth error over live patches).
    fn errors(p: &SyntheticProblem, poses: &[Se3], patches: &[PatchState]) -> (f64, f64) {
        let pose_err = p
            .optimised_poses
            .clone()
            .map(|t| se3_distance(&poses[t], &p.true_cam_from_world[t]))
            .fold(0.0, f64::max);
        let depth_err = p
            .stereo
            .iter()
            .map(|e| {
                let k = e.patch as usize;
                (patches[k].inv_depth / p.true_patches[k].inv_depth - 1.0).abs()
            })
            .fold(0.0, f64::max);
        (pose_err, depth_err)
    }

    fn run(
        p: &SyntheticProblem,
        problem: &BaProblem<'_>,
        cfg: BaConfig,
        seed: u64,
    ) -> (Vec<Se3>, Vec<PatchState>, BaReport) {
        let (mut poses, mut patches) = p.perturbed_state(seed, 0.03, 0.01, 0.2);
        let mut ba = BundleAdjuster::new(cfg);
        let report = ba.solve(problem, &mut poses, &mut patches).unwrap();
        (poses, patches, report)
    }

    #[test]
    fn recovers_a_noise_free_problem_exactly() {
        let p = SyntheticProblem::generate(&SyntheticConfig::dsec(7));
        let (start_poses, start_patches) = p.perturbed_state(11, 0.03, 0.01, 0.2);
        let (e0, d0) = errors(&p, &start_poses, &start_patches);
        assert!(e0 > 1e-2 && d0 > 0.2, "the start must be far: {e0} {d0}");
        let (poses, patches, report) = run(&p, &p.problem(), config(12), 11);
        let (e, d) = errors(&p, &poses, &patches);
        assert_eq!(report.outcome, BaOutcome::Solved);
        assert!(
            e < 1e-6 && d < 1e-6,
            "pose error {e}, inverse-depth error {d}"
        );
        assert!(
            report.last_cost < 1e-12 * report.initial_cost.max(1.0),
            "{report:?}"
        );
    }

    #[test]
    fn reference_config_recovers_too_and_two_iterations_make_progress() {
        let p = SyntheticProblem::generate(&SyntheticConfig::dsec(8));
        let (poses, patches, _) = run(
            &p,
            &p.problem(),
            BaConfig {
                iterations: 12,
                ..BaConfig::reference()
            },
            3,
        );
        let (e, d) = errors(&p, &poses, &patches);
        assert!(
            e < 1e-6 && d < 1e-6,
            "pose error {e}, inverse-depth error {d}"
        );
        // One tracker update (2 iterations) from the same start must shrink the error a lot.
        let (start_poses, start_patches) = p.perturbed_state(3, 0.03, 0.01, 0.2);
        let (e0, d0) = errors(&p, &start_poses, &start_patches);
        let (poses, patches, report) = run(&p, &p.problem(), BaConfig::reference(), 3);
        let (e2, d2) = errors(&p, &poses, &patches);
        assert_eq!(report.iterations_applied, 2);
        assert!(e2 < 0.1 * e0 && d2 < 0.1 * d0, "{e0}→{e2}, {d0}→{d2}");
    }

    #[test]
    fn noise_gives_a_bounded_error() {
        let cfg = SyntheticConfig {
            pixel_noise_px: 0.5,
            ..SyntheticConfig::dsec(21)
        };
        let p = SyntheticProblem::generate(&cfg);
        let (poses, patches, report) = run(&p, &p.problem(), config(12), 5);
        let (e, d) = errors(&p, &poses, &patches);
        eprintln!("noise 0.5 px: pose error {e:.3e}, inverse-depth error {d:.3e}");
        assert_eq!(report.outcome, BaOutcome::Solved);
        // Measured with this seed: see the report; bounds leave a ×3 margin.
        assert!(
            e < NOISE_POSE_BOUND && d < NOISE_DEPTH_BOUND,
            "pose error {e}, depth error {d}"
        );
    }
    // Measured (seed 21, σ = 0.5 px): 1.03e-2 pose, 0.18 inverse depth (the farthest patches,
    // ≈ 4 px of disparity, dominate).
    const NOISE_POSE_BOUND: f64 = 3e-2;
    const NOISE_DEPTH_BOUND: f64 = 0.5;

    #[test]
    fn low_weight_outliers_barely_move_the_solution() {
        let mut p = SyntheticProblem::generate(&SyntheticConfig::dsec(31));
        // Every 50th non-self edge is off by 20–40 px (inside the 128 px gate) with weight 0.01.
        let mut outliers = 0;
        for (n, e) in p.temporal.iter_mut().enumerate() {
            if e.source_frame != e.target_frame && n % 50 == 0 {
                e.target_px[0] += 20.0 + (n % 7) as f64 * 3.0;
                e.target_px[1] -= 10.0 + (n % 5) as f64 * 2.0;
                e.weight = [0.01, 0.01];
                outliers += 1;
            }
        }
        assert!(outliers > 200);
        let (poses, patches, _) = run(&p, &p.problem(), config(12), 9);
        let (e, d) = errors(&p, &poses, &patches);
        eprintln!("{outliers} outliers: pose error {e:.3e}, inverse-depth error {d:.3e}");
        assert!(
            e < OUTLIER_POSE_BOUND && d < OUTLIER_DEPTH_BOUND,
            "pose error {e}, depth error {d}"
        );
        // The low weights are what protects the solution: at full weight the same outliers hurt.
        for e in p.temporal.iter_mut().filter(|e| e.weight == [0.01, 0.01]) {
            e.weight = [1.0, 1.0];
        }
        let (poses, patches, _) = run(&p, &p.problem(), config(12), 9);
        let (e_full, d_full) = errors(&p, &poses, &patches);
        eprintln!(
            "same outliers at weight 1: pose error {e_full:.3e}, inverse-depth error {d_full:.3e}"
        );
        assert!(e_full > 5.0 * e && d_full > 2.0 * d, "{e_full} {d_full}");
    }
    // Measured (seed 31, 315 outliers): 7.6e-4 pose, 2.8e-2 inverse depth; ×3 margin.
    const OUTLIER_POSE_BOUND: f64 = 2.5e-3;
    const OUTLIER_DEPTH_BOUND: f64 = 0.1;

    #[test]
    fn fixed_poses_stay_put() {
        let p = SyntheticProblem::generate(&SyntheticConfig::dsec(41));
        let (mut poses, mut patches) = p.perturbed_state(2, 0.03, 0.01, 0.2);
        // Perturb a fixed pose too: BA must leave it exactly as given.
        poses[12] = poses[12].retract_left([0.01, 0.0, 0.0, 0.0, 0.002, 0.0]);
        let before = poses.clone();
        let mut ba = BundleAdjuster::new(config(2));
        ba.solve(&p.problem(), &mut poses, &mut patches).unwrap();
        for t in 0..poses.len() {
            if p.optimised_poses.contains(&t) {
                assert_ne!(poses[t], before[t], "pose {t} should move");
            } else {
                assert_eq!(poses[t], before[t], "fixed pose {t} moved");
            }
        }
    }

    /// Scale of the recovered trajectory: |t(first free → last)| over the truth's, with only the
    /// oldest pose of the graph fixed so that the stereo rows alone set the metric scale.
    fn recovered_scale(rig: Se3) -> (f64, f64) {
        let p = SyntheticProblem::generate(&SyntheticConfig::dsec(51));
        let oldest = p
            .temporal
            .iter()
            .map(|e| e.source_frame.min(e.target_frame))
            .min()
            .unwrap() as usize;
        let n = p.true_cam_from_world.len();
        let problem = BaProblem {
            cam_right_from_cam_left: rig,
            optimised_poses: oldest + 1..n,
            ..p.problem()
        };
        let (mut poses, mut patches) = p.perturbed_state(4, 0.01, 0.003, 0.1);
        let mut ba = BundleAdjuster::new(config(30));
        ba.solve(&problem, &mut poses, &mut patches).unwrap();
        let rel = |ps: &[Se3]| {
            let t = (ps[n - 1] * ps[oldest].inverse()).translation;
            (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt()
        };
        let depth_ratio = p
            .stereo
            .iter()
            .map(|e| {
                patches[e.patch as usize].inv_depth / p.true_patches[e.patch as usize].inv_depth
            })
            .sum::<f64>()
            / p.stereo.len() as f64;
        (rel(&poses) / rel(&p.true_cam_from_world), depth_ratio)
    }

    #[test]
    fn the_baseline_sets_the_metric_scale() {
        let (scale, depth) = recovered_scale(BaProblem::rectified_rig(0.599));
        assert!(
            (scale - 1.0).abs() < 1e-6 && (depth - 1.0).abs() < 1e-6,
            "{scale} {depth}"
        );
        // Half the baseline: the same disparities mean half the depth, so half the trajectory.
        let (scale, depth) = recovered_scale(BaProblem::rectified_rig(0.599 / 2.0));
        assert!(
            (scale - 0.5).abs() < 0.02 && (depth - 2.0).abs() < 0.05,
            "{scale} {depth}"
        );
        // Swapped sign (right camera on the left): no positive depth explains the disparities.
        let (scale, depth) = recovered_scale(BaProblem::rectified_rig(-0.599));
        eprintln!("swapped stereo sign: scale {scale:.3}, mean inverse-depth ratio {depth:.3}");
        assert!(
            (scale - 1.0).abs() > 0.3 || (depth - 1.0).abs() > 0.3,
            "{scale} {depth}"
        );
    }

    #[test]
    fn assembled_normal_equations_match_a_dense_assembly() {
        // Checks the pair-block / adjoint bookkeeping against the plain J^T W J of the
        // per-pixel Jacobians of project.rs (themselves checked against central differences).
        use crate::track::project::reproject_with_jacobians;
        let cfg = SyntheticConfig {
            frames: 14,
            patches_per_frame: 3,
            pixel_noise_px: 0.7,
            ..SyntheticConfig::dsec(61)
        };
        let p = SyntheticProblem::generate(&cfg);
        let (poses, patches) = p.perturbed_state(5, 0.02, 0.01, 0.2);
        let problem = p.problem();
        let mut ba = BundleAdjuster::new(config(1));
        let (lo, span) = ba.prepare(&problem, poses.len(), patches.len()).unwrap();
        ba.linearise(&problem, &poses, &patches, lo, span);

        let w0 = problem.optimised_poses.start;
        let n6 = 6 * problem.optimised_poses.len();
        let cols = ba.patch_of_col.len();
        let dim = n6 + cols;
        let mut h = vec![0.0; dim * dim];
        let mut g = vec![0.0; dim];
        let intr = problem.intrinsics;
        let mut rows = 0;
        for e in problem
            .temporal
            .iter()
            .filter(|e| e.source_frame != e.target_frame)
        {
            let (i, j) = (e.source_frame as usize, e.target_frame as usize);
            let k = e.patch as usize;
            let (proj, jac) = reproject_with_jacobians(
                &intr,
                &poses[i],
                &poses[j],
                None,
                patches[k].centre_px,
                patches[k].inv_depth,
            );
            let r = [
                e.target_px[0] - proj.pixel[0],
                e.target_px[1] - proj.pixel[1],
            ];
            let z = proj.point[2];
            if !passes_mask(&ba.config, &intr, r, z, proj.pixel) || !(0.02..2.0).contains(&z) {
                continue;
            }
            rows += 1;
            for row in 0..2 {
                let mut jrow = vec![0.0; dim];
                for c in 0..6 {
                    if problem.optimised_poses.contains(&i) {
                        jrow[6 * (i - w0) + c] += jac.d_pose_i[row][c];
                    }
                    if problem.optimised_poses.contains(&j) {
                        jrow[6 * (j - w0) + c] += jac.d_pose_j[row][c];
                    }
                }
                jrow[n6 + ba.col_of_patch[k] as usize] = jac.d_inv_depth[row];
                for a in 0..dim {
                    g[a] += e.weight[row] * jrow[a] * r[row];
                    for b in 0..dim {
                        h[a * dim + b] += e.weight[row] * jrow[a] * jrow[b];
                    }
                }
            }
        }
        assert!(rows > 100);
        for e in problem.stereo {
            let k = e.patch as usize;
            let c = n6 + ba.col_of_patch[k] as usize;
            let jz = -intr.fx * cfg.baseline_m;
            let r = e.target_px[0] - (patches[k].centre_px[0] + jz * patches[k].inv_depth);
            let w = 2.0 * e.weight[1];
            h[c * dim + c] += w * jz * jz;
            g[c] += w * jz * r;
        }
        let close = |a: f64, b: f64, what: &str| {
            assert!(
                (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                "{what}: {a} vs {b}"
            );
        };
        for a in 0..n6 {
            close(ba.pose_gradient[a], g[a], "v");
            for b in 0..n6 {
                close(ba.pose_hessian[b * n6 + a], h[a * dim + b], "B");
            }
            for c in 0..cols {
                close(ba.pose_depth[c * n6 + a], h[a * dim + n6 + c], "E");
            }
        }
        for c in 0..cols {
            close(ba.depth_hessian[c], h[(n6 + c) * dim + n6 + c], "C");
            close(ba.depth_gradient[c], g[n6 + c], "u");
        }
    }

    /// One patch on fixed frame 0 seen from frame 1, which stepped back so far that the depth
    /// ratio is 3 (≥ the gate's 2.0); the target is 5 px off.
    fn gated_problem(gate: JacobianGate) -> (Se3, Se3) {
        let intr = SyntheticConfig::dsec(0).intrinsics;
        let poses_true = [Se3::IDENTITY, Se3::from_translation([0.0, 0.0, 4.0])];
        let patch = PatchState {
            centre_px: [60.0, 50.0],
            inv_depth: 0.5,
        };
        let j_from_i = poses_true[1] * poses_true[0].inverse();
        let px =
            crate::track::project::reproject(&intr, &j_from_i, patch.centre_px, patch.inv_depth);
        assert!((px.point[2] - 3.0).abs() < 1e-12);
        let temporal = [TemporalEdge {
            source_frame: 0,
            target_frame: 1,
            patch: 0,
            target_px: [px.pixel[0] + 5.0, px.pixel[1]],
            weight: [1.0, 1.0],
        }];
        let problem = BaProblem {
            intrinsics: intr,
            cam_right_from_cam_left: BaProblem::rectified_rig(0.599),
            temporal: &temporal,
            stereo: &[],
            optimised_poses: 1..2,
        };
        let mut poses = poses_true;
        let mut patches = [patch];
        let mut ba = BundleAdjuster::new(BaConfig {
            gate,
            ..BaConfig::reference()
        });
        let report = ba.solve(&problem, &mut poses, &mut patches).unwrap();
        assert_eq!(report.outcome, BaOutcome::Solved);
        assert_eq!(
            patches[0].inv_depth, 0.5,
            "a gated row has a zero depth Jacobian"
        );
        (poses[1], poses_true[1])
    }

    #[test]
    fn gated_rows_rotate_the_pose_only_in_reference_mode() {
        // Quirk 2: the reference's gated Jacobian keeps (0,0,0,0,fx,0), so the x residual turns
        // pose 1 about its y axis; WholeRow drops the row and nothing moves.
        let (moved, truth) = gated_problem(JacobianGate::Reference);
        let phi = (moved * truth.inverse()).log();
        assert!(phi[4].abs() > 1e-3, "{phi:?}");
        assert!(phi[0].abs() < 1e-12 && phi[1].abs() < 1e-12 && phi[2].abs() < 1e-12);
        let (kept, truth) = gated_problem(JacobianGate::WholeRow);
        assert_eq!(kept, truth);
    }

    #[test]
    fn failed_cholesky_is_an_outcome_and_changes_nothing() {
        let p = SyntheticProblem::generate(&SyntheticConfig::dsec(71));
        let n = p.true_cam_from_world.len();
        // Pose 0 has no edge left in the graph; without damping its block is exactly zero.
        let problem = BaProblem {
            optimised_poses: 0..n,
            ..p.problem()
        };
        let (mut poses, mut patches) = p.perturbed_state(1, 0.01, 0.01, 0.1);
        let (poses0, patches0) = (poses.clone(), patches.clone());
        let cfg = BaConfig {
            pose_damping_absolute: 0.0,
            pose_damping_relative: 0.0,
            ..config(2)
        };
        let report = BundleAdjuster::new(cfg)
            .solve(&problem, &mut poses, &mut patches)
            .unwrap();
        assert!(
            matches!(
                report.outcome,
                BaOutcome::CholeskyFailed { iteration: 0, .. }
            ),
            "{report:?}"
        );
        assert_eq!(report.iterations_applied, 0);
        assert_eq!((poses, patches), (poses0, patches0));
        // The reference's absolute damping makes the same problem solvable (pose 0 stays).
        let (mut poses, mut patches) = p.perturbed_state(1, 0.01, 0.01, 0.1);
        let report = BundleAdjuster::new(config(2))
            .solve(&problem, &mut poses, &mut patches)
            .unwrap();
        assert_eq!(report.outcome, BaOutcome::Solved);
        assert_eq!(poses[0], p.true_cam_from_world[0]);
    }

    #[test]
    fn an_empty_window_refines_depths_only() {
        let p = SyntheticProblem::generate(&SyntheticConfig::dsec(81));
        let problem = BaProblem {
            optimised_poses: 5..5,
            ..p.problem()
        };
        let (_, mut patches) = p.perturbed_state(2, 0.0, 0.0, 0.2);
        let mut poses = p.true_cam_from_world.clone();
        let report = BundleAdjuster::new(config(6))
            .solve(&problem, &mut poses, &mut patches)
            .unwrap();
        assert_eq!(report.outcome, BaOutcome::Solved);
        assert_eq!(poses, p.true_cam_from_world);
        let (_, d) = errors(&p, &poses, &patches);
        assert!(d < 1e-6, "{d}");
    }

    #[test]
    fn bad_indices_are_errors_and_change_nothing() {
        let p = SyntheticProblem::generate(&SyntheticConfig::dsec(91));
        let (mut poses, mut patches) = p.perturbed_state(2, 0.01, 0.01, 0.1);
        let mut ba = BundleAdjuster::new(config(2));
        let short = poses.len() - 1;
        assert!(matches!(
            ba.solve(&p.problem(), &mut poses[..short], &mut patches),
            Err(BaError::FrameOutOfRange { .. } | BaError::WindowOutOfRange { .. })
        ));
        let few = patches.len() - 1;
        assert!(matches!(
            ba.solve(&p.problem(), &mut poses, &mut patches[..few]),
            Err(BaError::PatchOutOfRange { .. })
        ));
        let before = (poses.clone(), patches.clone());
        let problem = BaProblem {
            optimised_poses: 3..99,
            ..p.problem()
        };
        assert!(matches!(
            ba.solve(&problem, &mut poses, &mut patches),
            Err(BaError::WindowOutOfRange {
                start: 3,
                end: 99,
                ..
            })
        ));
        assert_eq!((poses, patches), before);
        // The solver is still usable afterwards (its column map was left clean).
        let report = ba
            .solve(&p.problem(), &mut before.0.clone(), &mut before.1.clone())
            .unwrap();
        assert_eq!(report.outcome, BaOutcome::Solved);
    }

    #[test]
    fn non_finite_weights_are_an_outcome_not_a_panic() {
        let mut p = SyntheticProblem::generate(&SyntheticConfig::dsec(101));
        let victim = p
            .temporal
            .iter()
            .position(|e| {
                e.source_frame != e.target_frame
                    && e.target_frame as usize == p.optimised_poses.end - 1
            })
            .unwrap();
        p.temporal[victim].weight = [f64::INFINITY, 1.0];
        let (mut poses, mut patches) = p.perturbed_state(3, 0.01, 0.01, 0.1);
        let before = (poses.clone(), patches.clone());
        let report = BundleAdjuster::new(config(2))
            .solve(&p.problem(), &mut poses, &mut patches)
            .unwrap();
        assert!(
            matches!(
                report.outcome,
                BaOutcome::NonFinite { iteration: 0 }
                    | BaOutcome::CholeskyFailed { iteration: 0, .. }
            ),
            "{report:?}"
        );
        assert_eq!((poses, patches), before);
    }

    #[test]
    fn the_solver_can_move_to_the_tracker_thread() {
        fn assert_send<T: Send>() {}
        assert_send::<BundleAdjuster>();
    }
}
