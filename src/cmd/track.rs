//! Tracking: a source through the synchroniser, the frame builder and the tracker, with the
//! trajectory written as TUM, `/pose` in an MCAP and JSON lines. Shared by `sdevo run` and by
//! `sdevo replay` when it is asked for poses.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::Args;
use events::{CameraId, EventBatch, SourceKind, StampedPose};
use pipeline::eval::{AlignOptions, Trajectory, TumRpeOptions, ate, tum_rpe};
use pipeline::net::{DevoNet, StateDict, Threads};
use pipeline::track::{DevoFrontEnd, FrameOutcome, FrontEnd, Tracker, TrackerConfig};
use pipeline_gpu::Backend;
use recording::{Recorder, RecorderConfig};
use serde_json::json;
use transport::{Pacer, RingConfig, StereoReceiver, SyncConfig, SystemClock};

use super::common::{AnySource, parse_sync};
use crate::plot::{EST_COLOR, GT_COLOR, Series};
use crate::runtime::frames::{FrameBuilder, FrameOptions};
use crate::runtime::sinks::{TrajectoryFile, pose_json};
use crate::runtime::track::{LoopSummary, StepEvent, geometry, run_loop, stamped};

/// Tracking options.
#[derive(Args, Debug, Clone, Default)]
pub struct TrackArgs {
    /// Ground truth found beside the recording (a dataset folder whose events come from a bag
    /// that does not carry it), used by `--eval` and `--gt-out` when the source has none.
    #[arg(skip)]
    pub sequence_ground_truth: Vec<events::StampedPose>,
    /// Calibration: a file, a folder, or LEFT,RIGHT files (default: the one stored in the
    /// recording or simulator).
    #[arg(long, value_name = "CALIB")]
    pub calib: Option<String>,
    /// Network weights: the official DEVO.pth or a safetensors file.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Tracker preset: dsec, rpg, mvsec, vector, tumvie, m3ed or sim (default: config.py defaults; a dataset folder uses its own, a `sim:` source `sim`).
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
    /// Network backend: `auto` (a hardware GPU when present, else the CPU), `cpu` or `gpu`
    /// (any adapter, software Vulkan included).
    #[arg(long, default_value = "auto")]
    pub backend: String,
    /// At the end, evaluate against ground truth: `--eval=GT.tum`, or `--eval` alone for the
    /// ground truth the source carries (simulator, dataset folders). Prints ATE (SE(3)) and the
    /// TUM-script RPE.
    #[arg(
        long,
        value_name = "GT.tum",
        num_args = 0..=1,
        require_equals = true,
        default_missing_value = ""
    )]
    pub eval: Option<String>,
    /// Write the ground truth the source carries (simulator, dataset folders; TUM, world ←
    /// left camera) to this file.
    #[arg(long, value_name = "GT.tum")]
    pub gt_out: Option<PathBuf>,
    /// With --eval: draw estimate and ground truth (top view, axes against time) to this PNG.
    #[arg(long, value_name = "OUT.png")]
    pub plot: Option<PathBuf>,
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
            || self.eval.is_some()
            || self.gt_out.is_some()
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

    fn backend(&self) -> Result<Backend> {
        self.backend
            .parse::<Backend>()
            .map_err(|e| anyhow::anyhow!("--backend {:?}: {e}", self.backend))
    }

    fn threads(&self) -> Result<Threads> {
        match self.threads.as_str() {
            "all" => Ok(Threads::All),
            "1" => Ok(Threads::Single),
            other => bail!("--threads {other:?}: expected `all` or `1`"),
        }
    }
}

/// Loads the network weights named by `--weights` (checked as a complete DEVO network), or the
/// built-in lite weights when none is named. Returns them with a name for logs.
pub fn load_weights(path: Option<&Path>) -> Result<(StateDict, String)> {
    let Some(path) = path else {
        let sd = StateDict::from_bytes(pipeline::net::BUILTIN_WEIGHTS)
            .context("the built-in weights")?;
        return Ok((sd, pipeline::net::BUILTIN_WEIGHTS_NAME.to_string()));
    };
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let sd = StateDict::from_bytes(&bytes)
        .with_context(|| format!("{}: not usable weights", path.display()))?;
    DevoNet::from_state_dict(&sd)
        .with_context(|| format!("{}: not usable weights", path.display()))?;
    Ok((sd, path.display().to_string()))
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
    weights: StateDict,
    /// Where the weights came from (a path, or the built-in weights).
    weights_name: String,
    /// The preset came from the command line or the config file (a dataset's own preset then
    /// does not replace it).
    explicit_preset: bool,
}

