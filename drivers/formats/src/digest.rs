//! The canonical event record that two tools hash to prove they decoded the same stream
//! (`sha256_canonical`: SHA-256 over these records in stream order).

use events::Event;

/// Size of one canonical record.
pub const CANONICAL_RECORD_LEN: usize = 13;

/// Packs `{t: u64, x: u16, y: u16, p: u8}` little-endian with no padding. Negative times (never
/// produced by a decoder) are written as their two's complement.
#[inline]
pub fn canonical_record(e: &Event) -> [u8; CANONICAL_RECORD_LEN] {
    let mut r = [0u8; CANONICAL_RECORD_LEN];
    r[..8].copy_from_slice(&(e.t as u64).to_le_bytes());
    r[8..10].copy_from_slice(&e.x.to_le_bytes());
    r[10..12].copy_from_slice(&e.y.to_le_bytes());
    r[12] = e.polarity.bit();
    r
}
