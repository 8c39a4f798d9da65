//! One simulated event camera: renders at an adaptive rate and turns renders into events,
//! splitting the sensor into row bands processed by scoped threads.
//!
//! Determinism: render times depend only on the per-render histogram of per-pixel log changes
//! (integer counts summed over bands) and the maximum change (the maximum over bands), neither
//! of which depends on how rows are split; pixel randomness comes from
//! `(seed, camera, pixel)`; events of one render interval are merged in `(t, y, x, polarity)`
//! order. So the event stream is bit-identical for a seed whatever the thread count.

use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Barrier};

use events::{CameraId, Event, Polarity};
use nalgebra::Isometry3;

use crate::esim::{CHANGE_BINS, EventConfig, Interval, PixelBank, change_quantile};
use crate::render::{CameraRays, FrameGeometry, render_rows};
use crate::scene::Scene;
use crate::trajectory::Trajectory;
use crate::{RenderConfig, SimError};

/// Render times are forced onto multiples of this (µs): a chunk of work between thread
/// synchronisations with the caller, and the longest possible render interval.
pub const CHUNK_US: i64 = 10_000;

#[derive(Debug)]
struct Band {
    y0: usize,
    y1: usize,
    bank: Option<PixelBank>,
    geom: FrameGeometry,
    log_l: Vec<f32>,
    scratch_e: Vec<f32>,
    scratch_id: Vec<u32>,
    scratch_hit: Vec<u32>,
    /// This band's histogram of per-pixel log changes of the last render, and the sum over
    /// bands.
    hist: Vec<u32>,
    hist_sum: Vec<u32>,
    keys: Vec<u64>,
    /// End index in `keys` of each render interval of the chunk.
    seg_end: Vec<usize>,
    /// Start time (µs) of each render interval of the chunk.
    seg_t0: Vec<i64>,
    /// The render interval after the chunk (µs), identical in all bands.
    dt_next: i64,
}

/// Everything the band threads read.
struct Shared<'a> {
    scene: &'a Scene,
    trajectory: &'a Trajectory,
    rays: &'a CameraRays,
    cam_left_from_cam: Isometry3<f64>,
    events: &'a EventConfig,
    render: &'a RenderConfig,
    seed: u64,
    camera: u64,
    /// Per band and render parity: the band's max log change (f32 bits).
    slots: Vec<AtomicU32>,
    /// Per band and render parity: the band's change histogram ([`CHANGE_BINS`] counts).
    hist_slots: Vec<AtomicU32>,
    barrier: Barrier,
    bands: usize,
}

