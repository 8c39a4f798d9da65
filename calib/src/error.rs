//! The crate's error type. Every variant names the file (or `<built in code>` for rigs made by
//! a program), the key, and what was expected, so a user can fix the file without reading code.

use std::path::PathBuf;

use events::CameraId;

/// What went wrong while reading a calibration or building a rig.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The file could not be read.
    #[error("{path}: cannot read calibration file")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The text is not the YAML subset calibration files use.
    #[error("{file}:{line}: YAML syntax: {message}")]
    Syntax {
        /// File name.
        file: String,
        /// 1-based line.
        line: usize,
        /// What the parser expected.
        message: String,
    },
    /// The file is none of the known formats.
    #[error("{file}: unknown calibration format: {expected}")]
    UnknownFormat {
        /// File name.
        file: String,
        /// What would have identified a format.
        expected: String,
    },
    /// A required key is absent.
    #[error("{file}: missing key `{key}` (expected {expected})")]
    MissingKey {
        /// File name.
        file: String,
        /// Dotted key path, for example `cam1.T_cn_cnm1`.
        key: String,
        /// What the key should hold.
        expected: String,
    },
    /// A key holds the wrong kind or number of values.
    #[error("{file}: key `{key}`: expected {expected}, found {found}")]
    BadValue {
        /// File name.
        file: String,
        /// Dotted key path.
        key: String,
        /// What the key should hold.
        expected: String,
        /// What it holds.
        found: String,
    },
    /// A camera or distortion model this crate does not implement.
    #[error("{file}: key `{key}`: unsupported model {model:?} (expected {expected})")]
    UnsupportedModel {
        /// File name.
        file: String,
        /// Dotted key path.
        key: String,
        /// The model named in the file.
        model: String,
        /// The models that are supported.
        expected: String,
    },
    /// A rotation matrix is not a rotation.
    #[error(
        "{file}: key `{key}`: expected an orthonormal rotation with determinant +1, \
         found |RᵀR − I| = {orthonormality_error:.3e}, det = {det:.6}"
    )]
    NotARotation {
        /// File name.
        file: String,
        /// Dotted key path.
        key: String,
        /// Largest entry of `|RᵀR − I|`.
        orthonormality_error: f64,
        /// Determinant.
        det: f64,
    },
    /// The right camera is not to the right of the left one (or the baseline is zero).
    #[error(
        "{file}: key `{key}`: expected the right camera at +x of the left camera (baseline > 0), \
         found baseline {baseline_m} m; are left and right swapped?"
    )]
    BadBaseline {
        /// File name.
        file: String,
        /// Dotted key path the baseline comes from.
        key: String,
        /// The baseline found, metres (positive = right camera at +x of the left one).
        baseline_m: f64,
    },
    /// The calibration and the event source disagree on a sensor size.
    #[error(
        "{file}: {camera} camera is {file_width}x{file_height} in the calibration but \
         {source_width}x{source_height} in {source_name}"
    )]
    ResolutionMismatch {
        /// Calibration file name.
        file: String,
        /// Which camera.
        camera: CameraId,
        /// Width in the calibration, pixels.
        file_width: u32,
        /// Height in the calibration, pixels.
        file_height: u32,
        /// Width of the event source, pixels.
        source_width: u32,
        /// Height of the event source, pixels.
        source_height: u32,
        /// The event source (a recording path, a camera).
        source_name: String,
    },
    /// The numbers are individually fine but do not make a usable stereo rig.
    #[error("{file}: {what}")]
    Geometry {
        /// File name.
        file: String,
        /// What is inconsistent.
        what: String,
    },
}

/// `Result` with [`CalibError`].
pub type Result<T, E = CalibError> = std::result::Result<T, E>;
