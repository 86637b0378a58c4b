//! Time surfaces: (2, H, W) f32 [OFF, ON], `exp(-(t_ref - t_last(p, y, x)) / tau)`, 0 where the
//! pixel never fired with that polarity.
//!
//! The state (the last timestamp per pixel and polarity) lives across windows: [`update`]
//! costs one store per event, [`render`] one [`crate::fastexp::exp`] per cell. Timestamps are
//! kept as `i32` microseconds relative to a base that moves forward with time, so rendering is
//! plain 32-bit vector arithmetic (a DAVIS346 surface, 180,000 cells, renders in well under
//! 0.1 ms); ages saturate at 2^30 us (17.9 minutes), where `exp(-age / tau)` is below 1e-7 for
//! any `tau` under one minute. Events later than `t_ref` give 1 (their age is taken as 0).
//!
//! [`update`]: TimeSurface::update
//! [`render`]: TimeSurface::render

use crate::fastexp;
use crate::{Event, ReprError, Sensor, check_len};
use panoptes_simd::Level;

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "aarch64")]
mod neon;

/// A cell that never fired.
const NEVER: i32 = i32::MIN;
/// Relative times stay within (-RANGE, RANGE]; the base moves when a time passes RANGE.
const RANGE: i64 = 1 << 30;

/// Latest timestamps per pixel and polarity.
#[derive(Debug, Clone)]
pub struct TimeSurface {
    sensor: Sensor,
    /// Absolute time of relative time 0, microseconds.
    base_us: i64,
    /// Plane 0 OFF, plane 1 ON: time of the last event relative to `base_us`, or [`NEVER`].
    last: Vec<i32>,
}

impl TimeSurface {
    /// A surface for `sensor` where no pixel has fired.
    #[must_use]
    pub fn new(sensor: Sensor) -> TimeSurface {
        TimeSurface {
            sensor,
            base_us: 0,
            last: vec![NEVER; 2 * sensor.pixels()],
        }
    }

    /// Elements of a rendered surface: 2 x H x W.
    #[must_use]
    pub fn len(&self) -> usize {
        self.last.len()
    }

    /// Always false.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Forgets every event.
    pub fn reset(&mut self) {
        self.last.fill(NEVER);
    }

    /// The time of the last event of polarity `on` at (`x`, `y`), `None` if it never fired
    /// (ages beyond 2^30 us are saturated).
    #[must_use]
    pub fn last_t(&self, on: bool, x: u32, y: u32) -> Option<i64> {
        if x >= self.sensor.width || y >= self.sensor.height {
            return None;
        }
        let i = usize::from(on) * self.sensor.pixels()
            + y as usize * self.sensor.width as usize
            + x as usize;
        let v = self.last[i];
        (v != NEVER).then(|| self.base_us + i64::from(v))
    }

    /// Moves the base so that `t_us` is representable.
    fn rebase_for(&mut self, t_us: i64) {
        if t_us - self.base_us <= RANGE && t_us - self.base_us > -RANGE {
            return;
        }
        let new_base = t_us - RANGE / 2;
        let delta = new_base - self.base_us;
        for v in &mut self.last {
            if *v != NEVER {
                *v = (i64::from(*v) - delta).clamp(-RANGE + 1, RANGE) as i32;
            }
        }
        self.base_us = new_base;
    }

    /// Records `events` (time-ordered).
    #[inline]
    pub fn update(&mut self, events: &[Event]) {
        self.update_at(events, panoptes_simd::selected());
    }

    /// [`Self::update`] with the kernel of `level` (the scalar code where the CPU lacks it).
    pub(crate) fn update_at(&mut self, events: &[Event], level: Level) {
        let Some(last) = events.last() else {
            return;
        };
        self.rebase_for(last.t);
        let plane = self.sensor.pixels();
        let base = self.base_us;
        let (w, h) = (self.sensor.width, self.sensor.height);
        if events[0].t - base > -RANGE {
            // Every time is representable (time-ordered, the last one is after the rebase):
            // no clamp; the two planes are separate slices so the store is a select, not a
            // polarity branch.
            let level = if self.last.len() <= i32::MAX as usize {
                crate::kernel_level(level)
            } else {
                Level::Scalar
            };
            let events = match level {
                #[cfg(target_arch = "x86_64")]
                Level::Avx512 => {
                    let (chunks, rest) = events.as_chunks::<16>();
                    // SAFETY: `kernel_level` checked that this CPU has x86-64-v4 (AVX-512F);
                    // the cell indices fit the kernel's 32-bit lanes (checked above).
                    #[allow(unsafe_code)]
                    unsafe {
                        x86::update(&mut self.last, chunks, base, w, h);
                    }
                    rest
                }
                #[cfg(target_arch = "x86_64")]
                Level::Avx2 => {
                    let (chunks, rest) = events.as_chunks::<8>();
                    // SAFETY: as above, x86-64-v3 (AVX2).
                    #[allow(unsafe_code)]
                    unsafe {
                        avx2::update(&mut self.last, chunks, base, w, h);
                    }
                    rest
                }
                #[cfg(target_arch = "aarch64")]
                Level::Neon => {
                    let (chunks, rest) = events.as_chunks::<4>();
                    // SAFETY: NEON is baseline on aarch64 (and `kernel_level` checked it);
                    // the cell indices fit the kernel's 32-bit lanes.
                    #[allow(unsafe_code)]
                    unsafe {
                        neon::update(&mut self.last, chunks, base, w, h);
                    }
                    rest
                }
                _ => events,
            };
            let (off, on) = self.last.split_at_mut(plane);
            for e in events {
                let (x, y) = (u32::from(e.x), u32::from(e.y));
                if x < w && y < h {
                    let i = y as usize * w as usize + x as usize;
                    let plane = if e.p != 0 { &mut *on } else { &mut *off };
                    if let Some(cell) = plane.get_mut(i) {
                        *cell = (e.t - base) as i32;
                    }
                }
            }
        } else {
            let (off, on) = self.last.split_at_mut(plane);
            for e in events {
                if let Some(i) = self.sensor.index(e) {
                    let plane = if e.p != 0 { &mut *on } else { &mut *off };
                    plane[i] = (e.t - base).clamp(-RANGE + 1, RANGE) as i32;
                }
            }
        }
    }

