//! iniVation USB event words: DAVIS (DAVIS240/346/640…) and DVXplorer 16-bit little-endian
//! words as the FPGA sends them on bulk endpoint 0x82 (spec drivers-inivation.md §6).
//!
//! Bit 15 set: a timestamp word, bits 14..0 the low 15 bits of the current time (µs). Otherwise
//! bits 14..12 are a code and 11..0 its data. Time is rebuilt as libcaer does: a wrap word (code
//! 7, data N) adds N × 2^15 µs; the sum is kept as `(overflow << 31) | current` so times run on
//! past 2^31 µs; a timestamp reset special event (code 0, data 1) sets everything back to 0.
//!
//! DAVIS: code 1 = row (y), code 2/3 = column with OFF/ON polarity (emits one event at the last
//! row), code 4/6 = APS samples and exposure data (skipped), code 5 = IMU bytes and scale.
//! DVXplorer: code 1 = column, code 4 = the two 8-row group addresses, code 3/2 = 8-pixel masks
//! of the first/second group (bit 8: 0 = ON), code 5 = IMU bytes and scale.
//!
//! External input edges become [`TriggerEvent`]s: falling (special 2) and rising (3) edges on
//! channel 0, pulses (4) on channel 1 as rising edges, generator edges (16/17) on channel 2.
//! IMU samples (START special 5, optional scale byte, up to 14 data bytes, END special 7) become
//! [`ImuSample`]s scaled to m/s², rad/s and °C at the time of END. A sample with bytes missing is
//! dropped and counted; after a timestamp reset or a wrap IMU bytes are ignored until the next
//! START (libcaer's rule).
//!
//! Out-of-range rows, columns and groups, unknown codes and cut IMU samples are counted in
//! [`Decoder::errors`]; decoding goes on with the next word.

use events::{Event, EventBatch, ImuSample, Polarity, SensorTime, TriggerEvent};

use crate::Decoder;

/// 2^15 µs: the span of a timestamp word.
pub const TS_WORD_SPAN_US: i64 = 1 << 15;
const STANDARD_G: f32 = 9.806_65;
const DEG_TO_RAD: f32 = std::f32::consts::PI / 180.0;

/// Which camera family produced the words.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Family {
    /// DAVIS cameras (InvenSense IMU).
    Davis,
    /// DVXplorer and DVXplorer Lite (Bosch BMI160 IMU, 8-pixel group words).
    Dvxplorer,
}

/// The IMU chip, for its temperature scale (SYSINFO/IMU module TYPE).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum ImuModel {
    /// InvenSense MPU-6050/6150.
    Mpu6050,
    /// InvenSense MPU-9250.
    Mpu9250,
    /// Bosch BMI160 (DVXplorer).
    Bmi160,
}

/// What the camera's configuration space says about its output (read at open).
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct InivationConfig {
    /// Camera family.
    pub family: Family,
    /// DVS columns (module 1 param 0); 0 accepts any.
    pub width: u16,
    /// DVS rows (module 1 param 1); 0 accepts any.
    pub height: u16,
    /// DVS orientation bit 2: swap x and y of the emitted events.
    pub swap_xy: bool,
    /// IMU chip.
    pub imu: ImuModel,
    /// IMU ORIENTATION_INFO: bit 2 negates X, bit 1 Y, bit 0 Z (accelerometer and gyroscope).
    pub imu_flip: u8,
}

impl InivationConfig {
    /// A DAVIS of `width × height` with an MPU-6050 and no orientation changes.
    pub fn davis(width: u16, height: u16) -> InivationConfig {
        InivationConfig {
            family: Family::Davis,
            width,
            height,
            swap_xy: false,
            imu: ImuModel::Mpu6050,
            imu_flip: 0,
        }
    }

    /// A DVXplorer of `width × height` (BMI160, no orientation changes).
    pub fn dvxplorer(width: u16, height: u16) -> InivationConfig {
        InivationConfig {
            family: Family::Dvxplorer,
            imu: ImuModel::Bmi160,
            ..InivationConfig::davis(width, height)
        }
    }
}

/// An IMU sample being assembled.
#[derive(Copy, Clone, Debug, Default)]
struct ImuAcc {
    active: bool,
    bytes: [u8; 14],
    n: usize,
    accel_scale: u8,
    gyro_scale: u8,
    /// bit 0 temperature, bit 1 gyroscope, bit 2 accelerometer.
    mask: u8,
}

