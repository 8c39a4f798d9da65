//! fp16 against fp32 correlation data on the GPU backend, in one run on one adapter: two engines
//! (`Precision::Fp32`, `Precision::Fp16`) with the same random official-size maps, patches and
//! edges; correlation r=3 and r=0 timed alternately, round by round, and the device bytes of the
//! correlation data (pyramid ring + patch store) of each.
//!
//! `cargo run --release -p pipeline-gpu --example corr_fp16 -- [H W] [EDGES] [RING] [ROUNDS]`
//! (default 120 160 1000 8 5; 96 patches per ring frame). Times are wall milliseconds per call,
//! uploads of edges and coordinates and the read-back included; the figure is the median over
//! rounds of the per-round ratio fp16 / fp32. A software adapter (lavapipe) measures a CPU
//! rasteriser, not a GPU.

use std::time::Instant;

use pipeline::net::{CORR_FEATURES, DevoNet, NetDims, StateDict};
use pipeline_gpu::bench::BenchInputs;
use pipeline_gpu::{GpuConfig, GpuEngine, Precision, probe_adapter};

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<usize> = std::env::args()
        .skip(1)
        .map(|s| s.parse())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("arguments are numbers (H W EDGES RING ROUNDS): {e}"))?;
    let arg = |i: usize, d: usize| a.get(i).copied().unwrap_or(d).max(1);
    let (h, w, edges, ring, rounds) =
        (arg(0, 120), arg(1, 160), arg(2, 1000), arg(3, 8), arg(4, 5));
    let patches = 96;
    let adapter = probe_adapter()?;
    println!(
        "adapter: {} ({}, {}, driver {}), shader-f16: {}",
        adapter.name, adapter.backend, adapter.device_type, adapter.driver, adapter.shader_f16
    );
    if !adapter.shader_f16 {
        return Err("the adapter does not offer shader-f16: no fp16 to compare".into());
    }
    let dims = NetDims::OFFICIAL;
    let sd = StateDict::random(dims, 7);
    let net = DevoNet::from_state_dict(&sd)?;
    let inputs = BenchInputs::random(&net, h, w, edges, ring, patches, 3)?;
    let cfg = GpuConfig {
        height: h,
        width: w,
        ring,
        max_patches: ring * patches,
        max_new_patches: patches,
        max_edges: edges,
    };
    let mut eng = [
        GpuEngine::with_precision(&sd, cfg, Precision::Fp32)?,
        GpuEngine::with_precision(&sd, cfg, Precision::Fp16)?,
    ];
    for g in &mut eng {
        inputs.load_into(g)?;
    }
    let (e, coords) = (&inputs.edges, &inputs.coords);
    let mut out = [
        vec![0.0; edges * CORR_FEATURES],
        vec![0.0; edges * CORR_FEATURES],
    ];
    let mut r0 = [vec![0.0; edges * 9], vec![0.0; edges * 9]];
    // Warm-up (pipelines, first submission), then the timed rounds.
    for (i, g) in eng.iter_mut().enumerate() {
        g.correlation(e, coords, &mut out[i])?;
        g.correlation_r0(e, coords, &mut r0[i])?;
    }
    let scale = out[0].iter().fold(1e-30f32, |m, v| m.max(v.abs()));
    let diff = out[0]
        .iter()
        .zip(&out[1])
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    let mut ms = [[Vec::new(), Vec::new()], [Vec::new(), Vec::new()]];
    let mut ratio = [Vec::new(), Vec::new()];
    for round in 0..rounds {
        let mut t = [[0.0; 2]; 2];
        // Alternate which precision goes first.
        let order = if round % 2 == 0 { [0, 1] } else { [1, 0] };
        for i in order {
            let s = Instant::now();
            eng[i].correlation(e, coords, &mut out[i])?;
            t[0][i] = s.elapsed().as_secs_f64() * 1e3;
            let s = Instant::now();
            eng[i].correlation_r0(e, coords, &mut r0[i])?;
            t[1][i] = s.elapsed().as_secs_f64() * 1e3;
        }
        for k in 0..2 {
            ms[k][0].push(t[k][0]);
            ms[k][1].push(t[k][1]);
            ratio[k].push(t[k][1] / t[k][0]);
        }
    }
    let (fh, fw) = eng[0].feature_size();
    println!(
        "input {h}×{w} (features {fh}×{fw}, {} channels), ring {ring} × {patches} patches, \
         {edges} edges, {rounds} rounds; fp16 vs fp32 correlation: max |diff| / max |fp32| = {:.2e}",
        dims.dim_fnet,
        diff / scale
    );
    let b = [eng[0].corr_bytes(), eng[1].corr_bytes()];
    println!(
        "correlation data on the device: fp32 {} bytes, fp16 {} bytes ({:.1} MB saved, fp16 / fp32 = {:.3})",
        b[0],
        b[1],
        (b[0] - b[1]) as f64 / 1e6,
        b[1] as f64 / b[0] as f64
    );
    println!("| kernel | fp32 (ms, median) | fp16 (ms, median) | fp16 / fp32 (median of rounds) |");
    println!("| --- | ---: | ---: | ---: |");
    for (k, name) in ["correlation r=3", "correlation r=0"].iter().enumerate() {
        let [m32, m16] = &mut ms[k];
        println!(
            "| {name} | {:.1} | {:.1} | {:.2} |",
            median(m32),
            median(m16),
            median(&mut ratio[k])
        );
    }
    Ok(())
}
