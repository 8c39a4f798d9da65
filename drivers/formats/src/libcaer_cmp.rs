//! The `libcaer_cmp` encoding of `event_camera_msgs/EventPacket` (libcaer_driver's default):
//! 16-bit little-endian words, code in bits 15..12 (facts from event_camera_codecs'
//! `libcaer_cmp` decoder; spec drivers.md §2.1).
//!
//! | code | word | effect |
//! |---|---|---|
//! | 0 | TIME_HIGH | bits 11..0 = time offset bits 23..12 |
//! | 1 | TIME_LOW | bits 11..0 = time offset bits 11..0 |
//! | 2 | ADDR_X | x = bits 10..0 |
//! | 3 | ADDR_Y | y = bits 10..0, polarity bit 11: emits (x, y) |
//! | 4 | VECT_BASE_Y | base y = bits 10..0, polarity bit 11 |
//! | 5 | VECT_8 | bit i of 7..0 emits (x, base y + i); then base y += 8 |
//!
//! The time offset (µs) is relative to the packet's `time_base` (ns) and starts at 0 in every
//! packet; x, the vector base and its polarity carry over. Event time (µs) =
//! `time_base / 1000` + offset. Codes 6 (VECT_12, never written by libcaer_driver) to 15 and
//! events outside the sensor are counted as errors and skipped.

use events::{Event, EventBatch, Polarity, SensorTime};

use crate::Decoder;

/// Decodes `libcaer_cmp` packets.
#[derive(Clone, Debug)]
pub struct LibcaerCmpDecoder {
    width: u16,
    height: u16,
    base_us: i64,
    high: i64,
    low: i64,
    x: u16,
    base_y: u16,
    polarity: bool,
    framer: crate::framing::Framer<2>,
    errors: u64,
    started: bool,
}

impl LibcaerCmpDecoder {
    /// A decoder for a `width × height` sensor (0 accepts any coordinate).
    pub fn new(width: u16, height: u16) -> LibcaerCmpDecoder {
        LibcaerCmpDecoder {
            width,
            height,
            base_us: 0,
            high: 0,
            low: 0,
            x: 0,
            base_y: 0,
            polarity: false,
            framer: Default::default(),
            errors: 0,
            started: false,
        }
    }

    #[inline]
    fn emit(&mut self, y: u16, on: bool, out: &mut EventBatch) {
        if (self.width != 0 && self.x >= self.width) || (self.height != 0 && y >= self.height) {
            self.errors += 1;
            return;
        }
        out.events.push(Event {
            t: self.base_us + self.high + self.low,
            x: self.x,
            y,
            polarity: if on { Polarity::On } else { Polarity::Off },
        });
    }

    #[inline(always)]
    fn word(&mut self, w: u16, out: &mut EventBatch) {
        let data = w & 0xFFF;
        match w >> 12 {
            0 => self.high = (data as i64) << 12,
            1 => self.low = data as i64,
            2 => self.x = data & 0x7FF,
            3 => self.emit(data & 0x7FF, data & 0x800 != 0, out),
            4 => {
                self.base_y = data & 0x7FF;
                self.polarity = data & 0x800 != 0;
            }
            5 => {
                let mut mask = (data & 0xFF) as u8;
                while mask != 0 {
                    let i = mask.trailing_zeros() as u16;
                    mask &= mask - 1;
                    self.emit(self.base_y.wrapping_add(i), self.polarity, out);
                }
                self.base_y = self.base_y.wrapping_add(8);
            }
            _ => self.errors += 1,
        }
    }
}

impl Decoder for LibcaerCmpDecoder {
    fn begin_packet(&mut self, time_base_ns: u64) {
        self.started = true;
        self.base_us = (time_base_ns / 1000) as i64;
        self.high = 0;
        self.low = 0;
        if self.framer.pending() > 0 {
            self.errors += 1;
            self.framer = Default::default();
        }
    }

