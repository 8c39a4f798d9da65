//! The event-pixel model (after ESIM, Rebecq, Gehrig, Scaramuzza, CoRL 2018, with the noise
//! models of v2e, Hu, Liu, Delbruck, CVPRW 2021).
//!
//! Each pixel remembers the log irradiance `L_ref` at its last event. Between two renders the
//! log irradiance is interpolated linearly per pixel; every crossing of `L_ref ± C` emits an
//! event at the interpolated crossing time (sub-step timestamps) and moves `L_ref` by `±C`.
//! The ON and OFF thresholds `C` differ per pixel (mismatch, a normal of σ around the nominal)
//! and jitter per event. During the refractory period after an event the pixel's reference
//! still follows the signal, but no event is emitted (the pixel is held in reset). Background
//! activity is a Poisson process per pixel, and a small fraction of hot pixels fire at a high
//! rate. Optional light flicker adds the curvature of the lamp's modulation between renders.

use crate::SimError;
use crate::rng::{Rng, hash2, splitmix64, unit_f64};
use crate::scene::Flicker;

/// Event-sensor parameters. Defaults follow v2e's "clean" DVS settings and published sensor
/// characterisation: contrast thresholds 0.25 (DAVIS346 and Prophesee Gen3/Gen4 sit at
/// 0.15–0.35 in log units), mismatch σ 0.03 (v2e default), refractory 0.5 ms (v2e), background
/// activity 0.2 Hz per pixel, 0.01 % hot pixels at 50 Hz.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct EventConfig {
    /// Nominal ON (brightness increase) threshold, log units (> 0).
    pub threshold_on: f64,
    /// Nominal OFF threshold, log units (> 0).
    pub threshold_off: f64,
    /// Standard deviation of the per-pixel threshold mismatch, log units (≥ 0, below a third of
    /// the smaller threshold).
    pub threshold_mismatch_sigma: f64,
    /// Standard deviation of the per-event threshold jitter, log units (≥ 0).
    pub threshold_jitter_sigma: f64,
    /// Refractory period after an event, microseconds (≥ 0).
    pub refractory_us: f64,
    /// Background activity (leak and shot noise) rate per pixel, Hz (≥ 0).
    pub background_rate_hz: f64,
    /// Fraction of background events with ON polarity, `[0, 1]`.
    pub background_on_fraction: f64,
    /// Fraction of hot pixels, `[0, 1]`.
    pub hot_pixel_fraction: f64,
    /// Event rate of a hot pixel, Hz (≥ 0).
    pub hot_pixel_rate_hz: f64,
    /// Dark-current floor added to the irradiance before the logarithm, in units of the
    /// irradiance of a white surface in daylight (> 0); sets the contrast lost in the dark.
    pub log_eps: f64,
}

impl Default for EventConfig {
    fn default() -> Self {
        EventConfig {
            threshold_on: 0.25,
            threshold_off: 0.25,
            threshold_mismatch_sigma: 0.03,
            threshold_jitter_sigma: 0.01,
            refractory_us: 500.0,
            background_rate_hz: 0.2,
            background_on_fraction: 0.5,
            hot_pixel_fraction: 1e-4,
            hot_pixel_rate_hz: 50.0,
            log_eps: 0.005,
        }
    }
}

