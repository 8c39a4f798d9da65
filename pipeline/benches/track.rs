//! Tracker overhead per frame, network excluded: `Tracker::step` at the DSEC configuration
//! (tracker.md §4.2: M = 96, RW = OW = r = 10, SEARCH_RANGE = 100; 640×480 voxel grids) with a
//! front end that answers in O(1) per edge (constant corrections and confidences, block-matching
//! scores peaking at a fixed disparity). `KEYFRAME_THRESH = 0` so no keyframe is ever removed and
//! the graph stays at its largest size (15,744 temporal edges, §6.4). A step then costs: voxel
//! checks and `std` normalisation of both grids, reprojection of every edge's 9 pixels, stereo
//! association of 96 patches × 100 candidates, the BA call (2 iterations), keyframe test,
//! edge removal, retirement and history. Peer in the same run: the BA call alone on the same
//! size of problem (`track::synthetic`, as in the `ba` bench).
//!
//! Before timing, the binary checks that a steady-state step does not allocate (a counting
//! global allocator; this bench is its own binary) and panics if it does.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use pipeline::track::synthetic::{SyntheticConfig, SyntheticProblem};
use pipeline::track::{
    BaConfig, BundleAdjuster, EdgeRef, FeatureGrid, FrontEnd, FrontEndError, Intrinsics, PatchRef,
    StampedPose, StateSet, StereoGeometry, Tracker, TrackerConfig,
};

#[path = "../../tests/common/counting_alloc.rs"]
mod counting_alloc;

#[global_allocator]
static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;

/// O(1)-per-edge answers: a constant 2.5 px correction (passes the motion probe), confidence
/// 0.5, and block-matching scores peaking at a 2 px disparity.
struct Constant {
    m: usize,
    x: u32,
}

impl FrontEnd for Constant {
    fn prepare(
        &mut self,
        width: usize,
        height: usize,
        m: usize,
        _slots: usize,
    ) -> Result<FeatureGrid, FrontEndError> {
        self.m = m;
        Ok(FeatureGrid {
            h: height / 4,
            w: width / 4,
            hidden_dim: 0,
        })
    }
    fn encode_left(
        &mut self,
        _slot: u32,
        _t: i64,
        _v: &[f32],
        centres: &mut [[f32; 2]],
    ) -> Result<(), FrontEndError> {
        for (p, c) in centres.iter_mut().enumerate().take(self.m) {
            self.x = self.x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            *c = [
                (10 + (self.x >> 8) % 140) as f32,
                (10 + (p as u32 * 7) % 100) as f32,
            ];
        }
        Ok(())
    }
    fn encode_right(&mut self, _slot: u32, _v: &[f32]) -> Result<(), FrontEndError> {
        Ok(())
    }
    fn remap_states(&mut self, _set: StateSet, _map: &[u32]) -> Result<(), FrontEndError> {
        Ok(()) // No recurrent state (hidden_dim 0).
    }
    fn update(
        &mut self,
        _set: StateSet,
        _e: &[EdgeRef],
        _c: &[f32],
        delta: &mut [f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError> {
        for d in delta.chunks_exact_mut(2) {
            d[0] = 2.5;
            d[1] = 0.0;
        }
        weight.fill(0.5);
        Ok(())
    }
    fn stereo_scores(
        &mut self,
        patches: &[PatchRef],
        offsets: &[f32],
        scores: &mut [f32],
    ) -> Result<(), FrontEndError> {
        for row in scores[..patches.len() * offsets.len()].chunks_exact_mut(offsets.len()) {
            for (s, o) in row.iter_mut().zip(offsets) {
                *s = -(o - 2.0).abs();
            }
        }
        Ok(())
    }
    fn stereo_refine(
        &mut self,
        _p: &[PatchRef],
        _first_row: usize,
        _c: &[f32],
        weight: &mut [f32],
    ) -> Result<(), FrontEndError> {
        weight.fill(0.5);
        Ok(())
    }
}

fn track(c: &mut Criterion) {
    let (w, h) = (640usize, 480usize);
    let intr = Intrinsics {
        fx: 536.0,
        fy: 536.0,
        cx: 336.25,
        cy: 222.25,
    };
    let geometry = StereoGeometry {
        left: intr,
        right: intr,
        baseline_m: 0.599,
        width: w,
        height: h,
    };
    let config = TrackerConfig {
        keyframe_thresh: 0.0,
        ..TrackerConfig::preset("dsec").unwrap()
    };
    let mut tr = Tracker::new(config, geometry, Constant { m: 0, x: 1 }).unwrap();
    let voxels: Vec<f32> = (0..5 * w * h)
        .map(|i| {
            if i % 5 == 0 {
                (i % 13) as f32 - 6.0
            } else {
                0.0
            }
        })
        .collect();
    let mut t_us = 0i64;
    let mut sink: Vec<StampedPose> = Vec::with_capacity(1024);
    let mut step = |tr: &mut Tracker<Constant>, sink: &mut Vec<StampedPose>| {
        t_us += 100_000;
        let r = tr.step(t_us, &voxels, &voxels).unwrap();
        sink.clear();
        tr.drain_final(sink);
        r
    };
    // Fill the window (8 init frames, then RW + r frames until retirement starts).
    for _ in 0..40 {
        step(&mut tr, &mut sink);
    }
    let r = step(&mut tr, &mut sink);
    assert!(r.initialised && !r.lost);
    println!(
        "steady state: {} keyframes, {} temporal edges; stage µs of one step: voxels {}, encoders {}, update {}, BA {}, total {}",
        r.keyframes,
        r.edges,
        r.timings.voxels_us,
        r.timings.encoders_us,
        r.timings.update_us,
        r.timings.ba_us,
        r.timings.total_us
    );
    let before = counting_alloc::allocations();
    for _ in 0..5 {
        step(&mut tr, &mut sink);
    }
    assert_eq!(
        counting_alloc::allocations(),
        before,
        "a steady-state tracker step allocated"
    );

    let mut g = c.benchmark_group("track_dsec");
    g.bench_function("step_without_network", |b| {
        b.iter(|| black_box(step(&mut tr, &mut sink)))
    });

    // Peer: one BA call on a problem of the same size.
    let p = SyntheticProblem::generate(&SyntheticConfig {
        pixel_noise_px: 0.5,
        ..SyntheticConfig::dsec(2026)
    });
    let problem = p.problem();
    let (poses0, patches0) = p.perturbed_state(7, 0.03, 0.01, 0.2);
    let (mut poses, mut patches) = (poses0.clone(), patches0.clone());
    let mut solver = BundleAdjuster::new(BaConfig::default());
    g.bench_function("peer_ba_call_only", |b| {
        b.iter(|| {
            poses.copy_from_slice(&poses0);
            patches.copy_from_slice(&patches0);
            black_box(solver.solve(&problem, &mut poses, &mut patches).unwrap())
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4));
    targets = track
}
criterion_main!(benches);
