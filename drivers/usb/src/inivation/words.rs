//! iniVation USB event words (DAVIS and DVXplorer): 16-bit little-endian, stateful
//! (drivers-inivation.md §6). A sans-io decoder implementing [`formats::Decoder`], and an
//! encoder used by the device model and tests.

use events::{Event, EventBatch, ImuSample, Polarity, SensorTime, TriggerEvent};
use formats::Decoder;

/// Which word dialect.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Dialect {
    /// DAVIS240/346/…: Y address then X address words, one event per X word.
    Davis,
    /// DVXplorer: column address, group addresses, 8-pixel group masks.
    Dvxplorer,
}

/// Trigger channel of the external input detector.
pub const CHANNEL_EXTINPUT: u8 = 0;
/// Trigger channel of the external generator's own edges.
pub const CHANNEL_GENERATOR: u8 = 1;

const MAX_EVENTS_PER_WORD: usize = 8;
const G: f32 = 9.806_65;
const DEG: f32 = std::f32::consts::PI / 180.0;

/// Decodes iniVation words into events, triggers (external input edges) and IMU samples.
#[derive(Clone, Debug)]
pub struct InivDecoder {
    dialect: Dialect,
    cols: u16,
    rows: u16,
    swap_xy: bool,
    flip_x: bool,
    flip_y: bool,
    wait_for_reset: bool,
    have_time: bool,
    wrap_add: i64,
    time: i64,
    y: u16,
    x: u16,
    y_g1: u16,
    y_g2: u16,
    carry: Option<u8>,
    errors: u64,
    resets: u64,
    imu: Option<ImuAcc>,
    imu_scale: (u8, u8),
}

#[derive(Clone, Debug, Default)]
struct ImuAcc {
    bytes: [u8; 14],
    n: usize,
}

impl InivDecoder {
    /// A decoder for a sensor whose DVS module reports `cols × rows` and orientation word
    /// `orientation` (bit 2 swap X/Y, bit 1 flip X, bit 0 flip Y; DAVIS uses only bit 2).
    pub fn new(dialect: Dialect, cols: u16, rows: u16, orientation: u32) -> InivDecoder {
        InivDecoder {
            dialect,
            cols,
            rows,
            swap_xy: orientation & 4 != 0,
            flip_x: dialect == Dialect::Dvxplorer && orientation & 2 != 0,
            flip_y: dialect == Dialect::Dvxplorer && orientation & 1 != 0,
            wait_for_reset: false,
            have_time: false,
            wrap_add: 0,
            time: 0,
            y: 0,
            x: 0,
            y_g1: 0,
            y_g2: 0,
            carry: None,
            errors: 0,
            resets: 0,
            imu: None,
            imu_scale: (1, 1),
        }
    }

    /// Drops everything until the first timestamp-reset event (stereo: only time after the
    /// master's reset is shared).
    pub fn wait_for_reset(mut self, on: bool) -> InivDecoder {
        self.wait_for_reset = on;
        self
    }

    /// Output size (after the X/Y swap).
    pub fn size(&self) -> (u16, u16) {
        if self.swap_xy {
            (self.rows, self.cols)
        } else {
            (self.cols, self.rows)
        }
    }

    /// Timestamp-reset events seen.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// Current time in µs once a time reference was seen.
    pub fn current_time(&self) -> Option<i64> {
        self.have_time.then_some(self.time)
    }

    #[inline]
    fn emit(&mut self, x: u16, y: u16, p: Polarity, out: &mut EventBatch) {
        let x = if self.flip_x { self.cols - 1 - x } else { x };
        let y = if self.flip_y { self.rows - 1 - y } else { y };
        let (x, y) = if self.swap_xy { (y, x) } else { (x, y) };
        out.events.push(Event::new(self.time, x, y, p));
    }

    fn special(&mut self, data: u16, out: &mut EventBatch) {
        match data {
            1 => {
                self.wrap_add = 0;
                self.time = 0;
                self.have_time = true;
                self.wait_for_reset = false;
                self.resets += 1;
                self.imu = None;
            }
            2..=4 => out.triggers.push(TriggerEvent {
                t: self.time,
                channel: CHANNEL_EXTINPUT,
                rising: data != 2,
            }),
            16 | 17 => out.triggers.push(TriggerEvent {
                t: self.time,
                channel: CHANNEL_GENERATOR,
                rising: data == 17,
            }),
            5 => self.imu = Some(ImuAcc::default()),
            7 => self.imu_end(out),
            0 => self.errors += 1,
            _ => {} // APS frame markers and readout markers: no VO use.
        }
    }