impl Shared<'_> {
    fn world_from_cam(&self, t_us: i64) -> Isometry3<f64> {
        self.trajectory.world_from_cam_left(t_us as f64 * 1e-6) * self.cam_left_from_cam
    }

    fn render(&self, band: &mut Band, t_us: i64) {
        let t_s = t_us as f64 * 1e-6;
        let flicker = self.scene.lighting.flicker.map_or(1.0, |f| {
            (1.0 + f.amplitude * (2.0 * std::f64::consts::PI * f.frequency_hz * t_s).sin()) as f32
        });
        let rows = band.y0.saturating_sub(1)..(band.y1 + 1).min(self.rays.height());
        band.geom.prepare(
            self.scene,
            self.rays,
            &self.world_from_cam(t_us),
            t_s,
            flicker,
            rows,
        );
        render_rows(
            &band.geom,
            self.scene,
            self.rays,
            band.y0,
            band.y1,
            self.events.log_eps as f32,
            &mut band.log_l,
            &mut band.scratch_e,
            &mut band.scratch_id,
            &mut band.scratch_hit,
            crate::render::simd_enabled(),
        );
    }

    /// Next render interval from the last one and its per-pixel log change (the configured
    /// quantile over the sensor).
    fn next_dt(&self, dt_us: i64, max_change: f32) -> i64 {
        let r = self.render;
        let wanted = if max_change > 0.0 {
            (dt_us as f64 * r.max_log_change / max_change as f64).min(2.0 * dt_us as f64)
        } else {
            2.0 * dt_us as f64
        };
        (wanted.round() as i64).clamp(r.min_interval_us, r.max_interval_us)
    }

    fn run_band(&self, index: usize, band: &mut Band, t_start: i64, dt_start: i64, t_end: i64) {
        band.keys.clear();
        band.seg_end.clear();
        band.seg_t0.clear();
        if band.bank.is_none() {
            self.render(band, t_start);
            band.bank = Some(PixelBank::new(
                self.rays.width(),
                band.y0,
                &band.log_l,
                t_start,
                self.events,
                self.seed,
                self.camera,
            ));
        }
        let (mut t, mut dt, mut parity) = (t_start, dt_start, 0usize);
        while t < t_end {
            let t1 = (t + dt).min(t_end);
            self.render(band, t1);
            let iv = Interval {
                t0_us: t,
                t1_us: t1,
                config: self.events,
                flicker: self.scene.lighting.flicker,
            };
            let bank = band.bank.as_mut().expect("bank created above");
            let seg_start = band.keys.len();
            let change = bank.step(&iv, &band.log_l, &mut band.keys, &mut band.hist);
            band.keys[seg_start..].sort_unstable();
            band.seg_end.push(band.keys.len());
            band.seg_t0.push(t);
            let slot = parity * self.bands + index;
            self.slots[slot].store(change.to_bits(), Ordering::Relaxed);
            if self.bands > 1 {
                for (a, &c) in self.hist_slots[slot * CHANGE_BINS..(slot + 1) * CHANGE_BINS]
                    .iter()
                    .zip(&band.hist)
                {
                    a.store(c, Ordering::Relaxed);
                }
            }
            // The barrier orders the stores above before the loads below in every band.
            self.barrier.wait();
            let max_change = (0..self.bands)
                .map(|b| {
                    f32::from_bits(self.slots[parity * self.bands + b].load(Ordering::Relaxed))
                })
                .fold(0.0f32, f32::max);
            let hist = if self.bands > 1 {
                band.hist_sum.fill(0);
                for b in 0..self.bands {
                    let s = (parity * self.bands + b) * CHANGE_BINS;
                    for (h, a) in band
                        .hist_sum
                        .iter_mut()
                        .zip(&self.hist_slots[s..s + CHANGE_BINS])
                    {
                        *h += a.load(Ordering::Relaxed);
                    }
                }
                &band.hist_sum
            } else {
                &band.hist
            };
            let change = change_quantile(hist, self.render.change_quantile, max_change);
            // A forced cut at the chunk end says nothing about the motion: keep the old rate.
            if t1 - t == dt {
                dt = self.next_dt(dt, change);
            }
            t = t1;
            parity ^= 1;
        }
        band.dt_next = dt;
    }
}

/// One camera of the simulated rig, producing its time-ordered event stream chunk by chunk.
#[derive(Debug)]
pub struct CameraSim {
    camera: CameraId,
    scene: Arc<Scene>,
    trajectory: Arc<Trajectory>,
    rays: Arc<CameraRays>,
    cam_left_from_cam: Isometry3<f64>,
    events: EventConfig,
    render: RenderConfig,
    seed: u64,
    bands: Vec<Band>,
    t_us: i64,
    dt_us: i64,
    end_us: i64,
    renders: u64,
}

