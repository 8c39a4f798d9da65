//! The pipeline: rectification, voxel grids, the DEVO network and the stereo tracker.
//! It knows nothing of USB, files, threads or the wall clock.
#![warn(missing_docs)]

pub mod eval;
pub mod net;
pub mod track;
pub mod voxel;

/// Runs `a` and `b` side by side on the rayon pool that the network's GEMMs use (faer's
/// fork-join, which hands the second task to an idle worker) when `parallel` is set and the pool
/// has more than one thread, else one after the other on this thread. Nested calls each offer
/// their second task to the whole pool again. For independent parts of a frame's work (the two
/// cameras' grids, the passes of the stereo encode); the pipeline spawns no threads of its own.
pub fn join(parallel: bool, a: impl Send + FnOnce(), b: impl Send + FnOnce()) {
    let par = if parallel {
        faer::Par::rayon(0)
    } else {
        faer::Par::Seq
    };
    faer::utils::thread::join_raw(|_| a(), |_| b(), par);
}
