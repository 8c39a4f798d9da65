//! The header of Prophesee's `.raw` recordings (spec drivers-prophesee.md §7), parsed from bytes.
//!
//! A `.raw` file is ASCII lines `% <key> <value>\n`, ended by `% end\n`, then the event words as
//! the camera sent them. Old files have no `% end`: their header stops at the first line that
//! does not start with `% `. The encoding comes from `format` (`EVT3;height=720;width=1280`),
//! else from the legacy `evt` key (`2.0`, `2.1`, `3.0`), else from `system_ID`; the geometry from
//! the `format` options, else `geometry` (`1280x720`), else `system_ID` (OpenEB's
//! `psee_raw_file_header.cpp` does the same, with the table below).

use std::fmt;

use crate::{Decoder, DecoderError, Encoding, evt21::Evt21Endianness};

/// What a `.raw` header says about the stream that follows it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RawHeader {
    /// The event encoding of the payload.
    pub encoding: Encoding,
    /// Byte order of EVT 2.1 words (meaningful for [`Encoding::Evt21`] only).
    pub endianness: Evt21Endianness,
    /// Sensor width and height in pixels, when the header gives or implies them.
    pub geometry: Option<(u16, u16)>,
    /// Byte offset of the first event word.
    pub payload_offset: usize,
    /// Whether the header ended with `% end` (old files do not).
    pub has_end_marker: bool,
    /// Every `key value` pair in file order (values trimmed).
    pub fields: Vec<(String, String)>,
}

impl RawHeader {
    /// The value of the first field named `key` (case-sensitive, as written by OpenEB).
    pub fn get(&self, key: &str) -> Option<&str> {
        self.fields
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// A decoder for the payload, sized to the header's geometry (any coordinate is accepted
    /// when the header implies none).
    pub fn decoder(&self) -> Result<Box<dyn Decoder>, DecoderError> {
        let (w, h) = self.geometry.unwrap_or((0, 0));
        match self.encoding {
            Encoding::Evt21 => Ok(Box::new(crate::evt21::Evt21Decoder::new(
                w,
                h,
                self.endianness,
            ))),
            other => crate::decoder_for(other, w, h),
        }
    }
}

/// Why a `.raw` header could not be used.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RawHeaderError {
    /// The bytes end inside a header line (a cut file, or a header read with too few bytes).
    Truncated {
        /// Offset of the unterminated line.
        offset: usize,
    },
    /// A header line is not of the form `% key value`.
    BadLine {
        /// 1-based line number.
        line: usize,
        /// The line as found (lossily decoded).
        text: String,
    },
    /// `format` or `evt` names an encoding sdevo does not decode.
    UnknownFormat(String),
    /// Neither `format`, `evt` nor a known `system_ID` says what the payload is.
    MissingFormat,
    /// A value could not be parsed.
    BadValue {
        /// The key (or `format` option) whose value is bad.
        key: String,
        /// The value as found.
        value: String,
    },
    /// The `format` options and the `geometry` key give different sizes.
    GeometryMismatch {
        /// Width × height from the `format` options.
        format: (u16, u16),
        /// Width × height from `geometry`.
        geometry: (u16, u16),
    },
}

impl fmt::Display for RawHeaderError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RawHeaderError::Truncated { offset } => {
                write!(f, "RAW header truncated: line at byte {offset} has no end")
            }
            RawHeaderError::BadLine { line, text } => {
                write!(f, "RAW header line {line} is not `% key value`: {text:?}")
            }
            RawHeaderError::UnknownFormat(s) => write!(
                f,
                "RAW header names event format {s:?} (known: EVT2, EVT21, EVT3)"
            ),
            RawHeaderError::MissingFormat => write!(
                f,
                "RAW header has no `format`, `evt` or known `system_ID`: event format unknown"
            ),
            RawHeaderError::BadValue { key, value } => {
                write!(f, "RAW header: bad value {value:?} for {key:?}")
            }
            RawHeaderError::GeometryMismatch { format, geometry } => write!(
                f,
                "RAW header: format says {}x{} but geometry says {}x{}",
                format.0, format.1, geometry.0, geometry.1
            ),
        }
    }
}