    fn imu_end(&mut self, out: &mut EventBatch) {
        let Some(acc) = self.imu.take() else { return };
        if acc.n < 14 {
            return; // libcaer discards incomplete samples
        }
        let v = |i: usize| i16::from_be_bytes([acc.bytes[2 * i], acc.bytes[2 * i + 1]]) as f32;
        let (a, g) = self.imu_scale;
        let sample = match self.dialect {
            Dialect::Davis => {
                let asc = 16384.0 / (1 << a) as f32;
                let gsc = 131.072 / (1 << g) as f32;
                ImuSample {
                    t: self.time,
                    accel_mps2: [v(0) / asc * G, v(1) / asc * G, v(2) / asc * G],
                    gyro_radps: [v(4) / gsc * DEG, v(5) / gsc * DEG, v(6) / gsc * DEG],
                    temperature_c: v(3) / 340.0 + 35.0,
                }
            }
            Dialect::Dvxplorer => {
                let asc = 16384.0 / (1 << a) as f32;
                let gsc = 65536.0 / (250.0 * (1u32 << (4u8.saturating_sub(g))) as f32);
                ImuSample {
                    t: self.time,
                    // Bosch order: accel Y, X, Z; gyro Y, X, Z (the chip is mounted rotated).
                    accel_mps2: [v(1) / asc * G, v(0) / asc * G, v(2) / asc * G],
                    gyro_radps: [v(5) / gsc * DEG, v(4) / gsc * DEG, v(6) / gsc * DEG],
                    temperature_c: v(3) / 512.0 + 23.0,
                }
            }
        };
        out.imu.push(sample);
    }

    #[inline]
    fn word(&mut self, w: u16, out: &mut EventBatch) {
        if w & 0x8000 != 0 {
            if self.wait_for_reset {
                return;
            }
            self.time = self.wrap_add + (w & 0x7FFF) as i64;
            self.have_time = true;
            return;
        }
        let code = (w >> 12) & 7;
        let data = w & 0xFFF;
        if code == 0 {
            if self.wait_for_reset && data != 1 {
                return;
            }
            if !self.have_time && data != 1 {
                return;
            }
            self.special(data, out);
            return;
        }
        if self.wait_for_reset || !self.have_time {
            return;
        }
        match (self.dialect, code) {
            (_, 7) => {
                self.wrap_add += 0x8000 * data as i64;
                self.time = self.wrap_add;
            }
            (_, 5) => {
                let sub = data >> 8;
                let byte = (data & 0xFF) as u8;
                match sub {
                    0 => {
                        if let Some(acc) = &mut self.imu
                            && acc.n < 14
                        {
                            acc.bytes[acc.n] = byte;
                            acc.n += 1;
                        }
                    }
                    3 => {
                        self.imu_scale = match self.dialect {
                            Dialect::Davis => ((byte >> 2) & 3, byte & 3),
                            Dialect::Dvxplorer => ((byte >> 3) & 3, byte & 7),
                        }
                    }
                    _ => {}
                }
            }
            (Dialect::Davis, 1) => {
                if data < self.rows {
                    self.y = data;
                } else {
                    self.errors += 1;
                }
            }
            (Dialect::Davis, 2 | 3) => {
                if data < self.cols {
                    self.emit(data, self.y, Polarity::from_bit(code & 1), out);
                } else {
                    self.errors += 1;
                }
            }
            (Dialect::Davis, 4 | 6) => {} // APS samples and exposure info
            (Dialect::Dvxplorer, 1) => {
                let x = data & 0x3FF;
                if x < self.cols {
                    self.x = x;
                } else {
                    self.errors += 1;
                }
            }
            (Dialect::Dvxplorer, 4) => {
                let g1 = data & 0x3F;
                let off = (data >> 6) & 0x1F;
                let g2 = if data & 0x800 != 0 {
                    g1.wrapping_sub(off)
                } else {
                    g1 + off
                };
                self.y_g1 = 8 * g1;
                self.y_g2 = 8u16.wrapping_mul(g2);
            }
            (Dialect::Dvxplorer, 2 | 3) => {
                let base = if code == 3 { self.y_g1 } else { self.y_g2 };
                let p = if data & 0x100 != 0 {
                    Polarity::Off
                } else {
                    Polarity::On
                };
                let mask = data & 0xFF;
                for i in 0..8 {
                    if mask & (1 << i) != 0 {
                        let y = base.wrapping_add(i);
                        if y < self.rows {
                            self.emit(self.x, y, p, out);
                        } else {
                            self.errors += 1;
                        }
                    }
                }
            }
            _ => self.errors += 1,
        }
    }
}