/// Decodes DAVIS or DVXplorer words. State (time, last row/column/groups, a partial IMU
/// sample, a partial word) carries across chunk boundaries.
#[derive(Clone, Debug)]
pub struct InivationDecoder {
    cfg: InivationConfig,
    wrap_add: i64,
    current: i64,
    overflow: i64,
    last_y: u16,
    y_valid: bool,
    last_x: u16,
    x_valid: bool,
    y_g1: u16,
    y_g2: u16,
    groups_valid: bool,
    imu: ImuAcc,
    framer: crate::framing::Framer<2>,
    errors: u64,
    resets: u64,
    readout_starts: u64,
}

/// The IMU bytes present for a sensor mask, in stream order: (accel, temperature, gyro).
fn imu_len(mask: u8) -> usize {
    6 * ((mask >> 2) & 1) as usize + 2 * (mask & 1) as usize + 6 * ((mask >> 1) & 1) as usize
}

impl InivationDecoder {
    /// A decoder for the camera `cfg` describes.
    pub fn new(cfg: InivationConfig) -> InivationDecoder {
        InivationDecoder {
            cfg,
            wrap_add: 0,
            current: 0,
            overflow: 0,
            last_y: 0,
            y_valid: false,
            last_x: 0,
            x_valid: false,
            y_g1: 0,
            y_g2: 0,
            groups_valid: false,
            imu: ImuAcc::default(),
            framer: Default::default(),
            errors: 0,
            resets: 0,
            readout_starts: 0,
        }
    }

    /// The current device time in µs.
    pub fn current_time(&self) -> i64 {
        (self.overflow << 31) | self.current
    }

    /// Timestamp-reset special events seen (each sets the time back to 0).
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// DVXplorer start-of-readout markers seen.
    pub fn readout_starts(&self) -> u64 {
        self.readout_starts
    }

    #[inline]
    fn emit(&mut self, x: u16, y: u16, on: bool, out: &mut EventBatch) {
        let (x, y) = if self.cfg.swap_xy { (y, x) } else { (x, y) };
        out.events.push(Event {
            t: self.current_time(),
            x,
            y,
            polarity: if on { Polarity::On } else { Polarity::Off },
        });
    }

    fn trigger(&mut self, channel: u8, rising: bool, out: &mut EventBatch) {
        out.triggers.push(TriggerEvent {
            t: self.current_time(),
            channel,
            rising,
        });
    }

    fn wrap(&mut self, n: i64) {
        let sum = self.wrap_add + n * TS_WORD_SPAN_US;
        if sum > i32::MAX as i64 {
            self.overflow += 1;
            self.wrap_add = sum - (1 << 31);
        } else {
            self.wrap_add = sum;
        }
        self.current = self.wrap_add;
        // libcaer drops a partial IMU sample across a wrap.
        self.imu.active = false;
    }

    fn special(&mut self, data: u16, out: &mut EventBatch) {
        match data {
            1 => {
                self.overflow = 0;
                self.wrap_add = 0;
                self.current = 0;
                self.resets += 1;
                self.imu.active = false;
            }
            2 => self.trigger(0, false, out),
            3 => self.trigger(0, true, out),
            4 => self.trigger(1, true, out),
            16 => self.trigger(2, false, out),
            17 => self.trigger(2, true, out),
            5 => {
                self.imu = ImuAcc {
                    active: true,
                    mask: 0b111,
                    ..ImuAcc::default()
                };
            }
            7 => self.imu_end(out),
            // APS frame / column / exposure markers (DAVIS only).
            8..=15 if self.cfg.family == Family::Davis => {}
            _ => self.errors += 1,
        }
    }

    fn misc8(&mut self, data: u16) {
        let sub = (data >> 8) & 0xF;
        let byte = (data & 0xFF) as u8;
        match sub {
            0 => {
                if !self.imu.active {
                    return;
                }
                if self.imu.n < imu_len(self.imu.mask) {
                    self.imu.bytes[self.imu.n] = byte;
                    self.imu.n += 1;
                } else {
                    self.errors += 1;
                }
            }
            3 => {
                if !self.imu.active {
                    return;
                }
                let (accel, gyro) = match self.cfg.family {
                    Family::Davis => ((byte >> 2) & 0x3, byte & 0x3),
                    Family::Dvxplorer => ((byte >> 3) & 0x3, byte & 0x7),
                };
                self.imu.accel_scale = accel;
                self.imu.gyro_scale = gyro;
                self.imu.mask = (byte >> 5) & 0x7;
            }
            // APS region-of-interest size bytes.
            1 | 2 if self.cfg.family == Family::Davis => {}
            _ => self.errors += 1,
        }
    }

