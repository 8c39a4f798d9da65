//! Camera models, stereo rectification and per-pixel event rectification maps, read from
//! Kalibr `camchain.yaml`, ROS camera_info YAML pairs, DSEC `cam_to_cam.yaml` and sdevo's own
//! format.
//!
//! Frames follow `shared/spec/datasets.md` §0: OpenCV camera axes (x right, y down, z forward),
//! pixels `(column, row)` with `(0, 0)` the centre of the top-left pixel, the left camera is the
//! reference, and transforms are named `target_from_source`.
//!
//! This crate knows nothing of USB, threads or the tracker.
#![warn(missing_docs)]
// `!(x > 0.0)` is deliberate throughout: it is true for NaN, which must be rejected too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod check_image;
mod error;
mod formats;
mod model;
mod rectify_map;
mod rig;
pub mod stereo_rectify;
mod yaml;

pub use check_image::{LINE_RGB, OFF_RGB, ON_RGB, RgbImage, line_spacing, render_check_image};
pub use error::{CalibError, Result};
pub use formats::{
    Format, LoadOptions, SDEVO_FORMAT_VERSION, load, load_arg, load_pair, load_pair_with,
    load_with, parse_embedded, parse_named, parse_str, to_camera_info_pair, to_embedded,
    to_sdevo_text,
};
pub use model::{CameraModel, Equidistant, Mat2, Mat2x3, Pinhole, PinholeRadtan, UndistortError};
pub use rectify_map::{RectifiedEvent, RectifyMap, StereoMaps};
pub use rig::{ROTATION_TOLERANCE, RectificationSource, RigParts, RigidTransform, StereoRig};
pub use stereo_rectify::{RectifyOptions, stereo_rectify};
