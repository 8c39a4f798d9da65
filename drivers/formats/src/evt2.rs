//! Prophesee EVT 2.0: 32-bit little-endian words (spec drivers-prophesee.md §5.1).
//!
//! Word layout: type in bits 31..28; CD_OFF (0x0) / CD_ON (0x1) carry `t[5:0]` in 27..22, x in
//! 21..11 and y in 10..0; EVT_TIME_HIGH (0x8) carries `t[33:6]` in 27..0; EXT_TRIGGER (0xA) carries
//! `t[5:0]` in 27..22, the channel in 12..8 and the edge in bit 0. Everything else (OTHERS 0xE and
//! its CONTINUED 0xF words, IMU 0xD, the never-generated 0xB/0xC) is skipped: those words are
//! single 32-bit units, so skipping them needs no state.
//!
//! Time reconstruction follows Prophesee's reference decoder (OpenEB's standalone EVT 2.0
//! decoder), because the published reference decodes of real files were made with it:
//! * words before the first TIME_HIGH are skipped;
//! * an event's time is the current time base plus its 6 low bits;
//! * a TIME_HIGH lower than the previous base by at least `(2^34 − 64) − 640` µs is a 34-bit wrap
//!   (4 h 46 min); smaller backward steps are taken as they are.

use events::{Event, EventBatch, Polarity, SensorTime, TriggerEvent};

use crate::Decoder;

/// Word types (bits 31..28).
pub(crate) mod ty {
    pub const CD_OFF: u32 = 0x0;
    pub const CD_ON: u32 = 0x1;
    pub const TIME_HIGH: u32 = 0x8;
    pub const EXT_TRIGGER: u32 = 0xA;
}

/// 2^34 µs: the span of TIME_HIGH + the 6 low bits of an event.
pub const TIME_LOOP_US: i64 = 1 << 34;
/// Largest time base a TIME_HIGH word can encode.
const MAX_TIME_BASE_US: i64 = ((1 << 28) - 1) << 6;
/// A backward TIME_HIGH step this large (or larger) is a wrap, not a bit error (the reference
/// decoder's rule: 10 × 64 µs of slack below a full loop).
const LOOP_THRESHOLD_US: i64 = MAX_TIME_BASE_US - (10 << 6);
const WORD: usize = 4;

/// Decodes EVT 2.0 words into events. Knows nothing about USB or files; state carries across
/// chunk boundaries, including a partial trailing word.
#[derive(Clone, Debug)]
pub struct Evt2Decoder {
    width: u16,
    height: u16,
    /// Time base (TIME_HIGH part, wraps included) in µs; `None` until the first TIME_HIGH.
    time_base: Option<i64>,
    /// Latest decoded time (base, or base plus an event's low bits), for the watermark.
    time: i64,
    /// Whole 2^34-µs loops restored from our recorder's `EventPacket.time_base`.
    offset_us: i64,
    framer: crate::framing::Framer<WORD>,
    errors: u64,
    started: bool,
}

impl Evt2Decoder {
    /// A decoder for a `width × height` sensor; CD events outside it are dropped and counted.
    /// Pass 0 for either to accept any coordinate.
    pub fn new(width: u16, height: u16) -> Evt2Decoder {
        Evt2Decoder {
            width,
            height,
            time_base: None,
            time: 0,
            offset_us: 0,
            framer: Default::default(),
            errors: 0,
            started: false,
        }
    }

    /// The current decoded time in µs, once a TIME_HIGH was seen.
    pub fn current_time(&self) -> Option<i64> {
        self.time_base.map(|_| self.time + self.offset_us)
    }

    #[inline]
    fn in_bounds(&self, x: u16, y: u16) -> bool {
        (self.width == 0 || x < self.width) && (self.height == 0 || y < self.height)
    }