impl std::error::Error for RawHeaderError {}

/// What old headers imply through `system_ID` (decimal in the file): OpenEB's
/// `psee_raw_file_header.cpp` table (ids from `device_systemid.h`), for the ids it lists.
const SYSTEM_IDS: [(u32, Encoding, (u16, u16)); 22] = {
    use Encoding::{Evt2, Evt3};
    const VGA: (u16, u16) = (640, 480);
    const HD: (u16, u16) = (1280, 720);
    [
        (0x15, Evt2, VGA), // CCAM3 Gen3
        (0x1C, Evt2, VGA), // CCAM3 Gen3.1
        (0x1A, Evt2, HD),  // CCAM3 Gen4
        (0x17, Evt2, VGA), // CCAM4 Gen3
        (0x19, Evt2, VGA), // CCAM4 Gen3 rev B
        (0x1D, Evt2, VGA), // CCAM4 Gen3 rev B EVK bridge
        (0x23, Evt2, VGA), // CCAM5 Gen3.1 (= EVK3 Gen3.1 EVT2)
        (0x1E, Evt3, HD),  // CCAM5 Gen4 (= CX3 CCAM5 Gen4)
        (0x2E, Evt3, HD),  // CCAM5 Gen4 fixed frame
        (0x21, Evt2, VGA), // VisionCam Gen3
        (0x22, Evt2, VGA), // VisionCam Gen3.1
        (0x29, Evt2, VGA), // EVK2 Gen3.1
        (0x1F, Evt2, HD),  // EVK2 Gen4
        (0x27, Evt2, HD),  // EVK2 Gen4.1
        (0x28, Evt3, VGA), // EVK3 Gen3.1 EVT3
        (0x30, Evt3, HD),  // EVK3 Gen4.1
        // The rest are listed by OpenEB without a table entry; their files carry `format`.
        (0x31, Evt3, HD),  // EVK3 IMX636
        (0x32, Evt3, HD),  // EVK2 IMX636
        (0x34, Evt3, VGA), // EVK3 IMX637
        (0x35, Evt3, HD),  // EVK3 IMX646
        (0x36, Evt3, VGA), // EVK3 IMX647
        (0x3A, Evt3, HD),  // RDK2 IMX636
    ]
};

fn system_id_info(id: u32) -> Option<(Encoding, (u16, u16))> {
    SYSTEM_IDS
        .iter()
        .find(|(i, _, _)| *i == id)
        .map(|&(_, e, g)| (e, g))
}

fn bad(key: &str, value: &str) -> RawHeaderError {
    RawHeaderError::BadValue {
        key: key.to_string(),
        value: value.to_string(),
    }
}

fn parse_dim(key: &str, value: &str) -> Result<u16, RawHeaderError> {
    value
        .trim()
        .parse::<u16>()
        .ok()
        .filter(|&v| v > 0)
        .ok_or_else(|| bad(key, value))
}

fn parse_encoding_name(name: &str) -> Result<Encoding, RawHeaderError> {
    match name.trim().to_ascii_uppercase().as_str() {
        "EVT2" => Ok(Encoding::Evt2),
        "EVT21" => Ok(Encoding::Evt21),
        "EVT3" => Ok(Encoding::Evt3),
        _ => Err(RawHeaderError::UnknownFormat(name.trim().to_string())),
    }
}

/// The header lines split off the payload.
struct Lines {
    fields: Vec<(String, String)>,
    payload_offset: usize,
    has_end_marker: bool,
}

