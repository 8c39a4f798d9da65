//! Bounded single-producer/single-consumer rings of batches, with recycling.

use std::sync::Arc;
use std::time::Duration;

use crossbeam_queue::ArrayQueue;
use crossbeam_utils::sync::{Parker, Unparker};
use events::{EventBatch, SourceError, StreamHealth};

/// What travels through a ring. End of stream is a value, not a null.
#[derive(Debug)]
pub enum Msg {
    /// Data.
    Batch(EventBatch),
    /// The stream ended normally.
    End,
    /// The stream failed; nothing follows.
    Failed(SourceError),
}

/// What the producer does when the ring is full.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum OverflowPolicy {
    /// Live sources: the oldest queued batch is dropped (and counted) so the newest data gets
    /// through; the producer never blocks.
    DropOldest,
    /// Replay: the producer waits until there is room; nothing is ever lost.
    Block,
}

struct Shared {
    data: ArrayQueue<Msg>,
    free: ArrayQueue<EventBatch>,
    /// Wakes the consumer after a push.
    consumer: Unparker,
    /// Wakes a producer blocked on a full ring after a pop.
    producer: Unparker,
}

/// The sending half, owned by the source's pump thread.
pub struct RingProducer {
    shared: Arc<Shared>,
    parker: Parker,
    policy: OverflowPolicy,
    health: Arc<StreamHealth>,
    batch_capacity: usize,
    camera: events::CameraId,
    allocated: usize,
}

/// The receiving half, owned by the pipeline thread.
pub struct RingConsumer {
    shared: Arc<Shared>,
    last_seq: Option<u64>,
}

/// A ring of `depth` batches for one camera. `consumer` wakes the thread that owns the
/// consumer (several rings may share it). Up to `depth + 2` batches of `batch_capacity` events
/// are allocated over the ring's life and then recycled.
///
/// # Panics
/// If `depth` is 0.
pub fn ring(
    camera: events::CameraId,
    depth: usize,
    batch_capacity: usize,
    policy: OverflowPolicy,
    health: Arc<StreamHealth>,
    consumer: Unparker,
) -> (RingProducer, RingConsumer) {
    assert!(depth > 0, "a ring needs room for at least one batch");
    let parker = Parker::new();
    let shared = Arc::new(Shared {
        data: ArrayQueue::new(depth),
        free: ArrayQueue::new(depth + 2),
        consumer,
        producer: parker.unparker().clone(),
    });
    (
        RingProducer {
            shared: shared.clone(),
            parker,
            policy,
            health,
            batch_capacity,
            camera,
            allocated: 0,
        },
        RingConsumer {
            shared,
            last_seq: None,
        },
    )
}

impl RingProducer {
    /// An empty batch: a recycled one when available, otherwise a new one (only until the
    /// pool of `depth + 2` batches exists; after that it waits for a recycled one, or under
    /// `DropOldest` allocates one more to stay non-blocking, which only happens if the consumer
    /// holds batches back).
    pub fn take_empty(&mut self) -> EventBatch {
        loop {
            if let Some(mut b) = self.shared.free.pop() {
                b.clear();
                return b;
            }
            if self.allocated < self.shared.free.capacity()
                || self.policy == OverflowPolicy::DropOldest
            {
                self.allocated += 1;
                return EventBatch::with_capacity(self.camera, self.batch_capacity);
            }
            self.parker.park_timeout(Duration::from_millis(5));
        }
    }

    /// Publishes a message according to the policy. Under `DropOldest` a full ring loses its
    /// oldest batch, which is counted in the stream's health and recycled; `End`/`Failed` are
    /// never dropped (the producer waits for room for them).
    pub fn push(&mut self, msg: Msg) {
        let terminal = !matches!(msg, Msg::Batch(_));
        let mut msg = msg;
        loop {
            if self.policy == OverflowPolicy::DropOldest && !terminal {
                if let Some(old) = self.shared.data.force_push(msg) {
                    self.drop_message(old);
                }
                break;
            }
            match self.shared.data.push(msg) {
                Ok(()) => break,
                Err(back) => {
                    msg = back;
                    self.shared.consumer.unpark();
                    self.parker.park_timeout(Duration::from_millis(5));
                }
            }
        }
        self.shared.consumer.unpark();
    }

    fn drop_message(&mut self, old: Msg) {
        match old {
            Msg::Batch(b) => {
                self.health.add_dropped_batches(1);
                self.health.add_dropped_events(b.events.len() as u64);
                let _ = self.shared.free.push(b);
            }
            // A terminal message is only ever the last one pushed, so it is never the oldest of a
            // full ring while the producer still pushes; keep it anyway.
            other => {
                let _ = self.shared.data.force_push(other);
            }
        }
    }

