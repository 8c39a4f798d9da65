//! Per-event rectification (`RectifyMap::rectify_events_into`) beside the physical limit, in
//! interleaved rounds: every round times each path once, back to back, so a load change on a
//! shared machine hits all of them alike.
//!
//! Inputs, each rectified through the DSEC `zurich_city_04_a` left table (640×480, the sensor
//! of the recordings):
//! - *real*: the events of two real Prophesee Gen3 VGA (640×480) EVT 2.0 recordings in
//!   `../shared/data/real`, decoded by `formats`, in windows of `input::N` events (skipped with a
//!   message when the data is absent);
//! - *uniform*: `input::N` events uniform over the sensor (every table read a likely cache miss:
//!   the worst case);
//! - *edges*: `input::N` events from 24 moving straight edges (synthetic locality).
//!
//! The peer of every input is `copy`: a plain copy of the same input bytes into an output of the
//! same size (16-byte events in, 16-byte events out, as the kernel reads and writes them), the
//! memory-bandwidth bound. Per path it prints the median and the best round in events per second
//! of this thread's CPU time (events/s/core even while other processes take turns on the core;
//! Linux thread CPU clock), the median in wall time, and the median per-round ratio to the copy
//! of the same input.
//!
//! `cargo bench -p calib --bench rectify_rounds` (optional argument: rounds, default 200).

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::time::Instant;

use calib::{RectifiedEvent, RectifyMap};
use events::{CameraId, Event, EventBatch};
use formats::{Decoder, evt2::Evt2Decoder, raw::parse_header};

#[path = "common/input.rs"]
mod input;

/// This thread's CPU time in seconds (wall time where the thread CPU clock is missing).
fn cpu_seconds(start: Instant) -> f64 {
    #[cfg(target_os = "linux")]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec; the call only writes it.
        if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9;
        }
    }
    start.elapsed().as_secs_f64()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// The real 640×480 EVT 2.0 recordings, decoded (`None` and a message when absent).
fn real_events() -> Option<(Vec<Event>, String)> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/real");
    let mut all = Vec::new();
    let mut names = Vec::new();
    for rel in ["faery-0.7.1/evt2.raw", "expelliarmus/evt2_sample.raw"] {
        let Ok(bytes) = std::fs::read(root.join(rel)) else {
            eprintln!("shared data absent ({rel} not found next to the repository): skipping");
            return None;
        };
        let h = parse_header(&bytes).expect("valid RAW header");
        let data = &bytes[h.payload_offset..];
        let mut batch = EventBatch::with_capacity(CameraId::Left, data.len() / 4 + 16);
        let mut d = Evt2Decoder::new(640, 480);
        assert_eq!(
            d.decode(data, &mut batch),
            data.len(),
            "one batch holds the file"
        );
        names.push(format!("{rel} ({} events)", batch.events.len()));
        all.extend_from_slice(&batch.events);
    }
    Some((all, names.join(" + ")))
}

fn main() {
    let rounds: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(200);
    let dir =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/calib/esvo2/zurich_city_04_a");
    let rig = calib::load(&dir).expect("committed DSEC fixture");
    let map = RectifyMap::new(&rig, CameraId::Left);
    let mut inputs: Vec<(String, Vec<Event>)> = Vec::new();
    if let Some((evs, names)) = real_events() {
        println!("real: {names}");
        inputs.push(("real".into(), evs));
    }
    inputs.push(("uniform".into(), input::uniform_events(640, 480)));
    inputs.push(("edges".into(), input::edge_events(640, 480)));
    let mut out: Vec<RectifiedEvent> = Vec::with_capacity(input::N);
    let mut copy: Vec<Event> = Vec::with_capacity(input::N);
    // Every path goes through its input in windows of `input::N` events, the output cleared
    // per window (as the runtime does per camera and window).
    type Timed<'a> = (String, usize, Box<dyn FnMut() -> usize + 'a>);
    let out = std::cell::RefCell::new(&mut out);
    let copy = std::cell::RefCell::new(&mut copy);
    let mut paths: Vec<Timed> = Vec::new();
    for (k, (name, evs)) in inputs.iter().enumerate() {
        let (out, copy, map) = (&out, &copy, &map);
        let windows = move || evs.chunks(input::N);
        paths.push((
            format!("copy ({name})"),
            k,
            Box::new(move || {
                let mut c = copy.borrow_mut();
                let mut n = 0;
                for w in windows() {
                    c.clear();
                    c.extend_from_slice(black_box(w));
                    n += c.len();
                }
                n
            }),
        ));
        paths.push((
            format!("table ({name})"),
            k,
            Box::new(move || {
                let mut o = out.borrow_mut();
                let mut dropped = 0;
                for w in windows() {
                    o.clear();
                    dropped += map.rectify_events_into(black_box(w), &mut o);
                }
                dropped
            }),
        ));
        paths.push((
            format!("table_no_prefetch ({name})"),
            k,
            Box::new(move || {
                let mut o = out.borrow_mut();
                let mut dropped = 0;
                for w in windows() {
                    o.clear();
                    dropped += map.rectify_blocks::<false>(black_box(w), &mut o);
                }
                dropped
            }),
        ));
        paths.push((
            format!("naive_per_event ({name})"),
            k,
            Box::new(move || {
                let mut o = out.borrow_mut();
                let mut dropped = 0;
                for w in windows() {
                    o.clear();
                    dropped += input::naive(map, black_box(w), &mut o);
                }
                dropped
            }),
        ));
    }
    let mut rate = vec![Vec::with_capacity(rounds); paths.len()];
    let mut wall = vec![Vec::with_capacity(rounds); paths.len()];
    let mut ratio = vec![Vec::with_capacity(rounds); paths.len()];
    let epoch = Instant::now();
    for (_, _, f) in paths.iter_mut() {
        for _ in 0..3 {
            black_box(f());
        }
    }
    for _ in 0..rounds {
        let mut r = vec![0.0; paths.len()];
        for (k, (_, input, f)) in paths.iter_mut().enumerate() {
            let n = inputs[*input].1.len() as f64;
            let (t, c) = (Instant::now(), cpu_seconds(epoch));
            black_box(f());
            r[k] = n / (cpu_seconds(epoch) - c);
            wall[k].push(n / t.elapsed().as_secs_f64());
        }
        for k in 0..paths.len() {
            // The copy of the same input is the first path of its group of four.
            let peer = k - k % 4;
            rate[k].push(r[k]);
            ratio[k].push(r[k] / r[peer]);
        }
    }
    println!(
        "{rounds} rounds, windows of {} events, DSEC zurich_city_04_a left table (640x480)",
        input::N
    );
    println!(
        "{:<32} {:>12} {:>12} {:>13} {:>10}",
        "path", "M ev/CPU-s", "best round", "M ev/wall-s", "x copy"
    );
    for (k, (name, _, _)) in paths.iter().enumerate() {
        let best = rate[k].iter().copied().fold(0.0, f64::max);
        println!(
            "{name:<32} {:>12.0} {:>12.0} {:>13.0} {:>10.3}",
            median(&mut rate[k]) / 1e6,
            best / 1e6,
            median(&mut wall[k]) / 1e6,
            median(&mut ratio[k])
        );
    }
}
