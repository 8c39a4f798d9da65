//! EVT 2.1, both byte orders: any bytes behind a TIME_HIGH, cut anywhere, into small batches.
#![no_main]
use events::{CameraId, EventBatch};
use formats::{
    Decoder,
    evt21::{Evt21Decoder, Evt21Endianness},
};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&split, rest)) = data.split_first() else {
        return;
    };
    let order = if split & 1 == 1 {
        Evt21Endianness::Legacy
    } else {
        Evt21Endianness::Little
    };
    let mut d = Evt21Decoder::new(1280, 720, order);
    d.begin_packet((split as u64) << 50);
    let mut b = EventBatch::with_capacity(CameraId::Left, 32 + (split as usize >> 2));
    let mut bytes = Vec::with_capacity(rest.len() + 8);
    if split & 2 == 2 {
        bytes.extend_from_slice(&order.join(0x8000_0001, 0));
    }
    bytes.extend_from_slice(rest);
    let cut = (split as usize * 13) % (bytes.len() + 1);
    for piece in [&bytes[..cut], &bytes[cut..]] {
        let mut p = piece;
        while !p.is_empty() {
            b.clear();
            let n = d.decode(p, &mut b);
            assert!(n > 0, "no progress on an empty batch");
            assert!(b.events.len() <= b.capacity());
            assert!(b.events.iter().all(|e| e.x < 1280 && e.y < 720));
            p = &p[n..];
        }
    }
});
