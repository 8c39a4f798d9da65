//! Tracking: a source through the synchroniser, the frame builder and the tracker, with the
//! trajectory written as TUM, `/pose` in an MCAP and JSON lines. Shared by `sdevo run` and by
//! `sdevo replay` when it is asked for poses.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::Args;
use events::{CameraId, EventBatch, SourceKind, StampedPose};
use pipeline::net::{DevoNet, Threads};
use pipeline::track::{DevoFrontEnd, FrameOutcome, Tracker, TrackerConfig};
use recording::{Recorder, RecorderConfig};
use serde_json::json;
use transport::{Pacer, RingConfig, StereoReceiver, SyncConfig, SystemClock};

use super::common::{AnySource, parse_sync};
use crate::runtime::frames::{FrameBuilder, FrameOptions};
use crate::runtime::sinks::{TrajectoryFile, pose_json};
use crate::runtime::track::{LoopSummary, StepEvent, geometry, run_loop, stamped};

/// Tracking options.
#[derive(Args, Debug, Clone, Default)]
pub struct TrackArgs {
    /// Calibration: a file, a folder, or LEFT,RIGHT files (default: the one stored in the
    /// recording or simulator).
    #[arg(long, value_name = "CALIB")]
    pub calib: Option<String>,
    /// Network weights: the official DEVO.pth or a safetensors file.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Tracker preset: dsec, rpg, mvsec, vector, tumvie or m3ed (default: config.py defaults).
    #[arg(long, value_name = "NAME")]
    pub preset: Option<String>,
    /// Tracker configuration (TOML; keys of tracker.md §4, optional `preset = "NAME"`).
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// Override one configuration key (repeatable): `--set keyframe_thresh=12.5`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Write the trajectory (TUM: seconds, world ← left camera; rewritten atomically as it grows).
    #[arg(short = 'o', long, value_name = "EST.tum")]
    pub output: Option<PathBuf>,
    /// Also record the events and the online poses (`/pose`) into this MCAP.
    #[arg(long, value_name = "OUT.mcap")]
    pub record: Option<PathBuf>,
    /// Write per-stage latency statistics and run counts as JSON to this file.
    #[arg(long, value_name = "FILE.json")]
    pub stats_json: Option<PathBuf>,
    /// Voxel window at the start of each tick, ms (the reference uses 50 of every 100).
    #[arg(long, default_value_t = 50)]
    pub voxel_ms: u32,
    /// Remove hot pixels from the voxel grids (the reference does so for TUM-VIE and M3ED).
    #[arg(long)]
    pub hot_pixels: bool,
    /// Network threads: `all` (rayon's pool) or `1`.
    #[arg(long, default_value = "all")]
    pub threads: String,
    /// Seed of the patch selection.
    #[arg(long, default_value_t = 1234)]
    pub seed: u64,
}

impl TrackArgs {
    /// Whether any option that only tracking uses was given.
    pub fn wanted(&self) -> bool {
        self.output.is_some()
            || self.record.is_some()
            || self.weights.is_some()
            || self.stats_json.is_some()
            || self.preset.is_some()
            || self.config.is_some()
    }

