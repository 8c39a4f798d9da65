//! The per-event path allocates nothing once the output `Vec` has capacity (style.md §3).

use std::path::Path;

use events::{CameraId, Event, Polarity};

#[path = "../../tests/common/counting_alloc.rs"]
mod counting_alloc;

#[global_allocator]
static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;

#[test]
fn rectify_events_into_does_not_allocate() {
    let rig = calib::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/calib/esvo2/zurich_city_04_a"),
    )
    .unwrap();
    let map = calib::RectifyMap::new(&rig, CameraId::Left);
    let events: Vec<Event> = (0..10_000)
        .map(|i| Event::new(i, (i * 7 % 700) as u16, (i * 13 % 500) as u16, Polarity::On))
        .collect();
    let mut out = Vec::with_capacity(events.len());
    let dropped = map.rectify_events_into(&events, &mut out);
    assert!(
        dropped > 0 && dropped < events.len(),
        "events outside 640x480 and the border are dropped"
    );
    assert_eq!(out.len() + dropped, events.len());
    let before = counting_alloc::allocations();
    for _ in 0..10 {
        out.clear();
        map.rectify_events_into(&events, &mut out);
        let _ = map.rectify(100, 100);
    }
    assert_eq!(
        counting_alloc::allocations(),
        before,
        "the steady-state path allocated"
    );
}
