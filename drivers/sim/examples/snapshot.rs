//! Writes a rendered frame and an event image of a simulated camera as PNG files, for looking at
//! scenes: `cargo run --release -p sim --example snapshot -- room davis346 0.5 snapshots/`.

use std::io::Write;

use events::{CameraId, Polarity};
use sim::{SimConfig, Simulator};

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// Minimal PNG writer (8-bit RGB, zlib stored blocks): enough for looking at frames.
fn write_png(path: &str, w: usize, h: usize, rgb: &[u8]) -> std::io::Result<()> {
    let mut raw = Vec::with_capacity(h * (3 * w + 1));
    for y in 0..h {
        raw.push(0);
        raw.extend_from_slice(&rgb[y * 3 * w..(y + 1) * 3 * w]);
    }
    let mut z = vec![0x78, 0x01];
    for (i, chunk) in raw.chunks(65535).enumerate() {
        let last = (i + 1) * 65535 >= raw.len();
        z.push(last as u8);
        z.extend_from_slice(&(chunk.len() as u16).to_le_bytes());
        z.extend_from_slice(&(!(chunk.len() as u16)).to_le_bytes());
        z.extend_from_slice(chunk);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &x in &raw {
        a = (a + x as u32) % 65521;
        b = (b + a) % 65521;
    }
    z.extend_from_slice(&((b << 16) | a).to_be_bytes());
    let mut f = std::fs::File::create(path)?;
    f.write_all(&[0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A])?;
    let mut chunk = |kind: &[u8], data: &[u8]| -> std::io::Result<()> {
        f.write_all(&(data.len() as u32).to_be_bytes())?;
        let mut c = kind.to_vec();
        c.extend_from_slice(data);
        f.write_all(&c)?;
        f.write_all(&crc32(&c).to_be_bytes())
    };
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&(w as u32).to_be_bytes());
    ihdr.extend_from_slice(&(h as u32).to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(b"IHDR", &ihdr)?;
    chunk(b"IDAT", &z)?;
    chunk(b"IEND", &[])
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let scene = args.get(1).map_or("room", |s| s.as_str());
    let camera = args.get(2).map_or("davis346", |s| s.as_str());
    let t_s: f64 = args.get(3).map_or(Ok(0.5), |s| s.parse())?;
    let out = args.get(4).map_or("/tmp", |s| s.as_str());
    let config = SimConfig {
        scene: scene.into(),
        camera: camera.into(),
        duration_s: t_s + 0.05,
        ..SimConfig::default()
    };
    let sim = Simulator::new(config)?;
    let (w, h) = (
        sim.rig().left.width as usize,
        sim.rig().left.height as usize,
    );
    let t_us = (t_s * 1e6) as i64;
    let log = sim.render_log(CameraId::Left, t_us);
    let rgb: Vec<u8> = log
        .iter()
        .flat_map(|&l| {
            let v = (l.exp() * 255.0).clamp(0.0, 255.0).powf(1.0) as u8;
            [v, v, v]
        })
        .collect();
    write_png(&format!("{out}/{scene}_{camera}_frame.png"), w, h, &rgb)?;
    // Events of the 20 ms before t_s (red OFF, green ON).
    let mut cam = sim.camera_sim(CameraId::Left, 2)?;
    let mut evs = Vec::new();
    let mut img = vec![0u8; w * h * 3];
    let mut count = 0usize;
    while let Some(wm) = cam.next_chunk(&mut evs) {
        for e in evs.drain(..) {
            if e.t >= t_us - 20_000 && e.t < t_us {
                let i = (e.y as usize * w + e.x as usize) * 3;
                let c = if e.polarity == Polarity::On { 1 } else { 0 };
                img[i + c] = 255;
                count += 1;
            }
        }
        if wm >= t_us {
            break;
        }
    }
    write_png(&format!("{out}/{scene}_{camera}_events.png"), w, h, &img)?;
    println!("{count} events in 20 ms, {} renders", cam.renders());
    Ok(())
}
