//! EVT 3.0: any bytes, cut anywhere, into small batches; a 1280 × 720 sensor, or (odd first
//! byte) 0 × 0, which accepts any coordinate (vector bases up to 2^16, the widest columns).
//! The default decoder (the AVX-512 kernel where the CPU has it), the one without AVX-512 (the
//! AVX2 kernel where the CPU has it) and the portable path must give the same events, triggers
//! and error count.
#![no_main]
use events::{CameraId, Event, EventBatch, TriggerEvent};
use formats::{Decoder, evt3::Evt3Decoder};

fn decode(mut d: Evt3Decoder, split: u8, rest: &[u8]) -> (Vec<Event>, Vec<TriggerEvent>, u64) {
    let (w, h) = if split & 1 == 0 { (1280, 720) } else { (0, 0) };
    let mut b = EventBatch::with_capacity(CameraId::Left, 12 + split as usize);
    let cut = (split as usize * 7) % (rest.len() + 1);
    let (mut events, mut triggers) = (Vec::new(), Vec::new());
    for piece in [&rest[..cut], &rest[cut..]] {
        let mut p = piece;
        while !p.is_empty() {
            b.clear();
            let n = d.decode(p, &mut b);
            assert!(b.events.len() <= b.capacity());
            if w != 0 {
                assert!(b.events.iter().all(|e| e.x < w && e.y < h));
            }
            assert!(b.events.iter().all(|e| e.y < 2048));
            events.extend_from_slice(&b.events);
            triggers.extend_from_slice(&b.triggers);
            p = &p[n..];
        }
    }
    (events, triggers, d.errors())
}

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&split, rest)) = data.split_first() else {
        return;
    };
    let (w, h) = if split & 1 == 0 { (1280, 720) } else { (0, 0) };
    let portable = decode(Evt3Decoder::new(w, h).portable(), split, rest);
    let avx512 = decode(Evt3Decoder::new(w, h), split, rest);
    assert_eq!(avx512, portable, "AVX-512 kernel and portable path differ");
    let avx2 = decode(Evt3Decoder::new(w, h).without_avx512(), split, rest);
    assert_eq!(avx2, portable, "AVX2 kernel and portable path differ");
});