    /// The tracker configuration: preset (or the config file's `preset`), then the file's
    /// keys, then `--set` overrides.
    pub fn tracker_config(&self) -> Result<TrackerConfig> {
        let mut table = toml::Table::new();
        let mut preset = self.preset.clone();
        if let Some(path) = &self.config {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let mut t: toml::Table = text
                .parse()
                .with_context(|| format!("{}: not valid TOML", path.display()))?;
            if let Some(p) = t.remove("preset") {
                let Some(p) = p.as_str() else {
                    bail!("{}: `preset` must be a string", path.display());
                };
                if preset.is_none() {
                    preset = Some(p.to_string());
                }
            }
            table = t;
        }
        for kv in &self.set {
            let Some((k, v)) = kv.split_once('=') else {
                bail!("--set {kv:?}: expected KEY=VALUE");
            };
            let value: toml::Value = format!("v = {v}")
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(v.to_string()));
            table.insert(k.trim().to_string(), value);
        }
        let base = match &preset {
            Some(p) => TrackerConfig::preset(p).map_err(anyhow::Error::msg)?,
            None => TrackerConfig::default(),
        };
        if table.is_empty() {
            return Ok(base);
        }
        let mut merged = toml::Table::try_from(&base).context("serialising the base config")?;
        for (k, v) in table {
            merged.insert(k, v);
        }
        let what = self
            .config
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "--set".to_string());
        toml::Value::Table(merged)
            .try_into::<TrackerConfig>()
            .with_context(|| format!("{what}: bad tracker configuration"))
    }

    fn threads(&self) -> Result<Threads> {
        match self.threads.as_str() {
            "all" => Ok(Threads::All),
            "1" => Ok(Threads::Single),
            other => bail!("--threads {other:?}: expected `all` or `1`"),
        }
    }
}

/// Loads the network weights named by `--weights`.
pub fn load_weights(path: Option<&Path>) -> Result<DevoNet> {
    let Some(path) = path else {
        bail!(
            "no network weights: pass --weights FILE (the official DEVO.pth, or safetensors exported by training/)"
        );
    };
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    DevoNet::from_bytes(&bytes).with_context(|| format!("{}: not usable weights", path.display()))
}

/// Options of the source side, from the calling command.
pub struct SourceOptions {
    /// Tick length, µs.
    pub window_us: i64,
    /// Stall timeout for live sources, µs.
    pub stall_timeout_us: i64,
    /// `--sync` value.
    pub sync: String,
    /// Pacing speed, if any.
    pub speed: Option<f64>,
    /// One JSON line per pose and a summary object on stdout.
    pub json: bool,
}

/// What tracking needs before a source is opened (checked first: opening a source can take a
/// while).
pub struct Prepared {
    config: TrackerConfig,
    net: DevoNet,
}

/// Reads and checks the configuration and the weights.
pub fn prepare(args: &TrackArgs) -> Result<Prepared> {
    let config = args.tracker_config()?;
    config.validate()?;
    args.threads()?;
    Ok(Prepared {
        config,
        net: load_weights(args.weights.as_deref())?,
    })
}

