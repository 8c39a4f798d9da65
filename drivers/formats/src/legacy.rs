//! Fixed-size records: the deprecated `mono` and `trigger` encodings of
//! `event_camera_msgs/EventPacket` (early Prophesee ROS drivers, spec drivers.md §2.1) and the
//! per-event records of ROS 1 `dvs_msgs/EventArray` and `prophesee_event_msgs/EventArray`.
//!
//! * `mono`: one little-endian u64 per event: bit 63 polarity (1 = ON), bits 62..48 y,
//!   bits 47..32 x, bits 31..0 `dt` in ns; event time (ns) = packet `time_base` + `dt`.
//! * `trigger`: one u64 per edge: bit 63 edge (1 = rising), bits 62..48 the channel (its low
//!   8 bits are kept), bits 31..0 `dt` (ns) after `time_base`.
//! * `event_array`: 13 bytes per event, as ROS 1 serialises `dvs_msgs/Event`: u16 x, u16 y,
//!   u32 secs, u32 nsecs (the event's absolute ROS time), u8 polarity (non-zero = ON).
//!
//! Times are kept in µs (ns / 1000, rounded down).

use events::{Event, EventBatch, Polarity, SensorTime, TriggerEvent};

use crate::Decoder;

/// Which record layout a [`RecordDecoder`] reads.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum RecordKind {
    /// `mono` events (8 bytes).
    Mono,
    /// `trigger` edges (8 bytes).
    Trigger,
    /// ROS 1 `dvs_msgs/Event` (13 bytes).
    EventArray,
}

/// Bytes per `event_array` record.
pub const EVENT_ARRAY_RECORD: usize = 13;

/// Decodes fixed-size records. A record cut by the end of a packet is counted as an error.
#[derive(Clone, Debug)]
pub struct RecordDecoder {
    kind: RecordKind,
    width: u16,
    height: u16,
    time_base_ns: u64,
    time_us: Option<i64>,
    f8: crate::framing::Framer<8>,
    f13: crate::framing::Framer<EVENT_ARRAY_RECORD>,
    partial: bool,
    errors: u64,
}

impl RecordDecoder {
    /// A decoder of `kind` records from a `width × height` sensor (0 accepts any coordinate).
    pub fn new(kind: RecordKind, width: u16, height: u16) -> RecordDecoder {
        RecordDecoder {
            kind,
            width,
            height,
            time_base_ns: 0,
            time_us: None,
            f8: Default::default(),
            f13: Default::default(),
            partial: false,
            errors: 0,
        }
    }

    fn cd(&mut self, t: i64, x: u16, y: u16, on: bool, out: &mut EventBatch) {
        if (self.width != 0 && x >= self.width) || (self.height != 0 && y >= self.height) {
            self.errors += 1;
            return;
        }
        out.events.push(Event {
            t,
            x,
            y,
            polarity: if on { Polarity::On } else { Polarity::Off },
        });
        self.time_us = Some(self.time_us.map_or(t, |p| p.max(t)));
    }

    fn word8(&mut self, r: &[u8; 8], out: &mut EventBatch) {
        let w = u64::from_le_bytes(*r);
        let t = (self.time_base_ns.saturating_add(w & 0xFFFF_FFFF) / 1000) as i64;
        let hi = w >> 63 != 0;
        match self.kind {
            RecordKind::Mono => {
                let y = ((w >> 48) & 0x7FFF) as u16;
                let x = ((w >> 32) & 0xFFFF) as u16;
                self.cd(t, x, y, hi, out);
            }
            _ => {
                out.triggers.push(TriggerEvent {
                    t,
                    channel: ((w >> 48) & 0xFF) as u8,
                    rising: hi,
                });
                self.time_us = Some(self.time_us.map_or(t, |p| p.max(t)));
            }
        }
    }

    fn word13(&mut self, r: &[u8; EVENT_ARRAY_RECORD], out: &mut EventBatch) {
        let x = u16::from_le_bytes([r[0], r[1]]);
        let y = u16::from_le_bytes([r[2], r[3]]);
        let secs = u32::from_le_bytes([r[4], r[5], r[6], r[7]]) as i64;
        let nsecs = u32::from_le_bytes([r[8], r[9], r[10], r[11]]) as i64;
        if nsecs >= 1_000_000_000 {
            self.errors += 1;
            return;
        }
        self.cd(secs * 1_000_000 + nsecs / 1000, x, y, r[12] != 0, out);
    }
}

