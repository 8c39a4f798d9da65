//! encode(events) → decode gives the same events, for any time-sorted stream (34-bit wraps
//! included): EVT 2.0 through our encoder, EVT 2.1 (both byte orders) through a small encoder
//! that lives only here.

use events::{CameraId, Event, EventBatch, Polarity, TriggerEvent};
use formats::{
    Decoder,
    evt2::{self, Evt2Decoder, Evt2Encoder},
    evt21::{Evt21Decoder, Evt21Endianness},
};
use proptest::prelude::*;

fn arb_stream() -> impl Strategy<Value = Vec<Event>> {
    (
        0i64..3 * evt2::TIME_LOOP_US,
        prop::collection::vec((0i64..3000, 0u16..1280, 0u16..720, any::<bool>()), 0..400),
    )
        .prop_map(|(t0, steps)| {
            let mut t = t0;
            steps
                .into_iter()
                .map(|(dt, x, y, p)| {
                    // Mostly small steps, sometimes long gaps (a few of them cross a wrap).
                    t += match dt {
                        0..2000 => dt / 100,
                        2000..2990 => (dt - 2000) * 1000,
                        _ => (dt - 2989) * (evt2::TIME_LOOP_US / 7),
                    };
                    Event::new(t, x, y, Polarity::from_bit(p as u32))
                })
                .collect()
        })
}

fn decode(
    mut d: impl Decoder,
    bytes: &[u8],
    time_base_ns: u64,
    chunk: usize,
    cap: usize,
) -> (Vec<Event>, Vec<TriggerEvent>) {
    d.begin_packet(time_base_ns);
    let mut b = EventBatch::with_capacity(CameraId::Left, cap);
    let mut out = (Vec::new(), Vec::new());
    for piece in bytes.chunks(chunk.max(1)) {
        let mut rest = piece;
        while !rest.is_empty() {
            b.clear();
            let n = d.decode(rest, &mut b);
            rest = &rest[n..];
            out.0.extend_from_slice(&b.events);
            out.1.extend_from_slice(&b.triggers);
            if let Some(last) = b.events.last() {
                assert!(b.watermark.0 >= last.t, "watermark behind the last event");
            }
        }
    }
    assert_eq!(d.errors(), 0);
    out
}

/// A minimal EVT 2.1 encoder: one CD word per run of same-time, same-row, same-polarity events
/// within 32 columns; TIME_HIGH as for EVT 2.0 (full-loop step at each wrap). Times are
/// relative to the first event's loop, returned as the `time_base` in ns.
fn encode_evt21(events: &[Event], order: Evt21Endianness) -> (Vec<u8>, u64) {
    const LOOP: i64 = evt2::TIME_LOOP_US;
    const MAX_HIGH: u32 = 0x0FFF_FFFF;
    let mut out = Vec::new();
    let Some(first) = events.first() else {
        return (out, 0);
    };
    let origin = first.t - first.t.rem_euclid(LOOP);
    let th = |out: &mut Vec<u8>, high: u32| {
        out.extend_from_slice(&order.join(0x8000_0000 | high, 0));
    };
    let mut cur: Option<i64> = None;
    let mut i = 0;
    while i < events.len() {
        let e = events[i];
        let rel = e.t - origin;
        match cur {
            None => th(&mut out, (rel >> 6) as u32 & MAX_HIGH),
            Some(mut c) if rel >> 6 != c >> 6 => {
                while rel.div_euclid(LOOP) > c.div_euclid(LOOP) {
                    let start = c - c.rem_euclid(LOOP);
                    if (c - start) >> 6 != MAX_HIGH as i64 {
                        th(&mut out, MAX_HIGH);
                    }
                    th(&mut out, 0);
                    c = start + LOOP;
                }
                if rel >> 6 != c >> 6 {
                    th(&mut out, (rel.rem_euclid(LOOP) >> 6) as u32);
                }
            }
            _ => {}
        }
        cur = Some(rel);
        let mut mask = 1u32;
        let mut j = i + 1;
        while j < events.len() {
            let f = events[j];
            if f.t != e.t || f.y != e.y || f.polarity != e.polarity || f.x <= e.x {
                break;
            }
            let d = (f.x - e.x) as u32;
            if d >= 32 || mask & (1 << d) != 0 || (j > i + 1 && f.x <= events[j - 1].x) {
                break;
            }
            mask |= 1 << d;
            j += 1;
        }
        let head = ((e.polarity.bit() as u32) << 28)
            | (((rel & 0x3F) as u32) << 22)
            | ((e.x as u32) << 11)
            | e.y as u32;
        out.extend_from_slice(&order.join(head, mask));
        i = j;
    }
    (out, (origin as u64) * 1000)
}

proptest! {
    #[test]
    fn evt2_round_trip(evs in arb_stream(), chunk in 1usize..300, cap in 1usize..100) {
        let mut enc = Evt2Encoder::new();
        let mut bytes = Vec::new();
        enc.encode(&evs, &mut bytes);
        let (got, _) = decode(Evt2Decoder::new(1280, 720), &bytes, enc.time_base_ns(), chunk, cap);
        prop_assert_eq!(got, evs);
        prop_assert_eq!(enc.clamped(), 0);
    }

    #[test]
    fn evt2_triggers_round_trip(times in prop::collection::vec(0i64..100_000, 1..50)) {
        let mut times = times;
        times.sort();
        let mut enc = Evt2Encoder::new();
        let mut bytes = Vec::new();
        let trig: Vec<TriggerEvent> = times.iter().enumerate()
            .map(|(i, &t)| TriggerEvent { t: t + 50_000_000, channel: (i % 31) as u8, rising: i % 2 == 0 })
            .collect();
        for t in &trig { enc.encode_trigger(t, &mut bytes); }
        let (_, got) = decode(Evt2Decoder::new(1280, 720), &bytes, enc.time_base_ns(), 64, 16);
        prop_assert_eq!(got, trig);
    }

    #[test]
    fn evt21_round_trip(evs in arb_stream(), chunk in 1usize..300, cap in 32usize..200, legacy in any::<bool>()) {
        // Runs of neighbours on one row make the masks carry several events.
        let evs: Vec<Event> = evs.into_iter().enumerate()
            .map(|(i, e)| if i % 4 != 0 { Event { x: e.x / 16 * 16 + (i % 16) as u16, y: e.y / 8, ..e } } else { e })
            .collect();
        let mut sorted = evs.clone();
        sorted.sort_by_key(|e| e.t);
        let order = if legacy { Evt21Endianness::Legacy } else { Evt21Endianness::Little };
        let (bytes, tb) = encode_evt21(&sorted, order);
        let (got, _) = decode(Evt21Decoder::new(1280, 720, order), &bytes, tb, chunk, cap);
        prop_assert_eq!(got, sorted);
    }
}

#[test]
fn evt21_encoder_packs_runs_into_one_word() {
    let evs: Vec<Event> = (0..32)
        .map(|x| Event::new(100, x, 3, Polarity::On))
        .collect();
    let (bytes, _) = encode_evt21(&evs, Evt21Endianness::Little);
    assert_eq!(bytes.len(), 16, "TIME_HIGH + one CD word");
}