/// Tracks `any` to the end; writes the outputs `args` asks for.
pub fn run(
    any: &mut AnySource,
    prepared: Prepared,
    args: &TrackArgs,
    src: &SourceOptions,
    quiet: bool,
) -> Result<()> {
    let Prepared { config, net } = prepared;
    let source = any.as_source();
    let info = source.open().context("opening the source")?.clone();
    if !info.is_stereo() {
        bail!(
            "{}: tracking needs a stereo source (found one camera); give two recordings or a file with both topics",
            info.name
        );
    }
    let rig = match (&args.calib, &info.calibration) {
        (Some(f), _) => calib::load_arg(f).with_context(|| format!("loading calibration {f}"))?,
        (None, Some(cal)) => calib::parse_embedded(cal)
            .with_context(|| format!("the calibration stored in {}", info.name))?,
        (None, None) => bail!("{} holds no calibration; pass --calib FILE", info.name),
    };
    for cam in &info.cameras {
        rig.check_resolution(cam.id, cam.width as u32, cam.height as u32, &cam.origin)?;
    }
    let live = info.kind == SourceKind::Live;
    let frame_opts = FrameOptions {
        voxel_duration_us: args.voxel_ms as i64 * 1000,
        remove_hot_pixels: args.hot_pixels,
        ..FrameOptions::default()
    };
    if frame_opts.voxel_duration_us > src.window_us {
        bail!(
            "--voxel-ms {} is longer than the window ({} ms)",
            args.voxel_ms,
            src.window_us / 1000
        );
    }
    let mut builder = FrameBuilder::new(&rig, frame_opts)?;
    let geom = geometry(&rig);
    let front = DevoFrontEnd::new(net, args.threads()?, args.seed);
    let mut tracker = Tracker::new(config, geom, front).context("setting up the tracker")?;
    let traj_file = match &args.output {
        Some(p) => Some(TrajectoryFile::create(p)?),
        None => None,
    };
    let mut recorder = match &args.record {
        Some(p) => Some(
            Recorder::create(p, &info, RecorderConfig::default())
                .with_context(|| format!("creating {}", p.display()))?,
        ),
        None => None,
    };
    let mapping = parse_sync(&src.sync, info.shared_clock)?;
    let pacer = match src.speed {
        None => None,
        Some(s) => Some(Arc::new(
            Pacer::new(Box::new(SystemClock::default()), s)
                .with_context(|| format!("--speed {s}: must be between 0.25 and 8"))?,
        )),
    };
    let streams = source.start()?;
    let sync = SyncConfig {
        window_us: src.window_us,
        stall_timeout_us: src.stall_timeout_us,
        mapping,
        ..SyncConfig::default()
    };
    let mut rx = StereoReceiver::start(streams, info.kind, sync, RingConfig::default(), pacer)?;
    if !quiet {
        let (w, h) = builder.size();
        eprintln!(
            "tracking {} ({} source, {w}×{h} rectified, baseline {:.4} m, {} network, {} patches/frame)",
            info.name,
            if live { "live" } else { "replay" },
            rig.baseline_m(),
            net_summary(tracker.front_end().net()),
            tracker.config().patches_per_frame
        );
    }
    let bar = super::common::progress(0, quiet || src.json, "frames");
    let mut batches = [
        EventBatch::with_capacity(CameraId::Left, 0),
        EventBatch::with_capacity(CameraId::Right, 0),
    ];
    let mut poses_written = 0u64;
    let mut last_checkpoint = 0u64;
    let mut record_error: Option<anyhow::Error> = None;
    let window_us = src.window_us;
    let result = run_loop(
        |w| rx.next_window(w).map_err(anyhow::Error::from),
        &mut builder,
        &mut tracker,
        live,
        window_us,
        |ev: StepEvent<'_>, tracker| {
            if let Some(rec) = recorder.as_mut()
                && record_error.is_none()
            {
                for id in CameraId::BOTH {
                    let b = &mut batches[id.index()];
                    b.clear();
                    b.events.extend_from_slice(ev.window.camera(id));
                    b.triggers
                        .extend_from_slice(&ev.window.triggers[id.index()]);
                    b.watermark = ev.window.window.end;
                    b.seq = ev.window.index;
                    if let Err(e) = rec.write_batch(b) {
                        record_error = Some(e.into());
                    }
                }
            }
            match ev.report {
                Ok(rep) => {
                    if let Some(pose) = rep.world_from_cam
                        && rep.outcome != FrameOutcome::FirstFrameDropped
                        && rep.outcome != FrameOutcome::EmptyWindow
                    {
                        let p = stamped(rep.t_us, &pose);
                        if let Some(rec) = recorder.as_mut()
                            && record_error.is_none()
                            && let Err(e) = rec.write_pose(&p)
                        {
                            record_error = Some(e.into());
                        }
                        if src.json {
                            println!("{}", pose_json(ev.frame.index, &p, rep.initialised));
                        }
                        poses_written += 1;
                    }
                    if rep.lost && !quiet {
                        bar.suspend(|| {
                            eprintln!(
                                "warning: track lost at t = {:.3} s; re-initialising",
                                rep.t_us as f64 * 1e-6
                            )
                        });
                    }
                }
                Err(msg) => {
                    if !quiet {
                        bar.suspend(|| eprintln!("warning: window {}: {msg}", ev.window.index));
                    }
                }
            }
            bar.inc(1);
            // Checkpoint the TUM file every 50 frames (cheap next to a step), so a crash or a
            // kill leaves the poses so far on disk.
            if let Some(f) = &traj_file
                && ev.frame.index >= last_checkpoint + 50
            {
                last_checkpoint = ev.frame.index;
                let poses: Vec<StampedPose> = tracker
                    .trajectory()
                    .iter()
                    .map(|p| stamped(p.t_us, &p.world_from_cam))
                    .collect();
                f.write(&poses)?;
            }
            Ok(())
        },
    );
    bar.finish_and_clear();
    let sync_stats = rx.sync_stats();
    rx.shutdown();
    let _ = source.stop();
    let trajectory: Vec<StampedPose> = tracker
        .finish()
        .iter()
        .map(|p| stamped(p.t_us, &p.world_from_cam))
        .collect();
    if let Some(f) = &traj_file {
        f.write(&trajectory)?;
    }
    let summary = match result {
        Ok(s) => s,
        Err(e) => {
            if let Some(rec) = recorder {
                let kept = rec.abandon();
                eprintln!("the recording so far is kept in {}", kept.display());
            }
            return Err(e.context(format!(
                "tracking stopped; the {} poses so far are in the trajectory file",
                trajectory.len()
            )));
        }
    };
    if let Some(rec) = recorder {
        if let Some(e) = record_error {
            let kept = rec.abandon();
            return Err(e.context(format!(
                "recording failed; what was written is kept in {}",
                kept.display()
            )));
        }
        rec.finish().context("finishing the recording")?;
    }
    report(&summary, &trajectory, poses_written, args, src.json, quiet)?;
    if sync_stats.stalled_windows > 0 && !quiet {
        eprintln!(
            "warning: {} windows had a stalled camera",
            sync_stats.stalled_windows
        );
    }
    for w in any.warnings() {
        eprintln!("warning: {w}");
    }
    Ok(())
}

