//! Driver errors: what went wrong, on which camera, and what to do about it.

use std::fmt;

use crate::link::LinkError;

/// A camera could not be found, opened, configured or started.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DriverError {
    /// A USB operation failed.
    Link {
        /// The camera (model and serial, or bus address) and the operation.
        what: String,
        /// What USB said.
        error: LinkError,
    },
    /// The device is not one sdevo drives.
    UnknownDevice(String),
    /// Firmware or FPGA logic older than the driver supports.
    Firmware(String),
    /// The device answered but not as the protocol says.
    Protocol(String),
    /// The configuration (serials, bias file, sync options) cannot be honoured.
    Config(String),
}

impl DriverError {
    /// Wraps a link error with what was being done.
    pub fn link(what: impl Into<String>, error: LinkError) -> DriverError {
        DriverError::Link {
            what: what.into(),
            error,
        }
    }
}

impl fmt::Display for DriverError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DriverError::Link { what, error } => write!(f, "{what}: {error}"),
            DriverError::UnknownDevice(s) => write!(f, "unknown device: {s}"),
            DriverError::Firmware(s) => write!(f, "unsupported firmware: {s}"),
            DriverError::Protocol(s) => write!(f, "protocol: {s}"),
            DriverError::Config(s) => write!(f, "configuration: {s}"),
        }
    }
}

impl std::error::Error for DriverError {}
