//! Prophesee EVT 2.1: 64-bit vectorised words (spec drivers-prophesee.md §5.2).
//!
//! Each word is a 32-bit head laid out like an EVT 2.0 word (type in 31..28, `t[5:0]` in 27..22,
//! x in 21..11, y in 10..0; TIME_HIGH `t[33:6]` in 27..0; EXT_TRIGGER channel in 12..8, edge in
//! bit 0; OTHERS subtype in 15..0) plus a 32-bit tail: for CD words a validity mask of the 32
//! pixels from x on, for OTHERS a payload. The two byte orders differ only in where the halves
//! sit: `little` is one little-endian u64 (tail in bytes 0..4, head in 4..8), `legacy` (what
//! IMX636 EVKs stream) puts the head first.
//!
//! Time reconstruction follows OpenEB's EVT 2.1 decoder (the only reference there is):
//! * words before the first TIME_HIGH are skipped;
//! * CD, EXT_TRIGGER and ERC-count OTHERS words (subtypes 0x0014, 0x0016) set the 6 low bits of
//!   the running time;
//! * a TIME_HIGH sets bits 33..6 (and clears the low bits) when it differs from the current
//!   ones; it counts a 34-bit wrap only when it drops by a full loop (from 0xFFFFFFF to 0), any
//!   smaller backward step is taken as it is.

use events::{Event, EventBatch, Polarity, SensorTime, TriggerEvent};

use crate::Decoder;

/// Word types (head bits 31..28).
mod ty {
    pub const CD_OFF: u32 = 0x0;
    pub const CD_ON: u32 = 0x1;
    pub const TIME_HIGH: u32 = 0x8;
    pub const EXT_TRIGGER: u32 = 0xA;
    pub const OTHERS: u32 = 0xE;
}

/// OTHERS subtypes whose word carries a time (ERC event counts).
const MASTER_IN_CD_EVENT_COUNT: u32 = 0x0014;
const MASTER_RATE_CONTROL_CD_EVENT_COUNT: u32 = 0x0016;

/// 2^34 µs: the span of TIME_HIGH + the 6 low bits.
pub const TIME_LOOP_US: i64 = 1 << 34;
/// Bits 33..6 of the running time.
const TIME_HIGH_MASK: i64 = ((1 << 28) - 1) << 6;
const WORD: usize = 8;
/// Most events one word can emit (a full validity mask).
const MAX_EVENTS_PER_WORD: usize = 32;

/// Byte order of EVT 2.1 words (the `endianness` option of the format string).
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Default)]
pub enum Evt21Endianness {
    /// One little-endian u64 per word; the mask is in the first four bytes. OpenEB's default
    /// when the format string names no endianness.
    #[default]
    Little,
    /// The EVT 2.0-like head first, then the mask (IMX636 EVKs).
    Legacy,
}

impl Evt21Endianness {
    /// The option value as written in a format string (`little`, `legacy`).
    pub fn name(self) -> &'static str {
        match self {
            Evt21Endianness::Little => "little",
            Evt21Endianness::Legacy => "legacy",
        }
    }

    /// Parses an option value (case-insensitive).
    pub fn parse(s: &str) -> Option<Evt21Endianness> {
        match s.trim().to_ascii_lowercase().as_str() {
            "little" => Some(Evt21Endianness::Little),
            "legacy" => Some(Evt21Endianness::Legacy),
            _ => None,
        }
    }

    /// Splits 8 bytes into (head, tail).
    #[inline(always)]
    fn split(self, w: &[u8]) -> (u32, u32) {
        let a = u32::from_le_bytes([w[0], w[1], w[2], w[3]]);
        let b = u32::from_le_bytes([w[4], w[5], w[6], w[7]]);
        match self {
            Evt21Endianness::Little => (b, a),
            Evt21Endianness::Legacy => (a, b),
        }
    }

    /// Joins (head, tail) into the 8 bytes of a word.
    pub fn join(self, head: u32, tail: u32) -> [u8; 8] {
        let (a, b) = match self {
            Evt21Endianness::Little => (tail, head),
            Evt21Endianness::Legacy => (head, tail),
        };
        let mut w = [0u8; 8];
        w[..4].copy_from_slice(&a.to_le_bytes());
        w[4..].copy_from_slice(&b.to_le_bytes());
        w
    }
}

