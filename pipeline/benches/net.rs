//! Network benchmarks at the official sizes (random weights): encoders and scorer at 640×480,
//! the update operator and the correlation per 1,000 edges, and a plain faer GEMM for the
//! machine's peak. Throughput is in FLOP (2 × MAC), so criterion's "elem/s" reads as FLOP/s.
//! `training/bench.sh` runs this beside the PyTorch reference and prints the ratios.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pipeline::net::{
    CORR_FEATURES, CorrEdge, CorrPyramid, DevoNet, Edges, NetDims, StateDict, Threads, UpdateOut,
    UpdateScratch, correlation,
};
use pipeline::net::{FrameScratch, SplitMix64, Uniforms};
use std::hint::black_box;
use std::time::Duration;

const H: usize = 480;
const W: usize = 640;
const EDGES: usize = 1000;

fn voxels(seed: u64) -> Vec<f32> {
    let mut r = SplitMix64(seed);
    (0..5 * H * W)
        .map(|_| {
            let u = r.next_uniform();
            // ~20 % non-zero, roughly what a 50 ms window of a moving camera gives.
            if u < 0.2 {
                (r.next_uniform() as f32 - 0.5) * 4.0
            } else {
                0.0
            }
        })
        .collect()
}

fn gemm_peak(c: &mut Criterion) {
    let n = 1024;
    let a = faer::Mat::<f32>::from_fn(n, n, |i, j| ((i * 7 + j) % 13) as f32 * 0.1);
    let b = faer::Mat::<f32>::from_fn(n, n, |i, j| ((i + 3 * j) % 11) as f32 * 0.1);
    let mut d = faer::Mat::<f32>::zeros(n, n);
    let mut g = c.benchmark_group("gemm");
    g.throughput(Throughput::Elements(2 * (n * n * n) as u64));
    for (name, par) in [
        ("1024_1thread", faer::Par::Seq),
        ("1024_all", faer::Par::rayon(0)),
    ] {
        g.bench_function(name, |bch| {
            bch.iter(|| {
                faer::linalg::matmul::matmul(
                    d.as_mut(),
                    faer::Accum::Replace,
                    a.as_ref(),
                    b.as_ref(),
                    1.0f32,
                    par,
                )
            })
        });
    }
    g.finish();
}

fn encoders(c: &mut Criterion) {
    let net = DevoNet::from_state_dict(&StateDict::random(NetDims::OFFICIAL, 7)).unwrap();
    let v = voxels(3);
    let [mf, mi, ms] = net.encoder_macs(H, W);
    let mut s = FrameScratch::new(Threads::All);
    let (mut f, mut i, mut sc) = (Vec::new(), Vec::new(), Vec::new());
    let mut g = c.benchmark_group("net_640x480");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(6))
        .warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(2 * mf));
    g.bench_function("fnet", |b| {
        b.iter(|| net.run_fnet(black_box(&v), H, W, &mut s, &mut f).unwrap())
    });
    g.throughput(Throughput::Elements(2 * mi));
    g.bench_function("inet", |b| {
        b.iter(|| net.run_inet(black_box(&v), H, W, &mut s, &mut i).unwrap())
    });
    g.throughput(Throughput::Elements(2 * ms));
    g.bench_function("scorer", |b| {
        b.iter(|| {
            net.run_scorer(black_box(&v), H, W, &mut s, &mut sc)
                .unwrap()
        })
    });
    g.finish();
}

/// A DSEC-like graph slice: patches of 10 frames (96 each) seen in up to 10 target frames.
fn graph(e: usize) -> (Vec<i64>, Vec<i64>, Vec<i64>) {
    let (mut ii, mut jj, mut kk) = (Vec::new(), Vec::new(), Vec::new());
    'outer: for t in 0..10i64 {
        for p in 0..96i64 {
            for i in 0..10i64 {
                if ii.len() == e {
                    break 'outer;
                }
                ii.push(i);
                jj.push(t);
                kk.push(i * 96 + p);
            }
        }
    }
    (ii, jj, kk)
}