impl Decoder for InivDecoder {
    fn begin_packet(&mut self, _time_base_ns: u64) {}

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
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
        let mut words = bytes[pos..].chunks_exact(2);
        for (n, pair) in words.by_ref().enumerate() {
            if out.events.len() + MAX_EVENTS_PER_WORD > cap {
                if self.have_time {
                    out.advance_watermark(SensorTime(self.time));
                }
                return pos + 2 * n;
            }
            self.word(u16::from_le_bytes([pair[0], pair[1]]), out);
        }
        if let [last] = words.remainder() {
            self.carry = Some(*last);
        }
        if self.have_time && !self.wait_for_reset {
            out.advance_watermark(SensorTime(self.time));
        }
        bytes.len()
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

/// Writes events as iniVation words (the device model's stream). One DVXplorer group word per
/// event, so any valid decoder reproduces them exactly.
#[derive(Clone, Debug)]
pub struct InivEncoder {
    dialect: Dialect,
    time: Option<i64>,
    wrap_add: i64,
    y: Option<u16>,
    x: Option<u16>,
}

impl InivEncoder {
    /// A new encoder; time starts at 0 (as after a timestamp reset).
    pub fn new(dialect: Dialect) -> InivEncoder {
        InivEncoder {
            dialect,
            time: None,
            wrap_add: 0,
            y: None,
            x: None,
        }
    }

    fn push(out: &mut Vec<u8>, w: u16) {
        out.extend_from_slice(&w.to_le_bytes());
    }

    /// Brings the stream to time `t` (µs, ≥ the previous time).
    pub fn advance_to(&mut self, t: i64, out: &mut Vec<u8>) {
        if self.time == Some(t) {
            return;
        }
        let wrap = t - (t & 0x7FFF);
        while wrap > self.wrap_add {
            let n = ((wrap - self.wrap_add) / 0x8000).min(0xFFF);
            Self::push(out, 0x7000 | n as u16);
            self.wrap_add += 0x8000 * n;
        }
        Self::push(out, 0x8000 | (t & 0x7FFF) as u16);
        self.time = Some(t);
    }

    /// A timestamp-reset special event: time restarts at 0.
    pub fn reset(&mut self, out: &mut Vec<u8>) {
        Self::push(out, 0x0001);
        self.time = Some(0);
        self.wrap_add = 0;
    }

    /// An external-input edge at `t`.
    pub fn trigger(&mut self, t: i64, rising: bool, out: &mut Vec<u8>) {
        self.advance_to(t, out);
        Self::push(out, if rising { 0x0003 } else { 0x0002 });
    }

