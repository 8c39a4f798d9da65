//! `sdevo eval`: ATE and RPE of a TUM trajectory against ground truth, as evo computes them,
//! plus the TUM RGB-D script's RPE in cm/s (datasets.md §6).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use pipeline::eval::{
    AlignMode, AlignOptions, AteResult, DeltaUnit, DuplicateStamps, RpeOptions, RpeResult, Stats,
    Trajectory, TumOptions, TumRpeOptions, TumRpeResult, ate, rpe, tum_rpe,
};
use serde_json::{Value, json};

use crate::plot;

/// Alignment of the estimate onto the ground truth.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum AlignArg {
    /// SE(3) Umeyama on positions (`evo_ape -a`).
    Se3,
    /// Sim(3) Umeyama: also absorbs a scale error (`evo_ape -as`).
    Sim3,
    /// No alignment (evo's default).
    None,
    /// Scale only (`evo_ape -s`).
    Scale,
    /// First poses made to coincide (`evo_ape --align_origin`).
    Origin,
}

impl AlignArg {
    fn mode(self) -> AlignMode {
        match self {
            AlignArg::Se3 => AlignMode::Se3,
            AlignArg::Sim3 => AlignMode::Sim3,
            AlignArg::None => AlignMode::None,
            AlignArg::Scale => AlignMode::ScaleOnly,
            AlignArg::Origin => AlignMode::Origin,
        }
    }
}

/// Unit of `--delta` (evo_rpe's `--delta_unit`).
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum DeltaUnitArg {
    /// Frames (poses).
    F,
    /// Metres travelled.
    M,
    /// Degrees rotated.
    D,
    /// Radians rotated.
    R,
}

/// Arguments of `sdevo eval`.
#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Estimated trajectory (TUM: `t tx ty tz qx qy qz qw`, seconds, metres).
    pub estimate: PathBuf,
    /// Ground-truth trajectory (TUM).
    pub ground_truth: PathBuf,
    /// Alignment before ATE and RPE (SE(3) leaves RPE unchanged; Sim(3) and scale rescale it).
    #[arg(long, value_enum, default_value = "se3")]
    pub align: AlignArg,
    /// Largest stamp difference for a matched pair (s); evo's `--t_max_diff`.
    #[arg(long, value_name = "S", default_value_t = pipeline::eval::DEFAULT_MAX_DIFF_S)]
    pub max_diff: f64,
    /// Added to the estimate's stamps before matching (s); evo's `--t_offset`.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 0.0,
        allow_hyphen_values = true
    )]
    pub offset: f64,
    /// Estimate the alignment from the first N matched poses only (evo's `--n_to_align`).
    #[arg(long, value_name = "N")]
    pub n_to_align: Option<usize>,
    /// RPE pair distance (evo_rpe's `--delta`).
    #[arg(long, value_name = "N", default_value_t = 1.0)]
    pub delta: f64,
    /// Unit of `--delta`: frames, metres, degrees, radians.
    #[arg(long, value_enum, default_value = "f")]
    pub delta_unit: DeltaUnitArg,
    /// RPE over every start pose instead of consecutive pairs (evo's `--all_pairs`).
    #[arg(long)]
    pub all_pairs: bool,
    /// Pair distance (s) of the TUM-script RPE (`evaluate_rpe.py --fixed_delta --delta`).
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub tum_delta: f64,
    /// Keep repeated stamps, as evo does, instead of rejecting the file.
    #[arg(long)]
    pub allow_duplicate_stamps: bool,
    /// Conjugate the ground truth by diag(-1, -1, 1) first (DSEC 04a-04f; datasets.md §6.8).
    #[arg(long)]
    pub flip_gt_xy: bool,
    /// Print one JSON object instead of the text report.
    #[arg(long)]
    pub json: bool,
    /// Draw the top view and x/y/z against time, estimate (aligned) and ground truth, as PNG.
    #[arg(long, value_name = "OUT.png")]
    pub plot: Option<PathBuf>,
}

fn read(path: &Path, what: &str, keep_duplicates: bool) -> Result<Trajectory> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading {what} {}", path.display()))?;
    let options = TumOptions {
        duplicate_stamps: if keep_duplicates {
            DuplicateStamps::Keep
        } else {
            DuplicateStamps::Reject
        },
    };
    let t = Trajectory::parse_tum_bytes(&bytes, options);
    let hint = if matches!(t, Err(pipeline::eval::EvalError::DuplicateStamp { .. })) {
        " (pass --allow-duplicate-stamps to keep both poses, as evo does)"
    } else {
        ""
    };
    t.with_context(|| format!("{what} {}{hint}", path.display()))
}

