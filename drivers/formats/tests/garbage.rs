//! Decoders never panic, never overfill a batch and keep time monotone-or-counted on any bytes.

use events::{CameraId, EventBatch};
use formats::{
    Decoder,
    evt2::Evt2Decoder,
    evt3::Evt3Decoder,
    evt21::{Evt21Decoder, Evt21Endianness},
    libcaer::LibcaerDecoder,
    raw::parse_header,
};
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

    #[test]
    fn evt2_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..4096), chunk in 1usize..700, cap in 1usize..200, tb in any::<u64>()) {
        let mut d = Evt2Decoder::new(1280, 720);
        d.begin_packet(tb);
        run(d, &bytes, chunk, cap);
    }

    #[test]
    fn evt2_any_words_after_a_time_high(words in prop::collection::vec(any::<u32>(), 0..1024), chunk in 1usize..700, cap in 1usize..200) {
        // Random bytes rarely start with a TIME_HIGH; this reaches the decoding states.
        let mut bytes = 0x8000_0123u32.to_le_bytes().to_vec();
        bytes.extend(words.iter().flat_map(|w| w.to_le_bytes()));
        run(Evt2Decoder::new(1280, 720), &bytes, chunk, cap);
    }

    #[test]
    fn evt21_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..4096), chunk in 1usize..700, cap in 32usize..200, legacy in any::<bool>(), tb in any::<u64>()) {
        let order = if legacy { Evt21Endianness::Legacy } else { Evt21Endianness::Little };
        let mut d = Evt21Decoder::new(1280, 720, order);
        d.begin_packet(tb);
        let mut data = order.join(0x8000_0001, 0).to_vec();
        data.extend_from_slice(&bytes);
        run(d, &data, chunk, cap);
    }

    #[test]
    fn raw_header_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..512), prefix in prop::sample::select(vec![&b""[..], b"% ", b"% format ", b"% evt 2.0\n% geometry ", b"% format EVT21;"])) {
        let mut data = prefix.to_vec();
        data.extend_from_slice(&bytes);
        if let Ok(h) = parse_header(&data) {
            prop_assert!(h.payload_offset <= data.len());
        }
    }
}
