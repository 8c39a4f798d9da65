//! The whole tracker on both network backends (issue #10): `sdevo run` on a short simulated
//! sequence with the built-in lite weights, once with `--backend cpu` and once with
//! `--backend gpu`, through the same path as any run (source → synchroniser → rectification →
//! voxels → network → patch graph → bundle adjustment). The two trajectories must agree pose by
//! pose within 1 mm and 0.1°. Any adapter counts, software Vulkan (lavapipe, as in CI) included;
//! the test skips with a message only when the machine has no Vulkan/Metal/DX12 adapter at all.

use std::path::Path;
use std::time::Instant;

#[path = "common/cli.rs"]
mod cli;
use cli::{text, tmp};

/// Runs `sdevo`: this build's binary, or `$SDEVO_BIN` where the test binary runs away from its
/// build (pipeline/gpu/device-check.sh carries both to a GPU machine).
fn sdevo(args: &[&str]) -> std::process::Output {
    let bin = std::env::var_os("SDEVO_BIN")
        .unwrap_or_else(|| std::ffi::OsString::from(env!("CARGO_BIN_EXE_sdevo")));
    std::process::Command::new(&bin)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("running {}: {e}", Path::new(&bin).display()))
}

/// `(t, [tx ty tz], [qx qy qz qw])` per pose of a TUM file.
type Poses = Vec<(f64, [f64; 3], [f64; 4])>;

fn read_tum(p: &Path) -> Poses {
    cli::read_tum(p)
        .into_iter()
        .map(|v| (v[0], [v[1], v[2], v[3]], [v[4], v[5], v[6], v[7]]))
        .collect()
}

/// 0.8 s of the demo's held-out hand-held sequence. The built-in weights need 1.7 s to pass
/// the default eight-keyframe motion probe there; three keyframes at a 0.5 px threshold
/// initialise it within the first frames, so most poses come from bundle adjustment. 48
/// patches per frame keep the update cheap on a software rasteriser.
const SEQUENCE: &str = "sim:room:davis240:7:handheld";
const SETTINGS: [&str; 3] = [
    "init_frames=3",
    "motion_probe_thresh=0.5",
    "patches_per_frame=48",
];

/// Poses, `--stats-json`, the output and the wall seconds of one run.
fn run(backend: &str) -> (Poses, serde_json::Value, String, f64) {
    let est = tmp(&format!("{backend}.tum"));
    let stats = tmp(&format!("{backend}.json"));
    let mut args = vec![
        "run",
        SEQUENCE,
        "--duration",
        "0.8",
        "--backend",
        backend,
        "-o",
        est.to_str().expect("path"),
        "--stats-json",
        stats.to_str().expect("path"),
    ];
    for s in &SETTINGS {
        args.extend(["--set", s]);
    }
    let t0 = Instant::now();
    let o = sdevo(&args);
    let secs = t0.elapsed().as_secs_f64();
    assert!(o.status.success(), "--backend {backend}: {}", text(&o));
    let s: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&stats).expect("stats")).expect("stats JSON");
    (read_tum(&est), s, text(&o), secs)
}

#[test]
fn tracker_gives_the_same_trajectory_on_the_cpu_and_the_gpu() {
    match pipeline_gpu::probe_adapter() {
        Ok(a) => eprintln!("GPU adapter: {} ({}, {})", a.name, a.backend, a.driver),
        Err(e) => {
            eprintln!(
                "no Vulkan/Metal/DX12 adapter on this machine, GPU tracker parity skipped: {e}"
            );
            return;
        }
    }
    let (cpu, cs, _, cpu_s) = run("cpu");
    let (gpu, gs, gpu_log, gpu_s) = run("gpu");
    eprintln!("CPU run {cpu_s:.1} s, GPU run {gpu_s:.1} s (wall, whole process)");
    if let Some(l) = gpu_log.lines().find(|l| l.starts_with("GPU transfers")) {
        eprintln!("{l}");
    }
    assert!(
        gpu_log.contains("network on the GPU"),
        "the GPU run did not run on the GPU: {gpu_log}"
    );
    // The comparison means something only if the tracker initialised and moved.
    for (name, s) in [("cpu", &cs), ("gpu", &gs)] {
        assert!(
            s["initialised_frames"].as_u64().unwrap_or(0) >= 4,
            "{name}: the tracker initialised on fewer than 4 frames; the sequence or the settings no longer exercise bundle adjustment: {s}"
        );
        assert_eq!(s["errors"], 0, "{name}: {s}");
    }
    let travel = cpu
        .iter()
        .map(|p| p.1.iter().map(|v| v * v).sum::<f64>().sqrt())
        .fold(0.0, f64::max);
    assert!(
        travel > 5e-3,
        "the CPU trajectory stays within {travel} m of the origin: nothing to compare"
    );
    assert_eq!(cpu.len(), gpu.len(), "pose count");
    assert!(cpu.len() >= 6, "{} poses", cpu.len());
    let (mut worst_t, mut worst_r) = (0.0f64, 0.0f64);
    for (c, g) in cpu.iter().zip(&gpu) {
        assert!((c.0 - g.0).abs() < 1e-6, "stamps {} vs {}", c.0, g.0);
        let dt = (0..3)
            .map(|i| (c.1[i] - g.1[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        // Angle between the rotations from the chord of the (sign-aligned) unit quaternions,
        // well conditioned at the 1e-9 resolution of the TUM files (acos of the dot is not).
        let sign = if (0..4).map(|i| c.2[i] * g.2[i]).sum::<f64>() < 0.0 {
            -1.0
        } else {
            1.0
        };
        let chord = (0..4)
            .map(|i| (c.2[i] - sign * g.2[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let dr = (4.0 * (chord / 2.0).min(1.0).asin()).to_degrees();
        worst_t = worst_t.max(dt);
        worst_r = worst_r.max(dr);
        assert!(
            dt <= 1e-3,
            "t = {:.3} s: positions differ by {:.3} mm (CPU {:?}, GPU {:?})",
            c.0,
            dt * 1e3,
            c.1,
            g.1
        );
        assert!(
            dr <= 0.1,
            "t = {:.3} s: rotations differ by {dr:.4}° (CPU {:?}, GPU {:?})",
            c.0,
            c.2,
            g.2
        );
    }
    eprintln!(
        "{} poses, {} initialised; largest difference {:.2e} m, {:.2e}°; CPU path {travel:.4} m from the origin",
        cpu.len(),
        cs["initialised_frames"],
        worst_t,
        worst_r
    );
}
