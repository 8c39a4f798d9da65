//! `sdevo info`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use recording::{RecordingSummary, inspect};
use serde_json::{Value, json};

/// Arguments of `sdevo info`.
#[derive(Args, Debug)]
pub struct InfoArgs {
    /// Recording(s) to describe (MCAP, ROS 1 bag).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Print one JSON object per file.
    #[arg(long)]
    pub json: bool,
    /// Add `sha256_canonical` per camera (SHA-256 over {t:u64,x:u16,y:u16,p:u8} LE records).
    #[arg(long)]
    pub digest: bool,
}

fn camera_role(
    summary: &RecordingSummary,
    topic: &str,
    n_event_topics: usize,
    index: usize,
) -> &'static str {
    let meta = summary.metadata.get("sdevo");
    for id in ["left", "right"] {
        if meta
            .and_then(|m| m.get(&format!("camera.{id}.topic")))
            .is_some_and(|t| t == topic)
        {
            return id;
        }
    }
    let lower = topic.to_ascii_lowercase();
    if lower.contains("left") || lower.contains("cam0") {
        "left"
    } else if lower.contains("right") || lower.contains("cam1") {
        "right"
    } else if n_event_topics == 1 || index == 0 {
        "left"
    } else {
        "right"
    }
}

fn to_json(file: &std::path::Path, s: &RecordingSummary) -> Value {
    let n_ev = s.event_topics().count();
    let mut cameras: Vec<Value> = s
        .event_topics()
        .enumerate()
        .map(|(i, t)| {
            let dur = match (t.t_start_us, t.t_end_us) {
                (Some(a), Some(b)) => (b - a) as f64 * 1e-6,
                _ => 0.0,
            };
            let mut c = json!({
                "camera": camera_role(s, &t.topic, n_ev, i),
                "topic": t.topic,
                "type": t.type_name,
                "encoding": t.encoding,
                "width": t.width,
                "height": t.height,
                "messages": t.messages,
                "events": t.events,
                "events_on": t.events_on,
                "triggers": t.triggers,
                "t_start_us": t.t_start_us,
                "t_end_us": t.t_end_us,
                "duration_s": dur,
                "event_rate_hz": if dur > 0.0 { t.events as f64 / dur } else { 0.0 },
                "out_of_order": t.out_of_order,
                "decode_errors": t.decode_errors,
                "seq_gaps": t.seq_gaps,
                "problem": t.problem,
            });
            if let Some(h) = &t.sha256_canonical {
                c["sha256_canonical"] = json!(h);
            }
            c
        })
        .collect();
    // Left first, whatever order the topics appear in the file.
    cameras.sort_by_key(|c| c["camera"] != "left");
    let topics: Vec<Value> = s
        .topics
        .iter()
        .map(|t| json!({"topic": t.topic, "type": t.type_name, "messages": t.messages}))
        .collect();
    let (start, end) = s
        .event_topics()
        .fold((None::<i64>, None::<i64>), |(a, b), t| {
            (
                a.min(t.t_start_us).or(a).or(t.t_start_us),
                b.max(t.t_end_us),
            )
        });
    json!({
        "file": file.display().to_string(),
        "bytes": s.bytes,
        "truncated": s.truncated,
        "duration_s": match (start, end) { (Some(a), Some(b)) => (b - a) as f64 * 1e-6, _ => 0.0 },
        "cameras": cameras,
        "topics": topics,
        "calibration": s.metadata.get("calibration").and_then(|m| m.get("format")),
        "metadata": s.metadata.keys().collect::<Vec<_>>(),
    })
}

/// Runs `sdevo info`.
pub fn run(args: &InfoArgs, quiet: bool) -> Result<()> {
    for file in &args.files {
        if !file.exists() {
            anyhow::bail!("{}: no such file", file.display());
        }
        let len = std::fs::metadata(file)
            .with_context(|| format!("{}", file.display()))?
            .len();
        let bar = super::common::progress(len, quiet || args.json, "reading");
        let summary = inspect(file, args.digest, |p| bar.set_position(p))
            .with_context(|| format!("reading {}", file.display()))?;
        bar.finish_and_clear();
        let j = to_json(file, &summary);
        if args.json {
            println!("{j}");
            continue;
        }
        println!(
            "{}: {:.1} MB, {:.3} s of events",
            file.display(),
            summary.bytes as f64 / 1e6,
            j["duration_s"].as_f64().unwrap_or(0.0)
        );
        if let Some(t) = &summary.truncated {
            println!("  warning: file is {t}; figures cover what was read");
        }
        for c in j["cameras"].as_array().into_iter().flatten() {
            println!(
                "  {:<5} {}  {}  {}x{}  {} events ({} on) over {:.3} s = {:.2} Mev/s, {} triggers, {} messages",
                c["camera"].as_str().unwrap_or(""),
                c["topic"].as_str().unwrap_or(""),
                c["encoding"].as_str().unwrap_or("?"),
                c["width"],
                c["height"],
                c["events"],
                c["events_on"],
                c["duration_s"].as_f64().unwrap_or(0.0),
                c["event_rate_hz"].as_f64().unwrap_or(0.0) / 1e6,
                c["triggers"],
                c["messages"],
            );
            if let Some(p) = c["problem"].as_str() {
                println!("        problem: {p}");
            }
            for (k, label) in [
                ("out_of_order", "out-of-order events"),
                ("decode_errors", "corrupt words"),
                ("seq_gaps", "sequence gaps"),
            ] {
                if c[k].as_u64().unwrap_or(0) > 0 {
                    println!("        warning: {} {label}", c[k]);
                }
            }
            if let Some(h) = c["sha256_canonical"].as_str() {
                println!("        sha256_canonical {h}");
            }
        }
        for t in summary.topics.iter().filter(|t| t.encoding.is_none()) {
            println!(
                "  topic {} ({}): {} messages",
                t.topic, t.type_name, t.messages
            );
        }
        if let Some(c) = summary.metadata.get("calibration") {
            println!(
                "  calibration inside ({})",
                c.get("format").map(String::as_str).unwrap_or("?")
            );
        }
        if summary.event_topics().next().is_none() {
            println!("  warning: no event topics (event_camera_msgs EventPacket) in this file");
        }
    }
    Ok(())
}
