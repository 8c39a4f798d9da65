//! Prophesee EVT 3.0: 16-bit little-endian stateful words (firmware-notes/prophesee-evt3.md).
//!
//! Time reconstruction follows Prophesee's reference decoder (OpenEB's standalone EVT 3.0
//! decoder), because the published reference decodes of real files were made with it:
//! * words before the first TIME_HIGH are skipped entirely (state words included);
//! * TIME_HIGH sets the time to `high << 12` (the low part restarts at 0);
//! * a TIME_HIGH that is lower than the previous one by at least `0xFFF000 − 10·4096` µs is a
//!   24-bit wrap (16.78 s); smaller backward steps are taken as they are (they are bit errors in
//!   the camera's stream, and repairing them would disagree with the reference).

use events::{Event, EventBatch, Polarity, SensorTime, TriggerEvent};

use crate::Decoder;

/// Word types (bits 15..12).
mod ty {
    pub const ADDR_Y: u16 = 0x0;
    pub const EM_ADDR_Y: u16 = 0x1;
    pub const ADDR_X: u16 = 0x2;
    pub const VECT_BASE_X: u16 = 0x3;
    pub const VECT_12: u16 = 0x4;
    pub const VECT_8: u16 = 0x5;
    pub const TIME_LOW: u16 = 0x6;
    pub const TIME_HIGH: u16 = 0x8;
    pub const EXT_TRIGGER: u16 = 0xA;
}

/// 2^24 µs: the span of TIME_HIGH + TIME_LOW.
pub const TIME_LOOP_US: i64 = 1 << 24;
/// Largest time base a TIME_HIGH word can encode.
const MAX_TIME_BASE_US: i64 = ((1 << 12) - 1) << 12;
/// A backward TIME_HIGH step this large (or larger) is a wrap, not a bit error (OpenEB's rule).
const LOOP_THRESHOLD_US: i64 = MAX_TIME_BASE_US - (10 << 12);
/// Most events one word can emit (VECT_12).
const MAX_EVENTS_PER_WORD: usize = 12;

/// Decodes EVT 3.0 words into events. Knows nothing about USB or files; state carries across
/// chunk boundaries, including an odd trailing byte.
#[derive(Clone, Debug)]
pub struct Evt3Decoder {
    width: u16,
    height: u16,
    /// Time base (TIME_HIGH part, wraps included) in µs; `None` until the first TIME_HIGH.
    time_base: Option<i64>,
    time: i64,
    /// Wraps added by our own recorder through `EventPacket.time_base` (see [`Evt3Encoder`]).
    offset_us: i64,
    y: u16,
    cd_row: bool,
    x_base: u16,
    polarity: Polarity,
    carry: Option<u8>,
    errors: u64,
    started: bool,
}

