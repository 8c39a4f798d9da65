//! Inputs shared by the rectification benches.
#![allow(dead_code)]

use calib::{RectifiedEvent, RectifyMap};
use events::{Event, Polarity};

/// 200 000 events: about one 100 ms tick of a busy 640x480 scene.
pub const N: usize = 200_000;

/// `N` events uniform over the sensor (xorshift, deterministic): every table read is likely a
/// cache miss, the worst case.
pub fn uniform_events(w: u16, h: u16) -> Vec<Event> {
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    (0..N)
        .map(|i| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            Event::new(
                i as i64,
                (s % w as u64) as u16,
                ((s >> 32) % h as u64) as u16,
                Polarity::from_bit((s >> 20) as u32 & 1),
            )
        })
        .collect()
}

/// `N` events from 24 straight edges sweeping over the sensor, interleaved in time as a camera
/// would report them: consecutive events are usually on different edges, but each edge's
/// events stay within 80 px of its centre, which moves slowly (the spatial locality of a real
/// event stream).
pub fn edge_events(w: u16, h: u16) -> Vec<Event> {
    let mut s = 0x2545_F491_4F6C_DD1Du64;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    const EDGES: usize = 24;
    // Each edge: a point on it, a direction along it, and a speed across it (px per event).
    let edges: Vec<[f64; 5]> = (0..EDGES)
        .map(|_| {
            let a = (next() % 6283) as f64 / 1000.0;
            [
                (next() % w as u64) as f64,
                (next() % h as u64) as f64,
                a.cos(),
                a.sin(),
                ((next() % 200) as f64 - 100.0) / 1e5,
            ]
        })
        .collect();
    (0..N)
        .map(|i| {
            let r = next();
            let e = &edges[(r % EDGES as u64) as usize];
            let along = ((r >> 8) % 160) as f64 - 80.0;
            let across = i as f64 * e[4];
            let x = e[0] + along * e[2] - across * e[3];
            let y = e[1] + along * e[3] + across * e[2];
            Event::new(
                i as i64,
                x.rem_euclid(w as f64) as u16,
                y.rem_euclid(h as f64) as u16,
                Polarity::from_bit((r >> 40) as u32 & 1),
            )
        })
        .collect()
}

/// The plain loop: one `RectifyMap::rectify` and a `push` per event.
pub fn naive(map: &RectifyMap, events: &[Event], out: &mut Vec<RectifiedEvent>) -> usize {
    for ev in events {
        if let Some((x, y)) = map.rectify(ev.x, ev.y) {
            out.push(RectifiedEvent::new(ev.t, x, y, ev.polarity));
        }
    }
    events.len() - out.len()
}
