//! `sdevo`: stereo event cameras to metric 6-DoF poses, in one binary.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cmd;
mod plot;
mod runtime;

/// Stereo deep event-camera visual odometry: drivers, recording, replay and tracking.
#[derive(Parser, Debug)]
#[command(name = "sdevo", version, about, propagate_version = true)]
struct Cli {
    /// Print only results and errors (no progress bars or per-window lines).
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Describe a recording: topics, cameras, resolution, duration, event counts and rates.
    Info(cmd::info::InfoArgs),
    /// List attached event cameras: vendor, model, serial, firmware, USB speed, sync.
    Devices(cmd::devices::DevicesArgs),
    /// Play a recording through the live code path (rings and stereo synchroniser); with -o or
    /// --weights, track it.
    Replay(cmd::replay::ReplayArgs),
    /// Track a source (recordings, `sim:SCENE`, cameras) to metric poses at the window rate.
    Run(cmd::replay::ReplayArgs),
    /// Copy a source into sdevo's recording format (rosbag2-compatible MCAP).
    Record(cmd::record::RecordArgs),
    /// Inspect a stereo calibration; check rectification on a recording.
    Calib(cmd::calib::CalibArgs),
    /// Simulate a stereo event camera with ground truth and write it as a recording.
    Simulate(cmd::simulate::SimulateArgs),
    /// Inspect network weights; run the encoders and scorer on a voxel tensor.
    Net(cmd::net::NetArgs),
    /// Compare a TUM trajectory with ground truth: ATE and RPE as evo computes them, RPE in cm/s.
    Eval(cmd::eval::EvalArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Info(a) => cmd::info::run(a, cli.quiet),
        Command::Devices(a) => cmd::devices::run(a, cli.quiet),
        Command::Replay(a) => cmd::replay::run(a, cli.quiet),
        Command::Run(a) => cmd::replay::run_tracking(a, cli.quiet),
        Command::Record(a) => cmd::record::run(a, cli.quiet),
        Command::Calib(a) => cmd::calib::run(a, cli.quiet),
        Command::Simulate(a) => cmd::simulate::run(a, cli.quiet),
        Command::Net(a) => cmd::net::run(a, cli.quiet),
        Command::Eval(a) => cmd::eval::run(a, cli.quiet),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
