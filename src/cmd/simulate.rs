//! `sdevo simulate`: writes a simulated stereo event sequence (EVT 3.0 events per camera,
//! ground-truth poses, calibration) to an sdevo MCAP recording. Bit-identical for a seed.

use std::path::PathBuf;
use std::sync::mpsc;

use anyhow::{Context, Result, bail};
use clap::Args;
use events::{CameraId, Event, EventBatch, EventSource, SensorTime};
use recording::{ChunkCompression, Recorder, RecorderConfig};
use sim::{EventConfig, SceneOptions, SimConfig, SimSource, Simulator};

/// Arguments of `sdevo simulate`.
#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// Scene: room, street, desk or random.
    #[arg(long, default_value = "room")]
    pub scene: String,
    /// Seed of the scene, trajectory, rig and sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Simulated duration in seconds.
    #[arg(
        long,
        value_name = "SECONDS",
        default_value_t = 10.0,
        allow_negative_numbers = true
    )]
    pub duration: f64,
    /// Camera preset: davis240, davis346, gen3-vga or imx636-hd.
    #[arg(long, default_value = "davis346")]
    pub camera: String,
    /// Trajectory: smooth, handheld, driving or drone (default: the scene's natural one).
    #[arg(long)]
    pub trajectory: Option<String>,
    /// Stereo baseline in metres (default: the preset's).
    #[arg(long, value_name = "METRES", allow_negative_numbers = true)]
    pub baseline: Option<f64>,
    /// Number of independently moving objects.
    #[arg(long, default_value_t = 0)]
    pub moving_objects: usize,
    /// Night: low light with 100 Hz lamp flicker.
    #[arg(long)]
    pub night: bool,
    /// Contrast threshold (ON and OFF), log units (default: the preset's).
    #[arg(long, allow_negative_numbers = true)]
    pub threshold: Option<f64>,
    /// Refractory period in µs (default: the preset's).
    #[arg(long, value_name = "US", allow_negative_numbers = true)]
    pub refractory_us: Option<f64>,
    /// Background activity per pixel in Hz (default: the preset's).
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    pub background_hz: Option<f64>,
    /// Threads per camera (both cameras always run in parallel); the output does not change.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Output MCAP file (written as OUT.partial until complete).
    #[arg(short, long, value_name = "OUT.mcap")]
    pub output: PathBuf,
    /// Chunk compression: none, lz4 or zstd.
    #[arg(long, default_value = "none")]
    pub compression: String,
}

impl SimulateArgs {
    /// The simulator configuration these arguments describe.
    pub fn config(&self) -> Result<SimConfig> {
        // Start from the preset's sensor so that one override keeps the other defaults.
        let preset = sim::CameraPreset::by_name(&self.camera)?;
        let mut events: EventConfig = preset.events;
        if let Some(c) = self.threshold {
            events.threshold_on = c;
            events.threshold_off = c;
        }
        if let Some(r) = self.refractory_us {
            events.refractory_us = r;
        }
        if let Some(b) = self.background_hz {
            events.background_rate_hz = b;
        }
        Ok(SimConfig {
            scene: self.scene.clone(),
            seed: self.seed,
            duration_s: self.duration,
            camera: self.camera.clone(),
            trajectory: self.trajectory.clone(),
            baseline_m: self.baseline,
            events: Some(events),
            scene_options: SceneOptions {
                moving_objects: self.moving_objects,
                night: self.night,
                ..SceneOptions::default()
            },
            threads: self.threads,
            ..SimConfig::default()
        })
    }
}

/// Events per message.
const BATCH_EVENTS: usize = 1 << 16;

/// Runs `sdevo simulate`.
pub fn run(args: &SimulateArgs, quiet: bool) -> Result<()> {
    let Some(compression) = ChunkCompression::parse(&args.compression) else {
        bail!(
            "--compression {:?}: expected none, lz4 or zstd",
            args.compression
        );
    };
    let sim = Simulator::new(args.config()?).context("configuring the simulator")?;
    let end_us = sim.duration_us();
    let mut source = SimSource::from_simulator(sim.clone(), false);
    let info = source.open().context("opening the simulator")?.clone();
    let mut rec = Recorder::create(
        &args.output,
        &info,
        RecorderConfig {
            compression,
            ..RecorderConfig::default()
        },
    )
    .with_context(|| format!("creating {}", args.output.display()))?;
    let bar = super::common::progress(end_us.max(0) as u64, quiet, "simulating");
    let mut counts = [0u64; 2];
    // Each camera simulates on its own thread; chunks are written left, right, left, ... so the
    // file is the same for a seed whatever the timing.
    let result: Result<()> = std::thread::scope(|s| {
        let mut rxs = Vec::new();
        for id in CameraId::BOTH {
            let (tx, rx) = mpsc::sync_channel::<(Vec<Event>, i64)>(2);
            let mut cam = sim.camera_sim(id, args.threads)?;
            s.spawn(move || {
                loop {
                    let mut out = Vec::new();
                    let Some(wm) = cam.next_chunk(&mut out) else {
                        break;
                    };
                    if tx.send((out, wm)).is_err() {
                        break; // the writer gave up
                    }
                }
            });
            rxs.push(rx);
        }
        let mut batch = [
            EventBatch::with_capacity(CameraId::Left, BATCH_EVENTS),
            EventBatch::with_capacity(CameraId::Right, BATCH_EVENTS),
        ];
        let mut ended = [false; 2];
        while !(ended[0] && ended[1]) {
            for id in CameraId::BOTH {
                let k = id.index();
                if ended[k] {
                    continue;
                }
                let Ok((events, wm)) = rxs[k].recv() else {
                    ended[k] = true;
                    continue;
                };
                counts[k] += events.len() as u64;
                let b = &mut batch[k];
                let mut chunks = events.chunks(BATCH_EVENTS).peekable();
                if chunks.peek().is_none() {
                    b.clear();
                    b.advance_watermark(SensorTime(wm));
                    rec.write_batch(b)?;
                }
                while let Some(part) = chunks.next() {
                    b.clear();
                    b.events.extend_from_slice(part);
                    let last = part.last().map_or(wm, |e| e.t);
                    b.advance_watermark(SensorTime(if chunks.peek().is_some() {
                        last
                    } else {
                        wm
                    }));
                    rec.write_batch(b)?;
                    b.seq += 1;
                }
                if id == CameraId::Left {
                    bar.set_position(wm.max(0) as u64);
                }
            }
        }
        Ok(())
    });
    bar.finish_and_clear();
    if let Err(e) = result {
        let kept = rec.abandon();
        return Err(e.context(format!(
            "simulation stopped; partial output kept in {}",
            kept.display()
        )));
    }
    let summary = rec
        .finish()
        .with_context(|| format!("finishing {}", args.output.display()))?;
    if !quiet {
        eprintln!(
            "wrote {}: {:.1} s of sim:{} ({}), {} left + {} right events, {} ground-truth poses",
            summary.path.display(),
            end_us as f64 * 1e-6,
            args.scene,
            args.camera,
            counts[0],
            counts[1],
            info.ground_truth.len()
        );
    }
    Ok(())
}