    fn imu_end(&mut self, out: &mut EventBatch) {
        let acc = self.imu;
        self.imu.active = false;
        if !acc.active {
            return;
        }
        if acc.n != imu_len(acc.mask) {
            self.errors += 1;
            return;
        }
        let mut raw = [0i16; 7]; // ax ay az temp gx gy gz, in stream order
        let mut k = 0;
        let mut take = |present: bool, slots: std::ops::Range<usize>| {
            if present {
                for s in slots {
                    raw[s] = i16::from_be_bytes([acc.bytes[k], acc.bytes[k + 1]]);
                    k += 2;
                }
            }
        };
        take(acc.mask & 4 != 0, 0..3);
        take(acc.mask & 1 != 0, 3..4);
        take(acc.mask & 2 != 0, 4..7);
        let (a, g) = match self.cfg.family {
            // The BMI160 is mounted rotated: the stream carries Y before X.
            Family::Dvxplorer => ([raw[1], raw[0], raw[2]], [raw[5], raw[4], raw[6]]),
            Family::Davis => ([raw[0], raw[1], raw[2]], [raw[4], raw[5], raw[6]]),
        };
        let accel_lsb_per_g = 16384.0 / (1u32 << acc.accel_scale) as f32;
        let gyro_lsb_per_dps = match self.cfg.family {
            Family::Davis => 131.072 / (1u32 << acc.gyro_scale) as f32,
            Family::Dvxplorer => {
                65536.0 / (250.0 * (1u32 << 4u8.saturating_sub(acc.gyro_scale)) as f32)
            }
        };
        let flip = |i: usize| {
            if self.cfg.imu_flip & (4 >> i) != 0 {
                -1.0
            } else {
                1.0
            }
        };
        let mut sample = ImuSample {
            t: self.current_time(),
            accel_mps2: [0.0; 3],
            gyro_radps: [0.0; 3],
            temperature_c: f32::NAN,
        };
        for i in 0..3 {
            sample.accel_mps2[i] = flip(i) * a[i] as f32 / accel_lsb_per_g * STANDARD_G;
            sample.gyro_radps[i] = flip(i) * g[i] as f32 / gyro_lsb_per_dps * DEG_TO_RAD;
        }
        if acc.mask & 1 != 0 {
            let t = raw[3] as f32;
            sample.temperature_c = match self.cfg.imu {
                ImuModel::Mpu6050 => t / 340.0 + 35.0,
                ImuModel::Mpu9250 => t / 333.87 + 21.0,
                ImuModel::Bmi160 => t / 512.0 + 23.0,
            };
        }
        out.imu.push(sample);
    }

    /// One word; the caller guarantees room for 8 events (a DVXplorer group word).
    #[inline(always)]
    fn word(&mut self, w: u16, out: &mut EventBatch) {
        if w & 0x8000 != 0 {
            self.current = self.wrap_add + (w & 0x7FFF) as i64;
            return;
        }
        let code = (w >> 12) & 0x7;
        let data = w & 0xFFF;
        let (width, height) = (self.cfg.width, self.cfg.height);
        let fits = |v: u16, lim: u16| lim == 0 || v < lim;
        match (self.cfg.family, code) {
            (_, 0) => self.special(data, out),
            (_, 5) => self.misc8(data),
            (_, 7) => self.wrap(data as i64),
            (Family::Davis, 1) => {
                if fits(data, height) {
                    self.last_y = data;
                    self.y_valid = true;
                } else {
                    self.errors += 1;
                }
            }
            (Family::Davis, 2 | 3) => {
                if fits(data, width) && self.y_valid {
                    self.emit(data, self.last_y, code == 3, out);
                } else {
                    self.errors += 1;
                }
            }
            (Family::Davis, 4 | 6) => {}
            (Family::Dvxplorer, 1) => {
                if data & 0x800 != 0 {
                    self.readout_starts += 1;
                }
                let x = data & 0x3FF;
                self.x_valid = fits(x, width);
                if self.x_valid {
                    self.last_x = x;
                } else {
                    self.errors += 1;
                }
            }
            (Family::Dvxplorer, 4) => {
                let g1 = (data & 0x3F) as i32;
                let off = ((data >> 6) & 0x1F) as i32;
                let g2 = if data & 0x800 != 0 {
                    g1 - off
                } else {
                    g1 + off
                };
                self.groups_valid = g2 >= 0;
                if self.groups_valid {
                    self.y_g1 = (g1 * 8) as u16;
                    self.y_g2 = (g2 * 8) as u16;
                } else {
                    self.errors += 1;
                }
            }
            (Family::Dvxplorer, 2 | 3) => {
                if !(self.x_valid && self.groups_valid) {
                    self.errors += 1;
                    return;
                }
                let base = if code == 3 { self.y_g1 } else { self.y_g2 };
                let on = data & 0x100 == 0;
                let mut mask = (data & 0xFF) as u8;
                while mask != 0 {
                    let i = mask.trailing_zeros() as u16;
                    mask &= mask - 1;
                    let y = base + i;
                    if fits(y, height) {
                        self.emit(self.last_x, y, on, out);
                    } else {
                        self.errors += 1;
                    }
                }
            }
            _ => self.errors += 1,
        }
    }
}