fn stats_json(s: &Stats) -> Value {
    json!({
        "rmse": s.rmse, "mean": s.mean, "median": s.median, "std": s.std,
        "min": s.min, "max": s.max, "sse": s.sse, "count": s.count,
    })
}

fn stats_line(name: &str, s: &Stats, k: f64) -> String {
    format!(
        "{name:<18} rmse {:>10.6}  mean {:>10.6}  median {:>10.6}  std {:>10.6}  min {:>10.6}  max {:>10.6}",
        s.rmse * k,
        s.mean * k,
        s.median * k,
        s.std * k,
        s.min * k,
        s.max * k
    )
}

/// Everything `sdevo eval` computes, for callers that print or plot it themselves
/// (`sdevo replay --eval`, the demo).
pub struct Evaluation {
    /// ATE (always present: the command fails without it).
    pub ate: AteResult,
    /// evo-style RPE, or why it could not be computed.
    pub rpe: std::result::Result<RpeResult, pipeline::eval::EvalError>,
    /// TUM-script RPE, or why it could not be computed.
    pub tum_rpe: std::result::Result<TumRpeResult, pipeline::eval::EvalError>,
}

/// Runs ATE, RPE and the TUM-script RPE with the command's options.
pub fn evaluate(est: &Trajectory, gt: &Trajectory, a: &EvalArgs) -> Result<Evaluation> {
    let align = AlignOptions {
        align: a.align.mode(),
        max_diff_s: a.max_diff,
        offset_s: a.offset,
        n_to_align: a.n_to_align,
    };
    let ate = ate(gt, est, &align).context("ATE")?;
    let rpe_opts = RpeOptions {
        align,
        delta: a.delta,
        delta_unit: match a.delta_unit {
            DeltaUnitArg::F => DeltaUnit::Frames,
            DeltaUnitArg::M => DeltaUnit::Meters,
            DeltaUnitArg::D => DeltaUnit::Degrees,
            DeltaUnitArg::R => DeltaUnit::Radians,
        },
        all_pairs: a.all_pairs,
        ..RpeOptions::default()
    };
    let rpe = rpe(gt, est, &rpe_opts);
    let tum_opts = TumRpeOptions {
        delta: a.tum_delta,
        offset_s: a.offset,
        ..TumRpeOptions::default()
    };
    let tum_rpe = tum_rpe(gt, est, &tum_opts);
    Ok(Evaluation { ate, rpe, tum_rpe })
}

