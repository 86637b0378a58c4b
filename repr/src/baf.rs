//! The background-activity noise filter, event for event the one of dv-processing 2.0
//! (`dv::noise::BackgroundActivityNoiseFilter`).
//!
//! An event is kept when at least one of its 8 neighbours (inside the sensor) fired less than
//! `duration` microseconds before it: `t - t_neighbour < duration`. Every event then records
//! its time at its own pixel, kept or not. As in dv-processing, every pixel starts at time 0,
//! so events earlier than `duration` after time 0 are kept. Events outside the sensor are
//! removed and change nothing.
//!
//! The map has a one-pixel border that never fires, so the 8 lookups need no bounds checks
//! and reduce to one comparison against their maximum.

use crate::{Event, ReprError, Sensor};

/// Events between a neighbourhood's prefetch and its use.
const PREFETCH: usize = 16;

/// Events between an event's prefetch and its use (on prefetched maps).
const EVENTS_AHEAD: usize = 256;

/// Maps larger than this are prefetched (smaller ones stay in L2, where the hints only cost).
const PREFETCH_ABOVE_BYTES: usize = 1 << 20;

/// Border cells: never within any duration of any event.
const BORDER: i64 = i64::MIN / 4;

fn check_duration(duration_us: i64) -> Result<(), ReprError> {
    if (1..=(1 << 40)).contains(&duration_us) {
        Ok(())
    } else {
        Err(ReprError::Parameter {
            name: "duration_us",
            value: duration_us as f64,
            expected: "must be between 1 and 2^40",
        })
    }
}

/// Filter state.
#[derive(Debug, Clone)]
pub struct BackgroundActivityFilter {
    sensor: Sensor,
    duration_us: i64,
    /// (H + 2) x (W + 2) last timestamps.
    map: Vec<i64>,
    stride: usize,
}

impl BackgroundActivityFilter {
    /// A filter for `sensor` with support window `duration_us` (1..=2^40).
    pub fn new(sensor: Sensor, duration_us: i64) -> Result<Self, ReprError> {
        check_duration(duration_us)?;
        let stride = sensor.width as usize + 2;
        let mut f = BackgroundActivityFilter {
            sensor,
            duration_us,
            map: crate::state_vec(BORDER, stride * (sensor.height as usize + 2)),
            stride,
        };
        f.reset();
        Ok(f)
    }

    /// The support window, microseconds.
    #[must_use]
    pub fn duration_us(&self) -> i64 {
        self.duration_us
    }

    /// Changes the support window (the state is kept).
    pub fn set_duration_us(&mut self, duration_us: i64) -> Result<(), ReprError> {
        check_duration(duration_us)?;
        self.duration_us = duration_us;
        Ok(())
    }

    /// Forgets every event (every pixel back at time 0).
    pub fn reset(&mut self) {
        let w = self.sensor.width as usize;
        for row in self
            .map
            .chunks_exact_mut(self.stride)
            .skip(1)
            .take(self.sensor.height as usize)
        {
            row[1..=w].fill(0);
        }
    }

    /// Decides `e` and records it. True: keep.
    #[inline]
    pub fn keep(&mut self, e: &Event) -> bool {
        match self.cell(e) {
            Some(c) => self.keep_at(c, e.t),
            None => false,
        }
    }

    /// The map cell of `e`, `None` outside the sensor.
    #[inline(always)]
    fn cell(&self, e: &Event) -> Option<usize> {
        let (x, y) = (u32::from(e.x), u32::from(e.y));
        (x < self.sensor.width && y < self.sensor.height)
            .then(|| (y as usize + 1) * self.stride + x as usize + 1)
    }

    /// Decides an event at time `t` of map cell `c` (inside the border: `c` comes from
    /// [`Self::cell`]) and records it.
    #[inline(always)]
    fn keep_at(&mut self, c: usize, t: i64) -> bool {
        let s = self.stride;
        debug_assert!(c > s && c + s + 1 < self.map.len());
        let m = self.map.as_mut_ptr();
        // SAFETY: `c` is the cell of a pixel inside the sensor, so its row has a border row
        // above and below and its column a border column left and right: `c - s - 1` and
        // `c + s + 1` lie inside the (H + 2) x (W + 2) map, and so do the 8 cells between.
        #[allow(unsafe_code)]
        unsafe {
            let at = |i: usize| *m.add(i);
            let newest = at(c - s - 1)
                .max(at(c - s))
                .max(at(c - s + 1))
                .max(at(c - 1))
                .max(at(c + 1))
                .max(at(c + s - 1))
                .max(at(c + s))
                .max(at(c + s + 1));
            *m.add(c) = t;
            t - newest < self.duration_us
        }
    }