/// Decodes EVT 2.1 words into events. Knows nothing about USB or files; state carries across
/// chunk boundaries, including a partial trailing word.
#[derive(Clone, Debug)]
pub struct Evt21Decoder {
    width: u16,
    height: u16,
    endianness: Evt21Endianness,
    /// Whether a TIME_HIGH was seen (nothing is decoded before it).
    base_set: bool,
    /// The running time in µs, wraps included (OpenEB's `last_timestamp_`).
    time: i64,
    /// Whole 2^34-µs loops restored from our recorder's `EventPacket.time_base`.
    offset_us: i64,
    framer: crate::framing::Framer<WORD>,
    errors: u64,
    started: bool,
}

impl Evt21Decoder {
    /// A decoder for a `width × height` sensor whose words are in `endianness` order; CD
    /// events outside the sensor are dropped and counted. Pass 0 for either size to accept any
    /// coordinate.
    pub fn new(width: u16, height: u16, endianness: Evt21Endianness) -> Evt21Decoder {
        Evt21Decoder {
            width,
            height,
            endianness,
            base_set: false,
            time: 0,
            offset_us: 0,
            framer: Default::default(),
            errors: 0,
            started: false,
        }
    }

    /// The current decoded time in µs, once a TIME_HIGH was seen.
    pub fn current_time(&self) -> Option<i64> {
        self.base_set.then_some(self.time + self.offset_us)
    }

    #[inline]
    fn in_bounds(&self, x: u16, y: u16) -> bool {
        (self.width == 0 || x < self.width) && (self.height == 0 || y < self.height)
    }

    #[inline(always)]
    fn set_low(&mut self, head: u32) {
        self.time = (self.time & !0x3F) + ((head >> 22) & 0x3F) as i64;
    }

    #[inline(always)]
    fn set_high(&mut self, head: u32) {
        let t = ((head & 0x0FFF_FFFF) as i64) << 6;
        let last_high = self.time & TIME_HIGH_MASK;
        let mut loops = self.time >> 34;
        if t < last_high && last_high - t >= TIME_HIGH_MASK {
            loops += 1;
        }
        if t != last_high {
            self.time = t | (loops << 34);
        }
    }

    /// Handles one word; the caller guarantees room for [`MAX_EVENTS_PER_WORD`] events.
    #[inline(always)]
    fn word(&mut self, w: &[u8], out: &mut EventBatch) {
        let (head, tail) = self.endianness.split(w);
        let kind = head >> 28;
        if !self.base_set {
            if kind == ty::TIME_HIGH {
                self.base_set = true;
                self.set_high(head);
            }
            return;
        }
        match kind {
            ty::CD_OFF | ty::CD_ON => {
                self.set_low(head);
                let t = self.time + self.offset_us;
                let x0 = ((head >> 11) & 0x7FF) as u16;
                let y = (head & 0x7FF) as u16;
                let polarity = Polarity::from_bit(kind);
                let mut mask = tail;
                while mask != 0 {
                    let x = x0 + mask.trailing_zeros() as u16;
                    mask &= mask - 1;
                    if self.in_bounds(x, y) {
                        out.events.push(Event { t, x, y, polarity });
                    } else {
                        self.errors += 1;
                    }
                }
            }
            ty::TIME_HIGH => self.set_high(head),
            ty::EXT_TRIGGER => {
                self.set_low(head);
                out.triggers.push(TriggerEvent {
                    t: self.time + self.offset_us,
                    channel: ((head >> 8) & 0x1F) as u8,
                    rising: head & 1 != 0,
                });
            }
            ty::OTHERS => {
                let subtype = head & 0xFFFF;
                if subtype == MASTER_IN_CD_EVENT_COUNT
                    || subtype == MASTER_RATE_CONTROL_CD_EVENT_COUNT
                {
                    self.set_low(head);
                }
            }
            // CONTINUED (0xF) and undefined types: skipped, as the spec requires.
            _ => {}
        }
    }

    fn finish(&self, out: &mut EventBatch) {
        if let Some(t) = self.current_time() {
            out.advance_watermark(SensorTime(t));
        }
    }
}

