#![warn(missing_docs)]
//! recording
