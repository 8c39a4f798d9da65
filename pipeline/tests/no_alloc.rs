//! Steady-state network calls do not allocate (style.md §3): after a warm-up call with the same
//! sizes, encoders, scorer, patch selection, patchify, correlation and the update operator run
//! without touching the heap. One test binary of its own: the counting allocator is global.

use pipeline::net::{
    CORR_FEATURES, CorrEdge, CorrPyramid, DevoNet, Edges, FrameFeatures, FrameScratch, NetDims,
    PatchSelector, SplitMix64, StateDict, Threads, UpdateOut, UpdateScratch, correlation,
    correlation_r0, patchify,
};
use pipeline::voxel::{RectifiedEvent, VoxelGrid};

#[path = "../../tests/common/counting_alloc.rs"]
mod counting_alloc;

#[global_allocator]
static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;

#[test]
fn steady_state_network_calls_do_not_allocate() {
    let dims = NetDims {
        bins: 5,
        dim: 8,
        dim_fnet: 16,
        dim_inet: 32,
        corr_dim: 882,
    };
    let net = DevoNet::from_state_dict(&StateDict::random(dims, 3)).unwrap();
    let (h, w) = (64, 96);
    let events: Vec<RectifiedEvent> = (0..2000)
        .map(|i| {
            RectifiedEvent::new(
                i * 20,
                (i * 37 % 960) as f32 * 0.1,
                (i * 53 % 640) as f32 * 0.1,
                events::Polarity::from_bit((i % 3 == 0) as u32),
            )
        })
        .collect();
    let mut grid = VoxelGrid::new(w, h);
    // Single-threaded GEMMs only: faer's rayon-parallel GEMM allocates its job bookkeeping on
    // every call (measured: ~1,300 allocations per step here), so `Threads::All` is not
    // allocation-free.
    for threads in [Threads::Single] {
        let mut scratch = FrameScratch::new(threads);
        let mut feats = FrameFeatures::default();
        let mut sel = PatchSelector::new();
        let m = 16;
        let mut centres = vec![[0.0f32; 2]; m];
        let mut gmap = vec![0.0; m * 9 * 16];
        let mut pyr = CorrPyramid::new(16, h / 4, w / 4);
        let e = 40;
        let (ii, jj): (Vec<i64>, Vec<i64>) = (0..e as i64).map(|i| (i % 3, i % 2)).unzip();
        let kk: Vec<i64> = (0..e as i64).map(|i| i % m as i64).collect();
        let edges: Vec<CorrEdge> = kk
            .iter()
            .map(|&k| CorrEdge {
                patch: k as usize,
                frame: 0,
            })
            .collect();
        let mut coords = vec![0.0f32; e * 18];
        let mut corr = vec![0.0f32; e * CORR_FEATURES];
        let mut corr0 = vec![0.0f32; e * 9];
        let mut hidden = vec![0.0f32; e * 32];
        let inp = vec![0.1f32; e * 32];
        let (mut delta, mut weight) = (vec![0.0; 2 * e], vec![0.0; 2 * e]);
        let mut us = UpdateScratch::new(e, 32, threads);
        let mut step = |seed: u64| {
            grid.rebuild(&events, 50_000, 0);
            grid.normalize_std();
            net.encode(grid.data(), h, w, true, &mut scratch, &mut feats)
                .unwrap();
            sel.select(
                &feats.scores,
                feats.sh,
                feats.sw,
                m,
                &mut SplitMix64(seed),
                &mut centres,
            )
            .unwrap();
            patchify(
                &feats.fmap,
                16,
                feats.h,
                feats.w,
                &centres,
                1,
                true,
                &mut gmap,
            );
            pyr.build(&feats.fmap);
            for (i, c) in coords.iter_mut().enumerate() {
                *c = (i % 18) as f32 * 0.7 + 1.3;
            }
            correlation(&gmap, &[&pyr], &edges, &coords, &mut corr);
            correlation_r0(&gmap, &[&pyr], &edges, &coords, &mut corr0);
            net.update()
                .forward(
                    &mut hidden,
                    &inp,
                    &corr,
                    Edges {
                        ii: &ii,
                        jj: &jj,
                        kk: &kk,
                    },
                    UpdateOut {
                        delta: &mut delta,
                        weight: &mut weight,
                    },
                    &mut us,
                )
                .unwrap();
        };
        step(1);
        step(2);
        let before = counting_alloc::allocations();
        for s in 3..6 {
            step(s);
        }
        assert_eq!(
            counting_alloc::allocations() - before,
            0,
            "{threads:?}: a steady-state call allocated"
        );
    }
    // The lite sizes at 64×128: wide enough for the AVX-512 paths (Winograd, space to depth,
    // and inet's fused chains headed by its stride-2 layers, where the CPU has AVX-512).
    let lite = NetDims {
        bins: 5,
        dim: 16,
        dim_fnet: 32,
        dim_inet: 64,
        corr_dim: 882,
    };
    let net = DevoNet::from_state_dict(&StateDict::random(lite, 5)).unwrap();
    let (h, w) = (64, 128);
    let mut grid = VoxelGrid::new(w, h);
    let mut scratch = FrameScratch::new(Threads::Single);
    let mut feats = FrameFeatures::default();
    let mut encode = |t0: usize| {
        grid.rebuild(&events[t0..], 50_000, 0);
        grid.normalize_std();
        net.encode(grid.data(), h, w, true, &mut scratch, &mut feats)
            .unwrap();
    };
    encode(0);
    let before = counting_alloc::allocations();
    for t0 in 1..4 {
        encode(t0 * 100);
    }
    assert_eq!(
        counting_alloc::allocations() - before,
        0,
        "lite encoders at 64×128: a steady-state call allocated"
    );
}
