//! The `sdevo calib check` picture: left and right rectified event images side by side with
//! horizontal lines across both. With a correct rectification an edge crosses each line at the
//! same row in both halves.

use std::io::Write;
use std::path::Path;

use events::{Event, Polarity};

use crate::error::{CalibError, Result};
use crate::rectify_map::{RectifiedEvent, StereoMaps};
use crate::rig::StereoRig;

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width · height · 3` bytes.
    pub pixels: Vec<u8>,
}

/// Colour of the epipolar lines.
pub const LINE_RGB: [u8; 3] = [0, 200, 0];
/// Colour of a pixel whose events are mostly `On`.
pub const ON_RGB: [u8; 3] = [220, 40, 40];
/// Colour of a pixel whose events are mostly `Off`.
pub const OFF_RGB: [u8; 3] = [40, 80, 230];

impl RgbImage {
    /// The colour at `(x, y)`.
    pub fn get(&self, x: u32, y: u32) -> [u8; 3] {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }

    /// Encodes the image as PNG into `w`.
    pub fn write_png_to(&self, w: impl Write) -> std::io::Result<()> {
        let mut enc = png::Encoder::new(w, self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(std::io::Error::other)?;
        writer
            .write_image_data(&self.pixels)
            .map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)
    }

    /// Writes the image as a PNG file.
    pub fn write_png(&self, path: &Path) -> Result<()> {
        let io = |source| CalibError::Io {
            path: path.to_path_buf(),
            source,
        };
        let f = std::fs::File::create(path).map_err(io)?;
        self.write_png_to(std::io::BufWriter::new(f)).map_err(io)
    }
}

/// Spacing of the epipolar lines in rectified rows: 16 lines over the image, at least 8 px.
pub fn line_spacing(height: u32) -> u32 {
    (height / 16).max(8)
}

/// Renders the left and right events, rectified with `maps`, into one image of
/// `2·W + 4` × `H` pixels (W, H: the rig's rectified size; a 4-pixel grey gap between the
/// halves). Each pixel that received events is coloured by its net polarity (brighter for more
/// events), on black; green lines mark every [`line_spacing`]-th rectified row in both halves.
/// Empty inputs give the lines alone.
pub fn render_check_image(
    left: &[Event],
    right: &[Event],
    rig: &StereoRig,
    maps: &StereoMaps,
) -> RgbImage {
    const GAP: u32 = 4;
    let (w, h) = rig.rectified_size();
    let width = 2 * w + GAP;
    let mut img = RgbImage {
        width,
        height: h,
        pixels: vec![0; width as usize * h as usize * 3],
    };
    for y in 0..h {
        for x in w..w + GAP {
            let i = (y as usize * width as usize + x as usize) * 3;
            img.pixels[i..i + 3].copy_from_slice(&[90, 90, 90]);
        }
    }
    let mut rect: Vec<RectifiedEvent> = Vec::with_capacity(left.len().max(right.len()));
    for (events, map, x0) in [(left, &maps.left, 0u32), (right, &maps.right, w + GAP)] {
        rect.clear();
        map.rectify_events_into(events, &mut rect);
        // Net polarity and count per rectified pixel of this half.
        let mut net = vec![0i32; w as usize * h as usize];
        let mut count = vec![0u32; w as usize * h as usize];
        for e in &rect {
            // The map keeps only events with −0.5 ≤ x < W − 0.5, so rounding is in range.
            let (x, y) = (e.x.round() as usize, e.y.round() as usize);
            let i = y * w as usize + x;
            net[i] += if e.polarity() == Polarity::On { 1 } else { -1 };
            count[i] += 1;
        }
        let max_count = count.iter().copied().max().unwrap_or(0).max(1) as f32;
        for y in 0..h as usize {
            for x in 0..w as usize {
                let c = count[y * w as usize + x];
                if c == 0 {
                    continue;
                }
                let base = if net[y * w as usize + x] >= 0 {
                    ON_RGB
                } else {
                    OFF_RGB
                };
                // At least 40 % brightness so single events stay visible.
                let k = 0.4 + 0.6 * (c as f32 / max_count).sqrt();
                let i = (y * width as usize + x0 as usize + x) * 3;
                for (dst, c) in img.pixels[i..i + 3].iter_mut().zip(base) {
                    *dst = (c as f32 * k) as u8;
                }
            }
        }
    }
    let step = line_spacing(h);
    for y in (step / 2..h).step_by(step as usize) {
        for x in (0..w).chain(w + GAP..width) {
            let i = (y as usize * width as usize + x as usize) * 3;
            // Events stay visible on the line: only black pixels become green.
            if img.pixels[i..i + 3] == [0, 0, 0] {
                img.pixels[i..i + 3].copy_from_slice(&LINE_RGB);
            }
        }
    }
    img
}
