//! GPU against CPU backend, module by module, in one run on one machine (official network sizes,
//! random weights): `cargo run --release -p pipeline-gpu --example backend_timing -- [H W] [ROUNDS]`.
//!
//! Each round times every module once on each backend (alternating, so both see the same load)
//! and the best round is printed. The GPU side includes its uploads and read-backs: the voxel
//! grid up and the score map down for the left frame; hidden state, context and edge arrays up
//! and hidden state and heads down for the update (the correlation stays on the device in
//! `corr+update`). Prints the adapter; a software one (lavapipe) measures a CPU rasteriser, not a
//! GPU.

use std::time::Instant;

use pipeline::net::{
    CORR_FEATURES, CorrEdge, CorrPyramid, DevoNet, Edges, FrameFeatures, FrameScratch, NetDims,
    SplitMix64, StateDict, Threads, Uniforms, UpdateOut, UpdateScratch, correlation,
};
use pipeline_gpu::{GpuConfig, GpuEngine};

const EDGES: usize = 1000;
const RING: usize = 10;
const PATCHES: usize = 96;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let (h, w) = match args[..] {
        [h, w, ..] => (h, w),
        _ => (480, 640),
    };
    let rounds = args.get(2).copied().unwrap_or(3).max(1);
    let sd = StateDict::random(NetDims::OFFICIAL, 7);
    let net = DevoNet::from_state_dict(&sd)?;
    let cfg = GpuConfig {
        height: h,
        width: w,
        ring: RING,
        max_patches: RING * PATCHES,
        max_new_patches: PATCHES,
        max_edges: EDGES,
    };
    let mut gpu = GpuEngine::new(&sd, cfg)?;
    let a = gpu.adapter().clone();
    println!(
        "adapter: {} ({}, {}, driver {})",
        a.name, a.backend, a.device_type, a.driver
    );
    println!("input {h}×{w}, {EDGES} edges, {rounds} rounds, best round shown");

    let mut r = SplitMix64(3);
    let v: Vec<f32> = (0..5 * h * w)
        .map(|_| {
            if r.next_uniform() < 0.2 {
                (r.next_uniform() as f32 - 0.5) * 4.0
            } else {
                0.0
            }
        })
        .collect();
    let (fh, fw) = net.feature_size(h, w).ok_or("input too small")?;
    let (cf, d) = (NetDims::OFFICIAL.dim_fnet, NetDims::OFFICIAL.dim_inet);
    let fmaps: Vec<Vec<f32>> = (0..RING)
        .map(|_| {
            (0..cf * fh * fw)
                .map(|_| r.next_uniform() as f32 - 0.5)
                .collect()
        })
        .collect();
    let pyrs: Vec<CorrPyramid> = fmaps
        .iter()
        .map(|f| {
            let mut p = CorrPyramid::new(cf, fh, fw);
            p.build(f);
            p
        })
        .collect();
    let refs: Vec<&CorrPyramid> = pyrs.iter().collect();
    let npatch = RING * PATCHES;
    let gmap: Vec<f32> = (0..npatch * 9 * cf)
        .map(|_| r.next_uniform() as f32 - 0.5)
        .collect();
    for (i, f) in fmaps.iter().enumerate() {
        gpu.load_fmap(i, f)?;
    }
    gpu.load_patches(0, &gmap)?;
    let edges: Vec<CorrEdge> = (0..EDGES)
        .map(|i| CorrEdge {
            patch: (i * 7) % npatch,
            frame: i % RING,
        })
        .collect();
    let coords: Vec<f32> = (0..EDGES * 18)
        .map(|i| r.next_uniform() as f32 * if (i / 9) % 2 == 0 { fw } else { fh } as f32)
        .collect();
    let ii: Vec<i64> = edges.iter().map(|e| (e.patch / PATCHES) as i64).collect();
    let jj: Vec<i64> = edges.iter().map(|e| e.frame as i64).collect();
    let kk: Vec<i64> = edges.iter().map(|e| e.patch as i64).collect();
    let edg = Edges {
        ii: &ii,
        jj: &jj,
        kk: &kk,
    };
    let inp: Vec<f32> = (0..EDGES * d)
        .map(|_| r.next_uniform() as f32 - 0.5)
        .collect();
    let corr: Vec<f32> = (0..EDGES * CORR_FEATURES)
        .map(|_| r.next_uniform() as f32 - 0.5)
        .collect();

    let mut fs = FrameScratch::new(Threads::All);
    let mut feats = FrameFeatures::default();
    let mut fmap = Vec::new();
    let mut scores = Vec::new();
    let mut cout = vec![0.0; EDGES * CORR_FEATURES];
    let mut hidden = vec![0.0; EDGES * d];
    let (mut delta, mut weight) = (vec![0.0; 2 * EDGES], vec![0.0; 2 * EDGES]);
    let mut us = UpdateScratch::new(EDGES, d, Threads::All);

    let names = [
        "fnet (right frame)",
        "fnet+inet+scorer (left frame)",
        "correlation, 1,000 edges",
        "update, 1,000 edges",
        "corr+update, 1,000 edges",
    ];
    let mut best = [[f64::INFINITY; 2]; 5];
    let time = |f: &mut dyn FnMut() -> Result<(), Box<dyn std::error::Error>>| -> Result<f64, Box<dyn std::error::Error>> {
        let t = Instant::now();
        f()?;
        Ok(t.elapsed().as_secs_f64() * 1e3)
    };
    // One untimed warm-up round (first dispatches compile or page in on some drivers).
    for round in 0..=rounds {
        let t = [
            [
                time(&mut || Ok(net.run_fnet(&v, h, w, &mut fs, &mut fmap)?))?,
                time(&mut || Ok(gpu.encode_frame(&v, false, 0, &mut scores)?))?,
            ],
            [
                time(&mut || Ok(net.encode(&v, h, w, true, &mut fs, &mut feats)?))?,
                time(&mut || Ok(gpu.encode_frame(&v, true, 0, &mut scores)?))?,
            ],
            [
                time(&mut || {
                    correlation(&gmap, &refs, &edges, &coords, &mut cout);
                    Ok(())
                })?,
                time(&mut || Ok(gpu.correlation(&edges, &coords, &mut cout)?))?,
            ],
            [
                time(&mut || {
                    hidden.fill(0.0);
                    Ok(net.update().forward(
                        &mut hidden,
                        &inp,
                        &corr,
                        edg,
                        UpdateOut {
                            delta: &mut delta,
                            weight: &mut weight,
                        },
                        &mut us,
                    )?)
                })?,
                time(&mut || {
                    hidden.fill(0.0);
                    Ok(gpu.update(&mut hidden, &inp, &corr, edg, &mut delta, &mut weight)?)
                })?,
            ],
            [
                time(&mut || {
                    hidden.fill(0.0);
                    correlation(&gmap, &refs, &edges, &coords, &mut cout);
                    Ok(net.update().forward(
                        &mut hidden,
                        &inp,
                        &cout,
                        edg,
                        UpdateOut {
                            delta: &mut delta,
                            weight: &mut weight,
                        },
                        &mut us,
                    )?)
                })?,
                time(&mut || {
                    hidden.fill(0.0);
                    Ok(gpu.correlate_and_update(
                        &mut hidden,
                        &inp,
                        &edges,
                        &coords,
                        edg,
                        &mut delta,
                        &mut weight,
                    )?)
                })?,
            ],
        ];
        if round > 0 {
            for (b, t) in best.iter_mut().zip(t) {
                b[0] = b[0].min(t[0]);
                b[1] = b[1].min(t[1]);
            }
        }
    }
    println!("| module | CPU (ms) | GPU (ms) | GPU / CPU |");
    println!("| --- | ---: | ---: | ---: |");
    for (n, b) in names.iter().zip(best) {
        println!("| {n} | {:.1} | {:.1} | {:.2}× |", b[0], b[1], b[1] / b[0]);
    }
    Ok(())
}
