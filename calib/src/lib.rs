//! Camera models, stereo rectification and per-pixel event rectification maps.
#![warn(missing_docs)]
