//! A synchronised stereo window: what the pipeline consumes once per tick.

use crate::{CameraId, Event, TickWindow, TriggerEvent};

/// Conditions of one window that downstream code and the user must know about.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct WindowFlags {
    /// Per camera (index by [`CameraId::index`]): emitted before this camera caught up with the
    /// window end (stall timeout). Its events in the window may be incomplete.
    pub stalled: [bool; 2],
    /// Per camera: the stream had ended (or the source has no such camera) before the window end.
    pub ended: [bool; 2],
    /// Per camera: data was lost inside the window (a batch flagged with a discontinuity).
    pub discontinuity: [bool; 2],
}

impl WindowFlags {
    /// Whether both cameras delivered complete data for the window.
    pub fn is_complete(&self) -> bool {
        !(self.stalled.iter().any(|&s| s) || self.discontinuity.iter().any(|&s| s))
    }
}

/// Events of both cameras in one tick `[window.start, window.end)` of left-camera sensor time.
/// Right-camera times are already mapped onto the left clock. Buffers are reused between ticks.
#[derive(Clone, Debug)]
pub struct StereoWindow {
    /// Tick number, 0 for the first window of the stream.
    pub index: u64,
    /// The span of sensor time.
    pub window: TickWindow,
    /// CD events per camera, time-sorted (index by [`CameraId::index`]).
    pub events: [Vec<Event>; 2],
    /// Trigger edges per camera.
    pub triggers: [Vec<TriggerEvent>; 2],
    /// What was unusual about the window.
    pub flags: WindowFlags,
}

impl StereoWindow {
    /// An empty window whose event buffers can hold `capacity` events per camera before growing.
    pub fn with_capacity(capacity: usize) -> StereoWindow {
        StereoWindow {
            index: 0,
            window: TickWindow {
                start: crate::SensorTime(0),
                end: crate::SensorTime(0),
            },
            events: [Vec::with_capacity(capacity), Vec::with_capacity(capacity)],
            triggers: [Vec::new(), Vec::new()],
            flags: WindowFlags::default(),
        }
    }

    /// The events of one camera.
    pub fn camera(&self, id: CameraId) -> &[Event] {
        &self.events[id.index()]
    }

    /// Empties the buffers, keeping their allocations.
    pub fn clear(&mut self) {
        for v in &mut self.events {
            v.clear();
        }
        for v in &mut self.triggers {
            v.clear();
        }
        self.flags = WindowFlags::default();
    }
}
