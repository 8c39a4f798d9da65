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
    /// Stop after this many seconds of sensor time (a simulated source runs 10 s by default).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Run a `sim:` source in real time as a live source (live overflow policy: a late
    /// consumer loses the oldest batches, counted), instead of as fast as possible.
    #[arg(long)]
    pub live: bool,
    /// Live cameras (`usb:`): refuse a stereo pair whose shared clock cannot be verified after
    /// start (paired triggers or the master's timestamp reset); without it, warn and go on.
    #[arg(long)]
    pub require_sync: bool,
    /// Live cameras: bias settings file (format in firmware-notes/README.md).
    #[arg(long, value_name = "FILE")]
    pub biases: Option<PathBuf>,
    /// Live iniVation cameras: stream the IMU too.
    #[arg(long)]
    pub imu: bool,
}

/// An opened source of either kind the CLI knows today.
pub enum AnySource {
    /// Recordings.
    Replay(Box<ReplaySource>),
    /// The simulator.
    Sim(Box<sim::SimSource>),
    /// Cameras on USB (`usb:`, `usb:SERIAL`, `usb:SERIAL_LEFT,SERIAL_RIGHT`).
    Usb(Box<usb::UsbSource>),
}

impl AnySource {
    /// The source as the trait every consumer uses.
    pub fn as_source(&mut self) -> &mut dyn events::EventSource {
        match self {
            AnySource::Replay(r) => r.as_mut(),
            AnySource::Sim(s) => s.as_mut(),
            AnySource::Usb(u) => u.as_mut(),
        }
    }

    /// Problems met while streaming that did not stop it.
    pub fn warnings(&self) -> Vec<String> {
        match self {
            AnySource::Replay(r) => r.warnings(),
            AnySource::Usb(u) => u.warnings(),
            AnySource::Sim(_) => Vec::new(),
        }
    }
}

impl SourceArgs {
    /// The source named by `files`: `sim:SCENE[:CAMERA[:SEED]]` for the simulator, else one
    /// recording (both cameras) or two (left, right).
    pub fn open(&self, files: &[PathBuf]) -> Result<AnySource> {
        if let [one] = files
            && let Some(spec) = one.to_str().and_then(|s| s.strip_prefix("usb:"))
        {
            return open_usb(self, spec).map(|u| AnySource::Usb(Box::new(u)));
        }
        if let [one] = files
            && let Some(spec) = one.to_str().and_then(|s| s.strip_prefix("sim:"))
        {
            let mut parts = spec.split(':');
            let scene = parts.next().unwrap_or("room").to_string();
            let camera = parts.next().unwrap_or("davis346").to_string();
            let seed = match parts.next() {
                Some(s) => s
                    .parse()
                    .with_context(|| format!("sim:{spec}: seed {s:?} is not a whole number"))?,
                None => 0,
            };
            if self.start != 0.0 {
                bail!("--start does not apply to a simulated source");
            }
            let config = sim::SimConfig {
                scene,
                camera,
                seed,
                duration_s: self.duration.unwrap_or(10.0),
                ..sim::SimConfig::default()
            };
            let source =
                sim::SimSource::new(config, self.live).with_context(|| format!("sim:{spec}"))?;
            return Ok(AnySource::Sim(Box::new(source)));
        }
        if self.live {
            bail!("--live applies to simulated sources (sim:SCENE); recordings replay losslessly");
        }
        self.replay(files).map(|r| AnySource::Replay(Box::new(r)))
    }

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

/// A USB source from `usb:` (the one or two cameras attached), `usb:SERIAL` or
/// `usb:SERIAL_LEFT,SERIAL_RIGHT` (for Prophesee the left one is the sync master).
pub fn open_usb(args: &SourceArgs, spec: &str) -> Result<usb::UsbSource> {
    if args.start != 0.0 {
        bail!("--start does not apply to live cameras");
    }
    let serials: Vec<String> = spec
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::to_string)
        .collect();
    if serials.len() > 2 {
        bail!("usb:{spec}: give at most two serials (left,right)");
    }
    let biases = match &args.biases {
        Some(p) => usb::BiasConfig::load(p).map_err(|e| anyhow::anyhow!("{e}"))?,
        None => usb::BiasConfig::default(),
    };
    Ok(usb::UsbSource::new(
        Box::new(usb::nusb_link::NusbBus),
        usb::UsbConfig {
            serials,
            require_sync: args.require_sync,
            biases,
            imu: args.imu,
            ..usb::UsbConfig::default()
        },
    ))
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
