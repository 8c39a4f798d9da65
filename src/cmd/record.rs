//! `sdevo record`: copies a source into sdevo's recording format.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use events::CameraId;
use recording::{ChunkCompression, Recorder, RecorderConfig};
use transport::{BatchReceiver, Delivery, Pacer, RingConfig, SystemClock};

use super::common::SourceArgs;

/// Arguments of `sdevo record`.
#[derive(Args, Debug)]
pub struct RecordArgs {
    /// Source: one recording with both cameras, two (left then right), or
    /// `sim:SCENE[:CAMERA[:SEED[:TRAJECTORY]]]`.
    #[arg(long = "from", required = true, num_args = 1..=2, value_name = "FILE")]
    pub from: Vec<PathBuf>,
    /// Output MCAP file (written as OUT.partial until complete).
    #[arg(short, long, value_name = "OUT.mcap")]
    pub output: PathBuf,
    #[command(flatten)]
    pub source: SourceArgs,
    /// Chunk compression: none, lz4 or zstd.
    #[arg(long, default_value = "none")]
    pub compression: String,
    /// Pace to sensor time at this speed (0.25 to 8); default: as fast as possible.
    #[arg(long)]
    pub speed: Option<f64>,
}

/// Runs `sdevo record`.
pub fn run(args: &RecordArgs, quiet: bool) -> Result<()> {
    let Some(compression) = ChunkCompression::parse(&args.compression) else {
        bail!(
            "--compression {:?}: expected none, lz4 or zstd",
            args.compression
        );
    };
    if args.from.iter().any(|f| f == &args.output) {
        bail!("{}: refusing to overwrite the input", args.output.display());
    }
    let mut any = args.source.open(&args.from)?;
    let source = any.as_source();
    let info = source.open().context("opening the source")?.clone();
    let pacer = match args.speed {
        None => None,
        Some(s) => Some(Arc::new(
            Pacer::new(Box::new(SystemClock::default()), s)
                .with_context(|| format!("--speed {s}: must be between 0.25 and 8"))?,
        )),
    };
    let config = RecorderConfig {
        compression,
        ..RecorderConfig::default()
    };
    let mut rec = Recorder::create(&args.output, &info, config)
        .with_context(|| format!("creating {}", args.output.display()))?;
    let streams = source.start()?;
    let mut rx = BatchReceiver::start(streams, info.kind, RingConfig::default(), pacer)?;
    let bar = super::common::progress(0, quiet, "recording");
    let mut counts = [0u64; 2];
    let mut failure: Option<anyhow::Error> = None;
    while !rx.all_ended() && failure.is_none() {
        let r = rx.poll(Duration::from_millis(20), |d| {
            if let (Delivery::Batch(b), None) = (d, &failure) {
                counts[b.camera.index()] += b.events.len() as u64;
                if let Err(e) = rec.write_batch(b) {
                    failure = Some(e.into());
                }
            }
        });
        if let Err(e) = r {
            failure = Some(e.into());
        }
        bar.set_message(format!("recording: {} + {} events", counts[0], counts[1]));
        bar.tick();
    }
    bar.finish_and_clear();
    rx.shutdown();
    let _ = source.stop();
    if let Some(e) = failure {
        let kept = rec.abandon();
        return Err(e.context(format!(
            "recording stopped; the {} + {} events written so far are kept in {} (a valid MCAP, named .partial because it is incomplete)",
            counts[0],
            counts[1],
            kept.display()
        )));
    }
    let summary = rec
        .finish()
        .with_context(|| format!("finishing {}", args.output.display()))?;
    for w in any.warnings() {
        eprintln!("warning: {w}");
    }
    if !quiet {
        eprintln!(
            "wrote {}: {} left + {} right events, {} messages",
            summary.path.display(),
            summary.events[CameraId::Left.index()],
            summary.events[CameraId::Right.index()],
            summary.messages
        );
    }
    Ok(())
}
