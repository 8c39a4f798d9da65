//! Helpers shared by the device-model tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use events::{CameraId, Event, EventBatch, EventSource, Polarity, SourceKind, TriggerEvent};
use formats::Decoder;
use transport::{BatchReceiver, Delivery, RingConfig, TransportError};
use usb::model::{ModelBus, ModelCamera};
use usb::{UsbConfig, UsbSource};

/// Deterministic time-sorted events inside `w × h`, `n` of them, `dt` µs apart on average.
pub fn gen_events(n: usize, w: u16, h: u16, t0: i64, dt: i64, seed: u64) -> Vec<Event> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut t = t0;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            t += (x % (2 * dt as u64 + 1)) as i64;
            Event::new(
                t,
                ((x >> 16) % w as u64) as u16,
                ((x >> 32) % h as u64) as u16,
                Polarity::from_bit(((x >> 48) & 1) as u32),
            )
        })
        .collect()
}

/// Rising trigger edges every `period` µs in `[t0, t1)`.
pub fn gen_triggers(t0: i64, t1: i64, period: i64) -> Vec<TriggerEvent> {
    (0..)
        .map(|k| t0 + k * period)
        .take_while(|&t| t < t1)
        .map(|t| TriggerEvent {
            t,
            channel: 0,
            rising: true,
        })
        .collect()
}

/// Sorted copy for comparisons (vector words may reorder events of one time and row).
pub fn sorted(mut v: Vec<Event>) -> Vec<Event> {
    v.sort_by_key(|e| (e.t, e.y, e.x, e.polarity));
    v
}

/// What the consumer saw.
#[derive(Default)]
pub struct Collected {
    pub events: [Vec<Event>; 2],
    pub triggers: [Vec<TriggerEvent>; 2],
    pub batches: [usize; 2],
    pub discontinuities: [usize; 2],
    pub ended: [bool; 2],
    pub error: Option<TransportError>,
}

/// Starts `source`, pumps its streams through the transport rings with the live policy and
/// collects until `done` says so, a stream fails, or `timeout`; then stops everything.
/// `slow` makes the consumer sleep per batch.
pub fn collect(
    source: &mut UsbSource,
    rings: RingConfig,
    slow: Option<Duration>,
    timeout: Duration,
    done: impl Fn(&Collected) -> bool,
) -> Collected {
    let streams = source.start().expect("start");
    let mut rx = BatchReceiver::start(streams, SourceKind::Live, rings, None).expect("pumps");
    let mut c = Collected::default();
    let t0 = Instant::now();
    while t0.elapsed() < timeout && !done(&c) && !rx.all_ended() {
        let r = rx.poll(Duration::from_millis(5), |d| match d {
            Delivery::Batch(b) => take(&mut c, b, slow),
            Delivery::End(id) => c.ended[id.index()] = true,
        });
        if let Err(e) = r {
            c.error = Some(e);
            break;
        }
    }
    // Take what is still queued (the producer may be a few batches ahead of `done`).
    if c.error.is_none() && slow.is_none() {
        let mut quiet = Instant::now();
        while quiet.elapsed() < Duration::from_millis(50) && !rx.all_ended() {
            let mut fresh = false;
            match rx.poll(Duration::from_millis(5), |d| match d {
                Delivery::Batch(b) => {
                    fresh |= !b.is_empty();
                    take(&mut c, b, None)
                }
                Delivery::End(id) => c.ended[id.index()] = true,
            }) {
                Ok(_) if fresh => quiet = Instant::now(),
                Ok(_) => {}
                Err(e) => {
                    c.error = Some(e);
                    break;
                }
            }
        }
    }
    let _ = source.stop();
    rx.shutdown();
    c
}

fn take(c: &mut Collected, b: &EventBatch, slow: Option<Duration>) {
    let i = b.camera.index();
    c.events[i].extend_from_slice(&b.events);
    c.triggers[i].extend_from_slice(&b.triggers);
    c.batches[i] += 1;
    if b.flags.discontinuity {
        c.discontinuities[i] += 1;
    }
    if let Some(d) = slow {
        std::thread::sleep(d);
    }
}

/// A source over model cameras.
pub fn source(cams: &[ModelCamera], config: UsbConfig) -> UsbSource {
    UsbSource::new(Box::new(ModelBus::new(cams.to_vec())), config)
}

/// Decodes `bytes` in one go with `d`.
pub fn decode_all(d: &mut dyn Decoder, bytes: &[u8]) -> Vec<Event> {
    let mut b = EventBatch::with_capacity(CameraId::Left, 1 << 16);
    let mut out = Vec::new();
    let mut rest = bytes;
    while !rest.is_empty() {
        b.clear();
        let n = d.decode(rest, &mut b);
        rest = &rest[n..];
        out.extend_from_slice(&b.events);
    }
    out
}

/// A file under ../shared/data/real, or `None` with the skip message printed.
pub fn shared(rel: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/real")
        .join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("data absent ({rel} not found next to the repository), skipped");
        None
    }
}

/// ../shared/spec/NAME, or `None` with the skip message printed.
pub fn spec(name: &str) -> Option<String> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/spec")
        .join(name);
    match std::fs::read_to_string(&p) {
        Ok(s) => Some(s),
        Err(_) => {
            eprintln!("spec absent ({name} not found next to the repository), skipped");
            None
        }
    }
}