impl CameraSim {
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        camera: CameraId,
        scene: Arc<Scene>,
        trajectory: Arc<Trajectory>,
        rays: Arc<CameraRays>,
        cam_left_from_cam: Isometry3<f64>,
        events: EventConfig,
        render: RenderConfig,
        seed: u64,
        end_us: i64,
        threads: usize,
    ) -> Result<CameraSim, SimError> {
        if threads == 0 || threads > 256 {
            return Err(SimError::BadParameter {
                name: "threads",
                value: threads as f64,
                allowed: "1..=256 threads per camera".into(),
            });
        }
        let h = rays.height();
        let n = threads.min(h);
        let bands = (0..n)
            .map(|b| {
                let (y0, y1) = (b * h / n, (b + 1) * h / n);
                Band {
                    y0,
                    y1,
                    bank: None,
                    geom: FrameGeometry::default(),
                    log_l: vec![0.0; (y1 - y0) * rays.width()],
                    scratch_e: Vec::new(),
                    scratch_id: Vec::new(),
                    scratch_hit: Vec::new(),
                    hist: vec![0; CHANGE_BINS],
                    hist_sum: vec![0; CHANGE_BINS],
                    keys: Vec::new(),
                    seg_end: Vec::new(),
                    seg_t0: Vec::new(),
                    dt_next: render.min_interval_us,
                }
            })
            .collect();
        Ok(CameraSim {
            camera,
            scene,
            trajectory,
            rays,
            cam_left_from_cam,
            events,
            render,
            seed,
            bands,
            t_us: 0,
            dt_us: render.min_interval_us,
            end_us,
            renders: 0,
        })
    }

    /// Which camera this is.
    pub fn camera(&self) -> CameraId {
        self.camera
    }

    /// Simulated time reached, µs: every event before it has been returned.
    pub fn time_us(&self) -> i64 {
        self.t_us
    }

    /// End of the simulation, µs.
    pub fn end_us(&self) -> i64 {
        self.end_us
    }

    /// Number of renders so far (for the benchmark).
    pub fn renders(&self) -> u64 {
        self.renders
    }

    /// Simulates up to the next multiple of [`CHUNK_US`] (or the end) and appends the events of
    /// that span to `out` in `(t, y, x, polarity)` order. Returns the new watermark (every later
    /// event has `t ≥` it), or `None` once the end was reached before the call.
    pub fn next_chunk(&mut self, out: &mut Vec<Event>) -> Option<i64> {
        if self.t_us >= self.end_us {
            return None;
        }
        let t_end = ((self.t_us / CHUNK_US + 1) * CHUNK_US).min(self.end_us);
        let n = self.bands.len();
        let shared = Shared {
            scene: &self.scene,
            trajectory: &self.trajectory,
            rays: &self.rays,
            cam_left_from_cam: self.cam_left_from_cam,
            events: &self.events,
            render: &self.render,
            seed: self.seed,
            camera: self.camera.index() as u64,
            slots: (0..2 * n).map(|_| AtomicU32::new(0)).collect(),
            hist_slots: if n > 1 {
                (0..2 * n * CHANGE_BINS)
                    .map(|_| AtomicU32::new(0))
                    .collect()
            } else {
                Vec::new()
            },
            barrier: Barrier::new(n),
            bands: n,
        };
        let (t0, dt0) = (self.t_us, self.dt_us);
        std::thread::scope(|s| {
            let (first, rest) = self.bands.split_first_mut().expect("at least one band");
            for (k, band) in rest.iter_mut().enumerate() {
                let shared = &shared;
                s.spawn(move || shared.run_band(k + 1, band, t0, dt0, t_end));
            }
            shared.run_band(0, first, t0, dt0, t_end);
        });
        self.renders += self.bands[0].seg_t0.len() as u64;
        self.t_us = t_end;
        self.dt_us = self.bands[0].dt_next;
        self.merge_into(out);
        Some(t_end)
    }

    /// k-way merge of the bands' sorted segments, render interval by render interval.
    fn merge_into(&self, out: &mut Vec<Event>) {
        let segments = self.bands[0].seg_t0.len();
        let mut heads: Vec<usize> = vec![0; self.bands.len()];
        for s in 0..segments {
            let t0 = self.bands[0].seg_t0[s];
            loop {
                let mut best: Option<(usize, u64)> = None;
                for (b, band) in self.bands.iter().enumerate() {
                    if heads[b] < band.seg_end[s] {
                        let k = band.keys[heads[b]];
                        if best.is_none_or(|(_, bk)| k < bk) {
                            best = Some((b, k));
                        }
                    }
                }
                let Some((b, k)) = best else { break };
                heads[b] += 1;
                out.push(Event::new(
                    t0 + (k >> 40) as i64,
                    ((k >> 8) & 0xFFFF) as u16,
                    ((k >> 24) & 0xFFFF) as u16,
                    if k & 1 == 1 {
                        Polarity::On
                    } else {
                        Polarity::Off
                    },
                ));
            }
        }
    }
}
