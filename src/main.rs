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
    /// The whole system in one command, no hardware and no downloads: a simulated stereo
    /// sequence tracked with the built-in weights, scored against its ground truth.
    Demo(cmd::demo::DemoArgs),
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
    /// Time the network per module and per stereo frame on the CPU and GPU backends (official
    /// and lite sizes).
    Bench(cmd::bench::BenchArgs),
    /// Compare a TUM trajectory with ground truth: ATE and RPE as evo computes them, RPE in cm/s.
    Eval(cmd::eval::EvalArgs),
}

/// On a headless machine (no `XDG_RUNTIME_DIR`) Mesa's Vulkan device-select layer tries to
/// reach a Wayland display while the GPU backend probes adapters and prints
/// "XDG_RUNTIME_DIR is invalid" lines. sdevo picks its adapter itself, so the layer is turned
/// off there (`NODEVICE_SELECT=1`, Mesa's documented switch) unless the user set it.
fn quiet_headless_vulkan() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none()
        && std::env::var_os("NODEVICE_SELECT").is_none()
    {
        // SAFETY: called first thing in `main`, before any other thread exists.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
}

fn main() -> ExitCode {
    quiet_headless_vulkan();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Demo(a) => cmd::demo::run(a, cli.quiet),
        Command::Info(a) => cmd::info::run(a, cli.quiet),
        Command::Devices(a) => cmd::devices::run(a, cli.quiet),
        Command::Replay(a) => cmd::replay::run(a, cli.quiet),
        Command::Run(a) => cmd::replay::run_tracking(a, cli.quiet),
        Command::Record(a) => cmd::record::run(a, cli.quiet),
        Command::Calib(a) => cmd::calib::run(a, cli.quiet),
        Command::Simulate(a) => cmd::simulate::run(a, cli.quiet),
        Command::Net(a) => cmd::net::run(a, cli.quiet),
        Command::Eval(a) => cmd::eval::run(a, cli.quiet),
        Command::Bench(a) => cmd::bench::run(a, cli.quiet),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
