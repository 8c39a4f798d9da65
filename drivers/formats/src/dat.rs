//! Prophesee DAT files (`.dat`, written by Metavision's and older Prophesee tools): ASCII header
//! lines `% key value`, then two bytes (event type, event size), then fixed-size records.
//!
//! CD records (types 0x00 "2D" and 0x0C "CD", 8 bytes): u32 LE time (µs), u32 LE data. In
//! version 2 (and files without a version) x = data bits 13..0, y = bits 27..14, polarity =
//! bits 31..28 (non-zero = ON); version 1 packs x in bits 8..0, y in 16..9 and polarity in
//! bit 17 (layouts as Metavision's and expelliarmus' DAT readers document them). The 32-bit
//! time wraps every 2^32 µs (71.6 min): a backward step of more than 2^31 µs counts as a wrap.

use std::fmt;

use events::{Event, EventBatch, Polarity, SensorTime};

use crate::Decoder;

/// What a DAT header says.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DatHeader {
    /// `key value` fields in file order.
    pub fields: Vec<(String, String)>,
    /// Sensor width and height (`Width`/`Height`, or `geometry WxH`).
    pub geometry: Option<(u16, u16)>,
    /// `Version` (2 when absent).
    pub version: u32,
    /// Event type byte (0x00 or 0x0C for CD events).
    pub event_type: u8,
    /// Bytes per record.
    pub event_size: u8,
    /// Offset of the first record.
    pub payload_offset: usize,
}

/// Why a DAT header is unusable.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DatError {
    /// The bytes end inside the header or before the type/size bytes.
    Truncated(usize),
    /// The records are not CD events of 8 bytes.
    Unsupported {
        /// Event type byte.
        event_type: u8,
        /// Record size byte.
        event_size: u8,
    },
    /// A field value does not parse.
    BadField(String),
}

impl fmt::Display for DatError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DatError::Truncated(at) => write!(f, "DAT header cut off at byte {at}"),
            DatError::Unsupported {
                event_type,
                event_size,
            } => write!(
                f,
                "DAT event type 0x{event_type:02X} of {event_size} bytes is not CD events (type 0x00/0x0C, 8 bytes)"
            ),
            DatError::BadField(s) => write!(f, "DAT header field {s}"),
        }
    }
}

impl std::error::Error for DatError {}

impl DatHeader {
    /// The value of the first field named `key` (case-insensitive).
    pub fn get(&self, key: &str) -> Option<&str> {
        self.fields
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(key))
            .map(|(_, v)| v.as_str())
    }

    /// A decoder for the records, sized to the geometry (any coordinate when unknown).
    pub fn decoder(&self) -> DatDecoder {
        let (w, h) = self.geometry.unwrap_or((0, 0));
        DatDecoder::new(w, h, self.version)
    }
}

/// Parses the header at the start of `bytes` (which must reach past the type/size bytes).
pub fn parse_dat_header(bytes: &[u8]) -> Result<DatHeader, DatError> {
    let mut pos = 0;
    let mut fields = Vec::new();
    while bytes[pos..].starts_with(b"%") {
        let Some(nl) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(DatError::Truncated(bytes.len()));
        };
        let line = String::from_utf8_lossy(&bytes[pos + 1..pos + nl]);
        let line = line.trim();
        if let Some((k, v)) = line.split_once(' ') {
            fields.push((k.trim().to_string(), v.trim().to_string()));
        } else if !line.is_empty() {
            fields.push((line.to_string(), String::new()));
        }
        pos += nl + 1;
    }
    if bytes.len() < pos + 2 {
        return Err(DatError::Truncated(bytes.len()));
    }
    let (event_type, event_size) = (bytes[pos], bytes[pos + 1]);
    let mut h = DatHeader {
        fields,
        geometry: None,
        version: 2,
        event_type,
        event_size,
        payload_offset: pos + 2,
    };
    if !matches!(event_type, 0x00 | 0x0C) || event_size != 8 {
        return Err(DatError::Unsupported {
            event_type,
            event_size,
        });
    }
    let fields = h.clone();
    let num = |k: &str| -> Result<Option<u32>, DatError> {
        fields
            .get(k)
            .map(|v| {
                v.parse::<u32>()
                    .map_err(|_| DatError::BadField(format!("{k} {v:?} is not a number")))
            })
            .transpose()
    };
    if let Some(v) = num("Version")? {
        h.version = v;
    }
    let size = |v: u32, k: &str| {
        u16::try_from(v)
            .ok()
            .filter(|&v| v > 0)
            .ok_or_else(|| DatError::BadField(format!("{k} {v} is not a sensor size")))
    };
    h.geometry = match (num("Width")?, num("Height")?) {
        (Some(w), Some(hh)) => Some((size(w, "Width")?, size(hh, "Height")?)),
        _ => match fields.get("geometry").and_then(|g| g.split_once('x')) {
            Some((w, hh)) => match (w.trim().parse::<u32>(), hh.trim().parse::<u32>()) {
                (Ok(w), Ok(hh)) => Some((size(w, "geometry")?, size(hh, "geometry")?)),
                _ => return Err(DatError::BadField("geometry is not WxH".into())),
            },
            None => None,
        },
    };
    Ok(h)
}

