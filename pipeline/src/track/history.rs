//! The trajectory of every processed frame (tracker.md §11), kept compactly and for runs of any
//! length.
//!
//! A frame is one of: a live keyframe (its pose is the tracker's current estimate), a frame
//! defined relative to a live keyframe (`cam_from_world(f) = rel · cam_from_world(ref)`: removed
//! keyframes and probe-rejected frames), or final (its keyframe left the tracker's window, so the
//! pose can no longer change). Relative entries always point at a *live* keyframe (chains are
//! composed when they are created or when their reference is removed), and final entries leave
//! the queue in frame order into a flat list of [`StampedPose`]s (64 bytes per frame), which the
//! runtime may drain ([`History::drain_final`]). So the live part stays bounded by the tracker's
//! window, whatever the run length — the reference's `BUFFER_SIZE` limit does not exist here.

use std::collections::VecDeque;

use super::se3::Se3;

/// One pose of the output trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedPose {
    /// The frame's timestamp (µs, the stamp passed to `Tracker::step`).
    pub t_us: i64,
    /// World ← left camera (the camera's pose in the frame of the first keyframe), metres.
    pub world_from_cam: Se3,
}

#[derive(Clone, Copy, Debug)]
enum Kind {
    /// A live keyframe.
    Key,
    /// `cam_from_world = rel · cam_from_world(reference)`, `reference` a live keyframe.
    Rel { reference: u64, rel: Se3 },
    /// A probe-rejected frame: the previous keyframe's pose until
    /// [`History::interpolate_rejected`] places it between its two neighbouring keyframes.
    Held { reference: u64 },
    /// Final `cam_from_world`.
    Final(Se3),
}

#[derive(Clone, Copy, Debug)]
struct Entry {
    frame: u64,
    t_us: i64,
    kind: Kind,
}

/// Compact per-frame pose history.
#[derive(Clone, Debug, Default)]
pub struct History {
    pending: VecDeque<Entry>,
    finals: Vec<StampedPose>,
    drained: usize,
    frames: u64,
}

impl History {
    /// Empty history.
    pub fn new() -> History {
        History::default()
    }