    /// Handles one word; the caller guarantees room for one event.
    #[inline(always)]
    fn word(&mut self, w: u32, out: &mut EventBatch) {
        let kind = w >> 28;
        let Some(base) = self.time_base else {
            if kind == ty::TIME_HIGH {
                let b = ((w & 0x0FFF_FFFF) as i64) << 6;
                self.time_base = Some(b);
                self.time = b;
            }
            return;
        };
        match kind {
            ty::CD_OFF | ty::CD_ON => {
                let t = base + ((w >> 22) & 0x3F) as i64;
                self.time = t;
                let x = ((w >> 11) & 0x7FF) as u16;
                let y = (w & 0x7FF) as u16;
                if self.in_bounds(x, y) {
                    out.events.push(Event {
                        t: t + self.offset_us,
                        x,
                        y,
                        polarity: Polarity::from_bit(kind),
                    });
                } else {
                    self.errors += 1;
                }
            }
            ty::TIME_HIGH => {
                let loops = base.div_euclid(TIME_LOOP_US);
                let mut new_base = (((w & 0x0FFF_FFFF) as i64) << 6) + loops * TIME_LOOP_US;
                if base > new_base && base - new_base >= LOOP_THRESHOLD_US {
                    new_base += TIME_LOOP_US;
                }
                self.time_base = Some(new_base);
                self.time = new_base;
            }
            ty::EXT_TRIGGER => {
                let t = base + ((w >> 22) & 0x3F) as i64;
                self.time = t;
                out.triggers.push(TriggerEvent {
                    t: t + self.offset_us,
                    channel: ((w >> 8) & 0x1F) as u8,
                    rising: w & 1 != 0,
                });
            }
            // OTHERS (0xE) + CONTINUED (0xF) carry monitoring data (ERC counts), 0xD is IMU,
            // 0xB/0xC are defined but never generated: skipped, as the spec requires.
            _ => {}
        }
    }

    fn finish(&self, out: &mut EventBatch) {
        if let Some(t) = self.current_time() {
            out.advance_watermark(SensorTime(t));
        }
    }
}

impl Decoder for Evt2Decoder {
    fn begin_packet(&mut self, time_base_ns: u64) {
        // As for EVT 3.0: only the first packet's time base counts, and only its whole 2^34-µs
        // loops, which our own encoder removes (see [`Evt2Encoder::time_base_ns`]).
        if !self.started {
            self.started = true;
            self.offset_us = crate::whole_loops_us(time_base_ns, TIME_LOOP_US);
        }
    }

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        self.started = true;
        let mut framer = self.framer;
        let n = framer.feed(bytes, out, 1, |w, out| {
            self.word(u32::from_le_bytes(*w), out)
        });
        self.framer = framer;
        self.finish(out);
        n
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

/// Encodes time-sorted events into EVT 2.0 words that any EVT 2.0 decoder (ours, OpenEB's)
/// decodes back to the same events.
///
/// Rules: a TIME_HIGH word whenever the time's upper bits (t >> 6) change; at a 2^34-µs wrap
/// the last TIME_HIGH of the loop and then TIME_HIGH 0 are written, so that the backward step
/// is a full loop and every decoder counts the wrap. Events must be in non-decreasing time
/// order: an event earlier than the previous one is written at the previous time and counted in
/// [`Evt2Encoder::clamped`]. x and y are written modulo 2048 (11 bits).
#[derive(Clone, Debug, Default)]
pub struct Evt2Encoder {
    /// Last time written, relative to `origin_us`.
    time: Option<i64>,
    origin_us: i64,
    clamped: u64,
}

impl Evt2Encoder {
    /// A new encoder; the first event written fixes the origin of the 34-bit clock.
    pub fn new() -> Evt2Encoder {
        Evt2Encoder::default()
    }

    /// The whole 2^34-µs loops removed from the times written (put it into
    /// `EventPacket.time_base`, in ns, so that our reader restores absolute times).
    pub fn time_base_ns(&self) -> u64 {
        (self.origin_us.max(0) as u64) * 1000
    }

    /// Events written earlier than their predecessor (moved forward to keep the stream valid).
    pub fn clamped(&self) -> u64 {
        self.clamped
    }

    #[inline(always)]
    fn push(out: &mut Vec<u8>, w: u32) {
        out.extend_from_slice(&w.to_le_bytes());
    }

    #[inline(always)]
    fn time_high(out: &mut Vec<u8>, rel: i64) {
        Self::push(
            out,
            (ty::TIME_HIGH << 28) | ((rel >> 6) as u32 & 0x0FFF_FFFF),
        );
    }

