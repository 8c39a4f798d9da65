//! The DEVO network on the GPU (spec/network.md), as WGSL compute kernels on wgpu: one code path
//! for Vulkan (Linux, Jetson), Metal and DX12, in parity with the CPU backend of
//! [`pipeline::net`] (which also loads and validates the weights).
//!
//! * [`GpuEngine`] mirrors [`DevoNet`](pipeline::net::DevoNet)'s per-frame calls (encoders and
//!   scorer, patch extraction, correlation at radius 3 and 0, the update operator) with the
//!   same inputs and outputs, and keeps the ring of frame pyramids and the patch features on the
//!   device ([`GpuEngine::encode_frame`], [`GpuEngine::patchify`],
//!   [`GpuEngine::correlate_and_update`]); stereo block matching makes its candidates and picks
//!   each patch's winner there too ([`GpuEngine::block_match_best`]).
//! * [`GpuFrontEnd`] is the tracker's [`FrontEnd`](pipeline::track::FrontEnd) on the GPU.
//! * [`Backend`] and [`choose`] implement `--backend auto|cpu|gpu`.
//!
//! The kernels are fp32 (convolutions and Linear layers as tiled GEMMs in workgroup memory),
//! except that the correlation data (the ring's pyramid levels and the patch store) and the
//! uploaded voxel grids can be held in fp16 on adapters with `shader-f16` ([`Precision`];
//! products and sums stay f32), which halves their bytes; fp32 is the default. [`AdapterSummary::shader_f16`] reports whether the
//! adapter offers it, [`GpuEngine::corr_precision`] which one an engine runs.

pub mod bench;
mod ctx;
mod engine;
mod frontend;
mod shaders;
mod weights;

pub use ctx::{AdapterSummary, Precision, Traffic, probe_adapter};
pub use engine::{BmSearch, GpuConfig, GpuEngine, NetRows, StatesId, voxel_f16_range};
pub use frontend::GpuFrontEnd;

use pipeline::net::{NetError, StateDict};

/// Errors of the GPU backend. None of them is a panic; callers fall back to the CPU.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpuError {
    /// No Vulkan, Metal or DX12 adapter on this machine.
    #[error("no GPU adapter (Vulkan, Metal or DX12) found: {0}")]
    NoAdapter(String),
    /// The device failed (open, validation, out of memory, lost).
    #[error("GPU device error: {0}")]
    Device(String),
    /// A buffer would exceed the device's limits.
    #[error("{what}: {bytes} bytes exceed the device's buffer limit of {limit} bytes")]
    TooLarge {
        /// Which buffer.
        what: String,
        /// Its size.
        bytes: u64,
        /// The device's limit.
        limit: u64,
    },
    /// The weights do not build a network (the CPU loader's error, as text).
    #[error("weights: {0}")]
    Weights(String),
    /// Inputs of the wrong size.
    #[error(transparent)]
    Net(#[from] NetError),
    /// A call outside the sizes the engine was built for.
    #[error("GPU engine configuration: {0}")]
    Config(String),
}

/// Which backend runs the network (`--backend auto|cpu|gpu`).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub enum Backend {
    /// A hardware GPU when one is present, else the CPU (a software adapter such as lavapipe is
    /// slower than the CPU backend, so `auto` does not take it).
    #[default]
    Auto,
    /// The CPU (`pipeline::net`).
    Cpu,
    /// The GPU; failing to open one is an error.
    Gpu,
}

impl std::str::FromStr for Backend {
    type Err = String;
    fn from_str(s: &str) -> Result<Backend, String> {
        match s {
            "auto" => Ok(Backend::Auto),
            "cpu" => Ok(Backend::Cpu),
            "gpu" => Ok(Backend::Gpu),
            other => Err(format!(
                "unknown backend `{other}` (expected auto, cpu or gpu)"
            )),
        }
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Backend::Auto => "auto",
            Backend::Cpu => "cpu",
            Backend::Gpu => "gpu",
        })
    }
}

/// The outcome of [`choose`]: the GPU engine, or `None` for the CPU, and a line for the log
/// (the adapter picked, or why the CPU runs).
pub struct Choice {
    /// The engine when the GPU was picked.
    pub gpu: Option<GpuEngine>,
    /// What was picked and why (adapter name, or the GPU error that led to the CPU).
    pub note: String,
}

/// Resolves `--backend`: `Cpu` never touches the GPU; `Gpu` opens any adapter (software ones
/// such as lavapipe included) or returns its error; `Auto` takes a hardware adapter when present
/// and otherwise notes why the CPU runs (never an error).
pub fn choose(backend: Backend, sd: &StateDict, cfg: GpuConfig) -> Result<Choice, GpuError> {
    let open = || {
        GpuEngine::new(sd, cfg).map(|g| {
            let a = g.adapter();
            let note = format!(
                "network on the GPU: {} ({}, {}, {}), correlation data in {}",
                a.name,
                a.backend,
                a.device_type,
                a.driver,
                g.corr_precision()
            );
            Choice { gpu: Some(g), note }
        })
    };
    match backend {
        Backend::Cpu => Ok(Choice {
            gpu: None,
            note: "network on the CPU (--backend cpu)".into(),
        }),
        Backend::Gpu => open(),
        Backend::Auto => Ok(match open() {
            // A software rasteriser (lavapipe, WARP) is slower than the CPU backend.
            Ok(c) if c.gpu.as_ref().is_some_and(|g| g.adapter().is_software()) => Choice {
                gpu: None,
                note: format!(
                    "network on the CPU: the only adapter is a software one ({}); --backend gpu forces it",
                    c.gpu.as_ref().map_or("", |g| g.adapter().name.as_str())
                ),
            },
            Ok(c) => c,
            Err(e) => Choice {
                gpu: None,
                note: format!("network on the CPU: {e}"),
            },
        }),
    }
}