    /// The stream's health counters.
    pub fn health(&self) -> &Arc<StreamHealth> {
        &self.health
    }
}

impl RingConsumer {
    /// The next message, if one is queued. A batch whose sequence number does not follow the
    /// previous one (batches were dropped in between) comes with `flags.discontinuity` set.
    pub fn try_pop(&mut self) -> Option<Msg> {
        let msg = self.shared.data.pop()?;
        self.shared.producer.unpark();
        Some(match msg {
            Msg::Batch(mut b) => {
                if self.last_seq.is_some_and(|s| b.seq != s + 1) {
                    b.flags.discontinuity = true;
                }
                self.last_seq = Some(b.seq);
                Msg::Batch(b)
            }
            other => other,
        })
    }

    /// Gives a consumed batch back to the producer for reuse.
    pub fn recycle(&self, batch: EventBatch) {
        let _ = self.shared.free.push(batch);
        self.shared.producer.unpark();
    }

    /// Batches queued now (for depth reports).
    pub fn depth(&self) -> usize {
        self.shared.data.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use events::{CameraId, Event, Polarity};

    fn batch(p: &mut RingProducer, seq: u64, n: usize) -> Msg {
        let mut b = p.take_empty();
        b.seq = seq;
        for i in 0..n {
            b.events.push(Event::new(i as i64, 0, 0, Polarity::On));
        }
        Msg::Batch(b)
    }

    #[test]
    fn live_overflow_drops_oldest_and_counts() {
        let health = Arc::new(StreamHealth::default());
        let parker = Parker::new();
        let (mut p, mut c) = ring(
            CameraId::Left,
            4,
            16,
            OverflowPolicy::DropOldest,
            health.clone(),
            parker.unparker().clone(),
        );
        for seq in 0..10 {
            let m = batch(&mut p, seq, 3);
            p.push(m);
        }
        let snap = health.snapshot();
        assert_eq!(snap.dropped_batches, 6);
        assert_eq!(snap.dropped_events, 18);
        let mut seqs = vec![];
        let mut flags = vec![];
        while let Some(Msg::Batch(b)) = c.try_pop() {
            seqs.push(b.seq);
            flags.push(b.flags.discontinuity);
            c.recycle(b);
        }
        assert_eq!(seqs, vec![6, 7, 8, 9], "the newest batches survive");
        assert_eq!(
            flags,
            vec![false, false, false, false],
            "first pop has no predecessor"
        );
        // The next batch after a drop is flagged.
        for seq in [10, 12] {
            let m = batch(&mut p, seq, 1);
            p.push(m);
        }
        let Some(Msg::Batch(b)) = c.try_pop() else {
            panic!("batch 10 queued")
        };
        assert!(!b.flags.discontinuity);
        let Some(Msg::Batch(b)) = c.try_pop() else {
            panic!("batch 12 queued")
        };
        assert!(b.flags.discontinuity, "seq 11 is missing");
    }

    #[test]
    fn blocking_policy_is_lossless_across_threads() {
        let health = Arc::new(StreamHealth::default());
        let parker = Parker::new();
        let (mut p, mut c) = ring(
            CameraId::Right,
            2,
            8,
            OverflowPolicy::Block,
            health.clone(),
            parker.unparker().clone(),
        );
        let n = 10_000u64;
        let t = std::thread::spawn(move || {
            for seq in 0..n {
                let m = batch(&mut p, seq, (seq % 5) as usize);
                p.push(m);
            }
            p.push(Msg::End);
            p.allocated
        });
        let mut next = 0;
        let mut events = 0;
        loop {
            match c.try_pop() {
                Some(Msg::Batch(b)) => {
                    assert_eq!(b.seq, next);
                    assert!(!b.flags.discontinuity);
                    next += 1;
                    events += b.events.len();
                    c.recycle(b);
                }
                Some(Msg::End) => break,
                Some(Msg::Failed(e)) => panic!("{e}"),
                None => parker.park_timeout(Duration::from_millis(1)),
            }
        }
        let allocated = t.join().expect("producer thread");
        assert_eq!(next, n);
        assert_eq!(events as u64, (0..n).map(|s| s % 5).sum::<u64>());
        assert_eq!(health.snapshot().dropped_batches, 0);
        assert!(
            allocated <= 4,
            "batches are recycled, not allocated per push ({allocated})"
        );
    }
}
