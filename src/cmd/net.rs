//! `sdevo net …`: inspect a weights file and run the encoders on a given voxel tensor.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use pipeline::net::{DevoNet, FrameFeatures, FrameScratch, StateDict, Threads, write_safetensors};

/// `sdevo net`: the DEVO network.
#[derive(clap::Args, Debug)]
pub struct NetArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: NetCommand,
}

/// Subcommands of `sdevo net`.
#[derive(clap::Subcommand, Debug)]
pub enum NetCommand {
    /// Print the dimensions inferred from a weights file, its parameter count, dtype and format.
    Info {
        /// Weights: DEVO.pth (PyTorch zip; state dict or training checkpoint) or .safetensors
        /// (default: the built-in weights).
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Run fnet, inet and the scorer on a normalised voxel tensor and write their outputs.
    Forward {
        /// Weights file, as for `info` (default: the built-in weights).
        #[arg(long)]
        weights: Option<PathBuf>,
        /// safetensors file with key `voxels`, shape [bins, H, W] (already std-normalised).
        #[arg(long)]
        input: PathBuf,
        /// Output safetensors: `fmap` and `imap` ([C, H/4, W/4], after the ÷4) and `scores`
        /// (sigmoid score map).
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Use one thread (default: all cores).
        #[arg(long)]
        single_thread: bool,
    },
}

fn load(path: Option<&Path>) -> anyhow::Result<DevoNet> {
    let Some(path) = path else {
        return DevoNet::from_bytes(pipeline::net::BUILTIN_WEIGHTS).context("the built-in weights");
    };
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    DevoNet::from_bytes(&bytes).with_context(|| format!("loading weights from {}", path.display()))
}

fn weights_name(path: Option<&Path>) -> String {
    path.map(|p| p.display().to_string())
        .unwrap_or_else(|| pipeline::net::BUILTIN_WEIGHTS_NAME.to_string())
}

/// Runs `sdevo net …`.
pub fn run(args: &NetArgs, quiet: bool) -> anyhow::Result<()> {
    match &args.command {
        NetCommand::Info { weights, json } => {
            let net = load(weights.as_deref())?;
            let i = net.info();
            let d = i.dims;
            let dtypes: Vec<&str> = i.dtypes.iter().map(|t| t.name()).collect();
            // writeln! rather than println!: a closed pipe (`| head`) is an error, not a panic.
            let mut out = std::io::stdout().lock();
            if *json {
                let v = serde_json::json!({
                    "file": weights_name(weights.as_deref()),
                    "format": i.format.name(),
                    "dtypes": dtypes,
                    "tensors": i.tensors,
                    "dims": {
                        "bins": d.bins, "dim": d.dim, "dim_fnet": d.dim_fnet,
                        "dim_inet": d.dim_inet, "corr_dim": d.corr_dim,
                    },
                    "params": {
                        "fnet": i.params[0], "inet": i.params[1], "scorer": i.params[2],
                        "update": i.params[3], "total": i.total_params(),
                    },
                });
                writeln!(out, "{}", serde_json::to_string_pretty(&v)?)?;
            } else {
                writeln!(out, "file      {}", weights_name(weights.as_deref()))?;
                writeln!(out, "format    {}", i.format.name())?;
                writeln!(out, "dtype     {}", dtypes.join(", "))?;
                writeln!(out, "tensors   {}", i.tensors)?;
                writeln!(
                    out,
                    "dims      bins {}  dim {}  dim_fnet {}  dim_inet {}  corr {}",
                    d.bins, d.dim, d.dim_fnet, d.dim_inet, d.corr_dim
                )?;
                writeln!(
                    out,
                    "params    {} total (fnet {}, inet {}, scorer {}, update {})",
                    i.total_params(),
                    i.params[0],
                    i.params[1],
                    i.params[2],
                    i.params[3]
                )?;
            }
            Ok(())
        }
        NetCommand::Forward {
            weights,
            input,
            output,
            single_thread,
        } => {
            let net = load(weights.as_deref())?;
            let bytes =
                std::fs::read(input).with_context(|| format!("reading {}", input.display()))?;
            let sd = StateDict::from_bytes(&bytes)
                .with_context(|| format!("parsing {}", input.display()))?;
            let Some(v) = sd.tensors.get("voxels") else {
                bail!("{}: no tensor named `voxels`", input.display());
            };
            let bins = net.dims().bins;
            let [b, h, w] = v.shape[..] else {
                bail!(
                    "{}: `voxels` has shape {:?}, expected [{bins}, H, W]",
                    input.display(),
                    v.shape
                );
            };
            if b != bins {
                bail!(
                    "{}: `voxels` has {b} bins, the network expects {bins}",
                    input.display()
                );
            }
            let threads = if *single_thread {
                Threads::Single
            } else {
                Threads::All
            };
            let mut scratch = FrameScratch::new(threads);
            let mut out = FrameFeatures::default();
            net.encode(&v.data, h, w, true, &mut scratch, &mut out)
                .with_context(|| format!("running the encoders on {}", input.display()))?;
            let d = net.dims();
            let fshape = [d.dim_fnet, out.h, out.w];
            let ishape = [d.dim_inet, out.h, out.w];
            let sshape = [out.sh, out.sw];
            let file = write_safetensors([
                ("fmap", &fshape[..], &out.fmap[..]),
                ("imap", &ishape[..], &out.imap[..]),
                ("scores", &sshape[..], &out.scores[..]),
            ]);
            std::fs::write(output, file)
                .with_context(|| format!("writing {}", output.display()))?;
            if !quiet {
                eprintln!(
                    "{}×{} voxels → fmap {:?}, imap {:?}, scores {:?} in {}",
                    h,
                    w,
                    fshape,
                    ishape,
                    sshape,
                    output.display()
                );
            }
            Ok(())
        }
    }
}
