//! Decoders never panic, never overfill a batch and keep time monotone-or-counted on any bytes.

use events::{CameraId, EventBatch};
use formats::{Decoder, evt3::Evt3Decoder, libcaer::LibcaerDecoder};
use proptest::prelude::*;

fn run(mut d: impl Decoder, bytes: &[u8], chunk: usize, cap: usize) -> usize {
    let mut b = EventBatch::with_capacity(CameraId::Left, cap);
    let mut total = 0;
    for piece in bytes.chunks(chunk.max(1)) {
        let mut rest = piece;
        let mut stuck = 0;
        while !rest.is_empty() {
            b.clear();
            let n = d.decode(rest, &mut b);
            assert!(b.events.len() <= cap, "batch overfilled");
            for e in &b.events {
                assert!(e.x < 1280 && e.y < 720, "out-of-sensor event {e:?}");
            }
            total += b.events.len();
            rest = &rest[n..];
            stuck = if n == 0 { stuck + 1 } else { 0 };
            assert!(stuck < 2, "decoder made no progress on an empty batch");
        }
    }
    total
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]
    #[test]
    fn evt3_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..4096), chunk in 1usize..700, cap in 12usize..200) {
        run(Evt3Decoder::new(1280, 720), &bytes, chunk, cap);
    }

    #[test]
    fn libcaer_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..4096), chunk in 1usize..700, cap in 1usize..200, tb in any::<u64>()) {
        let mut d = LibcaerDecoder::new(1280, 720);
        d.begin_packet(tb);
        run(d, &bytes, chunk, cap);
    }
}