/// Splits the header lines off `bytes`.
fn split_lines(bytes: &[u8]) -> Result<Lines, RawHeaderError> {
    let mut fields = Vec::new();
    let mut pos = 0;
    let mut line_no = 0;
    // A header line starts with `% ` (spec §7: parsing stops at the first line that does not);
    // a lone `%` at the very end is a cut line.
    while bytes.get(pos) == Some(&b'%') {
        match bytes.get(pos + 1) {
            None => return Err(RawHeaderError::Truncated { offset: pos }),
            Some(b' ') => {}
            Some(_) => break,
        }
        line_no += 1;
        let Some(len) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(RawHeaderError::Truncated { offset: pos });
        };
        let raw = &bytes[pos..pos + len];
        let next = pos + len + 1;
        let text = String::from_utf8_lossy(raw);
        let text = text.strip_suffix('\r').unwrap_or(&text);
        let body = text.get(2..).unwrap_or_default();
        if body.trim_end() == "end" {
            return Ok(Lines {
                fields,
                payload_offset: next,
                has_end_marker: true,
            });
        }
        let (key, value) = body.split_once(' ').unwrap_or((body, ""));
        if key.is_empty() {
            return Err(RawHeaderError::BadLine {
                line: line_no,
                text: text.to_string(),
            });
        }
        fields.push((key.to_string(), value.trim().to_string()));
        pos = next;
    }
    Ok(Lines {
        fields,
        payload_offset: pos,
        has_end_marker: false,
    })
}

