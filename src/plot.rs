//! A small rasteriser for trajectory figures, written to PNG with the `png` crate: a top view
//! (the two axes of largest spread) and each position axis against time, for any number of
//! trajectories (ground truth, estimates). Anti-aliased lines, a built-in 5×7 font, axes with
//! round-number ticks. Used by `sdevo eval --plot`.

use std::path::Path;

use anyhow::{Context, Result, bail};

/// One trajectory to draw.
pub struct Series<'a> {
    /// Legend text.
    pub label: &'a str,
    /// Stamps (s), one per position.
    pub stamps: &'a [f64],
    /// Positions (m).
    pub positions: &'a [[f64; 3]],
    /// Line colour, RGB.
    pub color: [u8; 3],
}

/// Ground-truth colour (dark grey).
pub const GT_COLOR: [u8; 3] = [60, 60, 60];
/// First estimate colour (blue).
pub const EST_COLOR: [u8; 3] = [31, 119, 180];

/// An RGB image.
pub struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: usize, height: usize) -> Canvas {
        Canvas {
            width,
            height,
            rgb: vec![255; width * height * 3],
        }
    }

    fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f64) {
        if x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height || alpha <= 0.0 {
            return;
        }
        let a = alpha.min(1.0);
        let i = (y as usize * self.width + x as usize) * 3;
        for (dst, &src) in self.rgb[i..i + 3].iter_mut().zip(&c) {
            let old = *dst as f64;
            *dst = (old + (src as f64 - old) * a).round() as u8;
        }
    }

    /// Fills `[x0, x1) × [y0, y1)`.
    pub fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
        for y in y0..y1 {
            for x in x0..x1 {
                self.blend(x, y, c, 1.0);
            }
        }
    }

    /// An anti-aliased segment of the given width (px), coverage from the distance to it.
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), width: f64, c: [u8; 3]) {
        if !(a.0.is_finite() && a.1.is_finite() && b.0.is_finite() && b.1.is_finite()) {
            return;
        }
        let r = width / 2.0 + 0.5;
        let (x0, x1) = (a.0.min(b.0) - r, a.0.max(b.0) + r);
        let (y0, y1) = (a.1.min(b.1) - r, a.1.max(b.1) + r);
        // Bound the work for a segment far outside the canvas.
        let x0 = x0.max(-1.0).floor() as i64;
        let y0 = y0.max(-1.0).floor() as i64;
        let x1 = x1.min(self.width as f64 + 1.0).ceil() as i64;
        let y1 = y1.min(self.height as f64 + 1.0).ceil() as i64;
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len2 = dx * dx + dy * dy;
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let t = if len2 > 0.0 {
                    (((px - a.0) * dx + (py - a.1) * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (qx, qy) = (a.0 + t * dx - px, a.1 + t * dy - py);
                let d = (qx * qx + qy * qy).sqrt();
                self.blend(x, y, c, width / 2.0 + 0.5 - d);
            }
        }
    }

    /// Text with its top-left corner at `(x, y)`, each font pixel `scale` px wide.
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: i64, c: [u8; 3]) {
        let mut cx = x;
        for ch in s.chars() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        let px = cx + col * scale;
                        let py = y + row as i64 * scale;
                        self.fill_rect(px, py, px + scale, py + scale, c);
                    }
                }
            }
            cx += 6 * scale;
        }
    }

    /// Width (px) of `s` drawn at `scale`.
    pub fn text_width(s: &str, scale: i64) -> i64 {
        (s.chars().count() as i64 * 6 - 1).max(0) * scale
    }

    /// PNG bytes (8-bit RGB).
    pub fn to_png(&self) -> Result<Vec<u8>> {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, self.width as u32, self.height as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().context("writing the PNG header")?;
            w.write_image_data(&self.rgb)
                .context("writing the PNG image")?;
        }
        Ok(out)
    }
}

