//! A whole `.raw` file: header parse, then the payload through the decoder the header picks.
#![no_main]
use events::{CameraId, EventBatch};
use formats::raw::parse_header;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(h) = parse_header(data) else { return };
    assert!(h.payload_offset <= data.len());
    let Ok(mut d) = h.decoder() else { return };
    let (w, hgt) = h.geometry.unwrap_or((u16::MAX, u16::MAX));
    let mut b = EventBatch::with_capacity(CameraId::Left, 64);
    let mut p = &data[h.payload_offset..];
    while !p.is_empty() {
        b.clear();
        let n = d.decode(p, &mut b);
        assert!(n > 0, "no progress on an empty batch");
        assert!(b.events.len() <= b.capacity());
        assert!(b.events.iter().all(|e| e.x < w && e.y < hgt));
        p = &p[n..];
    }
});