impl Decoder for InivationDecoder {
    /// USB streams have no packets; a packet start changes nothing.
    fn begin_packet(&mut self, _time_base_ns: u64) {}

    /// `out` must hold at least 8 events (one DVXplorer group word), else nothing is consumed.
    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        let mut framer = self.framer;
        let n = framer.feed(bytes, out, 8, |w, out| {
            self.word(u16::from_le_bytes(*w), out)
        });
        self.framer = framer;
        out.advance_watermark(SensorTime(self.current_time()));
        n
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

/// Writes time-sorted events as DAVIS or DVXplorer words that [`InivationDecoder`] decodes back
/// to the same events (for the simulator and tests; real cameras never need it). DVXplorer
/// events are written one per 8-pixel group word. Events earlier than their predecessor are
/// written at the previous time and counted in [`InivationEncoder::clamped`]; negative times
/// are written as 0.
#[derive(Clone, Debug)]
pub struct InivationEncoder {
    family: Family,
    /// Time written so far: the wrap part (a multiple of 2^15) and the full time.
    high: i64,
    time: Option<i64>,
    last_y: Option<u16>,
    last_x: Option<u16>,
    clamped: u64,
}

impl InivationEncoder {
    /// An encoder for `family`'s words; time starts at 0, as after a timestamp reset.
    pub fn new(family: Family) -> InivationEncoder {
        InivationEncoder {
            family,
            high: 0,
            time: None,
            last_y: None,
            last_x: None,
            clamped: 0,
        }
    }

    /// Events moved forward in time to keep the stream ordered.
    pub fn clamped(&self) -> u64 {
        self.clamped
    }

    fn push(out: &mut Vec<u8>, w: u16) {
        out.extend_from_slice(&w.to_le_bytes());
    }

    /// Brings the stream's time to `t` (µs).
    pub fn set_time(&mut self, t: i64, out: &mut Vec<u8>) {
        let mut t = t.max(0);
        if let Some(prev) = self.time {
            if t < prev {
                self.clamped += 1;
                t = prev;
            }
            if t == prev {
                return;
            }
        }
        let high = t & !(TS_WORD_SPAN_US - 1);
        let mut n = (high - self.high) / TS_WORD_SPAN_US;
        while n > 0 {
            let k = n.min(0xFFF);
            Self::push(out, 0x7000 | k as u16);
            n -= k;
        }
        self.high = high;
        Self::push(out, 0x8000 | (t & 0x7FFF) as u16);
        self.time = Some(t);
    }

    /// Appends the words of `events`.
    pub fn encode(&mut self, events: &[Event], out: &mut Vec<u8>) {
        for e in events {
            self.set_time(e.t, out);
            let on = e.polarity == Polarity::On;
            match self.family {
                Family::Davis => {
                    if self.last_y != Some(e.y) {
                        Self::push(out, 0x1000 | (e.y & 0xFFF));
                        self.last_y = Some(e.y);
                    }
                    Self::push(out, if on { 0x3000 } else { 0x2000 } | (e.x & 0xFFF));
                }
                Family::Dvxplorer => {
                    if self.last_x != Some(e.x) {
                        Self::push(out, 0x1000 | (e.x & 0x3FF));
                        self.last_x = Some(e.x);
                    }
                    let group = (e.y / 8) & 0x3F;
                    if self.last_y != Some(group) {
                        Self::push(out, 0x4000 | group);
                        self.last_y = Some(group);
                    }
                    let pol = if on { 0 } else { 0x100 };
                    Self::push(out, 0x3000 | pol | (1 << (e.y % 8)));
                }
            }
        }
    }