/// Reads and checks the configuration and the weights.
pub fn prepare(args: &TrackArgs) -> Result<Prepared> {
    let config = args.tracker_config()?;
    config.validate()?;
    args.threads()?;
    args.backend()?;
    if args.plot.is_some() && args.eval.is_none() {
        bail!("--plot needs --eval (the plot shows the estimate against ground truth)");
    }
    if args.gt_out.is_some() && args.eval.as_deref().is_some_and(|e| !e.is_empty()) {
        bail!(
            "--gt-out writes the ground truth the source carries; it does not go with --eval=FILE"
        );
    }
    let (weights, weights_name) = load_weights(args.weights.as_deref())?;
    Ok(Prepared {
        config,
        weights,
        weights_name,
        explicit_preset: args.preset.is_some() || args.config.is_some(),
    })
}

impl Prepared {
    /// Uses a dataset's preset when none was given explicitly; returns its name if used.
    pub fn apply_dataset_preset(
        &mut self,
        args: &TrackArgs,
        preset: Option<&str>,
    ) -> Result<Option<String>> {
        let Some(p) = preset else { return Ok(None) };
        if self.explicit_preset {
            return Ok(None);
        }
        let with = TrackArgs {
            preset: Some(p.to_string()),
            ..args.clone()
        };
        self.config = with.tracker_config()?;
        self.config.validate()?;
        Ok(Some(p.to_string()))
    }
}

/// Tracks `any` to the end; writes the outputs `args` asks for.
pub fn run(
    any: &mut AnySource,
    prepared: Prepared,
    args: &TrackArgs,
    src: &SourceOptions,
    quiet: bool,
) -> Result<()> {
    let Prepared {
        config,
        weights,
        weights_name,
        ..
    } = prepared;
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
    let builder = FrameBuilder::new(&rig, frame_opts)?;
    let geom = geometry(&rig);
    let net_line = format!(
        "{} ({weights_name})",
        net_summary(&DevoNet::from_state_dict(&weights)?)
    );
    let (w, h) = builder.size();
    let choice = pipeline_gpu::choose(
        args.backend()?,
        &weights,
        pipeline_gpu::GpuConfig::tracker(h, w),
    );
    let use_gpu = match &choice {
        Ok(c) => {
            if !quiet {
                eprintln!("{}", c.note);
            }
            c.gpu.is_some()
        }
        Err(e) => bail!("--backend {}: {e}", args.backend),
    };
    drop(choice);
    let ctx = Context_ {
        info: &info,
        rig: &rig,
        live,
        net_line,
    };
    if use_gpu {
        let max_edges = config.patches_per_frame * (config.patch_lifetime * 2 + 2) * 4
            + config.patches_per_frame * config.removal_window * 2;
        let front = match pipeline_gpu::GpuFrontEnd::new(weights.clone(), args.seed, max_edges) {
            Ok(f) => Some(f),
            Err(e) => {
                eprintln!("warning: the GPU front end failed ({e}); running on the CPU");
                None
            }
        };
        if let Some(front) = front {
            let tracker = Tracker::new(config, geom, front).context("setting up the tracker")?;
            return track_with(any, tracker, builder, ctx, args, src, quiet);
        }
    }
    let net = DevoNet::from_state_dict(&weights)?;
    let front = DevoFrontEnd::new(net, args.threads()?, args.seed);
    let tracker = Tracker::new(config, geom, front).context("setting up the tracker")?;
    track_with(any, tracker, builder, ctx, args, src, quiet)
}

/// What the generic part of a run needs to know about the source.
struct Context_<'a> {
    info: &'a events::SourceInfo,
    rig: &'a calib::StereoRig,
    live: bool,
    net_line: String,
}

/// Host ↔ device bytes of a front end (the GPU's; none for the CPU), for the summary line.
trait Transfers {
    fn transfers(&self) -> Option<pipeline_gpu::Traffic> {
        None
    }
}

impl Transfers for DevoFrontEnd {}

impl Transfers for pipeline_gpu::GpuFrontEnd {
    fn transfers(&self) -> Option<pipeline_gpu::Traffic> {
        Some(self.traffic())
    }
}