impl Decoder for Evt21Decoder {
    fn begin_packet(&mut self, time_base_ns: u64) {
        // As for EVT 2.0: only the first packet's whole 2^34-µs loops count.
        if !self.started {
            self.started = true;
            self.offset_us = crate::whole_loops_us(time_base_ns, TIME_LOOP_US);
        }
    }

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        self.started = true;
        let mut framer = self.framer;
        let n = framer.feed(bytes, out, MAX_EVENTS_PER_WORD, |w, out| self.word(w, out));
        self.framer = framer;
        self.finish(out);
        n
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    const PLAIN: [u8; 16] = [
        0x00, 0x00, 0x00, 0x00, 0x23, 0x01, 0x00, 0x80, 0x03, 0x00, 0x00, 0x80, 0x0A, 0x00, 0x41,
        0x11,
    ];
    const LEGACY: [u8; 16] = [
        0x23, 0x01, 0x00, 0x80, 0x00, 0x00, 0x00, 0x00, 0x0A, 0x00, 0x41, 0x11, 0x03, 0x00, 0x00,
        0x80,
    ];

    fn decode_all(d: &mut Evt21Decoder, bytes: &[u8]) -> Vec<Event> {
        let mut b = EventBatch::with_capacity(CameraId::Left, 1 << 12);
        assert_eq!(d.decode(bytes, &mut b), bytes.len());
        b.events
    }

    fn want() -> Vec<Event> {
        [32, 33, 63]
            .map(|x| Event::new(18_629, x, 10, Polarity::On))
            .to_vec()
    }

    #[test]
    fn spec_vectors_both_orders() {
        let mut d = Evt21Decoder::new(1280, 720, Evt21Endianness::Little);
        assert_eq!(decode_all(&mut d, &PLAIN), want());
        let mut d = Evt21Decoder::new(1280, 720, Evt21Endianness::Legacy);
        assert_eq!(decode_all(&mut d, &LEGACY), want());
        // The wrong order finds no TIME_HIGH head and so decodes nothing.
        let mut d = Evt21Decoder::new(1280, 720, Evt21Endianness::Legacy);
        assert!(decode_all(&mut d, &PLAIN).is_empty());
    }

    #[test]
    fn every_chunking_gives_the_same_events() {
        for split in 0..LEGACY.len() {
            for split2 in split..LEGACY.len() {
                let mut d = Evt21Decoder::new(0, 0, Evt21Endianness::Legacy);
                let mut b = EventBatch::with_capacity(CameraId::Left, 64);
                for piece in [&LEGACY[..split], &LEGACY[split..split2], &LEGACY[split2..]] {
                    assert_eq!(d.decode(piece, &mut b), piece.len());
                }
                assert_eq!(b.events, want(), "split {split} {split2}");
                assert_eq!(b.watermark, SensorTime(18_629));
            }
        }
    }

    #[test]
    fn full_batch_stops_and_out_of_sensor_is_counted() {
        let e = Evt21Endianness::Little;
        let mut bytes = e.join(0x8000_0001, 0).to_vec();
        // 32 events at x = 620..651: 20 inside a 640-wide sensor, 12 outside.
        bytes.extend_from_slice(&e.join((1 << 28) | (620 << 11) | 5, u32::MAX));
        let mut d = Evt21Decoder::new(640, 480, e);
        let mut b = EventBatch::with_capacity(CameraId::Left, 31);
        assert_eq!(d.decode(&bytes, &mut b), 0, "no room for a full mask");
        let mut b = EventBatch::with_capacity(CameraId::Left, 32);
        assert_eq!(d.decode(&bytes, &mut b), 16);
        assert_eq!(b.events.len(), 20);
        assert_eq!(d.errors(), 12);
    }

    #[test]
    fn wrap_only_on_a_full_loop() {
        let e = Evt21Endianness::Legacy;
        let cd = |ts: u32| e.join((1 << 28) | (ts << 22) | 1, 1);
        let mut bytes = Vec::new();
        for w in [
            e.join(0x8FFF_FFFF, 0),
            cd(3),
            e.join(0x8000_0000, 0),
            cd(4),
            e.join(0x8000_0010, 0),
            e.join(0x8000_0008, 0), // a small step back: taken as it is
            cd(5),
        ] {
            bytes.extend_from_slice(&w);
        }
        let ts: Vec<i64> = decode_all(&mut Evt21Decoder::new(0, 0, e), &bytes)
            .iter()
            .map(|ev| ev.t)
            .collect();
        assert_eq!(
            ts,
            vec![
                TIME_HIGH_MASK + 3,
                TIME_LOOP_US + 4,
                TIME_LOOP_US + 8 * 64 + 5
            ]
        );
    }
}
