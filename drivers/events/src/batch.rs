//! Reusable batches: the unit that travels through the rings.

use crate::{CameraId, Event, HostTime, ImuSample, SensorTime, TriggerEvent};

/// Facts about a batch that downstream code must not miss.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct BatchFlags {
    /// Data was lost between the previous batch of this camera and this one (ring overflow, USB
    /// buffer drop, a gap in the message sequence).
    pub discontinuity: bool,
}

/// A run of consecutive events of one camera, with everything else the stream carried in the
/// same span of time. Allocated once with a capacity and then reused: [`EventBatch::clear`] keeps
/// the allocations, producers stop filling at [`EventBatch::is_full`].
#[derive(Clone, Debug)]
pub struct EventBatch {
    /// Which camera produced the batch.
    pub camera: CameraId,
    /// CD events in stream order (non-decreasing `t` for a well-behaved stream).
    pub events: Vec<Event>,
    /// External trigger edges in stream order.
    pub triggers: Vec<TriggerEvent>,
    /// IMU samples in stream order.
    pub imu: Vec<ImuSample>,
    /// Every event of this camera that is still to come has `t >= watermark`: the stream is
    /// complete up to here. At least the time of the last event; larger when the stream reported
    /// time passing without events (an EVT3 TIME_HIGH word, an empty message).
    pub watermark: SensorTime,
    /// Per-camera batch counter, starting at 0 for the first batch after start.
    pub seq: u64,
    /// Host wall-clock time at which the data arrived (the message stamp for recordings).
    pub host_time: HostTime,
    /// Loss and ordering facts.
    pub flags: BatchFlags,
    capacity: usize,
}

impl EventBatch {
    /// A batch that holds up to `capacity` CD events without reallocating.
    pub fn with_capacity(camera: CameraId, capacity: usize) -> EventBatch {
        EventBatch {
            camera,
            events: Vec::with_capacity(capacity),
            triggers: Vec::with_capacity(64),
            imu: Vec::with_capacity(64),
            watermark: SensorTime::MIN,
            seq: 0,
            host_time: HostTime(0),
            flags: BatchFlags::default(),
            capacity,
        }
    }

    /// Empties the batch, keeping its allocations. The watermark is kept: it only moves forward.
    pub fn clear(&mut self) {
        self.events.clear();
        self.triggers.clear();
        self.imu.clear();
        self.flags = BatchFlags::default();
    }

    /// The CD-event capacity the batch was made with.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Room left before [`EventBatch::is_full`].
    pub fn remaining(&self) -> usize {
        self.capacity.saturating_sub(self.events.len())
    }

    /// Whether the batch holds `capacity` CD events (producers publish it then).
    pub fn is_full(&self) -> bool {
        self.events.len() >= self.capacity
    }

    /// Whether no CD event, trigger or IMU sample is held.
    pub fn is_empty(&self) -> bool {
        self.events.is_empty() && self.triggers.is_empty() && self.imu.is_empty()
    }

    /// Raises the watermark to `t` (never lowers it).
    #[inline]
    pub fn advance_watermark(&mut self, t: SensorTime) {
        if t > self.watermark {
            self.watermark = t;
        }
    }

    /// Time of the first and last CD event, if any.
    pub fn time_span(&self) -> Option<(SensorTime, SensorTime)> {
        Some((
            SensorTime(self.events.first()?.t),
            SensorTime(self.events.last()?.t),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Polarity;

    #[test]
    fn clear_keeps_capacity_and_watermark() {
        let mut b = EventBatch::with_capacity(CameraId::Left, 4);
        let ptr = b.events.as_ptr();
        for i in 0..4 {
            b.events.push(Event::new(i, 0, 0, Polarity::On));
        }
        b.advance_watermark(SensorTime(3));
        assert!(b.is_full());
        b.clear();
        assert!(b.is_empty());
        assert_eq!(b.events.as_ptr(), ptr, "clear must not reallocate");
        assert_eq!(b.watermark, SensorTime(3));
        b.advance_watermark(SensorTime(1));
        assert_eq!(b.watermark, SensorTime(3), "watermark never goes back");
    }
}
