//! Health counters shared between a stream, its transport and the synchroniser.

use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// Lock-free counters for one camera stream. Shared by `Arc` between the thread that produces
/// batches, the ring and the synchroniser; read at any time with [`StreamHealth::snapshot`].
#[derive(Debug, Default)]
pub struct StreamHealth {
    events: AtomicU64,
    batches: AtomicU64,
    dropped_batches: AtomicU64,
    dropped_events: AtomicU64,
    decode_errors: AtomicU64,
    gaps: AtomicU64,
    stalls: AtomicU64,
    out_of_order: AtomicU64,
    late_events: AtomicU64,
}

/// A copy of [`StreamHealth`] at one moment.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct HealthSnapshot {
    /// CD events delivered by the source.
    pub events: u64,
    /// Batches delivered by the source.
    pub batches: u64,
    /// Batches dropped because the consumer was late (live overflow policy).
    pub dropped_batches: u64,
    /// CD events inside the dropped batches (or lost on the device side when it says so).
    pub dropped_events: u64,
    /// Corrupt or unknown words and messages skipped by the decoder.
    pub decode_errors: u64,
    /// Discontinuities: sequence-number gaps, device drop reports, USB buffer loss.
    pub gaps: u64,
    /// Windows emitted while this camera had not caught up (stall timeout).
    pub stalls: u64,
    /// Events that arrived earlier in time than one already received (repaired by sorting).
    pub out_of_order: u64,
    /// Events that arrived after their window had been emitted (dropped and counted).
    pub late_events: u64,
}

macro_rules! counter {
    ($add:ident, $field:ident, $doc:literal) => {
        #[doc = $doc]
        #[inline]
        pub fn $add(&self, n: u64) {
            self.$field.fetch_add(n, Relaxed);
        }
    };
}

impl StreamHealth {
    counter!(add_events, events, "Counts delivered CD events.");
    counter!(add_batches, batches, "Counts delivered batches.");
    counter!(
        add_dropped_batches,
        dropped_batches,
        "Counts batches dropped by the transport."
    );
    counter!(
        add_dropped_events,
        dropped_events,
        "Counts CD events lost with dropped batches."
    );
    counter!(
        add_decode_errors,
        decode_errors,
        "Counts corrupt words or messages."
    );
    counter!(add_gaps, gaps, "Counts discontinuities in the stream.");
    counter!(
        add_stalls,
        stalls,
        "Counts windows emitted while this camera lagged."
    );
    counter!(
        add_out_of_order,
        out_of_order,
        "Counts events repaired by sorting."
    );
    counter!(
        add_late_events,
        late_events,
        "Counts events dropped because their window was gone."
    );

    /// Reads all counters (each atomically; the set is not one atomic snapshot).
    pub fn snapshot(&self) -> HealthSnapshot {
        HealthSnapshot {
            events: self.events.load(Relaxed),
            batches: self.batches.load(Relaxed),
            dropped_batches: self.dropped_batches.load(Relaxed),
            dropped_events: self.dropped_events.load(Relaxed),
            decode_errors: self.decode_errors.load(Relaxed),
            gaps: self.gaps.load(Relaxed),
            stalls: self.stalls.load(Relaxed),
            out_of_order: self.out_of_order.load(Relaxed),
            late_events: self.late_events.load(Relaxed),
        }
    }
}

impl HealthSnapshot {
    /// Whether anything was lost or repaired (used to decide whether to warn).
    pub fn has_losses(&self) -> bool {
        self.dropped_batches
            + self.dropped_events
            + self.decode_errors
            + self.gaps
            + self.late_events
            > 0
    }
}
