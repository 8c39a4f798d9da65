//! The pipeline: rectification, voxel grids, the DEVO network and the stereo tracker.
//! It knows nothing of USB, files, threads or the wall clock.
#![warn(missing_docs)]

pub mod eval;
pub mod net;
pub mod track;
pub mod voxel;
