//! GPU against CPU backend in the same run, official network sizes (random weights): the left
//! frame's encoders + scorer, the correlation and one update step per 1,000 edges.
//!
//! The encoder size defaults to 240×320 (software Vulkan runs 640×480 at seconds per frame);
//! `SDEVO_BENCH_SIZE=480x640` sets it. Throughput is FLOP (2 × MAC) for the encoders.
//! Without a GPU adapter only the CPU side runs and a message says so.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pipeline::net::{
    CORR_FEATURES, CorrPyramid, DevoNet, Edges, FrameFeatures, FrameScratch, NetDims, StateDict,
    Threads, UpdateOut, UpdateScratch, correlation,
};
use pipeline_gpu::bench::BenchInputs;
use pipeline_gpu::{GpuConfig, GpuEngine};

const EDGES: usize = 1000;
const RING: usize = 8;
const PATCHES: usize = 96;

fn size() -> (usize, usize) {
    std::env::var("SDEVO_BENCH_SIZE")
        .ok()
        .and_then(|s| {
            let (h, w) = s.split_once('x')?;
            Some((h.parse().ok()?, w.parse().ok()?))
        })
        .unwrap_or((240, 320))
}

fn bench(c: &mut Criterion) {
    let (h, w) = size();
    let sd = StateDict::random(NetDims::OFFICIAL, 7);
    let net = DevoNet::from_state_dict(&sd).unwrap();
    let cfg = GpuConfig {
        height: h,
        width: w,
        ring: RING,
        max_patches: RING * PATCHES,
        max_new_patches: PATCHES,
        max_edges: EDGES,
    };
    let mut gpu = match GpuEngine::new(&sd, cfg) {
        Ok(g) => {
            eprintln!("GPU adapter: {:?}", g.adapter());
            Some(g)
        }
        Err(e) => {
            eprintln!("GPU side skipped: {e}");
            None
        }
    };
    let inputs = BenchInputs::random(&net, h, w, EDGES, RING, PATCHES, 3).unwrap();
    if let Some(e) = gpu.as_mut() {
        inputs.load_into(e).unwrap();
    }
    let BenchInputs {
        voxels: v,
        pyramids: pyrs,
        gmap,
        edges,
        coords,
        ii,
        jj,
        kk,
        inp,
        corr,
        ..
    } = &inputs;
    let [mf, mi, ms] = net.encoder_macs(h, w);
    let mut g = c.benchmark_group(format!("backend_encoders_{h}x{w}"));
    g.sample_size(10)
        .measurement_time(Duration::from_secs(8))
        .warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(2 * (mf + mi + ms)));
    let mut s = FrameScratch::new(Threads::All);
    let mut out = FrameFeatures::default();
    g.bench_function("cpu", |b| {
        b.iter(|| {
            net.encode(black_box(v), h, w, true, &mut s, &mut out)
                .unwrap()
        })
    });
    let mut scores = Vec::new();
    if let Some(e) = gpu.as_mut() {
        g.bench_function("gpu_resident", |b| {
            b.iter(|| e.encode_frame(black_box(v), true, 0, &mut scores).unwrap())
        });
    }
    g.finish();

    // Correlation and update on 1,000 edges over a ring of RING frames.
    let d = NetDims::OFFICIAL.dim_inet;
    let refs: Vec<&CorrPyramid> = pyrs.iter().collect();
    let mut g = c.benchmark_group("backend_corr_1000_edges");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(5))
        .warm_up_time(Duration::from_secs(1));
    let mut out = vec![0.0; EDGES * CORR_FEATURES];
    g.bench_function("cpu", |b| {
        b.iter(|| correlation(gmap, &refs, edges, coords, &mut out))
    });
    if let Some(e) = gpu.as_mut() {
        g.bench_function("gpu_readback", |b| {
            b.iter(|| e.correlation(edges, coords, &mut out).unwrap())
        });
    }
    g.finish();

    let edg = Edges { ii, jj, kk };
    let mut hidden = vec![0.0; EDGES * d];
    let (mut delta, mut weight) = (vec![0.0; 2 * EDGES], vec![0.0; 2 * EDGES]);
    let mut us = UpdateScratch::new(EDGES, d, Threads::All);
    let mut g = c.benchmark_group("backend_update_1000_edges");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(5))
        .warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(
        2 * net.update().macs(EDGES, 2 * EDGES / 4),
    ));
    g.bench_function("cpu", |b| {
        b.iter(|| {
            hidden.fill(0.0);
            net.update()
                .forward(
                    &mut hidden,
                    inp,
                    corr,
                    edg,
                    UpdateOut {
                        delta: &mut delta,
                        weight: &mut weight,
                    },
                    &mut us,
                )
                .unwrap()
        })
    });
    if let Some(e) = gpu.as_mut() {
        g.bench_function("gpu", |b| {
            b.iter(|| {
                hidden.fill(0.0);
                e.update(&mut hidden, inp, corr, edg, &mut delta, &mut weight)
                    .unwrap()
            })
        });
        g.bench_function("gpu_correlate_and_update", |b| {
            b.iter(|| {
                hidden.fill(0.0);
                e.correlate_and_update(
                    &mut hidden,
                    inp,
                    edges,
                    coords,
                    edg,
                    &mut delta,
                    &mut weight,
                )
                .unwrap()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
