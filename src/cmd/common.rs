//! Pieces shared by the subcommands: opening sources, progress bars, time mapping flags.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use recording::{ReplayConfig, ReplaySource};
use transport::{OffsetSource, TimeMapping};

/// Where events come from.
#[derive(Args, Debug, Clone)]
pub struct SourceArgs {
    /// Left camera topic (default: from the file's metadata or topic names).
    #[arg(long, value_name = "TOPIC")]
    pub left: Option<String>,
    /// Right camera topic.
    #[arg(long, value_name = "TOPIC")]
    pub right: Option<String>,
    /// Skip this many seconds of sensor time at the start.
    #[arg(long, value_name = "SECONDS", default_value_t = 0.0)]
    pub start: f64,
    /// Stop after this many seconds of sensor time.
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
}

impl SourceArgs {
    /// A replay source over `files` (one file, or left and right files).
    pub fn replay(&self, files: &[PathBuf]) -> Result<ReplaySource> {
        if files.is_empty() || files.len() > 2 {
            bail!("give one recording, or two (left and right)");
        }
        for f in files {
            if !f.exists() {
                bail!("{}: no such file", f.display());
            }
        }
        if !(self.start >= 0.0 && self.start.is_finite()) {
            bail!(
                "--start must be a non-negative number of seconds, got {}",
                self.start
            );
        }
        let duration_us = match self.duration {
            Some(d) if !(d > 0.0 && d.is_finite()) => bail!("--duration must be positive, got {d}"),
            Some(d) => Some((d * 1e6) as i64),
            None => None,
        };
        Ok(ReplaySource::new(ReplayConfig {
            paths: files.to_vec(),
            left_topic: self.left.clone(),
            right_topic: self.right.clone(),
            start_offset_us: (self.start * 1e6) as i64,
            duration_us,
        }))
    }
}

/// Parses `--sync`: `auto`, `shared`, `triggers`, `first-events` or `offset:US`.
pub fn parse_sync(s: &str, shared_clock: bool) -> Result<TimeMapping> {
    Ok(match s {
        "auto" if shared_clock => TimeMapping::Shared,
        "auto" | "triggers" => TimeMapping::Estimate(OffsetSource::Triggers { channel: None }),
        "shared" => TimeMapping::Shared,
        "first-events" => TimeMapping::Estimate(OffsetSource::FirstEvents),
        other => match other.strip_prefix("offset:") {
            Some(v) => TimeMapping::Fixed {
                right_to_left_us: v
                    .parse()
                    .with_context(|| format!("--sync offset:{v}: not a whole number of µs"))?,
            },
            None => bail!(
                "--sync {other:?}: expected auto, shared, triggers, first-events or offset:US"
            ),
        },
    })
}

/// A progress bar on stderr (hidden with `--quiet` or when stderr is not a terminal).
pub fn progress(len: u64, quiet: bool, what: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    let style = ProgressStyle::with_template(
        "{spinner} {msg} [{bar:30}] {percent:>3}% {elapsed} (eta {eta})",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar())
    .progress_chars("=> ");
    bar.set_style(style);
    bar.set_message(what.to_string());
    bar
}
