//! The per-event path allocates nothing once the output `Vec` has capacity (style.md §3).

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

use events::{CameraId, Event, Polarity};

static ALLOCS: AtomicUsize = AtomicUsize::new(0);
struct Counting;
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Relaxed);
        // SAFETY: forwards the caller's layout to the system allocator.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: `p` came from `System.alloc` with layout `l`.
        unsafe { System.dealloc(p, l) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let before = ALLOCS.load(Relaxed);
    for _ in 0..10 {
        out.clear();
        map.rectify_events_into(&events, &mut out);
        let _ = map.rectify(100, 100);
    }
    assert_eq!(
        ALLOCS.load(Relaxed),
        before,
        "the steady-state path allocated"
    );
}
