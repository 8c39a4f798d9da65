//! The DEVO network (`eVONet`, spec/network.md) on the CPU: feature encoders, patch scorer, patch
//! selection, patch extraction, correlation and the update operator, plus native loading of the
//! official `DEVO.pth` (PyTorch zip + pickle) and of safetensors files.
//!
//! Weights come in as bytes ([`DevoNet::from_bytes`]); the caller reads the file, so this crate
//! never opens one. Dense math runs on faer's GEMM, which may split a GEMM over rayon's global
//! pool ([`Threads::All`]); nothing here spawns threads of its own.

mod buf;
mod conv;
mod corr;
mod encoder;
mod fastmath;
mod gemm;
mod model;
mod pth;
mod rowops;
mod select;
mod tensors;
mod update;
mod winograd;

pub use corr::{
    CORR_FEATURES, CORR_RADIUS, CorrEdge, CorrPyramid, correlation, correlation_par,
    correlation_r0, patchify,
};
pub use encoder::Norm;
pub use gemm::Threads;
pub use model::{DevoNet, FrameFeatures, FrameScratch, NetDims, NetInfo};
pub use select::{FixedUniforms, PatchSelector, SelectError, SplitMix64, Uniforms};
pub use tensors::{
    DType, SourceFormat, StateDict, Tensor, f16_to_f32, f32_to_f16, read_safetensors,
    write_safetensors,
};
pub use update::{Edges, UpdateOut, UpdateScratch, UpdateWeights, neighbors};
pub use winograd::{set_winograd, winograd_enabled};

/// The default weights shipped inside sdevo: the lite model (dim 16, fnet 32, inet 64) trained
/// by `training/train.py` on our simulator's data. Used whenever no weights file is given. Model
/// card (data, steps, losses, measured accuracy, how to reproduce): `pipeline/weights/README.md`.
pub const BUILTIN_WEIGHTS: &[u8] = include_bytes!("../../weights/sdevo-lite.safetensors");

/// How the built-in weights are named in logs.
pub const BUILTIN_WEIGHTS_NAME: &str = "built-in sdevo-lite weights";

/// Errors reading or validating a weights file. Each names the key (or entry) and the shapes.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    /// The zip container is malformed.
    #[error("not a readable PyTorch zip: {why}")]
    BadZip {
        /// What is wrong.
        why: String,
    },
    /// The pickle inside the zip could not be run.
    #[error("pickle error at byte {at}: {why}")]
    BadPickle {
        /// Byte offset in `data.pkl`.
        at: usize,
        /// What is wrong.
        why: String,
    },
    /// A torch < 1.6 (non-zip) file.
    #[error("legacy (pre-1.6, non-zip) torch.save format; re-save it with a recent PyTorch")]
    LegacyPickle,
    /// The safetensors container is malformed.
    #[error("not a readable safetensors file: {why}")]
    BadSafetensors {
        /// What is wrong.
        why: String,
    },
    /// The pickle's root is not a dict, or `model_state_dict` is not a dict.
    #[error(
        "the file holds no state dict (expected a dict of tensors or a checkpoint with model_state_dict)"
    )]
    NotAStateDict,
    /// A state-dict value is not a tensor.
    #[error("{key}: value is not a tensor")]
    NotATensor {
        /// Key.
        key: String,
    },
    /// A tensor's element type is not a float type we read.
    #[error("{key}: unsupported dtype {dtype}")]
    UnsupportedDtype {
        /// Key.
        key: String,
        /// The type as the file names it.
        dtype: String,
    },
    /// A tensor's bytes run past the end of the file or storage.
    #[error("{key}: truncated, needs {need} bytes but only {have} are there")]
    Truncated {
        /// Key or zip entry.
        key: String,
        /// Bytes needed.
        need: usize,
        /// Bytes present.
        have: usize,
    },
    /// A key the network needs is absent.
    #[error("missing key {key}")]
    MissingKey {
        /// Key.
        key: String,
    },
    /// A key has the wrong shape for the inferred dimensions.
    #[error("{key}: shape {found:?}, expected {expected:?}")]
    ShapeMismatch {
        /// Key.
        key: String,
        /// Shape the network needs.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A key used to infer dimensions has the wrong rank.
    #[error("{key}: shape {found:?} has rank {}, expected rank {expected}", found.len())]
    BadRank {
        /// Key.
        key: String,
        /// Rank needed.
        expected: usize,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// The file has a key the network does not know (strict loading, network.md §8.1).
    #[error("unexpected key {key} (shape {shape:?})")]
    UnexpectedKey {
        /// Key.
        key: String,
        /// Its shape.
        shape: Vec<usize>,
    },
}

/// Errors of running the network on given inputs (wrong sizes; never numerical trouble).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NetError {
    /// The voxel slice does not match `[bins][h][w]`.
    #[error("input has {len} values, expected shape {expected:?}")]
    InputShape {
        /// Expected shape.
        expected: Vec<usize>,
        /// Values given.
        len: usize,
    },
    /// The input is smaller than the network's receptive field.
    #[error("input {h}×{w} is too small for the network")]
    InputTooSmall {
        /// Height.
        h: usize,
        /// Width.
        w: usize,
    },
    /// A per-edge array has the wrong length.
    #[error("{what}: {len} values for {edges} edges, expected {per_edge} per edge")]
    EdgeShape {
        /// Which array.
        what: &'static str,
        /// Values given.
        len: usize,
        /// Edges.
        edges: usize,
        /// Values per edge.
        per_edge: usize,
    },
}