/// `sdevo eval EST GT`.
pub fn run(a: &EvalArgs, quiet: bool) -> Result<()> {
    if !(a.tum_delta > 0.0 && a.tum_delta.is_finite()) {
        bail!(
            "--tum-delta {} must be a positive number of seconds",
            a.tum_delta
        );
    }
    let est = read(&a.estimate, "estimate", a.allow_duplicate_stamps)?;
    let mut gt = read(&a.ground_truth, "ground truth", a.allow_duplicate_stamps)?;
    if a.flip_gt_xy {
        gt = gt.flipped_xy();
    }
    let ev = evaluate(&est, &gt, a).with_context(|| {
        format!(
            "evaluating {} against {}",
            a.estimate.display(),
            a.ground_truth.display()
        )
    })?;
    let al = ev.ate.aligned.alignment;
    let mode = a.align.mode().name();

    if let Some(path) = &a.plot {
        // The whole estimate, mapped by the alignment found on the matched poses.
        let est_aligned: Vec<[f64; 3]> =
            est.poses().iter().map(|p| al.act(p.translation)).collect();
        let title = format!(
            "ATE {:.4} m ({mode}, {} pairs)   {}",
            ev.ate.stats.rmse,
            ev.ate.matched_poses(),
            a.estimate
                .file_name()
                .and_then(|s| s.to_str())
                .unwrap_or("estimate")
        );
        // The ground truth over the estimate's time span (plus 1 s), so the views show where
        // the two can be compared.
        let (t0, t1) = (est.stamps()[0] - 1.0, est.stamps()[est.len() - 1] + 1.0);
        let lo = gt.stamps().partition_point(|&t| t < t0);
        let hi = gt.stamps().partition_point(|&t| t <= t1).max(lo);
        let (gt_t, gt_p) = if hi > lo {
            (&gt.stamps()[lo..hi], &gt.positions()[lo..hi])
        } else {
            (gt.stamps(), gt.positions())
        };
        plot::write_trajectory_png(
            path,
            &title,
            &[
                plot::Series {
                    label: "ground truth",
                    stamps: gt_t,
                    positions: gt_p,
                    color: plot::GT_COLOR,
                },
                plot::Series {
                    label: "estimate",
                    stamps: est.stamps(),
                    positions: &est_aligned,
                    color: plot::EST_COLOR,
                },
            ],
        )
        .context("--plot")?;
    }

    let rpe_trans = ev.rpe.as_ref().ok().map(|r| r.trans.rmse);
    if a.json {
        let rpe_json = match &ev.rpe {
            Ok(r) => json!({
                "delta": a.delta,
                "delta_unit": format!("{:?}", a.delta_unit).to_lowercase(),
                "all_pairs": a.all_pairs,
                "pairs": r.pairs.len(),
                "trans_m": stats_json(&r.trans),
                "rot_deg": stats_json(&r.rot_deg),
            }),
            Err(e) => json!({ "error": e.to_string() }),
        };
        let tum_json = match &ev.tum_rpe {
            Ok(r) => json!({
                "delta_s": a.tum_delta,
                "pairs": r.pairs.len(),
                "t_mean_cm": r.t_mean_cm(),
                "r_mean_deg": r.r_mean_deg(),
                "trans_m": stats_json(&r.trans),
                "rot_deg": stats_json(&r.rot_deg),
            }),
            Err(e) => json!({ "error": e.to_string() }),
        };
        let out = json!({
            "estimate": a.estimate.display().to_string(),
            "ground_truth": a.ground_truth.display().to_string(),
            "estimate_poses": est.len(),
            "ground_truth_poses": gt.len(),
            "matched_poses": ev.ate.matched_poses(),
            "max_diff_s": a.max_diff,
            "offset_s": a.offset,
            "align": mode,
            "alignment": {
                "scale": al.scale,
                "rotation": al.rotation,
                "translation": al.translation,
            },
            "ate_rmse_m": ev.ate.stats.rmse,
            "ate_m": stats_json(&ev.ate.stats),
            "rpe_trans_m": rpe_trans,
            "rpe_rot_deg": ev.rpe.as_ref().ok().map(|r| r.rot_deg.rmse),
            "rpe": rpe_json,
            "tum_rpe_t_cm_per_s": ev.tum_rpe.as_ref().ok().map(|r| r.t_mean_cm() / a.tum_delta),
            "tum_rpe_r_deg_per_s": ev.tum_rpe.as_ref().ok().map(|r| r.r_mean_deg() / a.tum_delta),
            "tum_rpe": tum_json,
            "gt_flipped_xy": a.flip_gt_xy,
            "plot": a.plot.as_ref().map(|p| p.display().to_string()),
        });
        println!("{out}");
        return Ok(());
    }

    let span = |t: &Trajectory| {
        format!(
            "{} poses, {:.3} s",
            t.len(),
            t.stamps().last().unwrap_or(&0.0) - t.stamps().first().unwrap_or(&0.0)
        )
    };
    if !quiet {
        println!("estimate:     {} ({})", a.estimate.display(), span(&est));
        println!("ground truth: {} ({})", a.ground_truth.display(), span(&gt));
    }
    println!(
        "matched poses: {} (max diff {} s, offset {} s)",
        ev.ate.matched_poses(),
        a.max_diff,
        a.offset
    );
    println!("alignment: {mode}, scale {:.6}", al.scale);
    println!("{}", stats_line("ATE [m]", &ev.ate.stats, 1.0));
    match &ev.rpe {
        Ok(r) => {
            let unit = match a.delta_unit {
                DeltaUnitArg::F => "frames",
                DeltaUnitArg::M => "m",
                DeltaUnitArg::D => "deg",
                DeltaUnitArg::R => "rad",
            };
            println!(
                "RPE: delta {} {unit}, {} pairs, alignment {mode}",
                a.delta,
                r.pairs.len()
            );
            println!("{}", stats_line("RPE trans [m]", &r.trans, 1.0));
            println!("{}", stats_line("RPE rot [deg]", &r.rot_deg, 1.0));
        }
        Err(e) => println!("RPE: not computed: {e}"),
    }
    match &ev.tum_rpe {
        Ok(r) => println!(
            "TUM-script RPE ({} s pairs, {} pairs, unaligned): t {:.3} cm/s  R {:.3} deg/s",
            a.tum_delta,
            r.pairs.len(),
            r.t_mean_cm() / a.tum_delta,
            r.r_mean_deg() / a.tum_delta
        ),
        Err(e) => println!("TUM-script RPE: not computed: {e}"),
    }
    if let Some(p) = &a.plot
        && !quiet
    {
        println!("plot: {}", p.display());
    }
    Ok(())
}
