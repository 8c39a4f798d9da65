//! The Treuzell control protocol of Prophesee EVK3/EVK4 (drivers-prophesee.md §3): request and
//! answer frames on two bulk endpoints, matched by order.

use std::time::Duration;

use crate::error::DriverError;
use crate::link::{Link, LinkError};

/// Bulk-OUT endpoint for requests (EVK4, per neuromorphic-drivers; OpenEB reads the descriptor).
pub const EP_CONTROL_OUT: u8 = 0x02;
/// Bulk-IN endpoint for answers.
pub const EP_CONTROL_IN: u8 = 0x82;
/// Bulk-IN endpoint for event data.
pub const EP_DATA: u8 = 0x81;

/// Properties (request codes) used here.
pub mod prop {
    /// Board serial number (u64, some boards u32).
    pub const SERIAL: u32 = 0x72;
    /// Firmware release version (u32, major << 16 | minor << 8 | patch, inferred).
    pub const RELEASE_VERSION: u32 = 0x79;
    /// Firmware build date (u64 time_t).
    pub const BUILD_DATE: u32 = 0x7A;
    /// Number of Treuzell devices on the board.
    pub const DEVICE_COUNT: u32 = 0x1_0000;
    /// A device's name strings.
    pub const DEVICE_NAME: u32 = 0x1_0001;
    /// A device's "compatible" strings.
    pub const DEVICE_COMPATIBLE: u32 = 0x1_0003;
    /// 32-bit register access (read; with [`WRITE`] set: write).
    pub const REGISTER: u32 = 0x1_0102;
    /// Bit set in a request that writes.
    pub const WRITE: u32 = 0x4000_0000;
    /// Bit the device sets in an answer when the command failed.
    pub const FAILED: u32 = 0x8000_0000;
}

/// Appends the request frame `property, size, payload` (little-endian u32s) to `out`.
pub fn encode_request(property: u32, payload: &[u32], out: &mut Vec<u8>) {
    out.extend_from_slice(&property.to_le_bytes());
    out.extend_from_slice(&((payload.len() * 4) as u32).to_le_bytes());
    for w in payload {
        out.extend_from_slice(&w.to_le_bytes());
    }
}

/// Checks an answer frame against its request property and returns the payload (OpenEB's
/// rules, §3.1).
pub fn parse_answer(request: u32, frame: &[u8]) -> Result<&[u8], String> {
    if frame.len() < 8 {
        return Err(format!(
            "answer to property {request:#010x} is {} bytes, shorter than a frame header",
            frame.len()
        ));
    }
    let property = u32::from_le_bytes([frame[0], frame[1], frame[2], frame[3]]);
    let size = u32::from_le_bytes([frame[4], frame[5], frame[6], frame[7]]) as usize;
    if size != frame.len() - 8 {
        return Err(format!(
            "answer to property {request:#010x} announces {size} payload bytes but carries {}",
            frame.len() - 8
        ));
    }
    if property == prop::FAILED {
        return Err(format!(
            "property {request:#010x} not implemented by the firmware"
        ));
    }
    if property == request | prop::FAILED {
        let errno = frame
            .get(16..20)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .unwrap_or(0);
        return Err(format!(
            "property {request:#010x} failed on the device (errno {errno})"
        ));
    }
    if property != request {
        return Err(format!(
            "answer property {property:#010x} does not match request {request:#010x}"
        ));
    }
    Ok(&frame[8..])
}