/// 5×7 glyphs, one byte per row, bit 4 = leftmost column. Unknown characters draw as '?'.
fn glyph(c: char) -> [u8; 7] {
    const fn g(rows: [u8; 7]) -> [u8; 7] {
        rows
    }
    match c {
        ' ' => [0; 7],
        '0' => g([0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E]),
        '1' => g([0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E]),
        '2' => g([0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F]),
        '3' => g([0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E]),
        '4' => g([0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02]),
        '5' => g([0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E]),
        '6' => g([0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E]),
        '7' => g([0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08]),
        '8' => g([0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E]),
        '9' => g([0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C]),
        'A' => g([0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11]),
        'B' => g([0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E]),
        'C' => g([0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E]),
        'D' => g([0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C]),
        'E' => g([0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F]),
        'F' => g([0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10]),
        'G' => g([0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F]),
        'H' => g([0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11]),
        'I' => g([0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E]),
        'J' => g([0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C]),
        'K' => g([0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11]),
        'L' => g([0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F]),
        'M' => g([0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11]),
        'N' => g([0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11]),
        'O' => g([0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E]),
        'P' => g([0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10]),
        'Q' => g([0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D]),
        'R' => g([0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11]),
        'S' => g([0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E]),
        'T' => g([0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04]),
        'U' => g([0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E]),
        'V' => g([0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04]),
        'W' => g([0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A]),
        'X' => g([0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11]),
        'Y' => g([0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04]),
        'Z' => g([0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F]),
        'a' => g([0x00, 0x00, 0x0E, 0x01, 0x0F, 0x11, 0x0F]),
        'b' => g([0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x1E]),
        'c' => g([0x00, 0x00, 0x0E, 0x10, 0x10, 0x11, 0x0E]),
        'd' => g([0x01, 0x01, 0x0D, 0x13, 0x11, 0x11, 0x0F]),
        'e' => g([0x00, 0x00, 0x0E, 0x11, 0x1F, 0x10, 0x0E]),
        'f' => g([0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08]),
        'g' => g([0x00, 0x0F, 0x11, 0x11, 0x0F, 0x01, 0x0E]),
        'h' => g([0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11]),
        'i' => g([0x04, 0x00, 0x0C, 0x04, 0x04, 0x04, 0x0E]),
        'j' => g([0x02, 0x00, 0x06, 0x02, 0x02, 0x12, 0x0C]),
        'k' => g([0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12]),
        'l' => g([0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E]),
        'm' => g([0x00, 0x00, 0x1A, 0x15, 0x15, 0x11, 0x11]),
        'n' => g([0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11]),
        'o' => g([0x00, 0x00, 0x0E, 0x11, 0x11, 0x11, 0x0E]),
        'p' => g([0x00, 0x00, 0x1E, 0x11, 0x1E, 0x10, 0x10]),
        'q' => g([0x00, 0x00, 0x0D, 0x13, 0x0F, 0x01, 0x01]),
        'r' => g([0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10]),
        's' => g([0x00, 0x00, 0x0E, 0x10, 0x0E, 0x01, 0x1E]),
        't' => g([0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06]),
        'u' => g([0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0D]),
        'v' => g([0x00, 0x00, 0x11, 0x11, 0x11, 0x0A, 0x04]),
        'w' => g([0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0A]),
        'x' => g([0x00, 0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11]),
        'y' => g([0x00, 0x00, 0x11, 0x11, 0x0F, 0x01, 0x0E]),
        'z' => g([0x00, 0x00, 0x1F, 0x02, 0x04, 0x08, 0x1F]),
        '.' => g([0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C]),
        ',' => g([0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08]),
        '-' => g([0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00]),
        '+' => g([0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00]),
        '[' => g([0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E]),
        ']' => g([0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E]),
        '(' => g([0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02]),
        ')' => g([0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08]),
        ':' => g([0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00]),
        '/' => g([0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00]),
        '=' => g([0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00]),
        '%' => g([0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03]),
        '_' => g([0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F]),
        '|' => g([0x04; 7]),
        '*' => g([0x00, 0x04, 0x15, 0x0E, 0x15, 0x04, 0x00]),
        '<' => g([0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02]),
        '>' => g([0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08]),
        '\'' => g([0x0C, 0x04, 0x08, 0x00, 0x00, 0x00, 0x00]),
        _ => g([0x0E, 0x11, 0x01, 0x02, 0x04, 0x00, 0x04]),
    }
}

/// Round tick positions covering `[lo, hi]`: steps of 1, 2 or 5 × 10^k, about `target` ticks.
fn ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, f64) {
    let span = (hi - lo).max(1e-12);
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    ((first..=last).map(|k| k as f64 * step).collect(), step)
}

fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let s = format!("{v:.decimals$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_string()
    } else {
        s
    }
}

/// A plot area: pixel rectangle and the data range it shows.
struct Panel {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
    dx: (f64, f64),
    dy: (f64, f64),
}

impl Panel {
    fn map(&self, x: f64, y: f64) -> (f64, f64) {
        let u = self.x0 + (x - self.dx.0) / (self.dx.1 - self.dx.0) * (self.x1 - self.x0);
        let v = self.y1 - (y - self.dy.0) / (self.dy.1 - self.dy.0) * (self.y1 - self.y0);
        (u, v)
    }

