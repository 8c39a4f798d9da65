//! encode(events) → decode gives the same events, for any time-sorted stream (wraps included).

use events::{CameraId, Event, EventBatch, Polarity, TriggerEvent};
use formats::{
    Decoder,
    evt3::{Evt3Decoder, Evt3Encoder},
};
use proptest::prelude::*;

fn arb_stream() -> impl Strategy<Value = (i64, Vec<Event>)> {
    (
        0i64..40_000_000,
        prop::collection::vec((0i64..3000, 0u16..1280, 0u16..720, any::<bool>()), 0..400),
    )
        .prop_map(|(t0, steps)| {
            let mut t = t0;
            let evs = steps
                .into_iter()
                .map(|(dt, x, y, p)| {
                    // Mostly equal times (vector words), sometimes jumps past TIME_HIGH steps and wraps.
                    t += if dt < 2000 { 0 } else { (dt - 2000) * 20_000 };
                    Event::new(t, x, y, Polarity::from_bit(p as u32))
                })
                .collect();
            (t0, evs)
        })
}

fn decode(bytes: &[u8], time_base_ns: u64, chunk: usize) -> (Vec<Event>, Vec<TriggerEvent>) {
    let mut d = Evt3Decoder::new(1280, 720);
    d.begin_packet(time_base_ns);
    let mut b = EventBatch::with_capacity(CameraId::Left, 1 << 12);
    let mut out = (Vec::new(), Vec::new());
    for piece in bytes.chunks(chunk.max(1)) {
        let mut rest = piece;
        while !rest.is_empty() {
            b.clear();
            let n = d.decode(rest, &mut b);
            rest = &rest[n..];
            out.0.extend_from_slice(&b.events);
            out.1.extend_from_slice(&b.triggers);
        }
    }
    assert_eq!(d.errors(), 0);
    out
}

proptest! {
    #[test]
    fn evt3_round_trip((_t0, evs) in arb_stream(), chunk in 1usize..300) {
        let mut enc = Evt3Encoder::new();
        let mut bytes = Vec::new();
        enc.encode(&evs, &mut bytes);
        let (got, _) = decode(&bytes, enc.time_base_ns(), chunk);
        prop_assert_eq!(got, evs);
        prop_assert_eq!(enc.clamped(), 0);
    }

    #[test]
    fn triggers_round_trip(times in prop::collection::vec(0i64..100_000, 1..50)) {
        let mut times = times;
        times.sort();
        let mut enc = Evt3Encoder::new();
        let mut bytes = Vec::new();
        let trig: Vec<TriggerEvent> = times.iter().enumerate()
            .map(|(i, &t)| TriggerEvent { t: t + 50_000_000, channel: (i % 7) as u8, rising: i % 2 == 0 })
            .collect();
        for t in &trig { enc.encode_trigger(t, &mut bytes); }
        let (_, got) = decode(&bytes, enc.time_base_ns(), 64);
        prop_assert_eq!(got, trig);
    }
}

/// Edge-like streams: at each time, a few rows with runs of nearby columns of one polarity (what
/// vector words are for), including runs longer than 12 and gaps inside them.
fn arb_edges() -> impl Strategy<Value = Vec<Event>> {
    prop::collection::vec(
        (
            0i64..3,
            0u16..720,
            0u16..1200,
            prop::collection::vec(1u16..6, 1..40),
            any::<bool>(),
        ),
        1..60,
    )
    .prop_map(|rows| {
        let mut t = 5_000_000;
        let mut out = Vec::new();
        for (dt, y, x0, gaps, p) in rows {
            t += dt * 700;
            let mut x = x0;
            for g in gaps {
                if x >= 1280 {
                    break;
                }
                out.push(Event::new(t, x, y, Polarity::from_bit(p as u32)));
                x += g;
            }
        }
        out
    })
}

proptest! {
    #[test]
    fn evt3_vector_runs_round_trip(evs in arb_edges(), chunk in 1usize..300) {
        let mut enc = Evt3Encoder::new();
        let mut bytes = Vec::new();
        enc.encode(&evs, &mut bytes);
        let (got, _) = decode(&bytes, enc.time_base_ns(), chunk);
        // Vector words make edge runs cheaper than one word per event.
        prop_assert!(bytes.len() <= 2 * 2 * evs.len() + 64);
        prop_assert_eq!(got, evs);
    }
}