fn track_with<F: FrontEnd + Transfers>(
    any: &mut AnySource,
    mut tracker: Tracker<F>,
    mut builder: FrameBuilder,
    ctx: Context_<'_>,
    args: &TrackArgs,
    src: &SourceOptions,
    quiet: bool,
) -> Result<()> {
    let (info, rig, live) = (ctx.info, ctx.rig, ctx.live);
    let source = any.as_source();
    let own_gt: &[events::StampedPose] = if info.ground_truth.is_empty() {
        &args.sequence_ground_truth
    } else {
        &info.ground_truth
    };
    if let Some(p) = &args.gt_out {
        if own_gt.is_empty() {
            bail!("--gt-out: {} carries no ground truth", info.name);
        }
        TrajectoryFile::create(p)?.write(own_gt)?;
    }
    let traj_file = match &args.output {
        Some(p) => Some(TrajectoryFile::create(p)?),
        None => None,
    };
    let mut recorder = match &args.record {
        Some(p) => Some(
            Recorder::create(p, info, RecorderConfig::default())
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
            ctx.net_line,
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
    if let Some(t) = tracker.front_end().transfers()
        && !quiet
    {
        let n = tracker.frames().max(1) as f64;
        eprintln!(
            "GPU transfers: {:.1} KB up, {:.1} KB down per frame ({} frames)",
            t.up_bytes as f64 / n / 1e3,
            t.down_bytes as f64 / n / 1e3,
            tracker.frames()
        );
    }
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
    if let Some(gt) = &args.eval {
        evaluate_run(
            &trajectory,
            gt,
            &info.name,
            own_gt,
            args.plot.as_deref(),
            src.json,
            quiet,
        )?;
    }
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

/// `--eval`: ATE and the TUM-script RPE of the run against a TUM file or the source's own
/// ground truth, and the optional plot.
fn evaluate_run(
    trajectory: &[StampedPose],
    gt: &str,
    source_name: &str,
    own_gt: &[events::StampedPose],
    plot: Option<&Path>,
    json: bool,
    quiet: bool,
) -> Result<()> {
    let to_traj = |poses: &[StampedPose]| -> Result<Trajectory> {
        let mut t = Trajectory::new();
        for p in poses {
            t.push(
                p.t.0 as f64 * 1e-6,
                p.pose.translation,
                p.pose.rotation_xyzw,
            )?;
        }
        Ok(t)
    };
    let (gt_traj, gt_name) = if gt.is_empty() {
        if own_gt.is_empty() {
            bail!("--eval: {source_name} carries no ground truth; give a TUM file (--eval GT.tum)");
        }
        (
            to_traj(own_gt)?,
            format!("the ground truth of {source_name}"),
        )
    } else {
        let text = std::fs::read_to_string(gt).with_context(|| format!("reading {gt}"))?;
        (
            Trajectory::parse_tum(&text).with_context(|| format!("{gt}: not a TUM trajectory"))?,
            gt.to_string(),
        )
    };
    let est = to_traj(trajectory)?;
    if trajectory
        .windows(2)
        .all(|w| w[0].pose.translation == w[1].pose.translation)
    {
        bail!(
            "--eval: the estimate never moves ({} poses at one position), so there is nothing to align; the tracker did not initialise",
            trajectory.len()
        );
    }
    let r = ate(&gt_traj, &est, &AlignOptions::default())
        .with_context(|| format!("ATE against {gt_name}"))?;
    let tum = tum_rpe(&gt_traj, &est, &TumRpeOptions::default());
    let path = gt_traj.path_length();
    let pct = if path > 0.0 {
        100.0 * r.stats.rmse / path
    } else {
        f64::NAN
    };
    if json {
        println!(
            "{}",
            json!({"eval": {"ate_rmse_m": r.stats.rmse, "ate_percent_of_path": pct,
                "gt_path_length_m": path, "matched_poses": r.matched_poses(),
                "standstill_ate_m": r.standstill_rmse(),
                "est_path_length_m": r.estimate_path_length(),
                "rpe_trans_cm_per_s": tum.as_ref().ok().map(|t| t.trans.mean * 100.0),
                "ground_truth": gt_name}})
        );
    } else if !quiet {
        eprintln!(
            "ATE (SE(3) aligned) {:.4} m = {:.2} % of the {:.2} m ground-truth path over {} matched poses (standing still: {:.4} m; the estimate travelled {:.2} m){}",
            r.stats.rmse,
            pct,
            path,
            r.matched_poses(),
            r.standstill_rmse(),
            r.estimate_path_length(),
            match &tum {
                Ok(t) => format!("; RPE {:.2} cm/s", t.trans.mean * 100.0),
                Err(e) => format!("; RPE not computed ({e})"),
            }
        );
    }
    if let Some(p) = plot {
        let est_pos: Vec<[f64; 3]> = r.aligned.estimate.iter().map(|q| q.translation).collect();
        let gt_pos: Vec<[f64; 3]> = r.aligned.reference.iter().map(|q| q.translation).collect();
        crate::plot::write_trajectory_png(
            p,
            &format!("sdevo vs ground truth (ATE {:.3} m)", r.stats.rmse),
            &[
                Series {
                    label: "ground truth",
                    stamps: &r.aligned.stamps,
                    positions: &gt_pos,
                    color: GT_COLOR,
                },
                Series {
                    label: "sdevo (SE(3) aligned)",
                    stamps: &r.aligned.stamps,
                    positions: &est_pos,
                    color: EST_COLOR,
                },
            ],
        )?;
        if !quiet {
            eprintln!("plot written to {}", p.display());
        }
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
        "initialised_frames": s.initialised, "probe_rejected": s.probe_rejected,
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
        if s.stepped > 0 && s.initialised == 0 {
            eprintln!(
                "warning: the tracker never initialised ({} of {} frames rejected by the motion probe): too little motion, or a network whose flow does not see it",
                s.probe_rejected, s.stepped
            );
        }
        if let Some(p) = &args.output {
            eprintln!("trajectory written to {}", p.display());
        }
    }
    Ok(())
}
