//! The subcommands. Each module owns its clap arguments and a `run` function.

pub mod bench;
pub mod calib;
pub mod common;
pub mod demo;
pub mod devices;
pub mod eval;
pub mod info;
pub mod net;
pub mod record;
pub mod replay;
pub mod simulate;
pub mod track;
