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
use panoptes_simd::Level;

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "aarch64")]
mod neon;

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

/// Events per batch of [`VoxelGrid::add_to`]: computed and prefetched one batch before
/// they are added (a multiple of 16, the SIMD step).
const BATCH: usize = 32;

/// Where a pixel's bins are: cell `i * pixel + bin * bin_stride` of pixel `i`'s bin `bin`.
#[derive(Debug, Clone, Copy)]
struct Layout {
    pixel: usize,
    bin_stride: usize,
}

/// The additions of up to [`BATCH`] events: event `k` adds `w0[k]` at cell `c0[k]` and
/// `w1[k]` at `c1[k]`; a negative cell: no addition (outside the sensor or the grid, or the
/// event's right bin does not exist).
struct Batch {
    c0: [i64; BATCH],
    c1: [i64; BATCH],
    w0: [f32; BATCH],
    w1: [f32; BATCH],
}

impl Batch {
    const EMPTY: Batch = Batch {
        c0: [-1; BATCH],
        c1: [-1; BATCH],
        w0: [0.0; BATCH],
        w1: [0.0; BATCH],
    };
}

/// The per-window constants of the time-to-bin mapping.
#[derive(Debug, Clone, Copy)]
struct Binning {
    t_first: i64,
    scale: f64,
    bins: usize,
    sensor: Sensor,
    layout: Layout,
    /// Prefetch the event stream ahead of the batch preparation: for grids beyond L2, where
    /// the additions' cache misses leave the event loads waiting too (1280x720: +25 %; on a
    /// grid that fits L2 the hints cost more than they save: 320x240 -50 % when always on).
    prefetch_events: bool,
}

/// Grids larger than this get the event-stream prefetch of [`Binning::prefetch_events`].
const PREFETCH_EVENTS_ABOVE_BYTES: usize = 4 << 20;

impl Binning {
    /// Fills `out[..part.len()]` (`part`: at most [`BATCH`] events) with their additions:
    /// whole SIMD steps with the kernel of `level` (16 events per step with AVX-512, 8 with
    /// AVX2, 4 with NEON; `level` comes from [`crate::kernel_level`] and the grid's cells fit
    /// `i32`), the rest one at a time (the same bits either way).
    #[inline(always)]
    fn prepare_batch(&self, part: &[Event], out: &mut Batch, level: Level) {
        let done = match level {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => {
                let (steps, _) = part.as_chunks::<16>();
                // SAFETY: the CPU has x86-64-v4 (AVX-512F and DQ), checked by the caller's
                // `kernel_level`, and the cells fit `i32`.
                #[allow(unsafe_code)]
                unsafe {
                    x86::prepare(self, steps, out);
                }
                steps.len() * 16
            }
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => {
                let (steps, _) = part.as_chunks::<8>();
                // SAFETY: the CPU has x86-64-v3 (AVX2), checked by the caller's
                // `kernel_level`, and the cells fit `i32`.
                #[allow(unsafe_code)]
                unsafe {
                    avx2::prepare(self, steps, out);
                }
                steps.len() * 8
            }
            #[cfg(target_arch = "aarch64")]
            Level::Neon => {
                let (steps, _) = part.as_chunks::<4>();
                // SAFETY: NEON is baseline on aarch64 (and `kernel_level` checked it); the
                // cells fit `i32`.
                #[allow(unsafe_code)]
                unsafe {
                    neon::prepare(self, steps, out);
                }
                steps.len() * 4
            }
            _ => 0,
        };
        self.prepare(&part[done..], out, done);
    }

    /// Fills `out[..events.len()]` with the additions of `events`, one event at a time.
    #[inline(always)]
    fn prepare(&self, events: &[Event], out: &mut Batch, from: usize) {
        for (k, e) in events.iter().enumerate() {
            let k = k + from;
            let ts = (e.t - self.t_first) as f64 * self.scale;
            let bin = ts as usize;
            let frac = ts - bin as f64;
            let p = f64::from(i32::from(e.p != 0) * 2 - 1);
            match self.sensor.index(e) {
                Some(i) if bin < self.bins => {
                    let cell = i * self.layout.pixel + bin * self.layout.bin_stride;
                    out.c0[k] = cell as i64;
                    out.c1[k] = if bin + 1 < self.bins {
                        (cell + self.layout.bin_stride) as i64
                    } else {
                        -1
                    };
                    out.w0[k] = (p * (1.0 - frac)) as f32;
                    out.w1[k] = (p * frac) as f32;
                }
                _ => {
                    out.c0[k] = -1;
                    out.c1[k] = -1;
                }
            }
        }
    }
}

