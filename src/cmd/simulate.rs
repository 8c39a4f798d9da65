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
    #[arg(
        short,
        long,
        value_name = "OUT.mcap",
        required_unless_present = "training_cache"
    )]
    pub output: Option<PathBuf>,
    /// Instead of an MCAP file, write a training cache into this folder: `--clips` short clips
    /// of randomised scenes, motions, cameras and sensor noise (seeds from `--seed`), each as
    /// normalised 5-bin voxel grids per 50 ms window with ground-truth poses and ¼-resolution
    /// depth (format: training/README.md). `--duration` is the length of one clip.
    #[arg(long, value_name = "DIR", conflicts_with = "output")]
    pub training_cache: Option<PathBuf>,
    /// Clips to write into the training cache (existing complete clips are kept).
    #[arg(long, default_value_t = 8, requires = "training_cache")]
    pub clips: usize,
    /// Training cache: comma-separated camera presets to draw from per clip.
    #[arg(long, default_value = "davis240,davis240,davis240,davis346")]
    pub cache_cameras: String,
    /// Training cache: comma-separated scenes to draw from per clip.
    #[arg(long, default_value = "room,street,desk,random,random,random")]
    pub cache_scenes: String,
    /// Training cache: simulate the left camera only (halves the cost; no right voxels).
    #[arg(long, requires = "training_cache")]
    pub left_only: bool,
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
    if let Some(dir) = &args.training_cache {
        return cache::write(args, dir, quiet);
    }
    let Some(output) = &args.output else {
        bail!("--output is required (or --training-cache DIR)");
    };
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
        output,
        &info,
        RecorderConfig {
            compression,
            ..RecorderConfig::default()
        },
    )
    .with_context(|| format!("creating {}", output.display()))?;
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
        .with_context(|| format!("finishing {}", output.display()))?;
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

/// The training cache of `sdevo simulate --training-cache DIR` (format: training/README.md).
mod cache {
    use std::fs;
    use std::path::Path;
    use std::time::Instant;

    use anyhow::{Context, Result, bail};
    use calib::StereoMaps;
    use events::{CameraId, Event};
    use pipeline::net::f32_to_f16;
    use pipeline::voxel::{BINS, DEFAULT_DURATION_US, RectifiedEvent, VoxelGrid};
    use serde_json::json;
    use sim::{CameraPreset, Rng, SceneOptions, SimConfig, Simulator};

    use super::SimulateArgs;

    /// Format name in every clip header.
    pub const FORMAT: &str = "sdevo-training-cache";
    /// Format version; bump on any incompatible change.
    pub const VERSION: u32 = 1;
    /// One voxel window (the tracker's 50 ms); windows follow each other without gaps, so the
    /// tracker's cadence (one 50 ms window every 100 ms) is every second frame.
    const WINDOW_US: i64 = DEFAULT_DURATION_US;
    /// Ground-truth depth is sampled every 4 rectified pixels (the feature grid).
    const DEPTH_STEP: usize = 4;
    /// The reference node's per-window event cap (tracker.md §2).
    const MAX_EVENTS: usize = 2_000_000;
    /// Simulator seed of clip `i`: `seed · CLIP_SEED_STRIDE + i` (held-out sequences should use
    /// other seeds).
    pub const CLIP_SEED_STRIDE: u64 = 1_000_000;

    /// What one clip was drawn as (besides the simulator configuration itself).
    struct Plan {
        config: SimConfig,
    }

