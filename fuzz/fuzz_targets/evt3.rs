//! EVT 3.0: any bytes, cut anywhere, into small batches.
#![no_main]
use events::{CameraId, EventBatch};
use formats::{Decoder, evt3::Evt3Decoder};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&split, rest)) = data.split_first() else {
        return;
    };
    let mut d = Evt3Decoder::new(1280, 720);
    let mut b = EventBatch::with_capacity(CameraId::Left, 12 + split as usize);
    let cut = (split as usize * 7) % (rest.len() + 1);
    for piece in [&rest[..cut], &rest[cut..]] {
        let mut p = piece;
        while !p.is_empty() {
            b.clear();
            let n = d.decode(p, &mut b);
            assert!(b.events.len() <= b.capacity());
            assert!(b.events.iter().all(|e| e.x < 1280 && e.y < 720));
            p = &p[n..];
        }
    }
});
