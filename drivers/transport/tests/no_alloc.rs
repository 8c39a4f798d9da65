//! Steady state through ring + synchroniser allocates nothing (the global allocator is per test
//! binary, so this file holds only this test).

use std::sync::Arc;

use crossbeam_utils::sync::Parker;
use events::{CameraId, Event, Polarity, SensorTime, StereoWindow, StreamHealth};
use transport::{Msg, OverflowPolicy, StereoSync, SyncConfig, ring};

#[path = "../../../tests/common/counting_alloc.rs"]
mod counting_alloc;

#[global_allocator]
static GLOBAL: counting_alloc::Counting = counting_alloc::Counting;

#[test]
fn steady_state_ring_and_sync_do_not_allocate() {
    const BATCH: usize = 2048;
    let parker = Parker::new();
    let mut rings: Vec<_> = CameraId::BOTH
        .iter()
        .map(|&id| {
            ring(
                id,
                8,
                BATCH,
                OverflowPolicy::DropOldest,
                Arc::new(StreamHealth::default()),
                parker.unparker().clone(),
            )
        })
        .collect();
    let mut sync = StereoSync::new(SyncConfig::default(), [None, None]);
    let mut win = StereoWindow::with_capacity(1 << 16);
    let mut t = [0i64; 2];
    let mut step = |rings: &mut Vec<(transport::RingProducer, transport::RingConsumer)>,
                    sync: &mut StereoSync,
                    win: &mut StereoWindow| {
        for (k, (p, c)) in rings.iter_mut().enumerate() {
            let mut b = p.take_empty();
            for i in 0..BATCH {
                b.events.push(Event::new(
                    t[k] + i as i64 * 10,
                    (i % 640) as u16,
                    7,
                    Polarity::On,
                ));
            }
            t[k] += BATCH as i64 * 10;
            b.advance_watermark(SensorTime(t[k] - 1));
            p.push(Msg::Batch(b));
            while let Some(Msg::Batch(b)) = c.try_pop() {
                sync.push(&b);
                c.recycle(b);
            }
        }
        while sync.poll(win) {}
    };
    for _ in 0..200 {
        step(&mut rings, &mut sync, &mut win); // warm-up: pools and queues reach their size
    }
    let before = counting_alloc::allocations();
    for _ in 0..500 {
        step(&mut rings, &mut sync, &mut win);
    }
    assert_eq!(
        counting_alloc::allocations(),
        before,
        "a steady-state batch allocated"
    );
    assert!(sync.stats().windows > 50);
}
