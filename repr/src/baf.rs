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

/// Border cells: never within any duration of any event.
const BORDER: i64 = i64::MIN / 4;

fn check_duration(duration_us: i64) -> Result<(), ReprError> {
    if (1..=(1 << 40)).contains(&duration_us) {
        Ok(())
    } else {
        Err(ReprError::Parameter {
            name: "duration_us",
            reason: format!("must be between 1 and 2^40 (got {duration_us})"),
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
            map: vec![BORDER; stride * (sensor.height as usize + 2)],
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
        let (x, y) = (u32::from(e.x), u32::from(e.y));
        if x >= self.sensor.width || y >= self.sensor.height {
            return false;
        }
        let s = self.stride;
        let c = (y as usize + 1) * s + x as usize + 1;
        let m = &self.map;
        let up = &m[c - s - 1..=c - s + 1];
        let down = &m[c + s - 1..=c + s + 1];
        let newest = up[0]
            .max(up[1])
            .max(up[2])
            .max(m[c - 1])
            .max(m[c + 1])
            .max(down[0])
            .max(down[1])
            .max(down[2]);
        self.map[c] = e.t;
        e.t - newest < self.duration_us
    }

    /// Decides every event of `events`, writing the verdicts to `keep` (same length) and
    /// returning how many are kept. The first pass of a count-then-copy into a loaned sample.
    pub fn decide(&mut self, events: &[Event], keep: &mut [bool]) -> usize {
        let mut n = 0;
        for (e, k) in events.iter().zip(keep.iter_mut()) {
            *k = self.keep(e);
            n += usize::from(*k);
        }
        n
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