/// The denser graph of `examples/net_timing.rs`: 100 patches (10 source frames × 10) each seen
/// in all 10 target frames, so almost every edge has temporal neighbours.
fn graph_dense() -> (Vec<i64>, Vec<i64>, Vec<i64>) {
    let (mut ii, mut jj, mut kk) = (Vec::new(), Vec::new(), Vec::new());
    for p in 0..100i64 {
        for t in 0..10i64 {
            ii.push(p / 10);
            jj.push(t);
            kk.push(p);
        }
    }
    (ii, jj, kk)
}

fn update(c: &mut Criterion) {
    let net = DevoNet::from_state_dict(&StateDict::random(NetDims::OFFICIAL, 7)).unwrap();
    let d = net.dims().dim_inet;
    let mut r = SplitMix64(5);
    let mut rnd = |n: usize| {
        (0..n)
            .map(|_| r.next_uniform() as f32 - 0.5)
            .collect::<Vec<f32>>()
    };
    let (inp, corr, net0) = (rnd(EDGES * d), rnd(EDGES * 882), rnd(EDGES * d));
    let mut hidden = net0.clone();
    let (mut delta, mut weight) = (vec![0.0; 2 * EDGES], vec![0.0; 2 * EDGES]);
    let mut s = UpdateScratch::new(EDGES, d, Threads::All);
    let mut g = c.benchmark_group("update");
    g.sample_size(10)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    for (name, (ii, jj, kk)) in [
        ("1000_edges", graph(EDGES)),
        ("1000_edges_dense", graph_dense()),
    ] {
        let groups = {
            let mut k = kk.clone();
            k.sort();
            k.dedup();
            let mut p: Vec<_> = ii.iter().zip(&jj).collect();
            p.sort();
            p.dedup();
            k.len() + p.len()
        };
        g.throughput(Throughput::Elements(2 * net.update().macs(EDGES, groups)));
        g.bench_function(name, |b| {
            b.iter(|| {
                hidden.copy_from_slice(&net0);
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
                        &mut s,
                    )
                    .unwrap()
            })
        });
    }
    g.finish();
}

fn corr(c: &mut Criterion) {
    let (ch, h, w) = (128, H / 4, W / 4);
    let mut r = SplitMix64(9);
    let mut pyrs = Vec::new();
    for _ in 0..10 {
        let f: Vec<f32> = (0..ch * h * w)
            .map(|_| r.next_uniform() as f32 - 0.5)
            .collect();
        let mut p = CorrPyramid::new(ch, h, w);
        p.build(&f);
        pyrs.push(p);
    }
    let pr: Vec<&CorrPyramid> = pyrs.iter().collect();
    let gmap: Vec<f32> = (0..960 * 9 * ch)
        .map(|_| r.next_uniform() as f32 - 0.5)
        .collect();
    let (_, jj, kk) = graph(EDGES);
    let edges: Vec<CorrEdge> = kk
        .iter()
        .zip(&jj)
        .map(|(&k, &j)| CorrEdge {
            patch: k as usize,
            frame: j as usize,
        })
        .collect();
    let mut coords = vec![0.0f32; EDGES * 18];
    for e in 0..EDGES {
        let (x, y) = (
            2.0 + r.next_uniform() as f32 * (w as f32 - 4.0),
            2.0 + r.next_uniform() as f32 * (h as f32 - 4.0),
        );
        for p in 0..9 {
            coords[e * 18 + p] = x + (p % 3) as f32 - 1.0;
            coords[e * 18 + 9 + p] = y + (p / 3) as f32 - 1.0;
        }
    }
    let mut out = vec![0.0f32; EDGES * CORR_FEATURES];
    let mut g = c.benchmark_group("correlation");
    g.sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_secs(1));
    // Reference MAC count (8×8 taps · 9 pixels · 2 levels · 128 channels per edge, §10.2).
    g.throughput(Throughput::Elements(2 * 147_456 * EDGES as u64));
    g.bench_function("1000_edges", |b| {
        b.iter(|| correlation(&gmap, &pr, &edges, black_box(&coords), &mut out))
    });
    g.finish();
}

criterion_group!(benches, gemm_peak, encoders, update, corr);
criterion_main!(benches);