    /// Frame, grid, tick labels and axis labels.
    fn axes(&self, c: &mut Canvas, xlabel: &str, ylabel: &str) {
        let grid = [225, 225, 225];
        let ink = [40, 40, 40];
        let (xt, xs) = ticks(self.dx.0, self.dx.1, 6);
        let (yt, ys) = ticks(self.dy.0, self.dy.1, 5);
        for &t in &xt {
            let (u, _) = self.map(t, self.dy.0);
            c.line((u, self.y0), (u, self.y1), 1.0, grid);
            let l = tick_label(t, xs);
            let w = Canvas::text_width(&l, 2);
            c.text(u as i64 - w / 2, self.y1 as i64 + 8, &l, 2, ink);
            c.line((u, self.y1), (u, self.y1 + 5.0), 1.5, ink);
        }
        for &t in &yt {
            let (_, v) = self.map(self.dx.0, t);
            c.line((self.x0, v), (self.x1, v), 1.0, grid);
            let l = tick_label(t, ys);
            let w = Canvas::text_width(&l, 2);
            c.text(self.x0 as i64 - 10 - w, v as i64 - 7, &l, 2, ink);
            c.line((self.x0 - 5.0, v), (self.x0, v), 1.5, ink);
        }
        for (a, b) in [
            ((self.x0, self.y0), (self.x1, self.y0)),
            ((self.x1, self.y0), (self.x1, self.y1)),
            ((self.x1, self.y1), (self.x0, self.y1)),
            ((self.x0, self.y1), (self.x0, self.y0)),
        ] {
            c.line(a, b, 1.5, ink);
        }
        let w = Canvas::text_width(xlabel, 2);
        c.text(
            ((self.x0 + self.x1) / 2.0) as i64 - w / 2,
            self.y1 as i64 + 30,
            xlabel,
            2,
            ink,
        );
        c.text(self.x0 as i64, self.y0 as i64 - 20, ylabel, 2, ink);
    }

    fn polyline(&self, c: &mut Canvas, pts: impl Iterator<Item = (f64, f64)>, color: [u8; 3]) {
        let mut prev: Option<(f64, f64)> = None;
        for (x, y) in pts {
            let p = self.map(x, y);
            if let Some(q) = prev {
                c.line(q, p, 2.0, color);
            }
            prev = Some(p);
        }
    }
}

fn range(vals: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    (lo <= hi).then_some((lo, hi))
}

fn padded(r: (f64, f64)) -> (f64, f64) {
    let span = (r.1 - r.0).max(1e-3);
    (r.0 - 0.05 * span, r.1 + 0.05 * span)
}