    /// Frames recorded so far (final, drained and pending).
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Entries whose pose may still change (bounded by the tracker's window).
    pub fn pending_len(&self) -> usize {
        self.pending.len()
    }

    #[cfg(test)]
    fn entry_mut(&mut self, frame: u64) -> Option<&mut Entry> {
        // Recent frames are at the back.
        self.pending.iter_mut().rev().find(|e| e.frame == frame)
    }

    /// Records frame `frame` (the next frame index) as a live keyframe.
    pub fn push_keyframe(&mut self, frame: u64, t_us: i64) {
        self.pending.push_back(Entry {
            frame,
            t_us,
            kind: Kind::Key,
        });
        self.frames = self.frames.max(frame + 1);
    }

    /// Records frame `frame` as `cam_from_world = rel · cam_from_world(reference)`, where
    /// `reference` is an earlier recorded frame (any kind). `fallback` is used when `reference`
    /// is unknown (already drained): it is taken as the reference's final `cam_from_world`.
    pub fn push_relative(
        &mut self,
        frame: u64,
        t_us: i64,
        reference: u64,
        rel: Se3,
        fallback: Se3,
    ) {
        let kind = match self.pending.iter().rev().find(|e| e.frame == reference) {
            Some(e) => match e.kind {
                Kind::Key => Kind::Rel { reference, rel },
                Kind::Rel {
                    reference: r,
                    rel: r2,
                } => Kind::Rel {
                    reference: r,
                    rel: rel * r2,
                },
                Kind::Held { reference: r } => Kind::Rel { reference: r, rel },
                Kind::Final(p) => Kind::Final(rel * p),
            },
            None => Kind::Final(rel * fallback),
        };
        self.pending.push_back(Entry { frame, t_us, kind });
        self.frames = self.frames.max(frame + 1);
        self.flush();
    }

    /// Records a probe-rejected frame (tracker.md §7 step 10): it has the pose of the previous
    /// frame (the reference's `delta = (counter − 2, identity)`) until
    /// [`History::interpolate_rejected`] runs; `fallback` as in [`History::push_relative`].
    pub fn push_rejected(&mut self, frame: u64, t_us: i64, previous: u64, fallback: Se3) {
        let kind = match self.pending.iter().rev().find(|e| e.frame == previous) {
            Some(e) => match e.kind {
                Kind::Key => Kind::Held {
                    reference: previous,
                },
                Kind::Held { reference } => Kind::Held { reference },
                Kind::Rel { reference, rel } => Kind::Rel { reference, rel },
                Kind::Final(p) => Kind::Final(p),
            },
            None => Kind::Final(fallback),
        };
        self.pending.push_back(Entry { frame, t_us, kind });
        self.frames = self.frames.max(frame + 1);
        self.flush();
    }

    /// Places every held (probe-rejected) frame that has a keyframe on both sides at the pose
    /// interpolated in time between them (`Exp(u · Log(T_b T_a⁻¹)) · T_a`), expressed relative to
    /// the earlier keyframe. The reference keeps the previous keyframe's pose (a staircase
    /// during initialisation, off by up to the whole probe gap): **fixed**, since only the
    /// output depends on it.
    pub fn interpolate_rejected(&mut self, live: impl Fn(u64) -> Option<Se3>) {
        let mut prev_key: Option<(usize, u64, i64)> = None;
        for idx in 0..self.pending.len() {
            let e = self.pending[idx];
            if !matches!(e.kind, Kind::Key) {
                continue;
            }
            if let Some((start, a, ta)) = prev_key
                && let (Some(pa), Some(pb)) = (live(a), live(e.frame))
            {
                let xi = (pb * pa.inverse()).log();
                for h in &mut self.pending.range_mut(start + 1..idx) {
                    if let Kind::Held { reference } = h.kind
                        && reference == a
                    {
                        let u = (h.t_us - ta) as f64 / (e.t_us - ta) as f64;
                        let rel = Se3::exp(xi.map(|v| v * u));
                        h.kind = Kind::Rel { reference: a, rel };
                    }
                }
            }
            prev_key = Some((idx, e.frame, e.t_us));
        }
    }

    /// Keyframe `frame` was removed: its pose becomes `rel · cam_from_world(reference)` with
    /// `reference` a live keyframe; entries pointing at `frame` are re-pointed.
    pub fn remove_keyframe(&mut self, frame: u64, reference: u64, rel: Se3) {
        for e in self.pending.iter_mut() {
            match e.kind {
                Kind::Key if e.frame == frame => {
                    e.kind = Kind::Rel { reference, rel };
                }
                Kind::Rel {
                    reference: r,
                    rel: r2,
                } if r == frame => {
                    e.kind = Kind::Rel {
                        reference,
                        rel: r2 * rel,
                    };
                }
                Kind::Held { reference: r } if r == frame => {
                    e.kind = Kind::Rel { reference, rel };
                }
                _ => {}
            }
        }
    }

    /// Keyframe `frame` left the window with final `cam_from_world`; it and every entry relative
    /// to it become final, and final entries at the front move to the final list.
    pub fn retire_keyframe(&mut self, frame: u64, cam_from_world: Se3) {
        for e in self.pending.iter_mut() {
            match e.kind {
                Kind::Key if e.frame == frame => e.kind = Kind::Final(cam_from_world),
                Kind::Rel { reference, rel } if reference == frame => {
                    e.kind = Kind::Final(rel * cam_from_world)
                }
                Kind::Held { reference } if reference == frame => {
                    e.kind = Kind::Final(cam_from_world)
                }
                _ => {}
            }
        }
        self.flush();
    }

    fn flush(&mut self) {
        while let Some(Entry {
            t_us,
            kind: Kind::Final(p),
            ..
        }) = self.pending.front().copied()
        {
            self.finals.push(StampedPose {
                t_us,
                world_from_cam: p.inverse(),
            });
            self.pending.pop_front();
        }
    }

    /// Final poses not yet drained, in frame order.
    pub fn finals(&self) -> &[StampedPose] {
        &self.finals
    }

    /// Moves the final poses out (the runtime writes them and frees the memory); later calls
    /// return only newer ones.
    pub fn drain_final(&mut self, out: &mut Vec<StampedPose>) {
        self.drained += self.finals.len();
        out.append(&mut self.finals);
    }

    /// Every recorded, undrained pose in frame order: final ones, then pending ones resolved with
    /// `live(frame) → cam_from_world` of live keyframes.
    pub fn resolve(&self, live: impl Fn(u64) -> Option<Se3>, out: &mut Vec<StampedPose>) {
        out.extend_from_slice(&self.finals);
        for e in &self.pending {
            let p = match e.kind {
                Kind::Key => live(e.frame),
                Kind::Rel { reference, rel } => live(reference).map(|p| rel * p),
                Kind::Held { reference } => live(reference),
                Kind::Final(p) => Some(p),
            };
            if let Some(p) = p {
                out.push(StampedPose {
                    t_us: e.t_us,
                    world_from_cam: p.inverse(),
                });
            }
        }
    }

    /// `cam_from_world` of a pending frame, resolved with `live`.
    pub fn pose_of(&self, frame: u64, live: impl Fn(u64) -> Option<Se3>) -> Option<Se3> {
        let e = self.pending.iter().rev().find(|e| e.frame == frame)?;
        match e.kind {
            Kind::Key => live(e.frame),
            Kind::Rel { reference, rel } => live(reference).map(|p| rel * p),
            Kind::Held { reference } => live(reference),
            Kind::Final(p) => Some(p),
        }
    }

    #[cfg(test)]
    fn kind_of(&mut self, frame: u64) -> Option<Kind> {
        self.entry_mut(frame).map(|e| e.kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, yaw: f64) -> Se3 {
        Se3::exp([x, 0.1 * x, 0.0, 0.0, yaw, 0.0])
    }

    fn close(a: &Se3, b: &Se3) -> bool {
        let d = (a.inverse() * *b).log();
        d.iter().all(|v| v.abs() < 1e-12)
    }

    #[test]
    fn removed_and_rejected_frames_follow_their_keyframes_and_leave_in_order() {
        let mut h = History::new();
        // Frames 0, 1 keyframes; 2 rejected (rel to 1); 3 keyframe, later removed (rel to 1).
        let mut live = vec![
            (0u64, pose(0.0, 0.0)),
            (1, pose(1.0, 0.1)),
            (3, pose(3.0, 0.3)),
        ];
        h.push_keyframe(0, 0);
        h.push_keyframe(1, 100);
        h.push_rejected(2, 200, 1, Se3::IDENTITY);
        h.push_keyframe(3, 300);
        h.push_keyframe(4, 400);
        live.push((4, pose(4.0, 0.4)));
        let rel3 = live[2].1 * live[1].1.inverse();
        h.remove_keyframe(3, 1, rel3);
        live.remove(2);
        let find = |l: &Vec<(u64, Se3)>, f: u64| l.iter().find(|e| e.0 == f).map(|e| e.1);
        // Keyframe 1 moves: frames 2 and 3 move with it.
        live[1].1 = pose(1.5, 0.2);
        let p1 = live[1].1;
        let mut out = Vec::new();
        h.resolve(|f| find(&live, f), &mut out);
        assert_eq!(out.len(), 5);
        assert!(close(&out[2].world_from_cam, &p1.inverse()));
        assert!(close(&out[3].world_from_cam, &(rel3 * p1).inverse()));
        // Retire 0, then 1: 0..=3 become final, in order; 4 stays pending.
        h.retire_keyframe(0, live[0].1);
        assert_eq!(h.finals().len(), 1);
        h.retire_keyframe(1, p1);
        assert_eq!(h.finals().len(), 4);
        assert_eq!(h.pending_len(), 1);
        assert!(matches!(h.kind_of(4), Some(Kind::Key)));
        let ts: Vec<i64> = h.finals().iter().map(|s| s.t_us).collect();
        assert_eq!(ts, [0, 100, 200, 300]);
        assert!(close(&h.finals()[3].world_from_cam, &(rel3 * p1).inverse()));
        let mut drained = Vec::new();
        h.drain_final(&mut drained);
        assert_eq!(drained.len(), 4);
        assert!(h.finals().is_empty());
    }

    #[test]
    fn pending_stays_bounded_over_a_long_run() {
        let mut h = History::new();
        let mut out = Vec::new();
        for f in 0..100_000u64 {
            h.push_keyframe(f, f as i64 * 100_000);
            if f >= 30 {
                h.retire_keyframe(f - 30, pose(f as f64, 0.0));
            }
            if f % 1000 == 0 {
                h.drain_final(&mut out);
                out.clear();
            }
            assert!(h.pending_len() <= 31);
        }
        assert!(h.finals().len() < 1000);
    }
}
