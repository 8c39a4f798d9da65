//! A seeded virtual stereo event camera.
#![warn(missing_docs)]
