//! GPU against CPU backend, module by module, in one run on one machine (official network sizes
//! with random weights, or the built-in lite weights with `lite`):
//! `cargo run --release -p pipeline-gpu --example backend_timing -- [H W] [ROUNDS] [lite]`.
//! The timing itself is [`pipeline_gpu::bench`] (also `sdevo bench`); this prints its table
//! for 1,000 edges. A software adapter (lavapipe) measures a CPU rasteriser, not a GPU.

use pipeline::net::{NetDims, StateDict};
use pipeline_gpu::bench::{self, BenchOptions, MODULES};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let (height, width) = match args[..] {
        [h, w, ..] => (h, w),
        _ => (480, 640),
    };
    let opts = BenchOptions {
        height,
        width,
        edges: 1000,
        rounds: args.get(2).copied().unwrap_or(3).max(1),
        ..BenchOptions::default()
    };
    // `lite`: the built-in weights (their sizes are taken from the file).
    let builtin = StateDict::from_bytes(pipeline::net::BUILTIN_WEIGHTS)?;
    let lite = std::env::args().any(|a| a == "lite");
    let r = bench::run(lite.then_some(&builtin), NetDims::OFFICIAL, &opts)?;
    match (&r.adapter, &r.gpu_error) {
        (Some(a), _) => println!(
            "adapter: {} ({}, {}, driver {})",
            a.name, a.backend, a.device_type, a.driver
        ),
        (None, Some(e)) => println!("no GPU: {e}"),
        (None, None) => {}
    }
    println!(
        "input {height}×{width}, {} edges, {} rounds, best round shown",
        opts.edges, opts.rounds
    );
    println!("| module | CPU (ms) | GPU (ms) | GPU / CPU |");
    println!("| --- | ---: | ---: | ---: |");
    let f = |x: Option<f64>| x.map(|v| format!("{v:.1}")).unwrap_or_else(|| "–".into());
    for (n, [c, g]) in MODULES.iter().zip(r.ms) {
        let ratio = match (c, g) {
            (Some(c), Some(g)) => format!("{:.2}×", g / c),
            _ => "–".into(),
        };
        println!("| {n} | {} | {} | {ratio} |", f(c), f(g));
    }
    Ok(())
}