impl Evt3Decoder {
    /// A decoder for a `width × height` sensor; CD events outside it are dropped and counted.
    /// Pass 0 for either to accept any coordinate.
    pub fn new(width: u16, height: u16) -> Evt3Decoder {
        Evt3Decoder {
            width,
            height,
            time_base: None,
            time: 0,
            offset_us: 0,
            y: 0,
            cd_row: true,
            x_base: 0,
            polarity: Polarity::Off,
            carry: None,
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

    /// Handles one word; the caller guarantees room for [`MAX_EVENTS_PER_WORD`] events.
    #[inline(always)]
    fn word(&mut self, w: u16, out: &mut EventBatch) {
        let kind = w >> 12;
        let Some(base) = self.time_base else {
            if kind == ty::TIME_HIGH {
                self.time_base = Some(((w & 0xFFF) as i64) << 12);
                self.time = self.time_base.unwrap_or(0);
            }
            return;
        };
        match kind {
            ty::ADDR_Y => {
                self.y = w & 0x7FF;
                self.cd_row = true;
            }
            ty::EM_ADDR_Y => self.cd_row = false,
            ty::ADDR_X if self.cd_row => {
                let x = w & 0x7FF;
                if self.in_bounds(x, self.y) {
                    out.events.push(Event {
                        t: self.time + self.offset_us,
                        x,
                        y: self.y,
                        polarity: Polarity::from_bit(w & 0x800),
                    });
                } else {
                    self.errors += 1;
                }
            }
            ty::VECT_BASE_X => {
                self.x_base = w & 0x7FF;
                self.polarity = Polarity::from_bit(w & 0x800);
            }
            ty::VECT_12 => self.vector((w & 0xFFF) as u32, 12, out),
            ty::VECT_8 => self.vector((w & 0xFF) as u32, 8, out),
            ty::TIME_LOW => self.time = base + (w & 0xFFF) as i64,
            ty::TIME_HIGH => {
                let loops = base.div_euclid(TIME_LOOP_US);
                let mut new_base = (((w & 0xFFF) as i64) << 12) + loops * TIME_LOOP_US;
                if base > new_base && base - new_base >= LOOP_THRESHOLD_US {
                    new_base += TIME_LOOP_US;
                }
                self.time_base = Some(new_base);
                self.time = new_base;
            }
            ty::EXT_TRIGGER => out.triggers.push(TriggerEvent {
                t: self.time + self.offset_us,
                channel: ((w >> 8) & 0xF) as u8,
                rising: w & 1 != 0,
            }),
            // OTHERS (0xE) and the CONTINUED words that follow it carry monitoring data
            // (temperature, ERC counts); 0x7/0xF alone, 0xB–0xD are unused: skipped by the spec.
            _ => {}
        }
    }

    #[inline(always)]
    fn vector(&mut self, mut mask: u32, width: u16, out: &mut EventBatch) {
        if self.cd_row {
            let t = self.time + self.offset_us;
            while mask != 0 {
                let i = mask.trailing_zeros() as u16;
                mask &= mask - 1;
                let x = self.x_base.wrapping_add(i);
                if self.in_bounds(x, self.y) {
                    out.events.push(Event {
                        t,
                        x,
                        y: self.y,
                        polarity: self.polarity,
                    });
                } else {
                    self.errors += 1;
                }
            }
        }
        self.x_base = self.x_base.wrapping_add(width);
    }
}

impl Decoder for Evt3Decoder {
    fn begin_packet(&mut self, time_base_ns: u64) {
        // Only the first packet's time base counts: it restores the whole wraps that our
        // recorder removed from the 24-bit time. metavision_driver writes 0.
        if !self.started {
            self.started = true;
            self.offset_us = crate::whole_loops_us(time_base_ns, TIME_LOOP_US);
        }
    }

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        // Not `framing::Framer` (EVT 2.x use it): with 16-bit words and up to 12 events per word,
        // checking room per word measured 15–25 % faster on the real EVK3/EVK4 files.
        self.started = true;
        let cap = out.capacity();
        let mut pos = 0;
        if let Some(lo) = self.carry {
            let Some(&hi) = bytes.first() else { return 0 };
            if out.events.len() + MAX_EVENTS_PER_WORD > cap {
                return 0;
            }
            self.carry = None;
            self.word(u16::from_le_bytes([lo, hi]), out);
            pos = 1;
        }
        let body = &bytes[pos..];
        let mut words = body.chunks_exact(2);
        for (n, pair) in words.by_ref().enumerate() {
            if out.events.len() + MAX_EVENTS_PER_WORD > cap {
                pos += 2 * n;
                self.finish(out);
                return pos;
            }
            self.word(u16::from_le_bytes([pair[0], pair[1]]), out);
        }
        if let [last] = words.remainder() {
            self.carry = Some(*last);
        }
        self.finish(out);
        bytes.len()
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

impl Evt3Decoder {
    fn finish(&self, out: &mut EventBatch) {
        if let Some(t) = self.current_time() {
            out.advance_watermark(SensorTime(t));
        }
    }
}

/// Encodes time-sorted events into EVT 3.0 words that any EVT 3.0 decoder (ours, OpenEB,
/// event_camera_codecs) decodes back to the same events.
///
/// Rules: a TIME_HIGH word is written for every 4096 µs step of time (as the cameras do), so
/// wraps are always detectable; TIME_LOW when the low bits change; ADDR_Y when the row changes;
/// runs of same-polarity events of one row and time within 12 columns go into vector words.
/// Events must be in non-decreasing time order: an event earlier than the previous one is
/// written at the previous time and counted in [`Evt3Encoder::clamped`].
#[derive(Clone, Debug, Default)]
pub struct Evt3Encoder {
    time: Option<i64>,
    y: Option<u16>,
    origin_us: i64,
    clamped: u64,
}

impl Evt3Encoder {
    /// A new encoder; the first event written fixes the origin of the 24-bit clock.
    pub fn new() -> Evt3Encoder {
        Evt3Encoder::default()
    }

    /// The whole 2^24-µs loops removed from the times written (put it into
    /// `EventPacket.time_base`, in ns, so that our reader restores absolute times).
    pub fn time_base_ns(&self) -> u64 {
        (self.origin_us.max(0) as u64) * 1000
    }

    /// Events written earlier than their predecessor (moved forward to keep the stream valid).
    pub fn clamped(&self) -> u64 {
        self.clamped
    }

    #[inline(always)]
    fn push(out: &mut Vec<u8>, w: u16) {
        out.extend_from_slice(&w.to_le_bytes());
    }

    /// Brings the stream's time to `t` (µs, absolute), writing TIME_HIGH steps and TIME_LOW.
    #[inline]
    fn set_time(&mut self, t: i64, out: &mut Vec<u8>) -> i64 {
        let t = match self.time {
            None => {
                self.origin_us = t - t.rem_euclid(TIME_LOOP_US);
                let rel = t - self.origin_us;
                Self::push(out, (ty::TIME_HIGH << 12) | ((rel >> 12) & 0xFFF) as u16);
                Self::push(out, (ty::TIME_LOW << 12) | (rel & 0xFFF) as u16);
                self.time = Some(t);
                return t;
            }
            Some(prev) if t < prev => {
                self.clamped += 1;
                prev
            }
            Some(_) => t,
        };
        let prev = self.time.unwrap_or(t);
        if prev == t {
            return t;
        }
        let (prev_high, high) = ((prev - self.origin_us) >> 12, (t - self.origin_us) >> 12);
        for h in prev_high + 1..=high {
            Self::push(out, (ty::TIME_HIGH << 12) | (h & 0xFFF) as u16);
        }
        let rel = t - self.origin_us;
        if high != prev_high || (rel & 0xFFF) != ((prev - self.origin_us) & 0xFFF) {
            Self::push(out, (ty::TIME_LOW << 12) | (rel & 0xFFF) as u16);
        }
        self.time = Some(t);
        t
    }

    /// Appends the words for `events` (time-sorted) to `out`.
    pub fn encode(&mut self, events: &[Event], out: &mut Vec<u8>) {
        // At most TIME_LOW + ADDR_Y + ADDR_X per event, plus TIME_HIGH steps (reserved as met).
        out.reserve(6 * events.len() + 8);
        let mut i = 0;
        while i < events.len() {
            let e = events[i];
            let t = self.set_time(e.t, out);
            if self.y != Some(e.y) {
                Self::push(out, (ty::ADDR_Y << 12) | (e.y & 0x7FF));
                self.y = Some(e.y);
            }
            // Gather the run of events at this time, row and polarity with x within 12 of e.x
            // and increasing: a vector word needs at least three of them to pay off.
            let (mask, mut j) = Self::gather(events, i + 1, t, e, e.x, 1);
            // Each gathered event set its own bit, so j − i counts them (cheaper than a popcount
            // on the baseline x86-64 target).
            if j - i >= 3 && e.x as u32 + 12 <= 0x7FF {
                let pol = (e.polarity.bit() as u16) << 11;
                Self::push(out, (ty::VECT_BASE_X << 12) | pol | (e.x & 0x7FF));
                Self::push(out, (ty::VECT_12 << 12) | mask as u16);
                // The base moves on by 12 after each VECT_12: continue the run in further
                // words while the next 12 columns hold events of the same row, time and sign.
                let mut base = e.x + 12;
                let mut last_x = events[j - 1].x;
                while j < events.len() && base as u32 + 12 <= 0x7FF {
                    let f = events[j];
                    if f.t > t
                        || f.y != e.y
                        || f.polarity != e.polarity
                        || f.x < base
                        || f.x <= last_x
                    {
                        break;
                    }
                    let (m, k) = Self::gather(events, j, t, e, base, 0);
                    if m == 0 {
                        break;
                    }
                    Self::push(out, (ty::VECT_12 << 12) | m as u16);
                    last_x = events[k - 1].x;
                    j = k;
                    base += 12;
                }
                for f in &events[i + 1..j] {
                    if f.t < t {
                        self.clamped += 1;
                    }
                }
                i = j;
            } else {
                let pol = (e.polarity.bit() as u16) << 11;
                Self::push(out, (ty::ADDR_X << 12) | pol | (e.x & 0x7FF));
                i += 1;
            }
        }
    }

    /// Collects, from `events[j..]`, the run at time `t` (or earlier, then clamped) with `e`'s
    /// row and polarity and strictly increasing x in `[base, base + 12)`, starting from `mask`
    /// (bit 0 set when `e` itself is at `base`). Returns the mask and the end of the run.
    #[inline(always)]
    fn gather(
        events: &[Event],
        mut j: usize,
        t: i64,
        e: Event,
        base: u16,
        mut mask: u32,
    ) -> (u32, usize) {
        let mut last: i32 = if mask & 1 != 0 { 0 } else { -1 };
        while j < events.len() {
            let f = events[j];
            if f.t > t || f.y != e.y || f.polarity != e.polarity || f.x < base {
                break;
            }
            let d = (f.x - base) as i32;
            if d >= 12 || d <= last {
                break;
            }
            mask |= 1 << d;
            last = d;
            j += 1;
        }
        (mask, j)
    }

    /// Appends an external-trigger word at time `t` (µs).
    pub fn encode_trigger(&mut self, trigger: &TriggerEvent, out: &mut Vec<u8>) {
        self.set_time(trigger.t, out);
        let w = (ty::EXT_TRIGGER << 12)
            | (((trigger.channel & 0xF) as u16) << 8)
            | trigger.rising as u16;
        Self::push(out, w);
    }

    /// Advances the stream's time to `t` without events (so a decoder's watermark moves on).
    pub fn advance_to(&mut self, t: i64, out: &mut Vec<u8>) {
        if self.time.is_some_and(|prev| t > prev) {
            self.set_time(t, out);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    fn decode_all(bytes: &[u8]) -> (Vec<Event>, Vec<TriggerEvent>) {
        let mut d = Evt3Decoder::new(0, 0);
        let mut b = EventBatch::with_capacity(CameraId::Left, 1 << 16);
        let n = d.decode(bytes, &mut b);
        assert_eq!(n, bytes.len());
        (b.events, b.triggers)
    }

    #[test]
    fn spec_vector_a() {
        let bytes = [
            0x23, 0x81, 0x56, 0x64, 0x10, 0x00, 0x05, 0x28, 0x64, 0x30, 0x03, 0x40, 0x00, 0x48,
            0x81, 0x50, 0x57, 0x64, 0x01, 0xA1,
        ];
        let (ev, tr) = decode_all(&bytes);
        let t = 1_193_046;
        let want = vec![
            Event::new(t, 5, 16, Polarity::On),
            Event::new(t, 100, 16, Polarity::Off),
            Event::new(t, 101, 16, Polarity::Off),
            Event::new(t, 123, 16, Polarity::Off),
            Event::new(t, 124, 16, Polarity::Off),
            Event::new(t, 131, 16, Polarity::Off),
        ];
        assert_eq!(ev, want);
        assert_eq!(
            tr,
            vec![TriggerEvent {
                t: 1_193_047,
                channel: 1,
                rising: true
            }]
        );
    }

    #[test]
    fn spec_vector_b_wrap() {
        let bytes = [
            0xFF, 0x8F, 0xFF, 0x6F, 0x01, 0x00, 0x02, 0x20, 0x00, 0x80, 0x01, 0x60, 0x03, 0x20,
        ];
        let (ev, _) = decode_all(&bytes);
        assert_eq!(
            ev,
            vec![
                Event::new(16_777_215, 2, 1, Polarity::Off),
                Event::new(16_777_217, 3, 1, Polarity::Off)
            ]
        );
    }

    #[test]
    fn spec_vector_c_leading_garbage_dropped() {
        let bytes = [0x05, 0x28, 0x23, 0x81, 0x10, 0x00, 0x05, 0x28];
        let (ev, _) = decode_all(&bytes);
        assert_eq!(ev, vec![Event::new(0x123000, 5, 16, Polarity::On)]);
    }

    #[test]
    fn every_chunking_gives_the_same_events() {
        let bytes = [
            0x23, 0x81, 0x56, 0x64, 0x10, 0x00, 0x05, 0x28, 0x64, 0x30, 0x03, 0x40, 0x00, 0x48,
            0x81, 0x50, 0x57, 0x64, 0x01, 0xA1,
        ];
        let whole = decode_all(&bytes);
        for split in 0..bytes.len() {
            let mut d = Evt3Decoder::new(0, 0);
            let mut b = EventBatch::with_capacity(CameraId::Left, 64);
            assert_eq!(d.decode(&bytes[..split], &mut b), split);
            assert_eq!(d.decode(&bytes[split..], &mut b), bytes.len() - split);
            assert_eq!((b.events, b.triggers), whole, "split at {split}");
        }
    }

    #[test]
    fn stops_before_overfilling_and_resumes() {
        let mut enc = Evt3Encoder::new();
        let evs: Vec<Event> = (0..100)
            .map(|i| Event::new(1000 + i / 3, (i % 40) as u16, 7, Polarity::On))
            .collect();
        let mut bytes = Vec::new();
        enc.encode(&evs, &mut bytes);
        let mut d = Evt3Decoder::new(640, 480);
        let mut got = Vec::new();
        let mut b = EventBatch::with_capacity(CameraId::Left, 16);
        let mut rest = &bytes[..];
        while !rest.is_empty() {
            b.clear();
            let n = d.decode(rest, &mut b);
            assert!(b.events.len() <= 16);
            got.extend_from_slice(&b.events);
            rest = &rest[n..];
        }
        assert_eq!(got, evs);
    }

    #[test]
    fn out_of_bounds_events_are_counted() {
        let mut enc = Evt3Encoder::new();
        let mut bytes = Vec::new();
        enc.encode(
            &[
                Event::new(5, 10, 10, Polarity::On),
                Event::new(6, 700, 10, Polarity::On),
            ],
            &mut bytes,
        );
        let mut d = Evt3Decoder::new(640, 480);
        let mut b = EventBatch::with_capacity(CameraId::Left, 16);
        d.decode(&bytes, &mut b);
        assert_eq!(b.events.len(), 1);
        assert_eq!(d.errors(), 1);
    }
}