    /// Appends an external-input edge (channel 0) or pulse (channel 1) at `t.t`.
    pub fn encode_trigger(&mut self, t: &TriggerEvent, out: &mut Vec<u8>) {
        self.set_time(t.t, out);
        let special = match (t.channel, t.rising) {
            (1, _) => 4,
            (2, false) => 16,
            (2, true) => 17,
            (_, false) => 2,
            (_, true) => 3,
        };
        Self::push(out, special);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    fn run(cfg: InivationConfig, bytes: &[u8]) -> (InivationDecoder, EventBatch) {
        let mut d = InivationDecoder::new(cfg);
        let mut b = EventBatch::with_capacity(CameraId::Left, 256);
        assert_eq!(d.decode(bytes, &mut b), bytes.len());
        (d, b)
    }

    #[test]
    fn davis_spec_vector() {
        let bytes = [
            0x01, 0x00, 0x64, 0x80, 0x05, 0x10, 0x0A, 0x30, 0x0B, 0x20, 0x01, 0x70, 0x10, 0x80,
            0x03, 0x00, 0x01, 0x30,
        ];
        let (d, b) = run(InivationConfig::davis(346, 260), &bytes);
        assert_eq!(
            b.events,
            vec![
                Event::new(100, 10, 5, Polarity::On),
                Event::new(100, 11, 5, Polarity::Off),
                Event::new(32_784, 1, 5, Polarity::On),
            ]
        );
        assert_eq!(
            b.triggers,
            vec![TriggerEvent {
                t: 32_784,
                channel: 0,
                rising: true
            }]
        );
        assert_eq!((d.resets(), d.errors()), (1, 0));
        assert_eq!(b.watermark, SensorTime(32_784));
    }

    #[test]
    fn dvxplorer_spec_vector() {
        let bytes = [0xC8, 0x80, 0x05, 0x18, 0x42, 0x40, 0x05, 0x30, 0x01, 0x21];
        let (d, b) = run(InivationConfig::dvxplorer(640, 480), &bytes);
        assert_eq!(
            b.events,
            vec![
                Event::new(200, 5, 16, Polarity::On),
                Event::new(200, 5, 18, Polarity::On),
                Event::new(200, 5, 24, Polarity::Off),
            ]
        );
        assert_eq!((d.readout_starts(), d.errors()), (1, 0));
    }

    #[test]
    fn wraps_run_past_31_bits_and_reset_restarts() {
        // 2^16 wraps of 2^15 µs = 2^31 µs (one overflow), in words of at most 0xFFF wraps.
        let mut bytes = Vec::new();
        let mut left = 1i64 << 16;
        while left > 0 {
            let k = left.min(0xFFF);
            bytes.extend_from_slice(&(0x7000u16 | k as u16).to_le_bytes());
            left -= k;
        }
        bytes.extend_from_slice(&0x8005u16.to_le_bytes());
        bytes.extend_from_slice(&0x1003u16.to_le_bytes());
        bytes.extend_from_slice(&0x3007u16.to_le_bytes());
        bytes.extend_from_slice(&0x0001u16.to_le_bytes()); // reset
        bytes.extend_from_slice(&0x8002u16.to_le_bytes());
        bytes.extend_from_slice(&0x2007u16.to_le_bytes());
        let (d, b) = run(InivationConfig::davis(346, 260), &bytes);
        assert_eq!(
            b.events,
            vec![
                Event::new((1 << 31) + 5, 7, 3, Polarity::On),
                Event::new(2, 7, 3, Polarity::Off),
            ]
        );
        assert_eq!(d.errors(), 0);
    }

    fn imu_words(scale: u8, raw: [i16; 7]) -> Vec<u8> {
        let mut w: Vec<u16> = vec![0x8100, 0x0005, 0x5300 | scale as u16];
        for v in raw {
            for b in v.to_be_bytes() {
                w.push(0x5000 | b as u16);
            }
        }
        w.push(0x8123);
        w.push(0x0007);
        w.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn davis_imu_is_scaled() {
        // Mask 0b111 (bits 7..5), accel scale 1 (±4 g), gyro scale 2 (±1000 °/s).
        let scale = 0b1110_0110;
        let bytes = imu_words(scale, [8192, -8192, 0, 340, 3277, 0, -3277]);
        let (d, b) = run(InivationConfig::davis(346, 260), &bytes);
        assert_eq!(d.errors(), 0);
        let s = b.imu[0];
        assert_eq!(s.t, 0x123);
        assert!((s.accel_mps2[0] - STANDARD_G).abs() < 1e-4, "{s:?}");
        assert!((s.accel_mps2[1] + STANDARD_G).abs() < 1e-4);
        assert!((s.temperature_c - 36.0).abs() < 1e-4);
        let dps = 3277.0 / (131.072 / 4.0);
        assert!((s.gyro_radps[0] - dps * DEG_TO_RAD).abs() < 1e-4);
        assert!((s.gyro_radps[2] + dps * DEG_TO_RAD).abs() < 1e-4);
    }

    #[test]
    fn dvxplorer_imu_swaps_x_and_y() {
        // accel scale 0 (bits 4..3), gyro scale 4 (±125 °/s: 65536 / 250 LSB per °/s).
        let scale = 0b1110_0100;
        let bytes = imu_words(scale, [16384, 0, 0, 512, 262, 0, 0]);
        let (d, b) = run(InivationConfig::dvxplorer(640, 480), &bytes);
        assert_eq!(d.errors(), 0);
        let s = b.imu[0];
        assert!(s.accel_mps2[0].abs() < 1e-6 && (s.accel_mps2[1] - STANDARD_G).abs() < 1e-4);
        assert!((s.temperature_c - 24.0).abs() < 1e-4);
        let dps = 262.0 / (65536.0 / 250.0);
        assert!((s.gyro_radps[1] - dps * DEG_TO_RAD).abs() < 1e-5);
    }

    #[test]
    fn malformed_words_are_counted_and_skipped() {
        let cut_imu: Vec<u8> = [0x0005u16, 0x5001, 0x0007]
            .iter()
            .flat_map(|w| w.to_le_bytes())
            .collect();
        let (d, b) = run(InivationConfig::davis(346, 260), &cut_imu);
        assert!(b.imu.is_empty());
        assert_eq!(d.errors(), 1);
        // Row out of range, column before any row, column out of range, unknown special.
        let bad: Vec<u8> = [0x1200u16, 0x3001, 0x1001, 0x3200, 0x0006, 0x3002]
            .iter()
            .flat_map(|w| w.to_le_bytes())
            .collect();
        let (d, b) = run(InivationConfig::davis(346, 260), &bad);
        assert_eq!(b.events, vec![Event::new(0, 2, 1, Polarity::On)]);
        assert_eq!(d.errors(), 4);
        // DVXplorer: a mask before any column/group, a group below zero, a column out of range.
        let bad: Vec<u8> = [0x3001u16, 0x4881, 0x1300, 0x6000]
            .iter()
            .flat_map(|w| w.to_le_bytes())
            .collect();
        let (d, b) = run(InivationConfig::dvxplorer(640, 480), &bad);
        assert!(b.events.is_empty());
        assert_eq!(d.errors(), 4);
    }

    #[test]
    fn odd_bytes_and_full_batches_resume() {
        let evs: Vec<Event> = (0..100)
            .map(|i| Event::new(i * 1000, (i % 300) as u16, (i % 200) as u16, Polarity::On))
            .collect();
        for family in [Family::Davis, Family::Dvxplorer] {
            let mut bytes = Vec::new();
            InivationEncoder::new(family).encode(&evs, &mut bytes);
            let cfg = InivationConfig {
                family,
                ..InivationConfig::davis(346, 260)
            };
            let mut d = InivationDecoder::new(cfg);
            let mut got = Vec::new();
            let mut b = EventBatch::with_capacity(CameraId::Left, 9);
            for piece in bytes.chunks(7) {
                let mut p = piece;
                while !p.is_empty() {
                    b.clear();
                    let n = d.decode(p, &mut b);
                    got.extend_from_slice(&b.events);
                    p = &p[n..];
                }
            }
            assert_eq!(got, evs, "{family:?}");
        }
    }
}
