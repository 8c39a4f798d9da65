//! The `libcaer` encoding of `event_camera_msgs/EventPacket`: libcaer polarity events copied
//! verbatim, 8 bytes each (docs: spec drivers.md §2.1).
//!
//! Record: u32 LE data word (bit 0 valid, bit 1 polarity, bits 16..2 y, bits 31..17 x), then
//! i32 LE timestamp holding the low 31 bits of device time in µs. The packet's `time_base` (ns)
//! carries the rest: event time = `time_base` + timestamp, plus 2^31 µs once the timestamp
//! wraps inside the packet. libcaer_driver adds 2^31 µs on any decrease; we count a wrap only
//! when the timestamp drops by more than 2^30 µs, so an out-of-order event stays in place (and
//! is reported as such) instead of jumping 35 minutes ahead.

use events::{Event, EventBatch, Polarity, SensorTime};

use crate::Decoder;

/// 2^31 µs: the span of the 31-bit libcaer timestamp.
pub const TS_WRAP_US: i64 = 1 << 31;
const RECORD: usize = 8;

/// Decodes `libcaer` packets.
#[derive(Clone, Debug)]
pub struct LibcaerDecoder {
    width: u16,
    height: u16,
    base_us: i64,
    last_ts: i64,
    carry: Vec<u8>,
    errors: u64,
}

impl LibcaerDecoder {
    /// A decoder for a `width × height` sensor (0 accepts any coordinate).
    pub fn new(width: u16, height: u16) -> LibcaerDecoder {
        LibcaerDecoder {
            width,
            height,
            base_us: 0,
            last_ts: 0,
            carry: Vec::with_capacity(RECORD),
            errors: 0,
        }
    }

    fn record(&mut self, r: &[u8], out: &mut EventBatch) {
        let data = u32::from_le_bytes([r[0], r[1], r[2], r[3]]);
        let ts = i32::from_le_bytes([r[4], r[5], r[6], r[7]]) as i64;
        if data & 1 == 0 || ts < 0 {
            self.errors += 1;
            return;
        }
        // A wrap drops the timestamp by nearly 2^31; a small step back is an out-of-order event
        // (reported downstream), not 35 minutes of lost time.
        if self.last_ts - ts > TS_WRAP_US / 2 {
            self.base_us += TS_WRAP_US;
            self.last_ts = ts;
        } else {
            self.last_ts = self.last_ts.max(ts);
        }
        let x = (data >> 17) as u16;
        let y = ((data >> 2) & 0x7FFF) as u16;
        if (self.width != 0 && x >= self.width) || (self.height != 0 && y >= self.height) {
            self.errors += 1;
            return;
        }
        let t = self.base_us + ts;
        out.events.push(Event {
            t,
            x,
            y,
            polarity: Polarity::from_bit(data & 2),
        });
        out.advance_watermark(SensorTime(t));
    }
}

impl Decoder for LibcaerDecoder {
    fn begin_packet(&mut self, time_base_ns: u64) {
        self.base_us = (time_base_ns / 1000) as i64;
        self.last_ts = 0;
        if !self.carry.is_empty() {
            // A record cut by the end of a packet cannot be completed by the next one.
            self.errors += 1;
            self.carry.clear();
        }
    }

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        let mut pos = 0;
        if !self.carry.is_empty() {
            if out.remaining() == 0 {
                return 0;
            }
            let need = (RECORD - self.carry.len()).min(bytes.len());
            self.carry.extend_from_slice(&bytes[..need]);
            pos = need;
            if self.carry.len() < RECORD {
                return pos;
            }
            let rec: [u8; RECORD] = self.carry[..].try_into().unwrap_or([0; RECORD]);
            self.carry.clear();
            self.record(&rec, out);
        }
        let room = out.remaining();
        let body = &bytes[pos..];
        let whole = (body.len() / RECORD).min(room);
        for r in body[..whole * RECORD].chunks_exact(RECORD) {
            self.record(r, out);
        }
        pos += whole * RECORD;
        if whole < room {
            self.carry.extend_from_slice(&bytes[pos..]);
            return bytes.len();
        }
        pos
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

/// Encodes events as one `libcaer` packet: returns the `time_base` (ns) to store with it.
/// The packet must span less than 2^31 µs (35 min).
pub fn encode_packet(events: &[Event], out: &mut Vec<u8>) -> u64 {
    let Some(first) = events.first() else {
        return 0;
    };
    let base = first.t - first.t.rem_euclid(TS_WRAP_US);
    for e in events {
        let ts = (e.t - base).rem_euclid(TS_WRAP_US) as i32;
        let data = 1u32
            | ((e.polarity.bit() as u32) << 1)
            | (((e.y as u32) & 0x7FFF) << 2)
            | ((e.x as u32) << 17);
        out.extend_from_slice(&data.to_le_bytes());
        out.extend_from_slice(&ts.to_le_bytes());
    }
    (base.max(0) as u64) * 1000
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    #[test]
    fn round_trip_across_the_31_bit_wrap() {
        let evs: Vec<Event> = (0..50)
            .map(|i| {
                Event::new(
                    TS_WRAP_US - 25 + i,
                    (i * 7 % 346) as u16,
                    (i % 260) as u16,
                    Polarity::from_bit(i as u32 & 1),
                )
            })
            .collect();
        let mut bytes = Vec::new();
        let tb = encode_packet(&evs, &mut bytes);
        let mut d = LibcaerDecoder::new(346, 260);
        d.begin_packet(tb);
        let mut b = EventBatch::with_capacity(CameraId::Left, 64);
        assert_eq!(d.decode(&bytes, &mut b), bytes.len());
        assert_eq!(b.events, evs);
        assert_eq!(d.errors(), 0);
    }

    #[test]
    fn small_steps_back_are_not_wraps() {
        let evs: Vec<Event> = [10, 20, 15, 30]
            .iter()
            .map(|&t| Event::new(t, 1, 1, Polarity::On))
            .collect();
        let mut bytes = Vec::new();
        let tb = encode_packet(&evs, &mut bytes);
        let mut d = LibcaerDecoder::new(0, 0);
        d.begin_packet(tb);
        let mut b = EventBatch::with_capacity(CameraId::Left, 8);
        d.decode(&bytes, &mut b);
        assert_eq!(b.events, evs);
    }

    #[test]
    fn chunked_decode_matches_whole() {
        let evs: Vec<Event> = (0..20)
            .map(|i| Event::new(100 + i, i as u16, 3, Polarity::On))
            .collect();
        let mut bytes = Vec::new();
        let tb = encode_packet(&evs, &mut bytes);
        for split in [1, 3, 8, 13, 77] {
            let mut d = LibcaerDecoder::new(0, 0);
            d.begin_packet(tb);
            let mut b = EventBatch::with_capacity(CameraId::Left, 64);
            let n = d.decode(&bytes[..split], &mut b);
            assert_eq!(n, split);
            d.decode(&bytes[split..], &mut b);
            assert_eq!(b.events, evs, "split {split}");
        }
    }
}
