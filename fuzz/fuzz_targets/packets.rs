//! EventPacket payloads of encodings libcaer_cmp, mono, trigger and ROS 1 EventArray records:
//! any bytes, split into two packets with any time base, small batches.
#![no_main]
use events::{CameraId, EventBatch};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if data.len() < 9 {
        return;
    }
    let name = ["libcaer_cmp", "mono", "trigger", "event_array"][data[0] as usize % 4];
    let tb = u64::from_le_bytes(data[1..9].try_into().unwrap_or([0; 8]));
    let rest = &data[9..];
    let Ok(mut d) = formats::decoder_for_name(name, 346, 260) else {
        return;
    };
    let mut b = EventBatch::with_capacity(CameraId::Left, 8 + (data[0] as usize >> 2));
    let cut = (data[0] as usize * 7) % (rest.len() + 1);
    for (k, piece) in [&rest[..cut], &rest[cut..]].into_iter().enumerate() {
        d.begin_packet(tb.wrapping_add(k as u64 * 1_000_000));
        let mut p = piece;
        while !p.is_empty() {
            b.clear();
            let n = d.decode(p, &mut b);
            assert!(n > 0, "no progress on an empty batch");
            assert!(b.events.len() <= b.capacity());
            assert!(b.events.iter().all(|e| e.x < 346 && e.y < 260));
            p = &p[n..];
        }
    }
});
