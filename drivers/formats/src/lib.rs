#![warn(missing_docs)]
//! formats
