//! Minimal ROS 2 CDR (XCDR1, the encoding rosbag2 stores; firmware-notes/ros-event-packets.md):
//! primitives aligned to their size relative to the end of the 4-byte encapsulation header,
//! strings as u32 length (with the NUL) + bytes + NUL, sequences as u32 count + elements.

/// CDR decoding failed: the message is shorter than its fields or malformed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The buffer ended inside a field.
    #[error("message ends at byte {at} inside field {field:?}")]
    Truncated {
        /// The field being read.
        field: &'static str,
        /// Offset where data ran out.
        at: usize,
    },
    /// The encapsulation header names an encoding other than plain CDR.
    #[error("unsupported CDR encapsulation {0:#06x}")]
    Encapsulation(u16),
    /// A string is not UTF-8 or lacks its terminating NUL.
    #[error("field {0:?} is not a valid string")]
    BadString(&'static str),
}

/// Reads CDR fields from a borrowed message.
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// Starts after the encapsulation header.
    pub fn new(buf: &'a [u8]) -> Result<CdrReader<'a>, CdrError> {
        if buf.len() < 4 {
            return Err(CdrError::Truncated {
                field: "encapsulation",
                at: buf.len(),
            });
        }
        let kind = u16::from_be_bytes([buf[0], buf[1]]);
        let little = match kind {
            0x0001 => true,
            0x0000 => false,
            other => return Err(CdrError::Encapsulation(other)),
        };
        Ok(CdrReader {
            buf: &buf[4..],
            pos: 0,
            little,
        })
    }

    fn take(&mut self, n: usize, align: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        let start = self.pos.next_multiple_of(align);
        let end = start.checked_add(n).filter(|&e| e <= self.buf.len());
        let Some(end) = end else {
            return Err(CdrError::Truncated {
                field,
                at: self.buf.len() + 4,
            });
        };
        self.pos = end;
        Ok(&self.buf[start..end])
    }

    /// A `uint8`/`bool`.
    pub fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, 1, field)?[0])
    }

    /// A `uint32`.
    pub fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        let b: [u8; 4] = self
            .take(4, 4, field)?
            .try_into()
            .map_err(|_| CdrError::Truncated { field, at: 0 })?;
        Ok(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    /// An `int32`.
    pub fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        Ok(self.u32(field)? as i32)
    }

    /// A `uint64`.
    pub fn u64(&mut self, field: &'static str) -> Result<u64, CdrError> {
        let b: [u8; 8] = self
            .take(8, 8, field)?
            .try_into()
            .map_err(|_| CdrError::Truncated { field, at: 0 })?;
        Ok(if self.little {
            u64::from_le_bytes(b)
        } else {
            u64::from_be_bytes(b)
        })
    }

    /// A `float64`.
    pub fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_bits(self.u64(field)?))
    }

    /// A `string` (borrowed, without its NUL).
    pub fn string(&mut self, field: &'static str) -> Result<&'a str, CdrError> {
        let n = self.u32(field)? as usize;
        let bytes = self.take(n, 1, field)?;
        let body = match bytes.split_last() {
            Some((0, body)) => body,
            None => bytes,
            _ => return Err(CdrError::BadString(field)),
        };
        std::str::from_utf8(body).map_err(|_| CdrError::BadString(field))
    }

    /// A `uint8[]` (borrowed).
    pub fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.u32(field)? as usize;
        self.take(n, 1, field)
    }
}

/// Writes little-endian CDR into a reused buffer.
pub struct CdrWriter<'a> {
    out: &'a mut Vec<u8>,
}

impl<'a> CdrWriter<'a> {
    /// Clears `out` and writes the encapsulation header.
    pub fn new(out: &'a mut Vec<u8>) -> CdrWriter<'a> {
        out.clear();
        out.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
        CdrWriter { out }
    }

    fn align(&mut self, n: usize) {
        let pos = self.out.len() - 4;
        self.out.resize(4 + pos.next_multiple_of(n), 0);
    }

    /// A `uint8`/`bool`.
    pub fn u8(&mut self, v: u8) {
        self.out.push(v);
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.u32(v as u32);
    }

    /// A `uint64`.
    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.out.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }

    /// A `string`.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
    }

    /// A `uint8[]`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.out.extend_from_slice(b);
    }
}
