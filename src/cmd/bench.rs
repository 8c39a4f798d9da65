//! `sdevo bench`: per-module milliseconds of the network and per-stereo-frame totals, on the CPU
//! and GPU backends in one run, for the official and the lite network sizes.

use anyhow::{Result, bail};
use clap::Args;
use pipeline::net::{NetDims, StateDict};
use pipeline_gpu::bench::{self, BenchOptions, BenchReport, MODULES};
use serde_json::json;

/// Arguments of `sdevo bench`.
#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Backends: `auto` (the CPU, and the GPU when a hardware adapter is present), `cpu`,
    /// `gpu` (any adapter, software Vulkan included) or `both`.
    #[arg(long, default_value = "auto")]
    pub backend: String,
    /// Network sizes: `official` (network.md), `lite` (the built-in weights) or `both`.
    #[arg(long, default_value = "both")]
    pub size: String,
    /// Input height (full resolution).
    #[arg(long, default_value_t = 480)]
    pub height: usize,
    /// Input width.
    #[arg(long, default_value_t = 640)]
    pub width: usize,
    /// Edges of the patch graph per update.
    #[arg(long, default_value_t = 2600)]
    pub edges: usize,
    /// Timed rounds per module (the best is reported; one warm-up round comes first).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// CPU threads: `all` or `1`.
    #[arg(long, default_value = "all")]
    pub threads: String,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Runs `sdevo bench`.
pub fn run(args: &BenchArgs, quiet: bool) -> Result<()> {
    let threads = match args.threads.as_str() {
        "all" => pipeline::net::Threads::All,
        "1" => pipeline::net::Threads::Single,
        other => bail!("--threads {other:?}: expected `all` or `1`"),
    };
    if args.height < 32 || args.width < 32 || args.height > 4096 || args.width > 4096 {
        bail!(
            "--height/--width {}×{}: between 32 and 4096",
            args.height,
            args.width
        );
    }
    if args.edges == 0 || args.edges > 200_000 {
        bail!("--edges {}: between 1 and 200000", args.edges);
    }
    let (cpu, gpu, gpu_note) = match args.backend.as_str() {
        "cpu" => (true, false, None),
        "gpu" => (false, true, None),
        "both" => (true, true, None),
        "auto" => match pipeline_gpu::probe_adapter() {
            Ok(a) if !a.is_software() => (true, true, None),
            Ok(a) => (
                true,
                false,
                Some(format!(
                    "GPU not timed: the only adapter is a software one ({}); --backend gpu or both forces it",
                    a.name
                )),
            ),
            Err(e) => (true, false, Some(format!("GPU not timed: {e}"))),
        },
        other => bail!("--backend {other:?}: expected auto, cpu, gpu or both"),
    };
    let sizes: Vec<&str> = match args.size.as_str() {
        "official" => vec!["official"],
        "lite" => vec!["lite"],
        "both" => vec!["official", "lite"],
        other => bail!("--size {other:?}: expected official, lite or both"),
    };
    let opts = BenchOptions {
        height: args.height,
        width: args.width,
        edges: args.edges,
        rounds: args.rounds.clamp(1, 100),
        threads,
        cpu,
        gpu,
        ..BenchOptions::default()
    };
    let builtin = StateDict::from_bytes(pipeline::net::BUILTIN_WEIGHTS)?;
    let mut reports = Vec::new();
    for size in &sizes {
        if !quiet && !args.json {
            eprintln!(
                "timing the {size} network at {}×{} ({} edges, {} rounds)…",
                args.height, args.width, args.edges, opts.rounds
            );
        }
        let r = match *size {
            "official" => bench::run(None, NetDims::OFFICIAL, &opts)?,
            _ => bench::run(Some(&builtin), NetDims::OFFICIAL, &opts)?,
        };
        reports.push((*size, r));
    }
    if args.json {
        let v: Vec<_> = reports.iter().map(|(s, r)| report_json(s, r)).collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "machine": machine(),
                "gpu_note": gpu_note,
                "reports": v,
            }))?
        );
        return Ok(());
    }
    println!("machine: {}", machine());
    if let Some(n) = &gpu_note {
        println!("{n}");
    }
    for (size, r) in &reports {
        let d = r.dims;
        println!();
        println!(
            "{size} network (dim {}, fnet {}, inet {}), input {}×{}, {} edges",
            d.dim, d.dim_fnet, d.dim_inet, args.height, args.width, args.edges
        );
        if let Some(a) = &r.adapter {
            println!(
                "GPU adapter: {} ({}, {}, driver {})",
                a.name, a.backend, a.device_type, a.driver
            );
        }
        if let Some(e) = &r.gpu_error {
            println!("GPU not timed: {e}");
        }
        println!("| module | CPU (ms) | GPU (ms) |");
        println!("| --- | ---: | ---: |");
        let f = |x: Option<f64>| x.map(|v| format!("{v:.1}")).unwrap_or_else(|| "–".into());
        for (n, [c, g]) in MODULES.iter().zip(r.ms) {
            println!("| {n} | {} | {} |", f(c), f(g));
        }
        println!(
            "| per stereo frame (right fnet + left encoders + corr+update) | {} | {} |",
            f(r.frame_ms(0)),
            f(r.frame_ms(1))
        );
    }
    Ok(())
}

fn report_json(size: &str, r: &BenchReport) -> serde_json::Value {
    let modules: Vec<_> = MODULES
        .iter()
        .zip(r.ms)
        .map(|(n, [c, g])| json!({"module": n, "cpu_ms": c, "gpu_ms": g}))
        .collect();
    json!({
        "size": size,
        "dims": {"dim": r.dims.dim, "dim_fnet": r.dims.dim_fnet, "dim_inet": r.dims.dim_inet},
        "height": r.options.height, "width": r.options.width, "edges": r.options.edges,
        "rounds": r.options.rounds,
        "adapter": r.adapter.as_ref().map(|a| json!({"name": a.name, "backend": a.backend,
            "device_type": a.device_type, "driver": a.driver, "shader_f16": a.shader_f16})),
        "gpu_error": r.gpu_error,
        "modules": modules,
        "frame_ms": {"cpu": r.frame_ms(0), "gpu": r.frame_ms(1)},
    })
}

/// CPU model and core count, for the record.
fn machine() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    format!("{model}, {cores} cores available")
}
