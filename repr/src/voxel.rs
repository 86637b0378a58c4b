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

/// Events between a cell's prefetch and its update.
const PREFETCH: usize = 24;

/// Builds voxel grids of `bins` temporal bins.
///
/// [`VoxelGrid::render`] accumulates straight into the (bins, H, W) output (rows of events
/// fill neighbouring cells of each plane). Windows fed in parts ([`VoxelGrid::begin`],
/// [`VoxelGrid::add`], [`VoxelGrid::finish`]) go to a pixel-major scratch grid (the `bins`
/// values of a pixel side by side), transposed into the output at the end.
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

    /// Writes the grid of `events` (one window, time-ordered) into `out`, overwriting it:
    /// accumulated straight into `out`'s (bins, H, W) layout (no scratch grid, no transpose;
    /// the same additions in the same order as [`add`], so the same values).
    ///
    /// [`add`]: VoxelGrid::add
    pub fn render(&mut self, events: &[Event], out: &mut [f32]) -> Result<(), ReprError> {
        check_len(self.len(), out.len())?;
        out.fill(0.0);
        if let (Some(first), Some(last)) = (events.first(), events.last()) {
            let plane = self.sensor.pixels();
            self.add_to(out, events, first.t, last.t, |i, bin| {
                (bin * plane + i, plane)
            });
        }
        Ok(())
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
        let bins = self.bins as usize;
        let mut grid = std::mem::take(&mut self.scratch);
        self.add_to(&mut grid, events, t_first, t_last, |i, bin| {
            (i * bins + bin, 1)
        });
        self.scratch = grid;
    }

    /// Adds `events` into `grid`, where `at(pixel, bin)` gives the cell of a pixel's bin and
    /// the distance to its next bin.
    #[inline(always)]
    fn add_to(
        &self,
        grid: &mut [f32],
        events: &[Event],
        t_first: i64,
        t_last: i64,
        at: impl Fn(usize, usize) -> (usize, usize),
    ) {
        let span = t_last - t_first;
        let span = if span == 0 { 1.0 } else { span as f64 };
        let scale = match self.norm {
            VoxelNorm::E2vid => f64::from(self.bins - 1),
            VoxelNorm::Tonic => f64::from(self.bins),
        } / span;
        let bins = self.bins as usize;
        let w = self.sensor.width as usize;
        for (n, e) in events.iter().enumerate() {
            // The grid of a large sensor is beyond the caches: ask for the cells of the event
            // PREFETCH places ahead now (a hint only: the address is never dereferenced).
            #[cfg(target_arch = "x86_64")]
            if let Some(a) = events.get(n + PREFETCH) {
                use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
                let bin = ((a.t - t_first) as f64 * scale) as usize;
                let (cell, next) = at(usize::from(a.y) * w + usize::from(a.x), bin);
                let cell = grid.as_ptr().wrapping_add(cell);
                // SAFETY: SSE is part of every x86-64 target; a prefetch never faults and
                // reads nothing, whatever the address.
                #[allow(unsafe_code)]
                unsafe {
                    _mm_prefetch::<_MM_HINT_T0>(cell.cast::<i8>());
                    _mm_prefetch::<_MM_HINT_T0>(cell.wrapping_add(next).cast::<i8>());
                }
            }
            let Some(i) = self.sensor.index(e) else {
                continue;
            };
            let ts = (e.t - t_first) as f64 * scale;
            let bin = ts as usize;
            let frac = ts - bin as f64;
            let p = f64::from(i32::from(e.p != 0) * 2 - 1);
            let (cell, next) = at(i, bin);
            if bin + 1 < bins {
                grid[cell] += (p * (1.0 - frac)) as f32;
                grid[cell + next] += (p * frac) as f32;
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
    fn render_and_windows_in_parts_give_the_same_grid() {
        // Random events (outside ones included) over two bin counts: `render` (straight into
        // the output) and begin / add in parts / finish (scratch, transposed) agree bit for bit.
        let sensor = Sensor::new(17, 9).expect("sensor");
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move |n: u64| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s % n
        };
        let mut t = 1000i64;
        let ev: Vec<Event> = (0..3000)
            .map(|_| {
                t += rnd(5) as i64;
                Event::new(t, rnd(19) as u16, rnd(10) as u16, rnd(2) as u8)
            })
            .collect();
        for (bins, norm) in [
            (5, VoxelNorm::E2vid),
            (3, VoxelNorm::Tonic),
            (1, VoxelNorm::E2vid),
        ] {
            let mut g = VoxelGrid::new(sensor, bins, norm).expect("grid");
            let mut a = vec![7.0; g.len()];
            g.render(&ev, &mut a).expect("render");
            let mut b = vec![7.0; g.len()];
            g.begin();
            for part in ev.chunks(333) {
                g.add(part, ev[0].t, t);
            }
            g.finish(&mut b).expect("finish");
            assert!(
                a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
                "{bins}"
            );
            assert!(a.iter().any(|&v| v != 0.0));
        }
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