    /// Decides every event of `events`, writing the verdicts to `keep` (same length) and
    /// returning how many are kept. The first pass of a count-then-copy into a loaned sample.
    pub fn decide(&mut self, events: &[Event], keep: &mut [bool]) -> usize {
        let mut n = 0;
        if self.map.len() * std::mem::size_of::<i64>() > PREFETCH_ABOVE_BYTES {
            for (i, (e, k)) in events.iter().zip(keep.iter_mut()).enumerate() {
                // A large sensor's map is beyond the caches: ask for the three rows of the
                // event PREFETCH places ahead now.
                if let Some(a) = events.get(i + PREFETCH) {
                    self.prefetch(a);
                }
                if i % 4 == 0 {
                    // The event stream itself, further ahead.
                    panoptes_simd::prefetch_l1(events.as_ptr().wrapping_add(i + EVENTS_AHEAD));
                }
                *k = match self.cell(e) {
                    Some(c) => self.keep_at(c, e.t),
                    None => false,
                };
                n += usize::from(*k);
            }
        } else {
            for (e, k) in events.iter().zip(keep.iter_mut()) {
                *k = match self.cell(e) {
                    Some(c) => self.keep_at(c, e.t),
                    None => false,
                };
                n += usize::from(*k);
            }
        }
        n
    }

    /// Hints the cache to load the neighbourhood of `e`'s cell.
    #[inline(always)]
    fn prefetch(&self, e: &Event) {
        let c = (usize::from(e.y) + 1) * self.stride + usize::from(e.x);
        let p = self.map.as_ptr().wrapping_add(c);
        for row in [p.wrapping_sub(self.stride), p, p.wrapping_add(self.stride)] {
            panoptes_simd::prefetch_l1(row);
            panoptes_simd::prefetch_l1(row.wrapping_add(2));
        }
    }

    /// Appends the kept events of `events` to `out` (offline use).
    pub fn filter(&mut self, events: &[Event], out: &mut Vec<Event>) {
        for e in events {
            if self.keep(e) {
                out.push(*e);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filt(w: u32, h: u32, d: i64) -> BackgroundActivityFilter {
        BackgroundActivityFilter::new(Sensor::new(w, h).expect("sensor"), d).expect("filter")
    }

    #[test]
    fn needs_a_recent_neighbour_not_itself() {
        let mut f = filt(5, 5, 100);
        // Pixels start at time 0: an event at t < duration passes (dv-processing's rule).
        assert!(f.keep(&Event::new(50, 2, 2, 1)));
        assert!(
            !f.keep(&Event::new(1000, 2, 2, 1)),
            "own pixel does not support"
        );
        assert!(
            f.keep(&Event::new(1050, 3, 3, 0)),
            "diagonal neighbour 50 us ago"
        );
        assert!(
            !f.keep(&Event::new(1150, 1, 1, 0)),
            "neighbour exactly 100 us ago is too old"
        );
        assert!(!f.keep(&Event::new(1200, 4, 1, 0)), "not a neighbour");
    }

    #[test]
    fn decide_agrees_with_keep_on_small_and_prefetched_maps() {
        // A map in L2 (no prefetch) and one above PREFETCH_ABOVE_BYTES (prefetching loop),
        // random events inside and outside, against `keep` event by event.
        for (w, h) in [(40u32, 30u32), (500, 400)] {
            assert_eq!(
                (w as usize + 2) * (h as usize + 2) * 8 > PREFETCH_ABOVE_BYTES,
                w > 100,
                "the test covers both loops"
            );
            let mut rnd = crate::test_rng(0x2545_f491_4f6c_dd1d);
            let mut t = 0i64;
            let ev: Vec<Event> = (0..20_000)
                .map(|k| {
                    t += rnd(3) as i64;
                    // Runs of neighbours (as an edge) mixed with random pixels.
                    let (x, y) = if k % 4 == 0 {
                        (rnd(w as u64 + 3), rnd(h as u64 + 2))
                    } else {
                        (rnd(8) + 10, rnd(8) + 10)
                    };
                    Event::new(t, x as u16, y as u16, rnd(2) as u8)
                })
                .collect();
            let mut a = filt(w, h, 20);
            let mut b = filt(w, h, 20);
            let mut keep = vec![false; ev.len()];
            let n = a.decide(&ev, &mut keep);
            let want: Vec<bool> = ev.iter().map(|e| b.keep(e)).collect();
            assert_eq!(keep, want);
            assert_eq!(n, want.iter().filter(|&&k| k).count());
            assert!(n > 100 && n < ev.len() - 100, "{n}");
        }
    }

    #[test]
    fn corners_and_outside() {
        let mut f = filt(3, 2, 10);
        assert!(!f.keep(&Event::new(100, 0, 0, 1)));
        assert!(f.keep(&Event::new(105, 1, 1, 1)));
        assert!(f.keep(&Event::new(106, 2, 0, 1)));
        assert!(!f.keep(&Event::new(107, 3, 0, 1)), "outside the sensor");
        let mut keep = [false; 2];
        assert_eq!(
            f.decide(
                &[Event::new(108, 1, 0, 0), Event::new(500, 0, 1, 0)],
                &mut keep
            ),
            1
        );
        assert_eq!(keep, [true, false]);
        assert!(BackgroundActivityFilter::new(Sensor::new(1, 1).expect("sensor"), 0).is_err());
    }
}