/// Draws the figure: the top view (the two axes along which the first series spreads most,
/// equal scale) on the left, x, y and z against time (s from the first series' first stamp) on
/// the right, a title line and a legend. The first series is normally the ground truth.
pub fn trajectory_figure(title: &str, series: &[Series]) -> Result<Canvas> {
    let Some(first) = series.iter().find(|s| !s.positions.is_empty()) else {
        bail!("nothing to plot: every trajectory is empty");
    };
    for s in series {
        if s.stamps.len() != s.positions.len() {
            bail!(
                "{}: {} stamps for {} positions",
                s.label,
                s.stamps.len(),
                s.positions.len()
            );
        }
    }
    let (w, h) = (1500usize, 900usize);
    let mut c = Canvas::new(w, h);
    let ink = [20, 20, 20];
    c.text(30, 18, title, 2, ink);
    // Legend, top right.
    let mut lx = w as i64 - 30;
    for s in series.iter().rev() {
        let tw = Canvas::text_width(s.label, 2);
        lx -= tw + 50;
        c.line((lx as f64, 25.0), (lx as f64 + 30.0, 25.0), 3.0, s.color);
        c.text(lx + 38, 18, s.label, 2, ink);
    }

    // Axes of largest spread in the first series.
    let spread: Vec<f64> = (0..3)
        .map(|k| {
            range(first.positions.iter().map(|p| p[k]))
                .map(|r| r.1 - r.0)
                .unwrap_or(0.0)
        })
        .collect();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| spread[b].total_cmp(&spread[a]));
    let (ax, ay) = (order[0].min(order[1]), order[0].max(order[1]));
    let names = ["x", "y", "z"];

    let all_pos = || series.iter().flat_map(|s| s.positions.iter());
    let rx = padded(range(all_pos().map(|p| p[ax])).unwrap_or((0.0, 1.0)));
    let ry = padded(range(all_pos().map(|p| p[ay])).unwrap_or((0.0, 1.0)));
    // Equal scale: widen the narrower range to the panel's aspect.
    let (px0, py0, px1, py1) = (110.0, 90.0, 760.0, 810.0);
    let sx = (rx.1 - rx.0) / (px1 - px0);
    let sy = (ry.1 - ry.0) / (py1 - py0);
    let s = sx.max(sy);
    let cx = (rx.0 + rx.1) / 2.0;
    let cy = (ry.0 + ry.1) / 2.0;
    let top = Panel {
        x0: px0,
        y0: py0,
        x1: px1,
        y1: py1,
        dx: (cx - s * (px1 - px0) / 2.0, cx + s * (px1 - px0) / 2.0),
        dy: (cy - s * (py1 - py0) / 2.0, cy + s * (py1 - py0) / 2.0),
    };
    top.axes(
        &mut c,
        &format!("{} [m]", names[ax]),
        &format!("{} [m]   (top view)", names[ay]),
    );
    for s in series {
        top.polyline(&mut c, s.positions.iter().map(|p| (p[ax], p[ay])), s.color);
    }
    // Start markers.
    for s in series {
        if let Some(p) = s.positions.first() {
            let (u, v) = top.map(p[ax], p[ay]);
            c.fill_rect(
                u as i64 - 4,
                v as i64 - 4,
                u as i64 + 5,
                v as i64 + 5,
                s.color,
            );
        }
    }

    // Per-axis position against time.
    let t0 = first.stamps[0];
    let rt =
        range(series.iter().flat_map(|s| s.stamps.iter().map(|t| t - t0))).unwrap_or((0.0, 1.0));
    let rt = (rt.0, rt.1.max(rt.0 + 1e-3));
    let (qx0, qx1) = (920.0, 1460.0);
    let band = 250.0;
    for k in 0..3 {
        let y0 = 90.0 + k as f64 * band;
        let rk = padded(range(all_pos().map(|p| p[k])).unwrap_or((0.0, 1.0)));
        let p = Panel {
            x0: qx0,
            y0,
            x1: qx1,
            y1: y0 + band - 70.0,
            dx: rt,
            dy: rk,
        };
        let xl = if k == 2 { "t [s]" } else { "" };
        p.axes(&mut c, xl, &format!("{} [m]", names[k]));
        for s in series {
            p.polyline(
                &mut c,
                s.stamps
                    .iter()
                    .zip(s.positions)
                    .map(|(t, q)| (t - t0, q[k])),
                s.color,
            );
        }
    }
    Ok(c)
}

/// [`trajectory_figure`] written to `path` as PNG.
pub fn write_trajectory_png(path: &Path, title: &str, series: &[Series]) -> Result<()> {
    let png = trajectory_figure(title, series)?.to_png()?;
    std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        let (t, s) = ticks(-0.23, 1.71, 6);
        assert_eq!(s, 0.5);
        assert_eq!(t, vec![0.0, 0.5, 1.0, 1.5]);
        assert_eq!(tick_label(-0.0, 0.5), "0.0");
        assert_eq!(tick_label(12.0, 2.0), "12");
    }

    #[test]
    fn figure_draws_both_series() {
        let stamps: Vec<f64> = (0..50).map(|k| k as f64 * 0.1).collect();
        let gt: Vec<[f64; 3]> = stamps.iter().map(|t| [t.cos(), t.sin(), 0.1 * t]).collect();
        let est: Vec<[f64; 3]> = gt.iter().map(|p| [p[0] * 1.1, p[1], p[2]]).collect();
        let c = trajectory_figure(
            "test",
            &[
                Series {
                    label: "ground truth",
                    stamps: &stamps,
                    positions: &gt,
                    color: GT_COLOR,
                },
                Series {
                    label: "estimate",
                    stamps: &stamps,
                    positions: &est,
                    color: EST_COLOR,
                },
            ],
        )
        .unwrap();
        let count = |col: [u8; 3]| c.rgb.chunks(3).filter(|p| *p == col).count();
        assert!(
            count(EST_COLOR) > 500,
            "estimate pixels: {}",
            count(EST_COLOR)
        );
        assert!(
            count(GT_COLOR) > 500,
            "ground-truth pixels: {}",
            count(GT_COLOR)
        );
        let png = c.to_png().unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert!(trajectory_figure("empty", &[]).is_err());
    }
}