    fn pick<'a>(rng: &mut Rng, list: &'a [String]) -> &'a str {
        &list[rng.below(list.len())]
    }

    fn list(arg: &str, what: &str) -> Result<Vec<String>> {
        let v: Vec<String> = arg
            .split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect();
        if v.is_empty() {
            bail!("{what}: empty list");
        }
        Ok(v)
    }

    /// The randomised configuration of clip `index`: scene, camera, motion, baseline, rig
    /// rotation, night, contrast thresholds, refractory period and background activity.
    fn plan(args: &SimulateArgs, index: usize) -> Result<Plan> {
        let scenes = list(&args.cache_scenes, "--cache-scenes")?;
        let cameras = list(&args.cache_cameras, "--cache-cameras")?;
        let seed = args
            .seed
            .checked_mul(CLIP_SEED_STRIDE)
            .and_then(|s| s.checked_add(index as u64))
            .context("--seed too large for the clip seed scheme")?;
        let mut rng = Rng::derive(seed, 0x7ca1_cac3);
        let scene = pick(&mut rng, &scenes).to_string();
        let camera = pick(&mut rng, &cameras).to_string();
        let preset = CameraPreset::by_name(&camera)?;
        let mut ev = preset.events;
        ev.threshold_on = rng.range(0.15, 0.45);
        ev.threshold_off = (ev.threshold_on * rng.range(0.8, 1.25)).clamp(0.1, 0.6);
        ev.refractory_us = preset.events.refractory_us * rng.log_range(0.3, 3.0);
        ev.background_rate_hz = rng.log_range(0.02, 2.0);
        let trajectory = if rng.chance(0.6) {
            None
        } else if scene == "street" {
            Some("driving".to_string())
        } else {
            Some(["smooth", "handheld", "drone"][rng.below(3)].to_string())
        };
        let config = SimConfig {
            scene,
            seed,
            duration_s: args.duration,
            camera,
            trajectory,
            baseline_m: Some(preset.baseline_m * rng.range(0.6, 1.6)),
            rig_rotation_deg: rng.range(0.0, 1.0),
            events: Some(ev),
            scene_options: SceneOptions {
                moving_objects: 0, // the losses assume a static world
                night: rng.chance(0.1),
                ..SceneOptions::default()
            },
            threads: args.threads,
            ..SimConfig::default()
        };
        Ok(Plan { config })
    }

    fn le_bytes_f16(v: &[u16]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn le_bytes_f32(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// Per-window facts of one camera.
    struct WindowInfo {
        events: usize,
        first_t: Option<i64>,
        mean: f32,
        std: f32,
    }

    /// Simulates camera `id` and returns the normalised voxel grids (f16 bits, `[frames][5][H][W]`)
    /// and the per-window facts.
    fn voxels(
        sim: &Simulator,
        maps: &StereoMaps,
        id: CameraId,
        frames: usize,
        threads: usize,
    ) -> Result<(Vec<u16>, Vec<WindowInfo>)> {
        let (w, h) = sim.stereo_rig().rectified_size();
        let (w, h) = (w as usize, h as usize);
        let mut cam = sim.camera_sim(id, threads)?;
        let map = maps.get(id);
        let mut raw: Vec<Event> = Vec::new();
        let mut rect: Vec<RectifiedEvent> = Vec::new();
        let mut grid = VoxelGrid::new(w, h);
        let mut out = Vec::with_capacity(frames * BINS * w * h);
        let mut info = Vec::with_capacity(frames);
        while info.len() < frames {
            let wm = cam.next_chunk(&mut raw);
            map.rectify_events_into(&raw, &mut rect);
            raw.clear();
            while info.len() < frames {
                let end = (info.len() as i64 + 1) * WINDOW_US;
                if wm.is_some_and(|wm| wm < end) {
                    break;
                }
                let n = rect.partition_point(|e| e.t() < end);
                grid.rebuild(&rect[..n], WINDOW_US, MAX_EVENTS);
                let stats = grid.normalize_std();
                let finite = stats.std.is_finite() && stats.std > 0.0;
                out.extend(
                    grid.data()
                        .iter()
                        .map(|&v| if finite { f32_to_f16(v) } else { 0 }),
                );
                info.push(WindowInfo {
                    events: n,
                    first_t: rect.first().filter(|_| n > 0).map(|e| e.t()),
                    mean: stats.mean,
                    std: stats.std,
                });
                rect.drain(..n);
            }
            if wm.is_none() {
                break;
            }
        }
        while info.len() < frames {
            // The simulation ended early (cannot happen for whole windows; kept for safety).
            out.extend(std::iter::repeat_n(0u16, BINS * w * h));
            info.push(WindowInfo {
                events: 0,
                first_t: None,
                mean: 0.0,
                std: 0.0,
            });
        }
        Ok((out, info))
    }

    fn pose_row(p: events::Pose) -> [f64; 7] {
        let [tx, ty, tz] = p.translation;
        let [qx, qy, qz, qw] = p.rotation_xyzw;
        [tx, ty, tz, qx, qy, qz, qw]
    }

    /// Simulates and writes clip `index` into `dir/clip_NNNNNN` (via a `.partial` folder, so a
    /// folder without that suffix is complete). Returns (simulated s, wall s, events).
    fn write_clip(args: &SimulateArgs, dir: &Path, index: usize) -> Result<(f64, f64, u64)> {
        let start = Instant::now();
        let Plan { config } = plan(args, index)?;
        let desc = format!(
            "clip {index}: {} / {} / {} seed {}",
            config.scene,
            config.camera,
            config.trajectory.as_deref().unwrap_or("natural"),
            config.seed
        );
        let sim = Simulator::new(config.clone()).with_context(|| desc.clone())?;
        let maps = StereoMaps::new(sim.stereo_rig());
        let frames = (sim.duration_us() / WINDOW_US) as usize;
        if frames < 2 {
            bail!(
                "--duration {} gives fewer than two 50 ms windows",
                args.duration
            );
        }
        let cams: &[CameraId] = if args.left_only {
            &[CameraId::Left]
        } else {
            &CameraId::BOTH
        };
        let threads = args.threads;
        type CamOut = Result<(Vec<u16>, Vec<WindowInfo>)>;
        let (results, depth): (Vec<CamOut>, Vec<f32>) = std::thread::scope(|s| {
            let handles: Vec<_> = cams
                .iter()
                .map(|&id| {
                    let (sim, maps) = (&sim, &maps);
                    s.spawn(move || voxels(sim, maps, id, frames, threads))
                })
                .collect();
            // Ground truth at window centres while the cameras simulate.
            let mut depth = Vec::new();
            for k in 0..frames {
                let t = k as i64 * WINDOW_US + WINDOW_US / 2;
                depth.extend(sim.rectified_depth(t, DEPTH_STEP).2);
            }
            let results = handles
                .into_iter()
                .map(|h| h.join().expect("camera thread panicked"))
                .collect();
            (results, depth)
        });
        let rig = sim.stereo_rig();
        let (w, h) = rig.rectified_size();
        let (dw, dh) = (
            (w as usize).div_ceil(DEPTH_STEP),
            (h as usize).div_ceil(DEPTH_STEP),
        );
        let k = rig.rectified(CameraId::Left);
        let times: Vec<i64> = (0..frames)
            .map(|k| k as i64 * WINDOW_US + WINDOW_US / 2)
            .collect();
        let poses: Vec<[f64; 7]> = times
            .iter()
            .map(|&t| pose_row(sim::to_pose(&sim.world_from_rect_left(t))))
            .collect();
        let partial = dir.join(format!("clip_{index:06}.partial"));
        let done = dir.join(format!("clip_{index:06}"));
        if partial.exists() {
            fs::remove_dir_all(&partial)
                .with_context(|| format!("removing stale {}", partial.display()))?;
        }
        fs::create_dir_all(&partial).with_context(|| format!("creating {}", partial.display()))?;
        let mut arrays = serde_json::Map::new();
        let mut cams_json = serde_json::Map::new();
        let mut total_events = 0u64;
        for (&id, res) in cams.iter().zip(results) {
            let (vox, info) = res.with_context(|| desc.clone())?;
            let name = format!("voxels_{}", id.name());
            let file = format!("{name}.f16");
            fs::write(partial.join(&file), le_bytes_f16(&vox))
                .with_context(|| format!("writing {file}"))?;
            arrays.insert(
                name,
                json!({"file": file, "dtype": "<f2", "shape": [frames, BINS, h, w]}),
            );
            total_events += info.iter().map(|i| i.events as u64).sum::<u64>();
            cams_json.insert(
                id.name().to_string(),
                json!({
                    "events": info.iter().map(|i| i.events).collect::<Vec<_>>(),
                    "first_event_us": info.iter().map(|i| i.first_t).collect::<Vec<_>>(),
                    "norm_mean": info.iter().map(|i| i.mean).collect::<Vec<_>>(),
                    "norm_std": info.iter().map(|i| i.std).collect::<Vec<_>>(),
                }),
            );
        }
        fs::write(partial.join("depth.f32"), le_bytes_f32(&depth)).context("writing depth.f32")?;
        arrays.insert(
            "depth".into(),
            json!({"file": "depth.f32", "dtype": "<f4", "shape": [frames, dh, dw]}),
        );
        let ev = sim.event_config();
        let header = json!({
            "format": FORMAT,
            "version": VERSION,
            "clip": index,
            "frames": frames,
            "width": w,
            "height": h,
            "window_us": WINDOW_US,
            "bins": BINS,
            "normalisation": "std per window (network.md 1.2); all-zero windows stay zero",
            "frame_time_us": times,
            "world_from_rect_left": poses,
            "pose_layout": "tx ty tz qx qy qz qw (world_from_camera, rectified left camera)",
            "intrinsics": [k.fx, k.fy, k.cx, k.cy],
            "baseline_m": rig.baseline_m(),
            "depth_step": DEPTH_STEP,
            "depth_convention": "z-depth in metres of rectified left pixel (step*u, step*v) at frame_time_us; 0 = no surface (sky)",
            "arrays": arrays,
            "cameras": cams_json,
            "sim": {
                "scene": config.scene,
                "seed": config.seed,
                "camera": config.camera,
                "trajectory": sim.trajectory().kind().name(),
                "duration_s": config.duration_s,
                "night": config.scene_options.night,
                "rig_rotation_deg": config.rig_rotation_deg,
                "threshold_on": ev.threshold_on,
                "threshold_off": ev.threshold_off,
                "refractory_us": ev.refractory_us,
                "background_rate_hz": ev.background_rate_hz,
            },
        });
        fs::write(
            partial.join("header.json"),
            serde_json::to_string_pretty(&header)?,
        )
        .context("writing header.json")?;
        fs::rename(&partial, &done).with_context(|| format!("finishing {}", done.display()))?;
        Ok((
            config.duration_s,
            start.elapsed().as_secs_f64(),
            total_events,
        ))
    }

    /// Writes `args.clips` clips into `dir`, skipping those already complete.
    pub fn write(args: &SimulateArgs, dir: &Path, quiet: bool) -> Result<()> {
        fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let start = Instant::now();
        let (mut sim_s, mut made) = (0.0, 0usize);
        for i in 0..args.clips {
            if dir.join(format!("clip_{i:06}")).is_dir() {
                continue;
            }
            let (s, wall, events) = write_clip(args, dir, i)?;
            sim_s += s;
            made += 1;
            if !quiet {
                eprintln!(
                    "clip {i}/{}: {s:.1} s simulated in {wall:.1} s wall ({:.3} sim s / wall s), {events} events",
                    args.clips,
                    s / wall
                );
            }
        }
        if !quiet {
            let wall = start.elapsed().as_secs_f64();
            eprintln!(
                "training cache {}: {made} new clips, {sim_s:.1} s simulated in {wall:.1} s wall",
                dir.display()
            );
        }
        Ok(())
    }
}
