//! Round trips through the iniVation (DAVIS, DVXplorer), libcaer_cmp, mono and ROS 1
//! EventArray encoders, in any chunking and batch size; garbage never panics.
use events::{CameraId, Event, EventBatch, Polarity, TriggerEvent};
use formats::Decoder;
use formats::inivation::{Family, InivationConfig, InivationDecoder, InivationEncoder};
use proptest::prelude::*;

fn arb_events(w: u16, h: u16, span: i64) -> impl Strategy<Value = Vec<Event>> {
    prop::collection::vec((0..span, 0..w, 0..h, any::<bool>()), 1..300).prop_map(|mut v| {
        v.sort_by_key(|e| e.0);
        v.into_iter()
            .map(|(t, x, y, p)| Event::new(t, x, y, if p { Polarity::On } else { Polarity::Off }))
            .collect()
    })
}

fn decode(d: &mut dyn Decoder, bytes: &[u8], chunk: usize, cap: usize) -> EventBatch {
    let mut all = EventBatch::with_capacity(CameraId::Left, 1 << 12);
    let mut b = EventBatch::with_capacity(CameraId::Left, cap);
    for piece in bytes.chunks(chunk.max(1)) {
        let mut p = piece;
        while !p.is_empty() {
            b.clear();
            let n = d.decode(p, &mut b);
            assert!(n > 0 || !b.events.is_empty(), "no progress");
            all.events.extend_from_slice(&b.events);
            all.triggers.extend_from_slice(&b.triggers);
            p = &p[n..];
        }
    }
    all
}

proptest! {
    #[test]
    fn davis_and_dvxplorer_round_trip(
        evs in arb_events(640, 480, 1 << 33),
        dvx in any::<bool>(),
        chunk in 1usize..200,
        cap in 8usize..64,
    ) {
        let family = if dvx { Family::Dvxplorer } else { Family::Davis };
        let mut enc = InivationEncoder::new(family);
        let mut bytes = Vec::new();
        enc.encode(&evs, &mut bytes);
        let cfg = InivationConfig { family, ..InivationConfig::davis(640, 480) };
        let mut d = InivationDecoder::new(cfg);
        let got = decode(&mut d, &bytes, chunk, cap);
        prop_assert_eq!(got.events, evs);
        prop_assert_eq!(d.errors(), 0);
    }

    #[test]
    fn davis_triggers_round_trip(times in prop::collection::vec(0i64..1 << 32, 1..50)) {
        let mut times = times;
        times.sort();
        let trig: Vec<TriggerEvent> = times.iter().enumerate()
            .map(|(i, &t)| TriggerEvent { t, channel: (i % 3) as u8, rising: i % 2 == 0 || i % 3 == 1 })
            .collect();
        let mut enc = InivationEncoder::new(Family::Davis);
        let mut bytes = Vec::new();
        for t in &trig { enc.encode_trigger(t, &mut bytes); }
        let mut d = InivationDecoder::new(InivationConfig::davis(346, 260));
        prop_assert_eq!(decode(&mut d, &bytes, 64, 16).triggers, trig);
    }

    #[test]
    fn libcaer_cmp_round_trip(evs in arb_events(346, 260, 1 << 24), chunk in 1usize..200, cap in 8usize..64) {
        let t0 = 1_700_000_000_000_000i64;
        let evs: Vec<Event> = evs.into_iter().map(|e| Event { t: e.t + t0, ..e }).collect();
        let mut bytes = Vec::new();
        let tb = formats::libcaer_cmp::encode_packet(&evs, &mut bytes);
        let mut d = formats::libcaer_cmp::LibcaerCmpDecoder::new(346, 260);
        d.begin_packet(tb);
        prop_assert_eq!(decode(&mut d, &bytes, chunk, cap).events, evs);
    }

    #[test]
    fn mono_and_event_array_round_trip(evs in arb_events(1280, 720, 4_000_000), chunk in 1usize..200) {
        use formats::legacy::{RecordDecoder, RecordKind, encode_event_array, encode_mono};
        let mut bytes = Vec::new();
        let tb = encode_mono(&evs, &mut bytes);
        let mut d = RecordDecoder::new(RecordKind::Mono, 1280, 720);
        d.begin_packet(tb);
        prop_assert_eq!(decode(&mut d, &bytes, chunk, 8).events, evs.clone());
        bytes.clear();
        encode_event_array(&evs, &mut bytes);
        let mut d = RecordDecoder::new(RecordKind::EventArray, 1280, 720);
        prop_assert_eq!(decode(&mut d, &bytes, chunk, 8).events, evs);
    }

    #[test]
    fn garbage_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..2000), chunk in 1usize..100) {
        let mut ds: Vec<Box<dyn Decoder>> = vec![
            Box::new(InivationDecoder::new(InivationConfig::davis(346, 260))),
            Box::new(InivationDecoder::new(InivationConfig::dvxplorer(640, 480))),
            Box::new(formats::libcaer_cmp::LibcaerCmpDecoder::new(346, 260)),
            Box::new(formats::dat::DatDecoder::new(1280, 720, 2)),
        ];
        for name in ["mono", "trigger", "event_array"] {
            ds.push(formats::decoder_for_name(name, 640, 480).expect("known"));
        }
        for d in ds.iter_mut() {
            d.begin_packet(7);
            let got = decode(d.as_mut(), &bytes, chunk, 8);
            prop_assert!(got.events.iter().all(|e| e.x < 1280 && e.y < 720));
        }
        let _ = formats::dat::parse_dat_header(&bytes);
    }
}
