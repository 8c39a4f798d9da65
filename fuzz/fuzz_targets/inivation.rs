//! DAVIS and DVXplorer USB words: any bytes, either family, cut anywhere, small batches.
#![no_main]
use events::{CameraId, EventBatch};
use formats::Decoder;
use formats::inivation::{InivationConfig, InivationDecoder};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Some((&ctl, rest)) = data.split_first() else {
        return;
    };
    let mut cfg = if ctl & 1 == 0 {
        InivationConfig::davis(346, 260)
    } else {
        InivationConfig::dvxplorer(640, 480)
    };
    cfg.swap_xy = ctl & 2 != 0;
    cfg.imu_flip = ctl >> 5;
    let (w, h) = if cfg.swap_xy {
        (cfg.height, cfg.width)
    } else {
        (cfg.width, cfg.height)
    };
    let mut d = InivationDecoder::new(cfg);
    let mut b = EventBatch::with_capacity(CameraId::Left, 8 + (ctl as usize >> 2 & 7));
    let cut = (ctl as usize * 13) % (rest.len() + 1);
    let mut last = b.watermark;
    for piece in [&rest[..cut], &rest[cut..]] {
        let mut p = piece;
        while !p.is_empty() {
            b.clear();
            let n = d.decode(p, &mut b);
            assert!(n > 0, "no progress on an empty batch");
            assert!(b.events.len() <= b.capacity());
            assert!(b.events.iter().all(|e| e.x < w && e.y < h));
            assert!(
                b.imu
                    .iter()
                    .all(|s| s.accel_mps2.iter().all(|a| a.is_finite()))
            );
            assert!(b.watermark >= last || d.resets() > 0);
            last = b.watermark;
            p = &p[n..];
        }
    }
});
