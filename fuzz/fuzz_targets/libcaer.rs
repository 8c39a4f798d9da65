//! libcaer packets: any bytes and time base.
#![no_main]
use events::{CameraId, EventBatch};
use formats::{Decoder, libcaer::LibcaerDecoder};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if data.len() < 9 {
        return;
    }
    let tb = u64::from_le_bytes(data[..8].try_into().unwrap_or([0; 8]));
    let mut d = LibcaerDecoder::new(640, 480);
    d.begin_packet(tb);
    let mut b = EventBatch::with_capacity(CameraId::Left, 1 + data[8] as usize);
    let mut p = &data[9..];
    while !p.is_empty() {
        b.clear();
        let n = d.decode(p, &mut b);
        assert!(b.events.len() <= b.capacity());
        p = &p[n..];
    }
});