/// Hints the cache to load the first `n` cells of `batch` (never dereferenced).
#[inline(always)]
fn prefetch(grid: &[f32], batch: &Batch, n: usize) {
    for (&c0, &c1) in batch.c0[..n].iter().zip(&batch.c1[..n]) {
        panoptes_simd::prefetch_l1(grid.as_ptr().wrapping_add(c0.max(0) as usize));
        panoptes_simd::prefetch_l1(grid.as_ptr().wrapping_add(c1.max(0) as usize));
    }
}

/// Adds the first `n` events of `batch` to `grid`, in order.
#[inline(always)]
fn apply(grid: &mut [f32], batch: &Batch, n: usize) {
    for k in 0..n {
        let c0 = batch.c0[k];
        if c0 < 0 {
            continue;
        }
        grid[c0 as usize] += batch.w0[k];
        let c1 = batch.c1[k];
        if c1 >= 0 {
            grid[c1 as usize] += batch.w1[k];
        }
    }
}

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
                value: f64::from(bins),
                expected: "must be between 1 and 1024",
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
            let layout = Layout {
                pixel: 1,
                bin_stride: self.sensor.pixels(),
            };
            self.add_to(
                out,
                events,
                first.t,
                last.t,
                layout,
                panoptes_simd::selected(),
            );
        }
        Ok(())
    }

    /// The window's time-to-bin mapping into `layout`.
    fn binning(&self, t_first: i64, t_last: i64, layout: Layout, grid_bytes: usize) -> Binning {
        let span = t_last - t_first;
        let span = if span == 0 { 1.0 } else { span as f64 };
        let scale = match self.norm {
            VoxelNorm::E2vid => f64::from(self.bins - 1),
            VoxelNorm::Tonic => f64::from(self.bins),
        } / span;
        Binning {
            t_first,
            scale,
            bins: self.bins as usize,
            sensor: self.sensor,
            layout,
            prefetch_events: grid_bytes > PREFETCH_EVENTS_ABOVE_BYTES,
        }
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
        let layout = Layout {
            pixel: bins,
            bin_stride: 1,
        };
        self.add_to(
            &mut grid,
            events,
            t_first,
            t_last,
            layout,
            panoptes_simd::selected(),
        );
        self.scratch = grid;
    }

    /// Adds `events` into `grid` laid out as `layout`.
    ///
    /// Software-pipelined in batches of [`BATCH`] events: the cells and weights of a batch
    /// are computed first (reading nothing but the events; 16 events per step with AVX-512
    /// where the CPU has it, the same operations) and their cells prefetched, then the
    /// previous batch is added, so the additions of one batch overlap the cache misses of the
    /// next. The additions are the same, in the same order, as one event at a time.
    fn add_to(
        &self,
        grid: &mut [f32],
        events: &[Event],
        t_first: i64,
        t_last: i64,
        layout: Layout,
        level: Level,
    ) {
        let binning = self.binning(t_first, t_last, layout, size_of_val(grid));
        let level = if grid.len() <= i32::MAX as usize {
            crate::kernel_level(level)
        } else {
            Level::Scalar
        };
        let mut batches = [Batch::EMPTY, Batch::EMPTY];
        let mut pending = 0;
        for (k, part) in events.chunks(BATCH).enumerate() {
            let [even, odd] = &mut batches;
            let (fill, ready) = if k % 2 == 0 {
                (even, &*odd)
            } else {
                (odd, &*even)
            };
            binning.prepare_batch(part, fill, level);
            prefetch(grid, fill, part.len());
            apply(grid, ready, pending);
            pending = part.len();
        }
        if let Some(k) = events.len().div_ceil(BATCH).checked_sub(1) {
            apply(grid, &batches[k % 2], pending);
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

/// The AVX-512 (F + DQ) batch preparation: 16 events per step, the same `f64` operations as
/// [`Binning::prepare`] lane by lane (so the same bits).
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::{
        __m512i, _CMP_LT_OQ, _MM_FROUND_NO_EXC, _MM_FROUND_TO_ZERO, _mm256_storeu_ps,
        _mm512_add_epi32, _mm512_and_si512, _mm512_castsi256_si512, _mm512_castsi512_si256,
        _mm512_cmp_pd_mask, _mm512_cmplt_epu32_mask, _mm512_cvtepi32_epi64, _mm512_cvtepi64_pd,
        _mm512_cvtpd_ps, _mm512_cvttpd_epi32, _mm512_extracti64x4_epi64, _mm512_inserti64x4,
        _mm512_mask_blend_pd, _mm512_mask_mov_epi32, _mm512_max_pd, _mm512_mul_pd,
        _mm512_mullo_epi32, _mm512_permutex2var_epi32, _mm512_permutex2var_epi64,
        _mm512_roundscale_pd, _mm512_set1_epi32, _mm512_set1_epi64, _mm512_set1_pd,
        _mm512_setr_epi32, _mm512_setr_epi64, _mm512_setzero_pd, _mm512_shuffle_i64x2,
        _mm512_srli_epi32, _mm512_storeu_si512, _mm512_sub_epi64, _mm512_sub_pd,
        _mm512_test_epi32_mask,
    };

    use super::{Batch, Binning};
    use crate::Event;

    /// Steps of 16 events between an event prefetch and its load.
    const EVENTS_AHEAD: usize = 16;

    /// Fills the first `16 * steps.len()` (at most [`super::BATCH`]) events of `out`.
    #[target_feature(enable = "avx512f,avx512dq")]
    pub(super) fn prepare(b: &Binning, steps: &[[Event; 16]], out: &mut Batch) {
        // Qword 0 of each event is t; dwords 2 and 3 are x | y << 16 and p | padding.
        let pick_t = _mm512_setr_epi64(0, 2, 4, 6, 8, 10, 12, 14);
        let pick_xy_p =
            _mm512_setr_epi32(2, 6, 10, 14, 18, 22, 26, 30, 3, 7, 11, 15, 19, 23, 27, 31);
        let t_first = _mm512_set1_epi64(b.t_first);
        let scale = _mm512_set1_pd(b.scale);
        let bins = _mm512_set1_pd(b.bins as f64);
        let last_bin = _mm512_set1_pd(b.bins as f64 - 1.0);
        let (one, minus_one) = (_mm512_set1_pd(1.0), _mm512_set1_pd(-1.0));
        let zero = _mm512_setzero_pd();
        let w = _mm512_set1_epi32(b.sensor.width as i32);
        let h = _mm512_set1_epi32(b.sensor.height as i32);
        let low16 = _mm512_set1_epi32(0xFFFF);
        let byte = _mm512_set1_epi32(0xFF);
        let pixel = _mm512_set1_epi32(b.layout.pixel as i32);
        let bin_stride = _mm512_set1_epi32(b.layout.bin_stride as i32);
        let none = _mm512_set1_epi32(-1);
        for (s, step) in steps.iter().enumerate().take(super::BATCH / 16) {
            if b.prefetch_events {
                crate::prefetch_events::<false>(step.as_ptr(), 16 * EVENTS_AHEAD, 4);
            }
            let [z0, z1, z2, z3] = crate::load_events16(step);
            let a = _mm512_permutex2var_epi32(z0, pick_xy_p, z1);
            let c = _mm512_permutex2var_epi32(z2, pick_xy_p, z3);
            let xy = _mm512_shuffle_i64x2::<0x44>(a, c);
            let pol = _mm512_shuffle_i64x2::<0xEE>(a, c);
            let on = _mm512_test_epi32_mask(pol, byte);
            let mut bin = [_mm512_castsi512_si256(none); 2];
            let (mut valid, mut has_next) = (0u16, 0u16);
            for (half, (za, zb)) in [(z0, z1), (z2, z3)].into_iter().enumerate() {
                let t = _mm512_permutex2var_epi64(za, pick_t, zb);
                let ts = _mm512_mul_pd(_mm512_cvtepi64_pd(_mm512_sub_epi64(t, t_first)), scale);
                // `ts as usize` as f64: truncated, negative to +0 (max returns its second
                // operand for two zeros, so -0 becomes +0 too).
                let bin_f = _mm512_max_pd(
                    _mm512_roundscale_pd::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(ts),
                    zero,
                );
                let frac = _mm512_sub_pd(ts, bin_f);
                let p = _mm512_mask_blend_pd((on >> (8 * half)) as u8, minus_one, one);
                let w0 = _mm512_cvtpd_ps(_mm512_mul_pd(p, _mm512_sub_pd(one, frac)));
                let w1 = _mm512_cvtpd_ps(_mm512_mul_pd(p, frac));
                let k = 16 * s + 8 * half;
                // SAFETY: `k + 8 <= BATCH` (at most BATCH / 16 steps): 8 writable floats.
                #[allow(unsafe_code)]
                unsafe {
                    _mm256_storeu_ps(out.w0.as_mut_ptr().add(k), w0);
                    _mm256_storeu_ps(out.w1.as_mut_ptr().add(k), w1);
                }
                valid |= u16::from(_mm512_cmp_pd_mask::<_CMP_LT_OQ>(bin_f, bins)) << (8 * half);
                has_next |=
                    u16::from(_mm512_cmp_pd_mask::<_CMP_LT_OQ>(bin_f, last_bin)) << (8 * half);
                bin[half] = _mm512_cvttpd_epi32(bin_f);
            }
            let bin = _mm512_inserti64x4::<1>(_mm512_castsi256_si512(bin[0]), bin[1]);
            let x = _mm512_and_si512(xy, low16);
            let y = _mm512_srli_epi32::<16>(xy);
            let inside = _mm512_cmplt_epu32_mask(x, w) & _mm512_cmplt_epu32_mask(y, h);
            let i = _mm512_add_epi32(_mm512_mullo_epi32(y, w), x);
            let cell = _mm512_add_epi32(
                _mm512_mullo_epi32(i, pixel),
                _mm512_mullo_epi32(bin, bin_stride),
            );
            let ok = inside & valid;
            let c0 = _mm512_mask_mov_epi32(none, ok, cell);
            let c1 = _mm512_mask_mov_epi32(none, ok & has_next, _mm512_add_epi32(cell, bin_stride));
            for (dst, v) in [(&mut out.c0, c0), (&mut out.c1, c1)] {
                let lo = _mm512_cvtepi32_epi64(_mm512_castsi512_si256(v));
                let hi = _mm512_cvtepi32_epi64(_mm512_extracti64x4_epi64::<1>(v));
                // SAFETY: `16 * s + 16 <= BATCH`: 16 writable i64.
                #[allow(unsafe_code)]
                unsafe {
                    let d = dst.as_mut_ptr().add(16 * s).cast::<__m512i>();
                    _mm512_storeu_si512(d, lo);
                    _mm512_storeu_si512(d.add(1), hi);
                }
            }
        }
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
        let mut rnd = crate::test_rng(0x2545_f491_4f6c_dd1d);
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
    fn simd_and_scalar_batches_agree() {
        // Events inside and outside the sensor, before the window, inside it and after it,
        // both polarities and odd polarity bytes, in windows fed straight and in parts: the
        // run-time-selected kernel (where the CPU has it) and the scalar code give the same
        // bits, and both match a one-event-at-a-time model.
        let sensor = Sensor::new(37, 23).expect("sensor");
        let mut rnd = crate::test_rng(0x9e37_79b9_7f4a_7c15);
        let mut t = -500i64;
        let ev: Vec<Event> = (0..5003)
            .map(|_| {
                t += rnd(7) as i64;
                let mut e = Event::new(t, rnd(40) as u16, rnd(25) as u16, rnd(2) as u8);
                if rnd(9) == 0 {
                    e.p = rnd(256) as u8;
                }
                e
            })
            .collect();
        let (lo, hi) = (ev[700].t, ev[4000].t);
        for (bins, norm) in [
            (5, VoxelNorm::E2vid),
            (3, VoxelNorm::Tonic),
            (1, VoxelNorm::E2vid),
            (9, VoxelNorm::Tonic),
        ] {
            let g = VoxelGrid::new(sensor, bins, norm).expect("grid");
            let plane = sensor.pixels();
            for (layout, t0, t1) in [
                (
                    Layout {
                        pixel: 1,
                        bin_stride: plane,
                    },
                    ev[0].t,
                    t,
                ),
                (
                    Layout {
                        pixel: bins as usize,
                        bin_stride: 1,
                    },
                    lo,
                    hi,
                ),
            ] {
                let mut b = vec![0f32; g.len()];
                let mut model = vec![0f32; g.len()];
                for part in ev.chunks(1000) {
                    g.add_to(&mut b, part, t0, t1, layout, Level::Scalar);
                }
                let span = if t1 == t0 { 1.0 } else { (t1 - t0) as f64 };
                let scale = match norm {
                    VoxelNorm::E2vid => f64::from(bins - 1),
                    VoxelNorm::Tonic => f64::from(bins),
                } / span;
                for e in &ev {
                    let Some(i) = sensor.index(e) else { continue };
                    let ts = (e.t - t0) as f64 * scale;
                    let bin = ts as usize;
                    let frac = ts - bin as f64;
                    let p = if e.p != 0 { 1.0 } else { -1.0 };
                    if bin < bins as usize {
                        model[i * layout.pixel + bin * layout.bin_stride] +=
                            (p * (1.0 - frac)) as f32;
                        if bin + 1 < bins as usize {
                            model[i * layout.pixel + (bin + 1) * layout.bin_stride] +=
                                (p * frac) as f32;
                        }
                    }
                }
                let same =
                    |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(u, v)| u.to_bits() == v.to_bits());
                assert!(same(&b, &model), "scalar vs model, {bins} bins");
                assert!(b.iter().any(|&v| v != 0.0));
                for level in crate::test_levels() {
                    let mut a = vec![0f32; g.len()];
                    for part in ev.chunks(1000) {
                        g.add_to(&mut a, part, t0, t1, layout, level);
                    }
                    assert!(same(&a, &b), "{level} vs scalar, {bins} bins");
                }
            }
        }
    }

    #[test]
    fn kernels_agree_on_times_far_from_the_window() {
        // Times beyond 2^51 us of the window's start (the AVX2 kernel's exact conversion
        // range: such steps go one event at a time) and just inside it, with ordinary ones.
        let sensor = Sensor::new(13, 7).expect("sensor");
        let mut rnd = crate::test_rng(0x1234_5678_9abc_def1);
        let far = [
            -(1i64 << 60),
            -(1 << 51) - 1,
            -(1 << 51),
            (1 << 51) - 1,
            1 << 51,
            1 << 62,
        ];
        let ev: Vec<Event> = (0..600)
            .map(|k| {
                let t = if rnd(5) == 0 {
                    far[rnd(far.len() as u64) as usize]
                } else {
                    k * 3
                };
                Event::new(t, rnd(15) as u16, rnd(8) as u16, rnd(3) as u8)
            })
            .collect();
        let g = VoxelGrid::new(sensor, 5, VoxelNorm::E2vid).expect("grid");
        let layout = Layout {
            pixel: 1,
            bin_stride: sensor.pixels(),
        };
        let mut want = vec![0f32; g.len()];
        g.add_to(&mut want, &ev, 0, 1800, layout, Level::Scalar);
        assert!(want.iter().any(|&v| v != 0.0));
        for level in crate::test_levels() {
            let mut got = vec![0f32; g.len()];
            g.add_to(&mut got, &ev, 0, 1800, layout, level);
            assert!(
                got.iter()
                    .zip(&want)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{level}"
            );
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
