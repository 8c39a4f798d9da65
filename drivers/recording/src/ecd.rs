//! The Event Camera Dataset's text format (`events.txt`): one event per line, `t x y p` with
//! `t` in seconds (decimal), `p` 1 for ON and 0 for OFF. Decoded as a byte stream through the
//! [`formats::Decoder`] seam, so the RAW-file machinery serves it too.

use events::{Event, EventBatch, Polarity, SensorTime};
use formats::Decoder;

/// Longest line accepted; a longer one is corrupt.
const MAX_LINE: usize = 256;

/// Decodes ECD text lines. Times are converted exactly from the decimal text (no floating
/// point), rounded to the nearest microsecond.
#[derive(Clone, Debug, Default)]
pub struct EcdTextDecoder {
    width: u16,
    height: u16,
    carry: Vec<u8>,
    errors: u64,
}

/// Parses `t x y p`; `None` for a malformed line.
pub fn parse_line(line: &[u8]) -> Option<Event> {
    let text = std::str::from_utf8(line).ok()?;
    let mut it = text.split_ascii_whitespace();
    let (t, x, y, p) = (it.next()?, it.next()?, it.next()?, it.next()?);
    if it.next().is_some() {
        return None;
    }
    let (secs, frac) = t.split_once('.').unwrap_or((t, ""));
    if !frac.bytes().all(|b| b.is_ascii_digit()) || secs.starts_with('-') {
        return None;
    }
    let secs: i64 = secs.parse().ok()?;
    // Microseconds from the first six decimals, rounded by the seventh.
    let mut us: i64 = 0;
    for k in 0..6 {
        us = us * 10 + frac.as_bytes().get(k).map_or(0, |b| (b - b'0') as i64);
    }
    if frac.as_bytes().get(6).is_some_and(|&b| b >= b'5') {
        us += 1;
    }
    let t = secs.checked_mul(1_000_000)?.checked_add(us)?;
    let polarity = match p {
        "1" => Polarity::On,
        "0" | "-1" => Polarity::Off,
        _ => return None,
    };
    Some(Event::new(t, x.parse().ok()?, y.parse().ok()?, polarity))
}

impl EcdTextDecoder {
    /// A decoder for a `width × height` sensor (0 accepts any coordinate).
    pub fn new(width: u16, height: u16) -> EcdTextDecoder {
        EcdTextDecoder {
            width,
            height,
            carry: Vec::with_capacity(MAX_LINE),
            errors: 0,
        }
    }

    fn line(&mut self, line: &[u8], out: &mut EventBatch) {
        let line = line.strip_suffix(b"\r").unwrap_or(line);
        if line.iter().all(|b| b.is_ascii_whitespace()) || line.first() == Some(&b'#') {
            return;
        }
        match parse_line(line) {
            Some(e)
                if (self.width == 0 || e.x < self.width)
                    && (self.height == 0 || e.y < self.height) =>
            {
                out.events.push(e);
                out.advance_watermark(SensorTime(e.t));
            }
            _ => self.errors += 1,
        }
    }
}

impl Decoder for EcdTextDecoder {
    fn begin_packet(&mut self, _time_base_ns: u64) {}

    fn decode(&mut self, bytes: &[u8], out: &mut EventBatch) -> usize {
        let mut pos = 0;
        while pos < bytes.len() && out.remaining() > 0 {
            let rest = &bytes[pos..];
            match rest.iter().position(|&b| b == b'\n') {
                Some(n) => {
                    if self.carry.is_empty() {
                        self.line(&rest[..n], out);
                    } else {
                        let mut line = std::mem::take(&mut self.carry);
                        line.extend_from_slice(&rest[..n]);
                        if line.len() <= MAX_LINE {
                            self.line(&line, out);
                        } else {
                            self.errors += 1;
                        }
                        line.clear();
                        self.carry = line;
                    }
                    pos += n + 1;
                }
                None => {
                    // A partial last line waits for the next chunk (bounded: longer is corrupt).
                    if self.carry.len() + rest.len() <= MAX_LINE {
                        self.carry.extend_from_slice(rest);
                    } else {
                        self.errors += 1;
                        self.carry.clear();
                    }
                    pos = bytes.len();
                }
            }
        }
        pos
    }

    fn errors(&self) -> u64 {
        self.errors
    }
}

/// Whether `head` (the first bytes of a file) looks like ECD text: its first line parses.
pub fn looks_like_ecd(head: &[u8]) -> bool {
    let first = head
        .split(|&b| b == b'\n')
        .find(|l| !l.iter().all(|b| b.is_ascii_whitespace()));
    first.is_some_and(|l| parse_line(l.strip_suffix(b"\r").unwrap_or(l)).is_some())
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::CameraId;

    #[test]
    fn times_are_exact_decimal_microseconds() {
        assert_eq!(
            parse_line(b"0.003820001 127 171 0"),
            Some(Event::new(3820, 127, 171, Polarity::Off))
        );
        assert_eq!(
            parse_line(b"1.0000005 1 2 1"),
            Some(Event::new(1_000_001, 1, 2, Polarity::On))
        );
        assert_eq!(
            parse_line(b"12 1 2 1"),
            Some(Event::new(12_000_000, 1, 2, Polarity::On))
        );
        for bad in [
            &b"0.1 1 2"[..],
            b"0.1 1 2 3",
            b"-1.0 1 2 1",
            b"x 1 2 1",
            b"0.1 1 2 1 9",
            b"0.1e3 1 2 1",
        ] {
            assert_eq!(parse_line(bad), None, "{}", String::from_utf8_lossy(bad));
        }
    }

    #[test]
    fn lines_cut_anywhere_decode_alike() {
        let text = b"0.1 1 2 1\n0.2 3 4 0\r\nbad line\n0.3 5 6 1\n";
        for cut in 0..text.len() {
            let mut d = EcdTextDecoder::new(240, 180);
            let mut b = EventBatch::with_capacity(CameraId::Left, 8);
            assert_eq!(d.decode(&text[..cut], &mut b), cut);
            assert_eq!(d.decode(&text[cut..], &mut b), text.len() - cut);
            assert_eq!(b.events.len(), 3, "cut {cut}");
            assert_eq!(d.errors(), 1, "cut {cut}");
        }
    }
}