impl Decoder for RecordDecoder {
    fn begin_packet(&mut self, time_base_ns: u64) {
        self.time_base_ns = time_base_ns;
        if self.partial {
            self.errors += 1;
            self.f8 = Default::default();
            self.f13 = Default::default();
            self.partial = false;
        }
    }

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        let n = match self.kind {
            RecordKind::EventArray => {
                let mut f = self.f13;
                let n = f.feed(bytes, out, 1, |r, out| self.word13(r, out));
                self.f13 = f;
                n
            }
            _ => {
                let mut f = self.f8;
                let n = f.feed(bytes, out, 1, |r, out| self.word8(r, out));
                self.f8 = f;
                n
            }
        };
        // Whether a partial record is held: the framer keeps what follows the last whole one.
        self.partial = self.f8.pending() + self.f13.pending() > 0;
        if let Some(t) = self.time_us {
            out.advance_watermark(SensorTime(t));
        }
        n
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

/// Encodes events as one `mono` packet; returns the `time_base` (ns) to store with it. Events
/// must be time-sorted and span less than 2^32 ns (4.29 s).
pub fn encode_mono(events: &[Event], out: &mut Vec<u8>) -> u64 {
    let base = events.first().map_or(0, |e| e.t.max(0) as u64 * 1000);
    for e in events {
        let dt = (e.t.max(0) as u64 * 1000).saturating_sub(base) & 0xFFFF_FFFF;
        let w = ((e.polarity.bit() as u64) << 63)
            | (((e.y & 0x7FFF) as u64) << 48)
            | ((e.x as u64) << 32)
            | dt;
        out.extend_from_slice(&w.to_le_bytes());
    }
    base
}

/// Encodes events as ROS 1 `dvs_msgs/Event` records (13 bytes each).
pub fn encode_event_array(events: &[Event], out: &mut Vec<u8>) {
    for e in events {
        let t = e.t.max(0);
        out.extend_from_slice(&e.x.to_le_bytes());
        out.extend_from_slice(&e.y.to_le_bytes());
        out.extend_from_slice(&((t / 1_000_000) as u32).to_le_bytes());
        out.extend_from_slice(&(((t % 1_000_000) * 1000) as u32).to_le_bytes());
        out.push(e.polarity.bit());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    fn decode(kind: RecordKind, tb: u64, bytes: &[u8], split: usize) -> (EventBatch, u64) {
        let mut d = RecordDecoder::new(kind, 640, 480);
        d.begin_packet(tb);
        let mut b = EventBatch::with_capacity(CameraId::Left, 64);
        let split = split.min(bytes.len());
        assert_eq!(d.decode(&bytes[..split], &mut b), split);
        assert_eq!(d.decode(&bytes[split..], &mut b), bytes.len() - split);
        (b, d.errors())
    }

    #[test]
    fn mono_words_decode() {
        // ON, y 7, x 300, dt 2500 ns after a time base of 1 ms.
        let w: u64 = (1 << 63) | (7 << 48) | (300 << 32) | 2500;
        let (b, e) = decode(RecordKind::Mono, 1_000_000, &w.to_le_bytes(), 3);
        assert_eq!(b.events, vec![Event::new(1002, 300, 7, Polarity::On)]);
        assert_eq!(e, 0);
        let evs: Vec<Event> = (0..20)
            .map(|i| {
                Event::new(
                    5_000 + i * 37,
                    i as u16,
                    (i * 3) as u16,
                    Polarity::from_bit(i as u32 & 1),
                )
            })
            .collect();
        let mut bytes = Vec::new();
        let tb = encode_mono(&evs, &mut bytes);
        for split in [0, 5, 8, 77] {
            assert_eq!(decode(RecordKind::Mono, tb, &bytes, split).0.events, evs);
        }
    }

    #[test]
    fn trigger_words_decode() {
        let w: u64 = (1 << 63) | (6 << 48) | 4000;
        let w2: u64 = (6 << 48) | 9000;
        let mut bytes = w.to_le_bytes().to_vec();
        bytes.extend_from_slice(&w2.to_le_bytes());
        let (b, _) = decode(RecordKind::Trigger, 2_000_000, &bytes, 9);
        assert_eq!(
            b.triggers,
            vec![
                TriggerEvent {
                    t: 2004,
                    channel: 6,
                    rising: true
                },
                TriggerEvent {
                    t: 2009,
                    channel: 6,
                    rising: false
                },
            ]
        );
    }

    #[test]
    fn event_array_records_round_trip() {
        let evs: Vec<Event> = (0..30)
            .map(|i| {
                Event::new(
                    1_468_940_000_000_000 + i * 999,
                    (i * 7) as u16,
                    (i * 5) as u16,
                    Polarity::from_bit(i as u32 & 1),
                )
            })
            .collect();
        let mut bytes = Vec::new();
        encode_event_array(&evs, &mut bytes);
        for split in [0, 1, 13, 14, 200] {
            assert_eq!(
                decode(RecordKind::EventArray, 0, &bytes, split).0.events,
                evs
            );
        }
    }

    #[test]
    fn bad_records_are_counted() {
        // Out of the sensor; nsecs ≥ 1e9.
        let mut bytes = Vec::new();
        encode_event_array(&[Event::new(0, 640, 0, Polarity::On)], &mut bytes);
        bytes.extend_from_slice(&[1, 0, 1, 0, 0, 0, 0, 0, 0, 0xCA, 0x9A, 0x3B, 1]);
        let (b, e) = decode(RecordKind::EventArray, 0, &bytes, 4);
        assert!(b.events.is_empty());
        assert_eq!(e, 2);
        // A record cut by the end of its packet.
        let mut d = RecordDecoder::new(RecordKind::Mono, 0, 0);
        let mut b = EventBatch::with_capacity(CameraId::Left, 4);
        d.begin_packet(0);
        d.decode(&[1, 2, 3], &mut b);
        d.begin_packet(0);
        assert_eq!(d.errors(), 1);
    }
}