impl EventConfig {
    /// Checks every parameter; the error names the parameter and the allowed range.
    pub fn validate(&self) -> Result<(), SimError> {
        let check = |name: &'static str, value: f64, ok: bool, allowed: &str| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(SimError::BadParameter {
                    name,
                    value,
                    allowed: allowed.to_string(),
                })
            }
        };
        let c = self.threshold_on.min(self.threshold_off);
        check(
            "threshold_on",
            self.threshold_on,
            self.threshold_on > 0.0 && self.threshold_on <= 2.0,
            "a contrast threshold in (0, 2] log units",
        )?;
        check(
            "threshold_off",
            self.threshold_off,
            self.threshold_off > 0.0 && self.threshold_off <= 2.0,
            "a contrast threshold in (0, 2] log units",
        )?;
        check(
            "threshold_mismatch_sigma",
            self.threshold_mismatch_sigma,
            self.threshold_mismatch_sigma >= 0.0 && self.threshold_mismatch_sigma <= c / 3.0,
            "a standard deviation in [0, min threshold / 3] log units",
        )?;
        check(
            "threshold_jitter_sigma",
            self.threshold_jitter_sigma,
            self.threshold_jitter_sigma >= 0.0 && self.threshold_jitter_sigma <= c / 3.0,
            "a standard deviation in [0, min threshold / 3] log units",
        )?;
        check(
            "refractory_us",
            self.refractory_us,
            (0.0..=1e6).contains(&self.refractory_us),
            "a refractory period in [0, 1e6] µs",
        )?;
        check(
            "background_rate_hz",
            self.background_rate_hz,
            (0.0..=1e4).contains(&self.background_rate_hz),
            "a rate in [0, 1e4] Hz per pixel",
        )?;
        check(
            "background_on_fraction",
            self.background_on_fraction,
            (0.0..=1.0).contains(&self.background_on_fraction),
            "a fraction in [0, 1]",
        )?;
        check(
            "hot_pixel_fraction",
            self.hot_pixel_fraction,
            (0.0..=1.0).contains(&self.hot_pixel_fraction),
            "a fraction in [0, 1]",
        )?;
        check(
            "hot_pixel_rate_hz",
            self.hot_pixel_rate_hz,
            (0.0..=1e5).contains(&self.hot_pixel_rate_hz),
            "a rate in [0, 1e5] Hz",
        )?;
        check(
            "log_eps",
            self.log_eps,
            self.log_eps > 0.0 && self.log_eps <= 1.0,
            "a dark-current floor in (0, 1]",
        )?;
        Ok(())
    }
}

/// Bins of the per-render histogram of per-pixel log changes: `CHANGE_BIN_WIDTH` log units
/// each, the last one open-ended. Integer counts summed over row bands do not depend on how the
/// rows were split, so the render control stays independent of the thread count.
pub(crate) const CHANGE_BINS: usize = 256;
/// Width of one change bin, log units (the bins cover `[0, 4)`).
pub(crate) const CHANGE_BIN_WIDTH: f32 = 1.0 / 64.0;

/// The `q` quantile of the per-pixel change from the summed histogram `hist`, rounded up to its
/// bin's upper edge (`max` when it falls in the open-ended last bin, or when `q` is 1).
pub(crate) fn change_quantile(hist: &[u32], q: f64, max: f32) -> f32 {
    let total: u64 = hist.iter().map(|&c| c as u64).sum();
    if total == 0 || q >= 1.0 {
        return max;
    }
    let rank = ((q * total as f64).ceil() as u64).max(1);
    let mut cum = 0u64;
    for (b, &c) in hist.iter().enumerate() {
        cum += c as u64;
        if cum >= rank {
            return if b + 1 == hist.len() {
                max
            } else {
                ((b + 1) as f32 * CHANGE_BIN_WIDTH).min(max)
            };
        }
    }
    max
}

/// Bound of the per-crossing threshold jitter in units of its σ: the Irwin–Hall draw of
/// [`PixelBank::crossings`] lies in `[−2√3, 2√3)` (2√3 = 3.4641…), with a margin for rounding.
const JITTER_REACH: f32 = 3.4642;

/// Packs an event relative to its render interval: `(t_rel_us << 40) | (y << 24) | (x << 8) | pol`.
/// Sorting the keys sorts by time, then row, then column: a total order that does not depend on
/// which thread produced an event.
#[inline]
pub(crate) fn key(t_rel_us: u64, x: usize, y: usize, on: bool) -> u64 {
    (t_rel_us << 40) | ((y as u64) << 24) | ((x as u64) << 8) | on as u64
}

/// The state of the pixels of rows `y0..y0 + rows` of one camera (structure of arrays).
#[derive(Debug)]
pub(crate) struct PixelBank {
    width: usize,
    y0: usize,
    l_prev: Vec<f32>,
    l_ref: Vec<f32>,
    c_on: Vec<f32>,
    c_off: Vec<f32>,
    t_last_us: Vec<f64>,
    rng: Vec<u64>,
    next_noise_us: Vec<f64>,
    noise_rate_hz: Vec<f32>,
    /// Scratch: `(time µs, log correction)` breakpoints of the current interval.
    pieces: Vec<(f64, f32)>,
    /// Scratch: four interleaved change histograms.
    hist4: Vec<u32>,
    /// Scratch: the pixels that may fire in the current interval.
    flagged: Vec<u32>,
}