fn net_summary(net: &DevoNet) -> String {
    let d = net.dims();
    format!(
        "dim {} / fnet {} / inet {} ({:.2} M parameters)",
        d.dim,
        d.dim_fnet,
        d.dim_inet,
        net.info().total_params() as f64 / 1e6
    )
}

fn report(
    s: &LoopSummary,
    trajectory: &[StampedPose],
    online_poses: u64,
    args: &TrackArgs,
    json: bool,
    quiet: bool,
) -> Result<()> {
    let path_m: f64 = trajectory
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0].pose.translation, w[1].pose.translation);
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        })
        .sum();
    let obj = json!({
        "windows": s.windows, "stepped": s.stepped, "overrun_dropped": s.overrun_dropped,
        "empty_windows": s.empty, "incomplete_windows": s.incomplete, "errors": s.errors,
        "first_errors": s.first_errors, "lost": s.lost, "nonfinite_outputs": s.nonfinite,
        "poses": trajectory.len(), "online_poses": online_poses, "path_length_m": path_m,
        "wall_s": s.wall_s,
        "frames_per_s": if s.wall_s > 0.0 { s.stepped as f64 / s.wall_s } else { 0.0 },
        "stages": s.stages.to_json(),
    });
    if let Some(p) = &args.stats_json {
        std::fs::write(p, serde_json::to_string_pretty(&obj)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if json {
        println!("{}", json!({ "summary": obj }));
    } else if !quiet {
        eprintln!(
            "{} windows, {} stepped ({:.1} frames/s), {} poses over {:.2} m; {} empty, {} dropped for overrun, {} errors, {} losses",
            s.windows,
            s.stepped,
            if s.wall_s > 0.0 {
                s.stepped as f64 / s.wall_s
            } else {
                0.0
            },
            trajectory.len(),
            path_m,
            s.empty,
            s.overrun_dropped,
            s.errors,
            s.lost
        );
        eprint!("{}", s.stages.table());
        if let Some(p) = &args.output {
            eprintln!("trajectory written to {}", p.display());
        }
    }
    Ok(())
}