    /// Time-sorted events (coordinates as the decoder outputs them with orientation 0).
    pub fn encode(&mut self, events: &[Event], out: &mut Vec<u8>) {
        for e in events {
            self.advance_to(e.t, out);
            match self.dialect {
                Dialect::Davis => {
                    if self.y != Some(e.y) {
                        Self::push(out, 0x1000 | (e.y & 0xFFF));
                        self.y = Some(e.y);
                    }
                    let code = if e.polarity == Polarity::On { 3 } else { 2 };
                    Self::push(out, (code << 12) | (e.x & 0xFFF));
                }
                Dialect::Dvxplorer => {
                    if self.x != Some(e.x) {
                        Self::push(out, 0x1000 | (e.x & 0x3FF));
                        self.x = Some(e.x);
                    }
                    Self::push(out, 0x4000 | (e.y / 8));
                    let pol = if e.polarity == Polarity::On { 0 } else { 0x100 };
                    Self::push(out, 0x3000 | pol | (1 << (e.y % 8)));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    fn run(d: &mut InivDecoder, bytes: &[u8]) -> EventBatch {
        let mut b = EventBatch::with_capacity(CameraId::Left, 64);
        assert_eq!(d.decode(bytes, &mut b), bytes.len());
        b
    }

    #[test]
    fn davis_spec_vector() {
        let bytes = [
            0x01, 0x00, 0x64, 0x80, 0x05, 0x10, 0x0A, 0x30, 0x0B, 0x20, 0x01, 0x70, 0x10, 0x80,
            0x03, 0x00, 0x01, 0x30,
        ];
        let mut d = InivDecoder::new(Dialect::Davis, 346, 260, 0);
        let b = run(&mut d, &bytes);
        assert_eq!(
            b.events,
            [
                Event::new(100, 10, 5, Polarity::On),
                Event::new(100, 11, 5, Polarity::Off),
                Event::new(32_784, 1, 5, Polarity::On),
            ]
        );
        assert_eq!(b.triggers.len(), 1);
        assert_eq!(b.triggers[0].t, 32_784);
        assert!(b.triggers[0].rising);
        assert_eq!(d.resets(), 1);
    }

    #[test]
    fn dvxplorer_spec_vector() {
        let bytes = [0xC8, 0x80, 0x05, 0x18, 0x42, 0x40, 0x05, 0x30, 0x01, 0x21];
        let mut d = InivDecoder::new(Dialect::Dvxplorer, 640, 480, 0);
        let b = run(&mut d, &bytes);
        assert_eq!(
            b.events,
            [
                Event::new(200, 5, 16, Polarity::On),
                Event::new(200, 5, 18, Polarity::On),
                Event::new(200, 5, 24, Polarity::Off),
            ]
        );
    }

    #[test]
    fn round_trip_across_odd_chunks_and_wraps() {
        for dialect in [Dialect::Davis, Dialect::Dvxplorer] {
            let events: Vec<Event> = (0..3000)
                .map(|i| {
                    Event::new(
                        i * 97,
                        (i * 7 % 320) as u16,
                        (i * 13 % 240) as u16,
                        Polarity::from_bit((i % 3 == 0) as u32),
                    )
                })
                .collect();
            let mut bytes = Vec::new();
            let mut enc = InivEncoder::new(dialect);
            enc.reset(&mut bytes);
            enc.encode(&events, &mut bytes);
            let mut d = InivDecoder::new(dialect, 346, 260, 0).wait_for_reset(true);
            let mut got = Vec::new();
            let mut b = EventBatch::with_capacity(CameraId::Left, 100);
            for chunk in bytes.chunks(333) {
                let mut rest = chunk;
                while !rest.is_empty() {
                    b.clear();
                    let n = d.decode(rest, &mut b);
                    rest = &rest[n..];
                    got.extend_from_slice(&b.events);
                }
            }
            assert_eq!(got, events, "{dialect:?}");
            assert_eq!(d.errors(), 0);
        }
    }

    #[test]
    fn garbage_never_panics_and_is_counted() {
        let mut d = InivDecoder::new(Dialect::Davis, 240, 180, 4);
        let mut x = 0x1234_5678u32;
        let bytes: Vec<u8> = (0..20_000)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                x as u8
            })
            .collect();
        let mut b = EventBatch::with_capacity(CameraId::Left, 1 << 16);
        let n = d.decode(&bytes, &mut b);
        assert_eq!(n, bytes.len());
        assert!(d.errors() > 0);
        let (w, h) = d.size();
        assert!(b.events.iter().all(|e| e.x < w && e.y < h));
        let mut dv = InivDecoder::new(Dialect::Dvxplorer, 640, 480, 7);
        b.clear();
        dv.decode(&bytes, &mut b);
        assert!(b.events.iter().all(|e| e.x < 480 && e.y < 640));
    }

    #[test]
    fn data_before_reset_is_dropped_when_waiting() {
        let mut bytes = Vec::new();
        let mut enc = InivEncoder::new(Dialect::Davis);
        enc.encode(&[Event::new(500, 1, 1, Polarity::On)], &mut bytes);
        enc.reset(&mut bytes);
        enc.encode(&[Event::new(7, 2, 2, Polarity::Off)], &mut bytes);
        let mut d = InivDecoder::new(Dialect::Davis, 346, 260, 0).wait_for_reset(true);
        let b = run(&mut d, &bytes);
        assert_eq!(b.events, [Event::new(7, 2, 2, Polarity::Off)]);
    }
}
