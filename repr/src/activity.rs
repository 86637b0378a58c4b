//! Event rate and per-pixel activity over a reporting interval, for `panoptes status`.
//!
//! Counts events per pixel; [`Activity::report`] summarises the interval since the previous
//! report (sensor time) and starts a new one. A pixel is "hot" when its rate exceeds
//! `hot_factor` times the mean rate of the active pixels and at least `hot_min_events` events
//! fell on it in the interval.

use crate::{Event, Sensor};

/// One interval's summary.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActivityReport {
    /// Sensor time covered, microseconds.
    pub span_us: i64,
    /// Events in the interval (inside the sensor).
    pub events: u64,
    /// ON events in the interval.
    pub on_events: u64,
    /// Events per second of sensor time.
    pub rate_ev_s: f64,
    /// Pixels with at least one event.
    pub active_pixels: u64,
    /// `active_pixels` / all pixels.
    pub active_fraction: f64,
    /// Mean rate of the active pixels, events per second.
    pub mean_active_rate_hz: f64,
    /// The busiest pixel's rate, events per second.
    pub max_pixel_rate_hz: f64,
    /// The busiest pixel (column, row).
    pub max_pixel: (u32, u32),
    /// Pixels whose rate is anomalously high (see the module doc).
    pub hot_pixels: u64,
}

/// Per-pixel counters.
#[derive(Debug, Clone)]
pub struct Activity {
    sensor: Sensor,
    counts: Vec<u32>,
    events: u64,
    on_events: u64,
    start_us: Option<i64>,
    last_us: i64,
    hot_factor: f64,
    hot_min_events: u32,
}

impl Activity {
    /// Counters for `sensor`; hot pixels defined by `hot_factor` (e.g. 10) and
    /// `hot_min_events` (e.g. 20).
    #[must_use]
    pub fn new(sensor: Sensor, hot_factor: f64, hot_min_events: u32) -> Activity {
        Activity {
            sensor,
            counts: vec![0; sensor.pixels()],
            events: 0,
            on_events: 0,
            start_us: None,
            last_us: 0,
            hot_factor,
            hot_min_events,
        }
    }

    /// Counts `events`.
    pub fn add(&mut self, events: &[Event]) {
        for e in events {
            if let Some(i) = self.sensor.index(e) {
                self.counts[i] = self.counts[i].saturating_add(1);
                self.events += 1;
                self.on_events += u64::from(e.p != 0);
            }
        }
        if let (Some(first), Some(last)) = (events.first(), events.last()) {
            self.start_us.get_or_insert(first.t);
            self.last_us = last.t;
        }
    }

    /// Notes that sensor time reached `t_us` (a quiet packet still advances time).
    pub fn advance(&mut self, t_us: i64) {
        self.start_us.get_or_insert(t_us);
        self.last_us = self.last_us.max(t_us);
    }

    /// Per-pixel counts of the current interval (row-major).
    #[must_use]
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }

    /// Summarises the interval [`start_us`, `end_us`) (`None`: from the first event or time
    /// seen) and starts the next one at `end_us`.
    pub fn report(&mut self, start_us: Option<i64>, end_us: i64) -> ActivityReport {
        let start = start_us.or(self.start_us).unwrap_or(end_us);
        let span_us = (end_us.max(self.last_us) - start).max(1);
        let secs = span_us as f64 * 1e-6;
        let mut active = 0u64;
        let mut max = (0u32, 0usize);
        for (i, &c) in self.counts.iter().enumerate() {
            active += u64::from(c > 0);
            if c > max.0 {
                max = (c, i);
            }
        }
        let mean_active = if active > 0 {
            self.events as f64 / active as f64
        } else {
            0.0
        };
        let threshold = (mean_active * self.hot_factor).max(f64::from(self.hot_min_events));
        let hot = self
            .counts
            .iter()
            .filter(|&&c| f64::from(c) > threshold)
            .count() as u64;
        let w = self.sensor.width as usize;
        let report = ActivityReport {
            span_us,
            events: self.events,
            on_events: self.on_events,
            rate_ev_s: self.events as f64 / secs,
            active_pixels: active,
            active_fraction: active as f64 / self.counts.len() as f64,
            mean_active_rate_hz: mean_active / secs,
            max_pixel_rate_hz: f64::from(max.0) / secs,
            max_pixel: ((max.1 % w) as u32, (max.1 / w) as u32),
            hot_pixels: hot,
        };
        self.counts.fill(0);
        self.events = 0;
        self.on_events = 0;
        self.start_us = Some(end_us);
        self.last_us = end_us;
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_active_and_hot_pixels() {
        let mut a = Activity::new(Sensor::new(10, 10).expect("sensor"), 10.0, 20);
        let mut ev = Vec::new();
        for k in 0..100 {
            ev.push(Event::new(k * 10, 3, 4, 1)); // a hot pixel: 100 events
        }
        for x in 0..10u16 {
            ev.push(Event::new(999, x, 9, 0));
        }
        ev.sort_by_key(|e| e.t);
        a.add(&ev);
        let r = a.report(Some(0), 1000);
        assert_eq!(r.events, 110);
        assert_eq!(r.on_events, 100);
        assert_eq!(r.span_us, 1000);
        assert!((r.rate_ev_s - 110_000.0).abs() < 1e-6);
        assert_eq!(r.active_pixels, 11);
        assert_eq!(r.max_pixel, (3, 4));
        assert!((r.max_pixel_rate_hz - 100_000.0).abs() < 1e-6);
        assert_eq!(r.hot_pixels, 0, "100 < 10 x mean 10");
        // The next interval starts empty.
        a.advance(2000);
        let r = a.report(None, 2000);
        assert_eq!((r.events, r.active_pixels, r.span_us), (0, 0, 1000));
    }
}