    /// Brings the stream's time to `t` (µs, absolute) and returns the time relative to the
    /// origin at which the next word is written.
    #[inline]
    fn set_time(&mut self, t: i64, out: &mut Vec<u8>) -> i64 {
        let Some(prev) = self.time else {
            self.origin_us = t - t.rem_euclid(TIME_LOOP_US);
            let rel = t - self.origin_us;
            Self::time_high(out, rel);
            self.time = Some(rel);
            return rel;
        };
        let mut rel = t - self.origin_us;
        if rel < prev {
            self.clamped += 1;
            rel = prev;
        }
        if rel >> 6 != prev >> 6 {
            // Walk through each wrap: the loop's last base (unless already there), then 0.
            let mut cur = prev;
            while rel.div_euclid(TIME_LOOP_US) > cur.div_euclid(TIME_LOOP_US) {
                let start = cur - cur.rem_euclid(TIME_LOOP_US);
                if cur - start < MAX_TIME_BASE_US {
                    Self::time_high(out, MAX_TIME_BASE_US);
                }
                Self::time_high(out, 0);
                cur = start + TIME_LOOP_US;
            }
            if rel >> 6 != cur >> 6 {
                Self::time_high(out, rel.rem_euclid(TIME_LOOP_US));
            }
        }
        self.time = Some(rel);
        rel
    }

    /// Appends the words for `events` (time-sorted) to `out`.
    pub fn encode(&mut self, events: &[Event], out: &mut Vec<u8>) {
        // One CD word per event, plus TIME_HIGH words (reserved as met).
        out.reserve(WORD * events.len() + 2 * WORD);
        for e in events {
            let rel = self.set_time(e.t, out);
            let kind = if e.polarity == Polarity::On {
                ty::CD_ON
            } else {
                ty::CD_OFF
            };
            Self::push(
                out,
                (kind << 28)
                    | (((rel & 0x3F) as u32) << 22)
                    | (((e.x & 0x7FF) as u32) << 11)
                    | (e.y & 0x7FF) as u32,
            );
        }
    }

    /// Appends an external-trigger word at the trigger's time (µs); channels are 5 bits.
    pub fn encode_trigger(&mut self, trigger: &TriggerEvent, out: &mut Vec<u8>) {
        let rel = self.set_time(trigger.t, out);
        Self::push(
            out,
            (ty::EXT_TRIGGER << 28)
                | (((rel & 0x3F) as u32) << 22)
                | (((trigger.channel & 0x1F) as u32) << 8)
                | trigger.rising as u32,
        );
    }

