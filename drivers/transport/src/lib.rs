#![warn(missing_docs)]
//! transport
