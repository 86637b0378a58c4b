//! The voxel grid of Zhu et al. 2019 (as rpg_e2vid builds it): (bins, H, W) f32.
//!
//! For the events of one window, `ts = S * (t - t_first) / (t_last - t_first)` with
//! `S = bins - 1` ([`VoxelNorm::E2vid`], the default) or `S = bins` ([`VoxelNorm::Tonic`],
//! tonic 1.7's `ToVoxelGrid`); polarity `p` is -1 (OFF) or +1 (ON); bin `floor(ts)` gets
//! `p * (1 - frac)` and bin `floor(ts) + 1` gets `p * frac` when it exists (either bin is
//! skipped when it is `>= bins`). When all events share one timestamp, `t_last - t_first` is
//! taken as 1 (rpg_e2vid's rule), so every event lands in bin 0. The arithmetic is `f64` per
//! event, accumulated in `f32`.

use crate::{Event, ReprError, Sensor, check_len};

/// How event times are scaled to bins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VoxelNorm {
    /// `ts = (bins - 1) * (t - t_first) / (t_last - t_first)` (rpg_e2vid; the last event lands
    /// exactly on the last bin).
    #[default]
    E2vid,
    /// `ts = bins * (t - t_first) / (t_last - t_first)` (tonic 1.7; the last event's left bin is
    /// `bins`, so it contributes nothing).
    Tonic,
}

impl VoxelNorm {
    /// Parses `"e2vid"` or `"tonic"`.
    #[must_use]
    pub fn parse(s: &str) -> Option<VoxelNorm> {
        match s {
            "e2vid" => Some(VoxelNorm::E2vid),
            "tonic" => Some(VoxelNorm::Tonic),
            _ => None,
        }
    }
}

/// Builds voxel grids of `bins` temporal bins.
///
/// Accumulation goes to a pixel-major scratch grid (the `bins` values of a pixel side by side,
/// so an event's two bins share a cache line), transposed into the (bins, H, W) output at the
/// end.
#[derive(Debug, Clone)]
pub struct VoxelGrid {
    sensor: Sensor,
    bins: u32,
    norm: VoxelNorm,
    /// (H, W, bins).
    scratch: Vec<f32>,
}

impl VoxelGrid {
    /// A voxel grid of `bins` (1..=1024) bins for `sensor`.
    pub fn new(sensor: Sensor, bins: u32, norm: VoxelNorm) -> Result<VoxelGrid, ReprError> {
        if !(1..=1024).contains(&bins) {
            return Err(ReprError::Parameter {
                name: "bins",
                reason: format!("must be between 1 and 1024 (got {bins})"),
            });
        }
        Ok(VoxelGrid {
            sensor,
            bins,
            norm,
            scratch: vec![0.0; bins as usize * sensor.pixels()],
        })
    }

    /// Number of bins.
    #[must_use]
    pub fn bins(&self) -> u32 {
        self.bins
    }

    /// Elements of the output: bins x H x W.
    #[must_use]
    pub fn len(&self) -> usize {
        self.scratch.len()
    }

    /// Always false.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Writes the grid of `events` (one window, time-ordered) into `out`, overwriting it.
    pub fn render(&mut self, events: &[Event], out: &mut [f32]) -> Result<(), ReprError> {
        check_len(self.len(), out.len())?;
        self.begin();
        if let (Some(first), Some(last)) = (events.first(), events.last()) {
            self.add(events, first.t, last.t);
        }
        self.finish(out)
    }

    /// Starts a window (for windows too large to hold in memory: a first pass finds the
    /// window's first and last event times, a second pass [`add`]s chunk by chunk, then
    /// [`finish`]).
    ///
    /// [`add`]: VoxelGrid::add
    /// [`finish`]: VoxelGrid::finish
    pub fn begin(&mut self) {
        self.scratch.fill(0.0);
    }

