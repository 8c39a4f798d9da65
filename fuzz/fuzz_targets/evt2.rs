//! EVT 2.0: any bytes behind a TIME_HIGH, cut anywhere, into small batches, any time base.
#![no_main]
use events::{CameraId, EventBatch};
use formats::{Decoder, evt2::Evt2Decoder};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&split, rest)) = data.split_first() else {
        return;
    };
    let mut d = Evt2Decoder::new(640, 480);
    d.begin_packet((split as u64) << 50);
    let mut b = EventBatch::with_capacity(CameraId::Left, 1 + (split as usize & 0x3F));
    // Random bytes rarely hold a TIME_HIGH first: odd splits start with one.
    let mut bytes = Vec::with_capacity(rest.len() + 4);
    if split & 1 == 1 {
        bytes.extend_from_slice(&0x8000_0001u32.to_le_bytes());
    }
    bytes.extend_from_slice(rest);
    let cut = (split as usize * 7) % (bytes.len() + 1);
    let mut last_watermark = b.watermark;
    for piece in [&bytes[..cut], &bytes[cut..]] {
        let mut p = piece;
        while !p.is_empty() {
            b.clear();
            let n = d.decode(p, &mut b);
            assert!(n > 0, "no progress on an empty batch");
            assert!(b.events.len() <= b.capacity());
            assert!(b.events.iter().all(|e| e.x < 640 && e.y < 480));
            assert!(b.watermark >= last_watermark);
            last_watermark = b.watermark;
            p = &p[n..];
        }
    }
});
