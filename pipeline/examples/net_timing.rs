//! Best-of-N timings of the network modules at the official sizes (random weights), printed as
//! one JSON object: the Rust half of `training/bench_compare.py`, which alternates this with the
//! PyTorch reference so both see the same machine load.
//!
//!     cargo run --release -p pipeline --example net_timing -- [reps] [single|all]

use std::time::Instant;

use pipeline::net::{
    CORR_FEATURES, CorrEdge, CorrPyramid, DevoNet, Edges, FrameScratch, NetDims, SplitMix64,
    StateDict, Threads, Uniforms, UpdateOut, UpdateScratch, correlation,
};

fn best(reps: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm-up: sizes the scratch
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::MAX, f64::min)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let reps = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(3);
    let threads = if args.get(2).map(String::as_str) == Some("single") {
        Threads::Single
    } else {
        Threads::All
    };
    let (h, w) = (480, 640);
    let net = DevoNet::from_state_dict(&StateDict::random(NetDims::OFFICIAL, 7))
        .expect("random weights build");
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
    let mut s = FrameScratch::new(threads);
    let mut o = Vec::new();
    // The stride-1 3×3 convolutions as Winograd F(4×4, 3×3) (the default on AVX-512) and, in
    // the same process, as the direct kernel (`*_direct`).
    let wino = pipeline::net::winograd_enabled();
    pipeline::net::set_winograd(false);
    let fnet_direct = best(reps, || net.run_fnet(&v, h, w, &mut s, &mut o).unwrap());
    let inet_direct = best(reps, || net.run_inet(&v, h, w, &mut s, &mut o).unwrap());
    pipeline::net::set_winograd(wino);
    // Multiplies executed (Winograd and space-to-depth layers count what their kernels run).
    let [fx, ix, sx] = net.encoder_executed_macs(h, w);
    let fnet = best(reps, || net.run_fnet(&v, h, w, &mut s, &mut o).unwrap());
    let inet = best(reps, || net.run_inet(&v, h, w, &mut s, &mut o).unwrap());
    let scorer = best(reps, || net.run_scorer(&v, h, w, &mut s, &mut o).unwrap());

    // The graph of benches/net.rs: 1,000 edges over 10 frames of 96 patches.
    let e = 1000;
    let (mut ii, mut jj, mut kk) = (Vec::new(), Vec::new(), Vec::new());
    'g: for t in 0..10i64 {
        for p in 0..96i64 {
            for i in 0..10i64 {
                if ii.len() == e {
                    break 'g;
                }
                ii.push(i);
                jj.push(t);
                kk.push(i * 96 + p);
            }
        }
    }
    let d = 384;
    let mut rnd = |n: usize| {
        (0..n)
            .map(|_| r.next_uniform() as f32 - 0.5)
            .collect::<Vec<f32>>()
    };
    let (inp, corr_in, net0) = (rnd(e * d), rnd(e * 882), rnd(e * d));
    let mut hidden = net0.clone();
    let (mut delta, mut weight) = (vec![0.0; 2 * e], vec![0.0; 2 * e]);
    let mut us = UpdateScratch::new(e, d, threads);
    let mut run_update = |ii: &[i64], jj: &[i64], kk: &[i64]| {
        best(reps, || {
            hidden.copy_from_slice(&net0);
            net.update()
                .forward(
                    &mut hidden,
                    &inp,
                    &corr_in,
                    Edges { ii, jj, kk },
                    UpdateOut {
                        delta: &mut delta,
                        weight: &mut weight,
                    },
                    &mut us,
                )
                .unwrap()
        })
    };
    let update = run_update(&ii, &jj, &kk);
    // A denser graph: 100 patches (10 source frames × 10) each seen in all 10 target frames, so
    // almost every edge has temporal neighbours and the SoftAgg groups have 10 edges each.
    let (mut di, mut dj, mut dk) = (Vec::new(), Vec::new(), Vec::new());
    for p in 0..100i64 {
        for t in 0..10i64 {
            di.push(p / 10);
            dj.push(t);
            dk.push(p);
        }
    }
    let update_dense = run_update(&di, &dj, &dk);

    let (c, fh, fw) = (128, h / 4, w / 4);
    let pyrs: Vec<CorrPyramid> = (0..10)
        .map(|_| {
            let f = rnd(c * fh * fw);
            let mut p = CorrPyramid::new(c, fh, fw);
            p.build(&f);
            p
        })
        .collect();
    let pr: Vec<&CorrPyramid> = pyrs.iter().collect();
    let gmap = rnd(960 * 9 * c);
    let edges: Vec<CorrEdge> = kk
        .iter()
        .zip(&jj)
        .map(|(&k, &j)| CorrEdge {
            patch: k as usize,
            frame: j as usize,
        })
        .collect();
    let mut coords = vec![0.0f32; e * 18];
    for i in 0..e {
        let (x, y) = (5.0 + (i * 37 % 150) as f32, 5.0 + (i * 53 % 110) as f32);
        for p in 0..9 {
            coords[i * 18 + p] = x + (p % 3) as f32 - 1.0;
            coords[i * 18 + 9 + p] = y + (p / 3) as f32 - 1.0;
        }
    }
    let mut out = vec![0.0f32; e * CORR_FEATURES];
    let corr = best(reps, || correlation(&gmap, &pr, &edges, &coords, &mut out));

    let n = 1024;
    let a = faer::Mat::<f32>::from_fn(n, n, |i, j| ((i * 7 + j) % 13) as f32 * 0.1);
    let b = faer::Mat::<f32>::from_fn(n, n, |i, j| ((i + 3 * j) % 11) as f32 * 0.1);
    let mut dm = faer::Mat::<f32>::zeros(n, n);
    let par = if threads == Threads::Single {
        faer::Par::Seq
    } else {
        faer::Par::rayon(0)
    };
    let gemm = best(reps.max(5), || {
        faer::linalg::matmul::matmul(
            dm.as_mut(),
            faer::Accum::Replace,
            a.as_ref(),
            b.as_ref(),
            1.0f32,
            par,
        )
    });
    println!(
        "{{\"fnet_640x480\": {fnet}, \"inet_640x480\": {inet}, \"fnet_640x480_direct\": {fnet_direct}, \
         \"inet_640x480_direct\": {inet_direct}, \"scorer_640x480\": {scorer}, \
         \"executed_gmac\": {{\"fnet_640x480\": {}, \"inet_640x480\": {}, \"scorer_640x480\": {}}}, \
         \"update_1000_edges\": {update}, \"update_1000_edges_dense\": {update_dense}, \"corr_1000_edges\": {corr}, \"gemm_1024\": {gemm}}}",
        fx as f64 / 1e9,
        ix as f64 / 1e9,
        sx as f64 / 1e9
    );
}