/// Per-interval constants shared by all pixels.
pub(crate) struct Interval<'a> {
    pub t0_us: i64,
    pub t1_us: i64,
    pub config: &'a EventConfig,
    pub flicker: Option<Flicker>,
}

impl PixelBank {
    /// Initial state from the first render `l0` at `t0_us`. Per-pixel randomness comes from
    /// `(seed, camera, pixel)` alone.
    pub fn new(
        width: usize,
        y0: usize,
        l0: &[f32],
        t0_us: i64,
        config: &EventConfig,
        seed: u64,
        camera: u64,
    ) -> PixelBank {
        let n = l0.len();
        let mut bank = PixelBank {
            width,
            y0,
            l_prev: l0.to_vec(),
            l_ref: Vec::with_capacity(n),
            c_on: Vec::with_capacity(n),
            c_off: Vec::with_capacity(n),
            t_last_us: vec![f64::MIN; n],
            rng: Vec::with_capacity(n),
            next_noise_us: Vec::with_capacity(n),
            noise_rate_hz: Vec::with_capacity(n),
            pieces: Vec::new(),
            hist4: Vec::new(),
            flagged: Vec::new(),
        };
        let cam_seed = hash2(seed, 0xE5_1000 + camera);
        for (i, &l) in l0.iter().enumerate() {
            let (x, y) = (i % width, y0 + i / width);
            let mut r = Rng::new(hash2(cam_seed, ((y as u64) << 32) | x as u64));
            let sigma = config.threshold_mismatch_sigma;
            let c_on = (config.threshold_on + sigma * r.normal()).max(0.01);
            let c_off = (config.threshold_off + sigma * r.normal()).max(0.01);
            // A real sensor starts with every pixel somewhere between its last reset and its next
            // event: a random phase, so the first edge does not fire all pixels in lockstep.
            let phase = r.f64();
            bank.l_ref
                .push(l + ((phase - 0.5) * c_on.min(c_off)) as f32);
            bank.c_on.push(c_on as f32);
            bank.c_off.push(c_off as f32);
            let hot = r.chance(config.hot_pixel_fraction);
            let rate = config.background_rate_hz + if hot { config.hot_pixel_rate_hz } else { 0.0 };
            bank.noise_rate_hz.push(rate as f32);
            bank.next_noise_us.push(if rate > 0.0 {
                t0_us as f64 + r.exp(rate) * 1e6
            } else {
                f64::MAX
            });
            bank.rng.push(r.next_u64());
        }
        bank
    }

