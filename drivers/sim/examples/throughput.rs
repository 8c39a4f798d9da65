//! Simulated seconds per wall second for one preset, both cameras, each camera on its own
//! thread: `cargo run --release -p sim --example throughput -- gen3-vga room 2.0 1`
//! (preset, scene, simulated seconds, threads per camera).

use std::time::Instant;

use events::CameraId;
use sim::{SimConfig, Simulator};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let camera = args.get(1).map_or("gen3-vga", |s| s.as_str()).to_string();
    let scene = args.get(2).map_or("room", |s| s.as_str()).to_string();
    let duration_s: f64 = args.get(3).map_or(Ok(2.0), |s| s.parse())?;
    let threads: usize = args.get(4).map_or(Ok(1), |s| s.parse())?;
    let t_setup = Instant::now();
    let sim = Simulator::new(SimConfig {
        scene: scene.clone(),
        camera: camera.clone(),
        duration_s,
        seed: 1,
        ..SimConfig::default()
    })?;
    let setup_s = t_setup.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let results: Vec<(u64, u64)> = std::thread::scope(|s| {
        let handles: Vec<_> = CameraId::BOTH
            .iter()
            .map(|&id| {
                let mut cam = sim.camera_sim(id, threads).expect("valid threads");
                s.spawn(move || {
                    let mut out = Vec::new();
                    let mut n = 0u64;
                    while cam.next_chunk(&mut out).is_some() {
                        n += out.len() as u64;
                        out.clear();
                    }
                    (n, cam.renders())
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("camera thread"))
            .collect()
    });
    let wall = t0.elapsed().as_secs_f64();
    let events: u64 = results.iter().map(|r| r.0).sum();
    println!(
        "{camera} {scene}: {duration_s} s simulated in {wall:.2} s (+{setup_s:.2} s setup) = {:.3} sim-s/wall-s; \
         {:.2} M events/s per camera; renders L/R {}/{}",
        duration_s / wall,
        events as f64 / 2.0 / duration_s / 1e6,
        results[0].1,
        results[1].1
    );
    Ok(())
}