    /// Adds `events` of a window whose first and last events are at `t_first` and `t_last`.
    pub fn add(&mut self, events: &[Event], t_first: i64, t_last: i64) {
        let span = t_last - t_first;
        let span = if span == 0 { 1.0 } else { span as f64 };
        let scale = match self.norm {
            VoxelNorm::E2vid => f64::from(self.bins - 1),
            VoxelNorm::Tonic => f64::from(self.bins),
        } / span;
        let bins = self.bins as usize;
        let grid = &mut self.scratch;
        for e in events {
            let Some(i) = self.sensor.index(e) else {
                continue;
            };
            let ts = (e.t - t_first) as f64 * scale;
            let bin = ts as usize;
            let frac = ts - bin as f64;
            let p = f64::from(i32::from(e.p != 0) * 2 - 1);
            let cell = i * bins + bin;
            if bin + 1 < bins {
                grid[cell] += (p * (1.0 - frac)) as f32;
                grid[cell + 1] += (p * frac) as f32;
            } else if bin < bins {
                grid[cell] += (p * (1.0 - frac)) as f32;
            }
        }
    }

    /// Writes the window's grid into `out` as (bins, H, W).
    pub fn finish(&self, out: &mut [f32]) -> Result<(), ReprError> {
        check_len(self.len(), out.len())?;
        let bins = self.bins as usize;
        if bins == 1 {
            out.copy_from_slice(&self.scratch);
            return Ok(());
        }
        let plane = self.sensor.pixels();
        for (b, dst) in out.chunks_exact_mut(plane).enumerate() {
            for (d, px) in dst.iter_mut().zip(self.scratch.chunks_exact(bins)) {
                *d = px[b];
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(bins: u32, norm: VoxelNorm) -> VoxelGrid {
        VoxelGrid::new(Sensor::new(3, 2).expect("sensor"), bins, norm).expect("grid")
    }

    #[test]
    fn single_event_window_goes_to_bin_zero() {
        let mut g = grid(4, VoxelNorm::E2vid);
        let mut out = vec![9.0; g.len()];
        g.render(&[Event::new(100, 2, 1, 0)], &mut out)
            .expect("render");
        assert_eq!(out[5], -1.0);
        assert_eq!(out.iter().filter(|&&v| v != 0.0).count(), 1);
    }

    #[test]
    fn empty_window_is_zero() {
        let mut g = grid(2, VoxelNorm::E2vid);
        let mut out = vec![1.0; g.len()];
        g.render(&[], &mut out).expect("render");
        assert!(out.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn bilinear_in_time_and_total_weight() {
        // Three events at 0, 25, 100 over 5 bins (e2vid): ts = 0, 1, 4.
        let mut g = grid(5, VoxelNorm::E2vid);
        let mut out = vec![0.0; g.len()];
        let ev = [
            Event::new(0, 0, 0, 1),
            Event::new(25, 0, 0, 1),
            Event::new(50, 1, 0, 0),
            Event::new(100, 0, 0, 1),
        ];
        g.render(&ev, &mut out).expect("render");
        let px = |b: usize, i: usize| out[b * 6 + i];
        assert_eq!([px(0, 0), px(1, 0), px(4, 0)], [1.0, 1.0, 1.0]);
        assert_eq!(px(2, 1), -1.0);
        // An event between bins splits its weight.
        let mut out = vec![0.0; g.len()];
        g.render(
            &[
                Event::new(0, 0, 0, 1),
                Event::new(30, 2, 1, 1),
                Event::new(100, 0, 0, 1),
            ],
            &mut out,
        )
        .expect("render");
        assert!((out[6 + 5] - 0.8).abs() < 1e-6 && (out[12 + 5] - 0.2).abs() < 1e-6);
        let total: f32 = out.iter().sum();
        assert!((total - 3.0).abs() < 1e-6);
    }

    #[test]
    fn tonic_norm_drops_the_last_event() {
        let mut g = grid(2, VoxelNorm::Tonic);
        let mut out = vec![0.0; g.len()];
        g.render(&[Event::new(0, 0, 0, 1), Event::new(10, 1, 0, 1)], &mut out)
            .expect("render");
        assert_eq!(out[0], 1.0);
        assert_eq!(out[1] + out[7], 0.0);
    }

    #[test]
    fn bins_are_checked() {
        assert!(VoxelGrid::new(Sensor::new(1, 1).expect("sensor"), 0, VoxelNorm::E2vid).is_err());
    }
}