/// Parses the header at the start of a `.raw` file's bytes (the whole file, or any prefix that
/// holds the whole header). Empty input and data without header lines give
/// [`RawHeaderError::MissingFormat`].
pub fn parse_header(bytes: &[u8]) -> Result<RawHeader, RawHeaderError> {
    let Lines {
        fields,
        payload_offset,
        has_end_marker,
    } = split_lines(bytes)?;
    let get = |key: &str| {
        fields
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    };

    let system = match get("system_ID") {
        Some(v) => Some(v.trim().parse::<u32>().map_err(|_| bad("system_ID", v))?),
        None => None,
    }
    .and_then(system_id_info);

    let mut format_geometry: (Option<u16>, Option<u16>) = (None, None);
    let mut endianness = None;
    let encoding = if let Some(format) = get("format") {
        let mut parts = format.split(';');
        let encoding = parse_encoding_name(parts.next().unwrap_or(""))?;
        for opt in parts.filter(|p| !p.trim().is_empty()) {
            let (k, v) = opt.split_once('=').ok_or_else(|| bad("format", format))?;
            match k.trim() {
                "width" => format_geometry.0 = Some(parse_dim("width", v)?),
                "height" => format_geometry.1 = Some(parse_dim("height", v)?),
                "endianness" => {
                    endianness = Some(Evt21Endianness::parse(v).ok_or_else(|| bad(k, v))?)
                }
                // Other options (none known to decoding) are kept in `fields` only.
                _ => {}
            }
        }
        encoding
    } else if let Some(evt) = get("evt") {
        match evt.trim() {
            "2.0" => Encoding::Evt2,
            "2.1" => Encoding::Evt21,
            "3.0" => Encoding::Evt3,
            other => return Err(RawHeaderError::UnknownFormat(format!("evt {other}"))),
        }
    } else if let Some((e, _)) = system {
        e
    } else {
        return Err(RawHeaderError::MissingFormat);
    };

    if let (None, Some(v)) = (endianness, get("endianness")) {
        endianness = Some(Evt21Endianness::parse(v).ok_or_else(|| bad("endianness", v))?);
    }

    let geometry_key = match get("geometry") {
        Some(g) => {
            let (w, h) = g.trim().split_once('x').ok_or_else(|| bad("geometry", g))?;
            Some((parse_dim("geometry", w)?, parse_dim("geometry", h)?))
        }
        None => None,
    };
    let geometry = match (format_geometry, geometry_key) {
        ((Some(w), Some(h)), Some(g)) if g != (w, h) => {
            return Err(RawHeaderError::GeometryMismatch {
                format: (w, h),
                geometry: g,
            });
        }
        ((Some(w), Some(h)), _) => Some((w, h)),
        ((None, None), g) => g.or(system.map(|(_, g)| g)),
        // Only one of width/height in `format`: useless alone.
        ((w, _), _) => {
            let (k, v) = if w.is_some() {
                ("height", "missing")
            } else {
                ("width", "missing")
            };
            return Err(bad(k, v));
        }
    };

    Ok(RawHeader {
        encoding,
        endianness: endianness.unwrap_or_default(),
        geometry,
        payload_offset,
        has_end_marker,
        fields,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const EVK4: &[u8] =
        b"% camera_integrator_name Prophesee\n% date 2024-05-01 12:00:00\n% evt 3.0\n\
% format EVT3;height=720;width=1280\n% geometry 1280x720\n% plugin_name hal_plugin_prophesee\n\
% end\n\x01\x02";

    #[test]
    fn modern_header_with_end() {
        let h = parse_header(EVK4).unwrap();
        assert_eq!(h.encoding, Encoding::Evt3);
        assert_eq!(h.geometry, Some((1280, 720)));
        assert!(h.has_end_marker);
        assert_eq!(&EVK4[h.payload_offset..], b"\x01\x02");
        assert_eq!(h.get("date"), Some("2024-05-01 12:00:00"));
    }

    #[test]
    fn old_header_without_end_uses_evt_and_system_id() {
        let b = b"% Date 2020-09-14 09:03:25\n% system_ID 21\n% evt 2.0\n\x23\x01\x00\x80";
        let h = parse_header(b).unwrap();
        assert_eq!(h.encoding, Encoding::Evt2);
        assert_eq!(h.geometry, Some((640, 480)));
        assert!(!h.has_end_marker);
        assert_eq!(h.payload_offset, b.len() - 4);
    }

    #[test]
    fn evt21_endianness_from_format_or_key() {
        let h = parse_header(b"% format EVT21;endianness=legacy;height=720;width=1280\n% end\n")
            .unwrap();
        assert_eq!(
            (h.encoding, h.endianness),
            (Encoding::Evt21, Evt21Endianness::Legacy)
        );
        let h = parse_header(b"% endianness legacy\n% evt 2.1\n% end\n").unwrap();
        assert_eq!(h.endianness, Evt21Endianness::Legacy);
        let h = parse_header(b"% format EVT21\n% end\n").unwrap();
        assert_eq!(h.endianness, Evt21Endianness::Little);
        assert_eq!(h.geometry, None);
    }

    #[test]
    fn errors_are_specific() {
        assert_eq!(
            parse_header(b"% format EVT3\n% geometry 1280x7"),
            Err(RawHeaderError::Truncated { offset: 14 })
        );
        assert_eq!(parse_header(b""), Err(RawHeaderError::MissingFormat));
        assert_eq!(
            parse_header(b"% format EVT4\n% end\n"),
            Err(RawHeaderError::UnknownFormat("EVT4".into()))
        );
        assert_eq!(
            parse_header(b"% evt 4.0\n% end\n"),
            Err(RawHeaderError::UnknownFormat("evt 4.0".into()))
        );
        assert_eq!(
            parse_header(b"% format EVT3;height=720;width=1280\n% geometry 640x480\n% end\n"),
            Err(RawHeaderError::GeometryMismatch {
                format: (1280, 720),
                geometry: (640, 480)
            })
        );
        assert!(matches!(
            parse_header(b"% geometry 640by480\n% evt 3.0\n% end\n"),
            Err(RawHeaderError::BadValue { .. })
        ));
        assert!(matches!(
            parse_header(b"% format EVT3\n%  EVT3\n"),
            Err(RawHeaderError::BadLine { line: 2, .. })
        ));
        // A line that does not start with `% ` is payload, not header.
        let h = parse_header(b"% evt 3.0\n%\x00\x81\n").unwrap();
        assert_eq!(h.payload_offset, 10);
        assert!(matches!(
            parse_header(b"% format EVT3;width=1280\n% end\n"),
            Err(RawHeaderError::BadValue { .. })
        ));
        let msg = parse_header(b"% format EVT4\n% end\n")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("EVT4"), "{msg}");
    }

    #[test]
    fn never_panics_on_prefixes() {
        for n in 0..EVK4.len() {
            let _ = parse_header(&EVK4[..n]);
        }
    }
}