/// Decodes 8-byte DAT CD records.
#[derive(Clone, Debug)]
pub struct DatDecoder {
    width: u16,
    height: u16,
    version: u32,
    wraps: i64,
    last: Option<u32>,
    framer: crate::framing::Framer<8>,
    errors: u64,
}

impl DatDecoder {
    /// A decoder for a `width × height` sensor (0 accepts any) and a header `Version`.
    pub fn new(width: u16, height: u16, version: u32) -> DatDecoder {
        DatDecoder {
            width,
            height,
            version,
            wraps: 0,
            last: None,
            framer: Default::default(),
            errors: 0,
        }
    }

    fn record(&mut self, r: &[u8; 8], out: &mut EventBatch) {
        let ts = u32::from_le_bytes([r[0], r[1], r[2], r[3]]);
        let d = u32::from_le_bytes([r[4], r[5], r[6], r[7]]);
        if let Some(last) = self.last
            && last > ts
            && last - ts > 1 << 31
        {
            self.wraps += 1;
        }
        self.last = Some(ts);
        let (x, y, on) = if self.version == 1 {
            (
                (d & 0x1FF) as u16,
                ((d >> 9) & 0xFF) as u16,
                (d >> 17) & 1 != 0,
            )
        } else {
            (
                (d & 0x3FFF) as u16,
                ((d >> 14) & 0x3FFF) as u16,
                d >> 28 != 0,
            )
        };
        if (self.width != 0 && x >= self.width) || (self.height != 0 && y >= self.height) {
            self.errors += 1;
            return;
        }
        out.events.push(Event {
            t: (self.wraps << 32) + ts as i64,
            x,
            y,
            polarity: if on { Polarity::On } else { Polarity::Off },
        });
    }
}

impl Decoder for DatDecoder {
    fn begin_packet(&mut self, _time_base_ns: u64) {}

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        let mut f = self.framer;
        let n = f.feed(bytes, out, 1, |r, out| self.record(r, out));
        self.framer = f;
        if let Some(t) = self.last {
            out.advance_watermark(SensorTime((self.wraps << 32) + t as i64));
        }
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

    #[test]
    fn header_and_records() {
        let mut f =
            b"% Height 720\n% Version 2\n% Width 1280\n% date 2023-10-19 15:36:14\n\x0c\x08"
                .to_vec();
        f.extend_from_slice(&[0xe0, 0x16, 0, 0, 0xe4, 0xc1, 0x4e, 0x10]);
        let h = parse_dat_header(&f).expect("header");
        assert_eq!(h.geometry, Some((1280, 720)));
        assert_eq!(h.payload_offset, f.len() - 8);
        let mut d = h.decoder();
        let mut b = EventBatch::with_capacity(CameraId::Left, 4);
        d.decode(&f[h.payload_offset..], &mut b);
        assert_eq!(b.events, vec![Event::new(5856, 484, 315, Polarity::On)]);
    }

    #[test]
    fn bad_headers_are_named() {
        assert_eq!(
            parse_dat_header(b"% Width 10\n"),
            Err(DatError::Truncated(11))
        );
        assert!(matches!(
            parse_dat_header(b"% Width 10\n\x0e\x08"),
            Err(DatError::Unsupported {
                event_type: 0x0E,
                ..
            })
        ));
        assert!(matches!(
            parse_dat_header(b"% Width ten\n% Height 4\n\x0c\x08"),
            Err(DatError::BadField(_))
        ));
        assert!(matches!(
            parse_dat_header(b"% Width 0\n% Height 4\n\x0c\x08"),
            Err(DatError::BadField(_))
        ));
    }

    #[test]
    fn time_wraps_and_version_1() {
        let rec = |t: u32, d: u32| {
            let mut r = t.to_le_bytes().to_vec();
            r.extend_from_slice(&d.to_le_bytes());
            r
        };
        let mut bytes = rec(u32::MAX - 1, 5 | (3 << 14));
        bytes.extend(rec(2, 6 | (1 << 28)));
        bytes.extend(rec(1, 7)); // a small step back is not a wrap
        let mut d = DatDecoder::new(0, 0, 2);
        let mut b = EventBatch::with_capacity(CameraId::Left, 8);
        d.decode(&bytes, &mut b);
        let t: Vec<i64> = b.events.iter().map(|e| e.t).collect();
        assert_eq!(t, vec![u32::MAX as i64 - 1, (1 << 32) + 2, (1 << 32) + 1]);
        let mut d = DatDecoder::new(0, 0, 1);
        b.clear();
        d.decode(&rec(9, 300 | (200 << 9) | (1 << 17)), &mut b);
        assert_eq!(b.events, vec![Event::new(9, 300, 200, Polarity::On)]);
    }
}