    /// Emits the events of `(t0, t1]` given the new render `l1` (same layout as the bank) as
    /// keys relative to `t0`, and returns the largest per-pixel change `|l1 − l0|`. The changes
    /// are also counted into `hist` (zeroed here, [`CHANGE_BINS`] long).
    pub fn step(
        &mut self,
        iv: &Interval<'_>,
        l1: &[f32],
        keys: &mut Vec<u64>,
        hist: &mut [u32],
    ) -> f32 {
        hist.fill(0);
        let last_bin = hist.len() - 1;
        let cfg = iv.config;
        let (t0, t1) = (iv.t0_us as f64, iv.t1_us as f64);
        let span = t1 - t0;
        let refractory = cfg.refractory_us;
        let jitter = cfg.threshold_jitter_sigma as f32;
        let on_fraction = cfg.background_on_fraction;
        // Flicker: the renders hold ln(E·k(t)); between them add the part of ln k(t) a straight
        // line misses, on pieces of 1/16 period.
        // Reused between calls (taken out of `self` while the pixels borrow it mutably).
        let mut pieces = std::mem::take(&mut self.pieces);
        pieces.clear();
        match iv.flicker {
            Some(f) if f.amplitude > 0.0 => {
                let g = |t_us: f64| {
                    (1.0 + f.amplitude
                        * (2.0 * std::f64::consts::PI * f.frequency_hz * t_us * 1e-6).sin())
                    .ln()
                };
                let n = ((span * 1e-6 * f.frequency_hz * 16.0).ceil() as usize).max(1);
                let (g0, g1) = (g(t0), g(t1));
                pieces.extend((0..=n).map(|k| {
                    let t = t0 + span * k as f64 / n as f64;
                    let a = (t - t0) / span;
                    (t, (g(t) - (g0 + (g1 - g0) * a)) as f32)
                }));
            }
            _ => pieces.extend([(t0, 0.0), (t1, 0.0)]),
        }
        let mut max_change = 0.0f32;
        let flickering = pieces.len() > 2;
        // Four interleaved histograms: neighbours mostly fall in the same bin, and one counter
        // would chain every increment through a store and a load.
        let bins = hist.len();
        let mut sub = std::mem::take(&mut self.hist4);
        sub.clear();
        sub.resize(4 * bins, 0);
        if flickering {
            let (mut x, mut y) = (0usize, self.y0);
            for (i, &lb) in l1.iter().enumerate() {
                let la = self.l_prev[i];
                let change = (lb - la).abs();
                max_change = max_change.max(change);
                sub[(i & 3) * bins
                    + ((change * (1.0 / CHANGE_BIN_WIDTH)) as usize).min(last_bin)] += 1;
                for w in pieces.windows(2) {
                    let (ta, tb) = (w[0].0, w[1].0);
                    let fa = ((ta - t0) / span) as f32;
                    let fb = ((tb - t0) / span) as f32;
                    let va = la + (lb - la) * fa + w[0].1;
                    let vb = la + (lb - la) * fb + w[1].1;
                    self.crossings(i, x, y, ta, va, tb, vb, t0, refractory, jitter, keys);
                }
                self.noise(i, x, y, t0, t1, on_fraction, keys);
                x += 1;
                if x == self.width {
                    x = 0;
                    y += 1;
                }
            }
        } else {
            // First pass over plain slices (no event state changes): the change statistics
            // and the pixels that may fire, i.e. that can reach a threshold (the early exit of
            // `crossings`) or have background activity due. Most pixels do neither.
            let n = l1.len();
            let mut flagged = std::mem::take(&mut self.flagged);
            flagged.resize(n, 0);
            let mut count = 0usize;
            let reach = JITTER_REACH * jitter;
            let (l_prev, l_ref) = (&self.l_prev[..n], &self.l_ref[..n]);
            let (c_on, c_off) = (&self.c_on[..n], &self.c_off[..n]);
            let next_noise = &self.next_noise_us[..n];
            for i in 0..n {
                let (la, lb) = (l_prev[i], l1[i]);
                let change = (lb - la).abs();
                max_change = max_change.max(change);
                sub[(i & 3) * bins
                    + ((change * (1.0 / CHANGE_BIN_WIDTH)) as usize).min(last_bin)] += 1;
                let on = lb > la;
                let c_min = ((if on { c_on[i] } else { c_off[i] }) - reach).max(0.01);
                let r = l_ref[i];
                let cross = la != lb && !((on && r + c_min > lb) || (!on && r - c_min < lb));
                flagged[count] = i as u32;
                count += (cross || next_noise[i] <= t1) as usize;
            }
            // Second pass: events of the flagged pixels, each pixel's crossings before its
            // background events as before (the order within a render interval is restored by
            // sorting the keys).
            for &i in &flagged[..count] {
                let i = i as usize;
                let (x, y) = (i % self.width, self.y0 + i / self.width);
                let (la, lb) = (self.l_prev[i], l1[i]);
                if la != lb {
                    self.crossings(i, x, y, t0, la, t1, lb, t0, refractory, jitter, keys);
                }
                self.noise(i, x, y, t0, t1, on_fraction, keys);
            }
            self.flagged = flagged;
        }
        self.l_prev.copy_from_slice(l1);
        for (b, h) in hist.iter_mut().enumerate() {
            *h = sub[b] + sub[bins + b] + sub[2 * bins + b] + sub[3 * bins + b];
        }
        self.hist4 = sub;
        self.pieces = pieces;
        max_change
    }