/// Little-endian u32 at word `i` of `payload`.
pub fn word(payload: &[u8], i: usize) -> Option<u32> {
    payload
        .get(4 * i..4 * i + 4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// A Treuzell client over a [`Link`]. One request at a time (`&mut self`).
pub struct Treuzell {
    link: Box<dyn Link>,
    name: String,
    out: Vec<u8>,
    answer: Vec<u8>,
}

impl Treuzell {
    /// A client on `link`; `name` prefixes error messages.
    pub fn new(link: Box<dyn Link>, name: &str) -> Treuzell {
        Treuzell {
            link,
            name: name.to_string(),
            out: Vec::with_capacity(64),
            answer: vec![0; 1024],
        }
    }

    /// The link (for streams and delays).
    pub fn link(&mut self) -> &mut dyn Link {
        self.link.as_mut()
    }

    /// Renames the client (once the serial is known).
    pub fn set_name(&mut self, name: &str) {
        self.name = name.to_string();
    }

    /// Sends `property` with `payload` and returns the answer payload.
    pub fn request(&mut self, property: u32, payload: &[u32]) -> Result<Vec<u8>, DriverError> {
        self.out.clear();
        encode_request(property, payload, &mut self.out);
        let what = || format!("{}: Treuzell property {property:#010x}", self.name);
        self.link
            .bulk_out(EP_CONTROL_OUT, &self.out)
            .map_err(|e| DriverError::link(what(), e))?;
        let n = self
            .link
            .bulk_in(EP_CONTROL_IN, &mut self.answer, Duration::from_secs(10))
            .map_err(|e| DriverError::link(what(), e))?;
        parse_answer(property, &self.answer[..n])
            .map(|p| p.to_vec())
            .map_err(|e| DriverError::Protocol(format!("{}: {e}", self.name)))
    }

    /// Reads a u32 property.
    pub fn read_u32(&mut self, property: u32) -> Result<u32, DriverError> {
        let p = self.request(property, &[])?;
        word(&p, 0).ok_or_else(|| {
            DriverError::Protocol(format!(
                "{}: property {property:#x}: short answer",
                self.name
            ))
        })
    }

    /// The board serial as OpenEB prints it: lower-case hex, at least 8 digits.
    pub fn serial(&mut self) -> Result<String, DriverError> {
        let p = self.request(prop::SERIAL, &[])?;
        let v = match p.len() {
            n if n >= 8 => u64::from_le_bytes(p[..8].try_into().expect("8 bytes")),
            n if n >= 4 => word(&p, 0).unwrap_or(0) as u64,
            _ => {
                return Err(DriverError::Protocol(format!(
                    "{}: serial answer has {} bytes",
                    self.name,
                    p.len()
                )));
            }
        };
        Ok(format!("{v:08x}"))
    }

    /// The NUL-separated strings after the device id in a name/compatible answer.
    pub fn strings(&mut self, property: u32, device: u32) -> Result<Vec<String>, DriverError> {
        let p = self.request(property, &[device])?;
        let body = p.get(4..).unwrap_or(&[]);
        Ok(body
            .split(|&b| b == 0)
            .filter(|s| !s.is_empty())
            .map(|s| String::from_utf8_lossy(s).into_owned())
            .collect())
    }

    /// Reads register `addr` of `device`.
    pub fn read_reg(&mut self, device: u32, addr: u32) -> Result<u32, DriverError> {
        let p = self.request(prop::REGISTER, &[device, addr, 1])?;
        if word(&p, 0) != Some(device) || word(&p, 1) != Some(addr) {
            return Err(DriverError::Protocol(format!(
                "{}: register read {addr:#x}: answer names another register",
                self.name
            )));
        }
        word(&p, 2).ok_or_else(|| {
            DriverError::Protocol(format!(
                "{}: register read {addr:#x}: no value in the answer",
                self.name
            ))
        })
    }

    /// Writes `value` to register `addr` of `device`.
    pub fn write_reg(&mut self, device: u32, addr: u32, value: u32) -> Result<(), DriverError> {
        let p = self.request(prop::REGISTER | prop::WRITE, &[device, addr, value])?;
        if word(&p, 0) != Some(device) || word(&p, 1) != Some(addr) {
            return Err(DriverError::Protocol(format!(
                "{}: register write {addr:#x}: answer names another register",
                self.name
            )));
        }
        Ok(())
    }

    /// Read-modify-write: `new = (old & !mask) | (value & mask)`.
    pub fn write_field(
        &mut self,
        device: u32,
        addr: u32,
        value: u32,
        mask: u32,
    ) -> Result<(), DriverError> {
        let old = self.read_reg(device, addr)?;
        self.write_reg(device, addr, (old & !mask) | (value & mask))
    }

    /// Whether a link error means the camera is gone.
    pub fn is_gone(e: &DriverError) -> bool {
        matches!(
            e,
            DriverError::Link {
                error: LinkError::Disconnected,
                ..
            }
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_match_the_spec_vectors() {
        let mut out = Vec::new();
        encode_request(prop::DEVICE_COUNT, &[], &mut out);
        assert_eq!(out, [0, 0, 1, 0, 0, 0, 0, 0]);
        out.clear();
        encode_request(prop::REGISTER, &[0, 0x14, 1], &mut out);
        assert_eq!(
            out,
            [
                0x02, 0x01, 0x01, 0x00, 0x0C, 0, 0, 0, 0, 0, 0, 0, 0x14, 0, 0, 0, 1, 0, 0, 0
            ]
        );
        out.clear();
        encode_request(prop::REGISTER | prop::WRITE, &[0, 0x9008, 0x645], &mut out);
        assert_eq!(&out[..4], &[0x02, 0x01, 0x01, 0x40]);
        assert_eq!(&out[12..], &[0x08, 0x90, 0, 0, 0x45, 0x06, 0, 0]);
        let answer = [
            0x02, 0x01, 0x01, 0x00, 0x0C, 0, 0, 0, 0, 0, 0, 0, 0x14, 0, 0, 0, 0x06, 0x18, 0x40,
            0xA0,
        ];
        let p = parse_answer(prop::REGISTER, &answer).unwrap();
        assert_eq!(word(p, 2), Some(0xA040_1806));
    }

    #[test]
    fn bad_answers_are_errors_not_panics() {
        assert!(parse_answer(0x72, &[]).is_err());
        assert!(parse_answer(0x72, &[0x72, 0, 0, 0, 9, 0, 0, 0, 1]).is_err());
        assert!(parse_answer(0x72, &[0, 0, 0, 0x80, 0, 0, 0, 0]).is_err());
        let failed = [0x72, 0, 0, 0x80, 0, 0, 0, 0];
        assert!(parse_answer(0x72, &failed).unwrap_err().contains("failed"));
        assert!(parse_answer(0x72, &[0x79, 0, 0, 0, 0, 0, 0, 0]).is_err());
    }
}