    /// `out` must hold at least 8 events (one VECT_8 word), else nothing is consumed.
    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        let mut framer = self.framer;
        let n = framer.feed(bytes, out, 8, |w, out| {
            self.word(u16::from_le_bytes(*w), out)
        });
        self.framer = framer;
        if self.started {
            out.advance_watermark(SensorTime(self.base_us + self.high + self.low));
        }
        n
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

/// Encodes time-sorted events as one `libcaer_cmp` packet and returns its `time_base` (ns):
/// the first event's time. Runs of events at one time and column on consecutive rows of one
/// polarity become VECT_8 words. The packet must span less than 2^24 µs (16.7 s); later events
/// are written at offsets modulo 2^24.
pub fn encode_packet(events: &[Event], out: &mut Vec<u8>) -> u64 {
    let Some(first) = events.first() else {
        return 0;
    };
    let base = first.t.max(0);
    let push = |out: &mut Vec<u8>, w: u16| out.extend_from_slice(&w.to_le_bytes());
    let (mut high, mut low, mut x) = (None, None, None);
    let mut i = 0;
    while i < events.len() {
        let e = events[i];
        let off = (e.t - base).max(0) & 0xFF_FFFF;
        let (h, l) = ((off >> 12) as u16, (off & 0xFFF) as u16);
        if high != Some(h) {
            push(out, h);
            high = Some(h);
            low = None;
        }
        if low != Some(l) {
            push(out, 0x1000 | l);
            low = Some(l);
        }
        if x != Some(e.x) {
            push(out, 0x2000 | (e.x & 0x7FF));
            x = Some(e.x);
        }
        let pol = (e.polarity.bit() as u16) << 11;
        // A run of rows y, y+1, … (up to 8) at the same time, column and polarity.
        let mut run = 1;
        while run < 8
            && i + run < events.len()
            && events[i + run].t == e.t
            && events[i + run].x == e.x
            && events[i + run].polarity == e.polarity
            && events[i + run].y == e.y.wrapping_add(run as u16)
        {
            run += 1;
        }
        if run >= 3 {
            push(out, 0x4000 | pol | (e.y & 0x7FF));
            push(out, 0x5000 | ((1u16 << run) - 1));
        } else {
            run = 1;
            push(out, 0x3000 | pol | (e.y & 0x7FF));
        }
        i += run;
    }
    base as u64 * 1000
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    fn words(ws: &[u16]) -> Vec<u8> {
        ws.iter().flat_map(|w| w.to_le_bytes()).collect()
    }

    #[test]
    fn words_decode_as_the_codecs_do() {
        // time 0x001_002 µs, x 5, y 7 ON; vector at base 10 OFF, rows 10, 12; then 18.
        let b = words(&[0x0001, 0x1002, 0x2005, 0x3807, 0x400A, 0x5005, 0x5001]);
        let mut d = LibcaerCmpDecoder::new(346, 260);
        d.begin_packet(3_000_999);
        let mut out = EventBatch::with_capacity(CameraId::Left, 64);
        assert_eq!(d.decode(&b, &mut out), b.len());
        let t = 3000 + 4098;
        assert_eq!(
            out.events,
            vec![
                Event::new(t, 5, 7, Polarity::On),
                Event::new(t, 5, 10, Polarity::Off),
                Event::new(t, 5, 12, Polarity::Off),
                Event::new(t, 5, 18, Polarity::Off),
            ]
        );
        assert_eq!(d.errors(), 0);
        // A new packet restarts the offset but keeps x.
        d.begin_packet(10_000_000);
        out.clear();
        d.decode(&words(&[0x1003, 0x3001]), &mut out);
        assert_eq!(out.events, vec![Event::new(10_003, 5, 1, Polarity::Off)]);
    }

    #[test]
    fn bad_words_are_counted() {
        let b = words(&[0x6000, 0xF123, 0x2200, 0x3001, 0x2001, 0x3200]);
        let mut d = LibcaerCmpDecoder::new(346, 260);
        d.begin_packet(0);
        let mut out = EventBatch::with_capacity(CameraId::Left, 64);
        d.decode(&b, &mut out);
        assert!(out.events.is_empty());
        assert_eq!(d.errors(), 4);
        d.decode(&[0x01], &mut out);
        d.begin_packet(0);
        assert_eq!(d.errors(), 5);
    }

    #[test]
    fn encoder_round_trips_with_vectors() {
        let mut evs = Vec::new();
        for i in 0..40i64 {
            let t = 1_000_000 + i * 300;
            for y in 0..(i % 9) as u16 {
                evs.push(Event::new(
                    t,
                    (i * 7 % 346) as u16,
                    20 + y,
                    Polarity::from_bit(i as u32 & 1),
                ));
            }
        }
        let mut bytes = Vec::new();
        let tb = encode_packet(&evs, &mut bytes);
        assert!(bytes.len() < evs.len() * 2, "vectors used");
        for cap in [8, 9, 64] {
            let mut d = LibcaerCmpDecoder::new(346, 260);
            d.begin_packet(tb);
            let mut got = Vec::new();
            let mut out = EventBatch::with_capacity(CameraId::Left, cap);
            let mut rest = &bytes[..];
            while !rest.is_empty() {
                out.clear();
                let n = d.decode(rest, &mut out);
                got.extend_from_slice(&out.events);
                rest = &rest[n..];
            }
            assert_eq!(got, evs, "cap {cap}");
        }
    }
}