    /// Background activity and hot-pixel events of pixel `i` due by `t1`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn noise(
        &mut self,
        i: usize,
        x: usize,
        y: usize,
        t0: f64,
        t1: f64,
        on_fraction: f64,
        keys: &mut Vec<u64>,
    ) {
        while self.next_noise_us[i] <= t1 {
            let t = self.next_noise_us[i];
            let bits = splitmix64(&mut self.rng[i]);
            let on = unit_f64(bits) < on_fraction;
            keys.push(key(((t - t0).max(0.0)) as u64, x, y, on));
            let u = unit_f64(splitmix64(&mut self.rng[i]));
            self.next_noise_us[i] = t - (1.0 - u).ln() / self.noise_rate_hz[i] as f64 * 1e6;
        }
    }

    /// Level crossings of the straight segment `(ta, va) → (tb, vb)` for pixel `i`.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn crossings(
        &mut self,
        i: usize,
        x: usize,
        y: usize,
        ta: f64,
        va: f32,
        tb: f64,
        vb: f32,
        t0: f64,
        refractory: f64,
        jitter: f32,
        keys: &mut Vec<u64>,
    ) {
        let dv = vb - va;
        if dv == 0.0 {
            return;
        }
        let mut l_ref = self.l_ref[i];
        // Most segments cross nothing: skip them without drawing a jitter when even the
        // smallest threshold the jitter can give (the Irwin–Hall sum below stays within
        // ±2√3 σ) is out of reach.
        {
            let on = dv > 0.0;
            let c = if on { self.c_on[i] } else { self.c_off[i] };
            let c_min = (c - JITTER_REACH * jitter).max(0.01);
            if (on && l_ref + c_min > vb) || (!on && l_ref - c_min < vb) {
                return;
            }
        }
        loop {
            let on = dv > 0.0;
            let c = if on { self.c_on[i] } else { self.c_off[i] };
            let c = if jitter > 0.0 {
                // Jitter per crossing from the pixel's own stream: an Irwin–Hall sum of four
                // 16-bit uniforms, rescaled to unit variance (close to normal within ±3.5σ, and
                // far cheaper than Box–Muller at millions of events per second).
                let b = splitmix64(&mut self.rng[i]);
                let s = (b & 0xFFFF) + ((b >> 16) & 0xFFFF) + ((b >> 32) & 0xFFFF) + (b >> 48);
                let n = (s as f32 * (1.0 / 65536.0) - 2.0) * 1.732_050_8;
                (c + jitter * n).max(0.01)
            } else {
                c
            };
            let level = if on { l_ref + c } else { l_ref - c };
            if (on && level > vb) || (!on && level < vb) {
                break;
            }
            // Crossing time by linear interpolation inside the segment (sub-step timestamps).
            let frac = ((level - va) / dv).clamp(0.0, 1.0) as f64;
            let t = ta + (tb - ta) * frac;
            l_ref = level;
            if t - self.t_last_us[i] >= refractory {
                self.t_last_us[i] = t;
                keys.push(key((t - t0) as u64, x, y, on));
            }
        }
        self.l_ref[i] = l_ref;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> EventConfig {
        EventConfig {
            threshold_mismatch_sigma: 0.0,
            threshold_jitter_sigma: 0.0,
            refractory_us: 0.0,
            background_rate_hz: 0.0,
            hot_pixel_fraction: 0.0,
            ..EventConfig::default()
        }
    }

    fn decode(k: u64) -> (u64, usize, usize, bool) {
        (
            k >> 40,
            ((k >> 24) & 0xFFFF) as usize,
            ((k >> 8) & 0xFFFF) as usize,
            k & 1 == 1,
        )
    }

    #[test]
    fn a_ramp_fires_one_event_per_threshold_at_the_crossing_times() {
        let cfg = quiet();
        let mut bank = PixelBank::new(1, 0, &[0.0], 0, &cfg, 1, 0);
        bank.l_ref[0] = 0.0;
        let mut keys = Vec::new();
        let iv = Interval {
            t0_us: 0,
            t1_us: 1000,
            config: &cfg,
            flicker: None,
        };
        bank.step(&iv, &[1.0], &mut keys, &mut [0; CHANGE_BINS]);
        // 1.0 / 0.25 = 4 crossings at 250, 500, 750, 1000 µs, all ON.
        let ev: Vec<_> = keys.iter().map(|&k| decode(k)).collect();
        assert_eq!(ev.len(), 4, "{ev:?}");
        for (j, e) in ev.iter().enumerate() {
            assert!((e.0 as i64 - 250 * (j as i64 + 1)).abs() <= 1, "{ev:?}");
            assert!(e.3);
        }
        keys.clear();
        let iv = Interval {
            t0_us: 1000,
            t1_us: 2000,
            config: &cfg,
            flicker: None,
        };
        bank.step(&iv, &[0.4], &mut keys, &mut [0; CHANGE_BINS]);
        assert_eq!(keys.len(), 2, "down by 0.6 crosses 0.75 and 0.5");
        assert!(keys.iter().all(|&k| !decode(k).3));
    }

    #[test]
    fn refractory_period_drops_events_that_follow_too_soon() {
        let cfg = EventConfig {
            refractory_us: 300.0,
            ..quiet()
        };
        let mut bank = PixelBank::new(1, 0, &[0.0], 0, &cfg, 1, 0);
        bank.l_ref[0] = 0.0;
        let mut keys = Vec::new();
        bank.step(
            &Interval {
                t0_us: 0,
                t1_us: 1000,
                config: &cfg,
                flicker: None,
            },
            &[2.0],
            &mut keys,
            &mut [0; CHANGE_BINS],
        );
        // Crossings every 125 µs; with 300 µs refractory only every third survives.
        let times: Vec<u64> = keys.iter().map(|&k| decode(k).0).collect();
        assert_eq!(times, vec![125, 500, 875], "{times:?}");
    }

    #[test]
    fn background_activity_has_the_configured_rate() {
        let cfg = EventConfig {
            background_rate_hz: 1.0,
            ..quiet()
        };
        let n = 10_000;
        let mut bank = PixelBank::new(100, 0, &vec![0.0; n], 0, &cfg, 3, 0);
        let mut keys = Vec::new();
        let l = vec![0.0; n];
        for k in 0..10 {
            bank.step(
                &Interval {
                    t0_us: k * 1_000_000,
                    t1_us: (k + 1) * 1_000_000,
                    config: &cfg,
                    flicker: None,
                },
                &l,
                &mut keys,
                &mut [0; CHANGE_BINS],
            );
        }
        let rate = keys.len() as f64 / (n as f64 * 10.0);
        assert!((rate - 1.0).abs() < 0.05, "rate {rate} Hz");
        let on = keys.iter().filter(|&&k| k & 1 == 1).count() as f64 / keys.len() as f64;
        assert!((on - 0.5).abs() < 0.03, "on fraction {on}");
    }

    #[test]
    fn flicker_makes_a_static_scene_fire() {
        let cfg = quiet();
        let mut bank = PixelBank::new(1, 0, &[0.0], 0, &cfg, 1, 0);
        let mut keys = Vec::new();
        // One render per 10 ms: a straight line would see nothing, the 100 Hz lamp does.
        let flicker = Some(Flicker {
            frequency_hz: 100.0,
            amplitude: 0.5,
        });
        for k in 0..10 {
            bank.step(
                &Interval {
                    t0_us: k * 10_000,
                    t1_us: (k + 1) * 10_000,
                    config: &cfg,
                    flicker,
                },
                &[0.0],
                &mut keys,
                &mut [0; CHANGE_BINS],
            );
        }
        assert!(keys.len() >= 40, "{} events", keys.len());
    }

    #[test]
    fn change_quantile_ignores_the_few_largest_changes() {
        let mut hist = [0u32; CHANGE_BINS];
        hist[3] = 990; // changes in [3/64, 4/64)
        hist[100] = 10;
        let q = change_quantile(&hist, 0.99, 1.7);
        assert!((q - 4.0 / 64.0).abs() < 1e-6, "{q}");
        assert_eq!(change_quantile(&hist, 0.995, 1.7), 101.0 / 64.0);
        assert_eq!(change_quantile(&hist, 1.0, 1.7), 1.7);
        hist[CHANGE_BINS - 1] = 1000;
        assert_eq!(change_quantile(&hist, 0.99, 9.0), 9.0);
        assert_eq!(change_quantile(&[0; CHANGE_BINS], 0.99, 0.0), 0.0);
    }

    #[test]
    fn bad_parameters_are_named_with_their_range() {
        let e = EventConfig {
            threshold_on: -0.2,
            ..EventConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("threshold_on") && e.contains("(0, 2]"), "{e}");
        let e = EventConfig {
            refractory_us: f64::NAN,
            ..EventConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("refractory_us"), "{e}");
        assert!(EventConfig::default().validate().is_ok());
    }
}