    /// Advances the stream's time to `t` without events (so a decoder's watermark moves on to
    /// `t`'s 64-µs base).
    pub fn advance_to(&mut self, t: i64, out: &mut Vec<u8>) {
        if self.time.is_some_and(|prev| t - self.origin_us > prev) {
            self.set_time(t, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    const SPEC: [u8; 16] = [
        0x23, 0x01, 0x00, 0x80, 0xC8, 0x20, 0x43, 0x11, 0xCF, 0xFA, 0xE7, 0x0F, 0x01, 0x01, 0x80,
        0xA2,
    ];

    fn decode_all(d: &mut Evt2Decoder, bytes: &[u8]) -> (Vec<Event>, Vec<TriggerEvent>) {
        let mut b = EventBatch::with_capacity(CameraId::Left, 1 << 16);
        let n = d.decode(bytes, &mut b);
        assert_eq!(n, bytes.len());
        (b.events, b.triggers)
    }

    #[test]
    fn spec_vector() {
        let (ev, tr) = decode_all(&mut Evt2Decoder::new(1280, 720), &SPEC);
        assert_eq!(
            ev,
            vec![
                Event::new(18_629, 100, 200, Polarity::On),
                Event::new(18_687, 1279, 719, Polarity::Off),
            ]
        );
        assert_eq!(
            tr,
            vec![TriggerEvent {
                t: 18_634,
                channel: 1,
                rising: true
            }]
        );
    }

    #[test]
    fn words_before_the_first_time_high_are_dropped() {
        let mut bytes = vec![0xC8, 0x20, 0x43, 0x11];
        bytes.extend_from_slice(&SPEC);
        let (ev, _) = decode_all(&mut Evt2Decoder::new(0, 0), &bytes);
        assert_eq!(ev.len(), 2);
        assert_eq!(ev[0].t, 18_629);
    }

    #[test]
    fn wrap_is_counted_and_small_steps_back_are_not() {
        let th = |v: u32| (0x8000_0000u32 | v).to_le_bytes();
        let cd = |ts: u32, x: u32| ((1 << 28) | (ts << 22) | (x << 11) | 3).to_le_bytes();
        let mut bytes = Vec::new();
        for w in [
            th(0x0FFF_FFFF),
            cd(1, 2),
            th(0),
            cd(2, 3),
            th(5),
            th(3),
            cd(0, 4),
        ] {
            bytes.extend_from_slice(&w);
        }
        let (ev, _) = decode_all(&mut Evt2Decoder::new(0, 0), &bytes);
        let ts: Vec<i64> = ev.iter().map(|e| e.t).collect();
        assert_eq!(
            ts,
            vec![
                MAX_TIME_BASE_US + 1,
                TIME_LOOP_US + 2,
                TIME_LOOP_US + 3 * 64
            ]
        );
    }

    #[test]
    fn every_chunking_gives_the_same_events() {
        let whole = decode_all(&mut Evt2Decoder::new(0, 0), &SPEC);
        for split in 0..SPEC.len() {
            for split2 in split..SPEC.len() {
                let mut d = Evt2Decoder::new(0, 0);
                let mut b = EventBatch::with_capacity(CameraId::Left, 64);
                for piece in [&SPEC[..split], &SPEC[split..split2], &SPEC[split2..]] {
                    assert_eq!(d.decode(piece, &mut b), piece.len());
                }
                assert_eq!(
                    (b.events, b.triggers),
                    whole.clone(),
                    "split {split} {split2}"
                );
            }
        }
    }

    #[test]
    fn stops_before_overfilling_and_resumes() {
        let evs: Vec<Event> = (0..100)
            .map(|i| Event::new(1000 + i * 7, (i % 40) as u16, 7, Polarity::On))
            .collect();
        let mut bytes = Vec::new();
        Evt2Encoder::new().encode(&evs, &mut bytes);
        let mut d = Evt2Decoder::new(640, 480);
        let mut got = Vec::new();
        let mut b = EventBatch::with_capacity(CameraId::Left, 3);
        // Odd pieces: a partial word is kept while the batch is full.
        for piece in bytes.chunks(5) {
            let mut rest = piece;
            while !rest.is_empty() {
                b.clear();
                let n = d.decode(rest, &mut b);
                assert!(b.events.len() <= 3);
                got.extend_from_slice(&b.events);
                rest = &rest[n..];
            }
        }
        assert_eq!(got, evs);
        assert_eq!(b.watermark, SensorTime(1000 + 99 * 7));
    }

    #[test]
    fn out_of_bounds_events_are_counted() {
        let mut bytes = Vec::new();
        Evt2Encoder::new().encode(
            &[
                Event::new(5, 10, 10, Polarity::On),
                Event::new(6, 700, 10, Polarity::On),
                Event::new(7, 10, 500, Polarity::Off),
            ],
            &mut bytes,
        );
        let mut d = Evt2Decoder::new(640, 480);
        let (ev, _) = decode_all(&mut d, &bytes);
        assert_eq!(ev.len(), 1);
        assert_eq!(d.errors(), 2);
    }

    #[test]
    fn encoder_crosses_wraps_with_a_full_loop_step() {
        let evs = [
            Event::new(TIME_LOOP_US - 10, 1, 1, Polarity::On),
            Event::new(TIME_LOOP_US + 5, 2, 1, Polarity::Off),
            Event::new(3 * TIME_LOOP_US + 100, 3, 1, Polarity::On),
        ];
        let mut enc = Evt2Encoder::new();
        let mut bytes = Vec::new();
        enc.encode(&evs, &mut bytes);
        assert_eq!(enc.time_base_ns(), 0);
        let (got, _) = decode_all(&mut Evt2Decoder::new(0, 0), &bytes);
        assert_eq!(got, evs);
    }
}
