//! One 10 ms chunk of both cameras per preset (room, hand-held), after 50 ms of warm-up.
//! Throughput is set in simulated microseconds, so criterion's "elements/s" reads as simulated
//! µs per wall second (divide by 1e6 for simulated seconds per second).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use events::CameraId;
use sim::{CHUNK_US, SceneOptions, SimConfig, Simulator};

fn chunk(c: &mut Criterion) {
    let mut g = c.benchmark_group("sim_chunk");
    g.sample_size(10);
    g.throughput(Throughput::Elements(CHUNK_US as u64));
    for preset in sim::PRESET_NAMES {
        let config = SimConfig {
            camera: preset.into(),
            duration_s: 1000.0,
            seed: 1,
            scene_options: SceneOptions {
                texture_size: 1024,
                ..SceneOptions::default()
            },
            ..SimConfig::default()
        };
        let sim = Simulator::new(config).expect("valid config");
        let mut cams: Vec<_> = CameraId::BOTH
            .iter()
            .map(|&id| sim.camera_sim(id, 1).expect("threads"))
            .collect();
        let mut out = Vec::new();
        for cam in cams.iter_mut() {
            for _ in 0..5 {
                cam.next_chunk(&mut out);
            }
        }
        g.bench_function(preset, |b| {
            b.iter(|| {
                // Both cameras in parallel, as `sdevo simulate` runs them.
                std::thread::scope(|s| {
                    for cam in cams.iter_mut() {
                        s.spawn(move || {
                            let mut out = Vec::new();
                            cam.next_chunk(&mut out);
                            out.len()
                        });
                    }
                });
            })
        });
    }
    g.finish();
}

criterion_group!(benches, chunk);
criterion_main!(benches);
