//! `sdevo calib show FILE [--json]` and `sdevo calib check RECORDING --calib FILE -o check.png`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use calib::{RectificationSource, StereoMaps, StereoRig};
use events::{CameraId, Event};

/// `sdevo calib`: inspect a stereo calibration.
#[derive(clap::Args, Debug)]
pub struct CalibArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: CalibCommand,
}

/// The `calib` subcommands.
#[derive(clap::Subcommand, Debug)]
pub enum CalibCommand {
    /// Print the stereo rig a calibration describes.
    Show {
        /// A Kalibr camchain, a DSEC cam_to_cam.yaml, an sdevo calibration, a folder with
        /// left.yaml and right.yaml, or `LEFT,RIGHT` camera_info files.
        file: String,
        /// Print JSON (baseline_m, width, height, fx, fy, cx, cy, ...).
        #[arg(long)]
        json: bool,
    },
    /// Draw a rectified event image pair with horizontal epipolar lines.
    Check {
        /// The recording to take events from.
        recording: PathBuf,
        /// Calibration (as for `show`); the recording's own calibration when absent.
        #[arg(long)]
        calib: Option<String>,
        /// Output PNG.
        #[arg(short = 'o', long = "output", default_value = "check.png")]
        output: PathBuf,
    },
}

/// Runs `sdevo calib ...`.
pub fn run(args: &CalibArgs, quiet: bool) -> Result<()> {
    match &args.command {
        CalibCommand::Show { file, json } => {
            let rig =
                calib::load_arg(file).with_context(|| format!("loading calibration {file}"))?;
            if *json {
                println!("{}", serde_json::to_string_pretty(&rig_json(&rig))?);
            } else {
                print!("{}", rig_text(&rig));
            }
            Ok(())
        }
        CalibCommand::Check {
            recording,
            calib: file,
            output,
        } => {
            let (rig, left, right) = read_recording_events(recording, file.as_deref())?;
            let maps = StereoMaps::new(&rig);
            let img = calib::render_check_image(&left, &right, &rig, &maps);
            img.write_png(output)
                .with_context(|| format!("writing {}", output.display()))?;
            if !quiet {
                eprintln!(
                    "wrote {} ({}x{}; {} left and {} right events; lines every {} rows)",
                    output.display(),
                    img.width,
                    img.height,
                    left.len(),
                    right.len(),
                    calib::line_spacing(img.height)
                );
            }
            Ok(())
        }
    }
}

/// The calibration (from `--calib`, else the recording's own) and the first 100 ms of left and
/// right events of a recording, checked against the rig's sizes.
fn read_recording_events(
    recording: &std::path::Path,
    file: Option<&str>,
) -> Result<(StereoRig, Vec<Event>, Vec<Event>)> {
    use events::{EventBatch, EventSource, StreamStatus};
    let mut src = recording::ReplaySource::new(recording::ReplayConfig {
        paths: vec![recording.to_path_buf()],
        duration_us: Some(100_000),
        ..recording::ReplayConfig::default()
    });
    let info = src
        .open()
        .with_context(|| format!("opening {}", recording.display()))?
        .clone();
    let rig = match (file, &info.calibration) {
        (Some(f), _) => calib::load_arg(f).with_context(|| format!("loading calibration {f}"))?,
        (None, Some(cal)) => calib::parse_embedded(cal)
            .with_context(|| format!("the calibration inside {}", recording.display()))?,
        (None, None) => bail!(
            "{} holds no calibration; pass --calib FILE",
            recording.display()
        ),
    };
    if !info.is_stereo() {
        bail!(
            "{}: calib check needs a stereo recording (found {} event topic)",
            recording.display(),
            info.cameras.len()
        );
    }
    for cam in &info.cameras {
        rig.check_resolution(cam.id, cam.width as u32, cam.height as u32, &cam.origin)?;
    }
    let mut out = (Vec::new(), Vec::new());
    for mut stream in src.start()? {
        let mut batch = EventBatch::with_capacity(stream.camera(), 1 << 15);
        loop {
            let status = stream.next_batch(&mut batch)?;
            let dst = if stream.camera() == CameraId::Left {
                &mut out.0
            } else {
                &mut out.1
            };
            dst.extend_from_slice(&batch.events);
            if status == StreamStatus::End {
                break;
            }
        }
    }
    Ok((rig, out.0, out.1))
}

fn rig_json(rig: &StereoRig) -> serde_json::Value {
    let (w, h) = rig.rectified_size();
    let kl = rig.rectified(CameraId::Left);
    let kr = rig.rectified(CameraId::Right);
    let cam = |id: CameraId| {
        let m = rig.camera(id);
        let k = m.pinhole();
        serde_json::json!({
            "width": m.width(), "height": m.height(),
            "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
            "distortion_model": m.distortion_name(), "distortion_coeffs": m.coeffs(),
            "rectification_matrix": rig.rect_from_cam(id).transpose().as_slice(),
            "projection_matrix": rig.projection(id).transpose().as_slice(),
        })
    };
    let e = rig.cam_right_from_cam_left();
    serde_json::json!({
        "name": rig.name(),
        "baseline_m": rig.baseline_m(),
        "width": w, "height": h,
        "fx": kl.fx, "fy": kl.fy, "cx": kl.cx, "cy": kl.cy,
        "cx_right": kr.cx,
        "rectification": match rig.rectification_source() {
            RectificationSource::File => "file".to_string(),
            RectificationSource::Bouguet { alpha } => format!("bouguet alpha {alpha}"),
        },
        "cam_right_from_cam_left": {
            "rotation": e.rotation.transpose().as_slice(),
            "translation_m": e.translation_m.as_slice(),
        },
        "left": cam(CameraId::Left),
        "right": cam(CameraId::Right),
        "notes": rig.notes(),
    })
}

fn rig_text(rig: &StereoRig) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let (w, h) = rig.rectified_size();
    let k = rig.rectified(CameraId::Left);
    let _ = writeln!(s, "calibration  {}", rig.name());
    let _ = writeln!(
        s,
        "baseline     {:.6} m (right camera at +x of the left)",
        rig.baseline_m()
    );
    let _ = writeln!(
        s,
        "rectified    {w}x{h}  fx {:.4}  fy {:.4}  cx {:.4}  cy {:.4}",
        k.fx, k.fy, k.cx, k.cy
    );
    let cr = rig.rectified(CameraId::Right).cx;
    if cr != k.cx {
        let _ = writeln!(s, "             right cx {cr:.4} (not zero-disparity)");
    }
    let _ = writeln!(s, "source       {:?}", rig.rectification_source());
    for id in CameraId::BOTH {
        let m = rig.camera(id);
        let p = m.pinhole();
        let _ = writeln!(
            s,
            "{:<12} {}x{}  fx {:.4}  fy {:.4}  cx {:.4}  cy {:.4}  {} {:?}",
            id.name(),
            m.width(),
            m.height(),
            p.fx,
            p.fy,
            p.cx,
            p.cy,
            m.distortion_name(),
            m.coeffs()
        );
    }
    let t = rig.cam_right_from_cam_left().translation_m;
    let _ = writeln!(s, "T_right_left t = [{:.6}, {:.6}, {:.6}] m", t.x, t.y, t.z);
    for n in rig.notes() {
        let _ = writeln!(s, "note         {n}");
    }
    s
}