    /// Writes the surface at reference time `t_ref_us` with decay constant `tau_us` into `out`.
    pub fn render(&mut self, t_ref_us: i64, tau_us: f64, out: &mut [f32]) -> Result<(), ReprError> {
        check_len(self.len(), out.len())?;
        if !(tau_us > 0.0 && tau_us.is_finite()) {
            return Err(ReprError::Parameter {
                name: "tau_us",
                value: tau_us,
                expected: "must be a positive number",
            });
        }
        self.rebase_for(t_ref_us);
        let t_rel = (t_ref_us - self.base_us) as i32;
        let k = (-1.0 / tau_us) as f32;
        for (o, &t) in out.iter_mut().zip(&self.last) {
            // No overflow: t_rel <= RANGE and t >= -RANGE + 1 unless NEVER (masked below).
            let age = t_rel.wrapping_sub(t).max(0) as f32;
            let v = fastexp::exp(age * k);
            *o = if t == NEVER { 0.0 } else { v };
        }
        Ok(())
    }
}

/// The AVX-512 update: 16 events per step, their cells written by one scatter.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::{
        _mm512_add_epi32, _mm512_and_si512, _mm512_cmplt_epu32_mask, _mm512_mask_add_epi32,
        _mm512_mask_i32scatter_epi32, _mm512_mullo_epi32, _mm512_set1_epi32, _mm512_srli_epi32,
        _mm512_sub_epi32, _mm512_test_epi32_mask,
    };

    use crate::Event;

    /// Steps of 16 events between an event prefetch into L1 and its load.
    const EVENTS_AHEAD: usize = 8;
    /// Steps of 16 events between an event prefetch into L2 and its load.
    const EVENTS_AHEAD_L2: usize = 16;

    /// Stores `t - base` (which the caller has checked to fit `i32` for every event) at the
    /// cell (p, y, x) of `last` for every event inside `w` x `h`, in event order (the
    /// scatter writes overlapping lanes from the lowest to the highest, so the latest event
    /// of a cell wins, as in the scalar loop).
    #[target_feature(enable = "avx512f")]
    pub(super) fn update(last: &mut [i32], chunks: &[[Event; 16]], base: i64, w: u32, h: u32) {
        let plane = (w as usize * h as usize) as i32;
        let base = _mm512_set1_epi32(base as i32);
        let (wv, hv) = (_mm512_set1_epi32(w as i32), _mm512_set1_epi32(h as i32));
        let low16 = _mm512_set1_epi32(0xFFFF);
        let byte = _mm512_set1_epi32(0xFF);
        let planev = _mm512_set1_epi32(plane);
        let ptr = last.as_mut_ptr();
        // One step: the cells, times and in-sensor mask of 16 events.
        let decode = |chunk: &[Event; 16]| {
            let [t, xy, p] = crate::fields16(crate::load_events16(chunk));
            let x = _mm512_and_si512(xy, low16);
            let y = _mm512_srli_epi32::<16>(xy);
            let inside = _mm512_cmplt_epu32_mask(x, wv) & _mm512_cmplt_epu32_mask(y, hv);
            let idx = _mm512_add_epi32(_mm512_mullo_epi32(y, wv), x);
            let idx = _mm512_mask_add_epi32(idx, _mm512_test_epi32_mask(p, byte), idx, planev);
            // (t - base) as i32 is the difference of the low 32 bits, wrapping.
            (idx, _mm512_sub_epi32(t, base), inside)
        };
        let Some(first) = chunks.first() else {
            return;
        };
        let mut pending = decode(first);
        for (n, chunk) in chunks.iter().enumerate() {
            // The event stream: into L1 for the steps just ahead, into L2 further ahead (more
            // lines in flight than the L1 fill buffers allow).
            crate::prefetch_events::<false>(chunk.as_ptr(), 16 * EVENTS_AHEAD, 4);
            crate::prefetch_events::<true>(chunk.as_ptr(), 16 * EVENTS_AHEAD_L2, 4);
            // The next step's events are read before this step's scatter.
            let next = chunks.get(n + 1).map(&decode);
            let (idx, rel, inside) = pending;
            // SAFETY: only lanes inside the sensor are written, whose index
            // p * plane + y * w + x is below 2 * w * h = `last.len()` (and fits i32, checked
            // by the caller); `last` is exclusively borrowed.
            #[allow(unsafe_code)]
            unsafe {
                _mm512_mask_i32scatter_epi32::<4>(ptr, inside, idx, rel);
            }
            match next {
                Some(v) => pending = v,
                None => break,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decays_per_polarity_and_zero_where_never() {
        let mut ts = TimeSurface::new(Sensor::new(2, 1).expect("sensor"));
        ts.update(&[
            Event::new(0, 0, 0, 1),
            Event::new(500, 0, 0, 1),
            Event::new(900, 1, 0, 0),
        ]);
        let mut out = vec![0.0; ts.len()];
        ts.render(1000, 1000.0, &mut out).expect("render");
        assert_eq!(out[0], 0.0);
        assert!((out[1] - (-0.1f32).exp()).abs() < 1e-6);
        assert!((out[2] - (-0.5f32).exp()).abs() < 1e-6);
        assert_eq!(out[3], 0.0);
        // Later than t_ref counts as age 0.
        ts.render(400, 1000.0, &mut out).expect("render");
        assert_eq!(out[2], 1.0);
        assert!(ts.render(400, 0.0, &mut out).is_err());
        assert_eq!(ts.last_t(true, 0, 0), Some(500));
        assert_eq!(ts.last_t(false, 0, 0), None);
        ts.reset();
        ts.render(400, 10.0, &mut out).expect("render");
        assert!(out.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn update_keeps_the_latest_event_of_every_cell() {
        // Random events (repeated cells within one 16-event step, both polarities, p values
        // other than 0/1, addresses outside the sensor), checked cell by cell against a plain
        // model: whichever kernel runs on this CPU must give its results.
        let (w, h) = (37u32, 11u32);
        let sensor = Sensor::new(w, h).expect("sensor");
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move |n: u64| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s % n
        };
        let t0 = 1_589_163_147_368_868i64;
        let mut t = t0;
        let events: Vec<Event> = (0..5_003)
            .map(|_| {
                t += rnd(3) as i64;
                let hot = rnd(4) == 0;
                let x = if hot { 3 } else { rnd(u64::from(w) + 3) as u16 };
                let y = if hot { 5 } else { rnd(u64::from(h) + 2) as u16 };
                Event::new(t, x, y, [0, 1, 2, 255][rnd(4) as usize])
            })
            .collect();
        let mut want = vec![None; 2 * sensor.pixels()];
        for e in &events {
            if let Some(i) = sensor.index(e) {
                want[usize::from(e.p != 0) * sensor.pixels() + i] = Some(e.t);
            }
        }
        let levels = [vec![Level::Scalar], crate::test_levels()].concat();
        for (level, piece) in levels
            .iter()
            .flat_map(|l| [events.len(), 16, 7, 100].map(|p| (*l, p)))
        {
            let mut ts = TimeSurface::new(sensor);
            for part in events.chunks(piece) {
                ts.update_at(part, level);
            }
            for on in [false, true] {
                for y in 0..h {
                    for x in 0..w {
                        let i = usize::from(on) * sensor.pixels() + (y * w + x) as usize;
                        assert_eq!(
                            ts.last_t(on, x, y),
                            want[i],
                            "{level}: ({on}, {x}, {y}), {piece}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn epoch_timestamps_and_rebasing_keep_exact_ages() {
        let t0 = 1_589_163_147_368_868i64; // a DAVIS epoch timestamp
        let mut ts = TimeSurface::new(Sensor::new(2, 1).expect("sensor"));
        ts.update(&[Event::new(t0, 0, 0, 1)]);
        let later = t0 + 3 * RANGE + 12_345;
        ts.update(&[Event::new(later, 1, 0, 1)]);
        assert_eq!(ts.last_t(true, 1, 0), Some(later));
        // The old event's age saturates (far beyond any useful tau).
        let mut out = vec![0.0; ts.len()];
        ts.render(later + 1000, 1000.0, &mut out).expect("render");
        assert!((out[3] - (-1.0f32).exp()).abs() < 1e-6);
        assert_eq!(out[2], 0.0);
        // Rendering far in the future without new events rebases too.
        ts.render(later + 5 * RANGE, 1e12, &mut out)
            .expect("render");
        assert!(out[3] > 0.99 && out[3] < 1.0);
    }
}
