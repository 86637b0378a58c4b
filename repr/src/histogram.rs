//! Event counts per pixel and polarity: (2, H, W), plane 0 OFF, plane 1 ON (tonic's `ToFrame`
//! layout for one window).

use crate::{Event, ReprError, Sensor, check_len};

/// A counter cell: `u16` (what the daemon publishes) or `u32` (offline), saturating.
pub trait Count: Copy + Default + Send + 'static {
    /// Adds one, saturating at the type's maximum.
    fn bump(&mut self);
}

impl Count for u16 {
    #[inline]
    fn bump(&mut self) {
        *self = self.saturating_add(1);
    }
}

impl Count for u32 {
    #[inline]
    fn bump(&mut self) {
        *self = self.saturating_add(1);
    }
}

/// Counts events into a (2, H, W) array.
#[derive(Debug, Clone, Copy)]
pub struct Histogram {
    sensor: Sensor,
}

impl Histogram {
    /// A histogram for `sensor`.
    #[must_use]
    pub fn new(sensor: Sensor) -> Histogram {
        Histogram { sensor }
    }

    /// Elements of the output: 2 x H x W.
    #[must_use]
    pub fn len(&self) -> usize {
        2 * self.sensor.pixels()
    }

    /// Always false (a sensor has at least one pixel).
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Adds `events` to `out` (which the caller zeroes at the start of each window).
    pub fn add<C: Count>(&self, events: &[Event], out: &mut [C]) -> Result<(), ReprError> {
        check_len(self.len(), out.len())?;
        let plane = self.sensor.pixels();
        for e in events {
            if let Some(i) = self.sensor.index(e) {
                // Branch-free on polarity (which is unpredictable).
                out[usize::from(e.p != 0) * plane + i].bump();
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_per_polarity_and_ignores_outside() {
        let h = Histogram::new(Sensor::new(4, 3).expect("sensor"));
        let mut out = vec![0u32; h.len()];
        let ev = [
            Event::new(0, 1, 2, 1),
            Event::new(1, 1, 2, 1),
            Event::new(2, 1, 2, 0),
            Event::new(3, 4, 0, 1),
            Event::new(4, 0, 3, 0),
        ];
        h.add(&ev, &mut out).expect("add");
        assert_eq!(out[12 + 2 * 4 + 1], 2);
        assert_eq!(out[2 * 4 + 1], 1);
        assert_eq!(out.iter().sum::<u32>(), 3);
    }

    #[test]
    fn saturates_and_checks_size() {
        let h = Histogram::new(Sensor::new(1, 1).expect("sensor"));
        let mut out = [u16::MAX - 1, 0];
        h.add(&[Event::new(0, 0, 0, 0); 3], &mut out).expect("add");
        assert_eq!(out, [u16::MAX, 0]);
        assert!(h.add::<u16>(&[], &mut [0; 3]).is_err());
    }

    #[test]
    fn empty_window_adds_nothing() {
        let h = Histogram::new(Sensor::new(2, 2).expect("sensor"));
        let mut out = vec![0u16; h.len()];
        h.add(&[], &mut out).expect("add");
        assert!(out.iter().all(|&c| c == 0));
    }
}
