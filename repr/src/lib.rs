//! Event representations and noise filtering, shared by the daemon's plugins and
//! `panoptes events render` / `panoptes events filter`.
//!
//! Every type here is built once for a sensor size (all memory is allocated then) and then
//! fed time-ordered events; rendering writes into a caller-provided slice (in the daemon, a
//! loaned shared-memory sample), so the steady state allocates nothing.
//!
//! | module | what | output layout |
//! |---|---|---|
//! | [`histogram`] | event counts per pixel and polarity | (2, H, W) counts, plane 0 OFF, plane 1 ON |
//! | [`voxel`] | Zhu et al. 2019 voxel grid (rpg_e2vid), bilinear in time | (bins, H, W) f32 |
//! | [`timesurface`] | exponentially decayed time of the last event per pixel and polarity | (2, H, W) f32 |
//! | [`accumulator`] | dv-processing's `Accumulator` (defaults: exponential decay) | (H, W) f32 |
//! | [`baf`] | dv-processing's `BackgroundActivityNoiseFilter` | a subset of the events |
//! | [`activity`] | event rate and per-pixel activity statistics | numbers |
//! | [`fastexp`] | the vectorisable `exp` the surfaces use | |
//!
//! Events outside the sensor (x >= W or y >= H) are ignored by every representation and
//! removed by the filter; sensor time must not go backwards (a source restart resets state).

pub mod accumulator;
pub mod activity;
#[cfg(target_arch = "aarch64")]
mod arm_neon;
pub mod baf;
pub mod fastexp;
pub mod histogram;
pub mod timesurface;
pub mod voxel;
#[cfg(target_arch = "x86_64")]
mod x86_avx2;

pub use accumulator::{Accumulator, AccumulatorParams};
pub use activity::{Activity, ActivityReport};
pub use baf::BackgroundActivityFilter;
pub use histogram::Histogram;
pub use panoptes_proto::Event;
use panoptes_simd::Level;
pub use timesurface::TimeSurface;
pub use voxel::{VoxelGrid, VoxelNorm};

/// The level each hot kernel of this crate runs at under the current `PANOPTES_SIMD`
/// selection (what `panoptes simd --json` prints): `repr.accumulator` (exponential decay),
/// `repr.voxel` (batch preparation), `repr.timesurface` (update) and the scalar-only
/// `repr.baf` and `repr.histogram`.
#[must_use]
pub fn simd_kernels() -> panoptes_simd::KernelLevels {
    let now = panoptes_simd::selected();
    vec![
        ("repr.accumulator", kernel_level(now)),
        ("repr.voxel", kernel_level(now)),
        ("repr.timesurface", kernel_level(now)),
        ("repr.baf", Level::Scalar),
        ("repr.histogram", Level::Scalar),
    ]
}

/// The level a kernel with scalar, NEON, AVX2 and AVX-512 paths runs at when `wanted` is
/// asked for: `wanted` when this CPU has it, else scalar (every level the crate dispatches on
/// has a path, so no other fallback is needed; [`panoptes_simd::selected`] is always on the
/// CPU, the check is for the tests' direct calls).
#[inline]
pub(crate) fn kernel_level(wanted: Level) -> Level {
    if wanted.on_cpu() {
        wanted
    } else {
        Level::Scalar
    }
}

/// A representation could not be built or rendered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReprError {
    /// The sensor size is zero or too large.
    #[error("invalid sensor size {width}x{height}")]
    Geometry {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// A parameter is out of range.
    #[error("{name}: {expected} (got {value})")]
    Parameter {
        /// The parameter.
        name: &'static str,
        /// The value given.
        value: f64,
        /// The accepted values ("must be between 1 and 1024", ...).
        expected: &'static str,
    },
    /// The accumulator's lower bound exceeds its upper bound (or one of them is NaN).
    #[error("min: must not exceed max ({min} > {max})")]
    MinAboveMax {
        /// The lower bound given.
        min: f32,
        /// The upper bound given.
        max: f32,
    },
    /// The output slice does not have the representation's size.
    #[error("output has {got} elements, the representation needs {need}")]
    OutputSize {
        /// Elements needed.
        need: usize,
        /// Elements given.
        got: usize,
    },
}

/// A sensor size, checked once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sensor {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

impl Sensor {
    /// A sensor of `width` x `height` pixels (each 1..=65536).
    pub fn new(width: u32, height: u32) -> Result<Sensor, ReprError> {
        if width == 0 || height == 0 || width > 65536 || height > 65536 {
            return Err(ReprError::Geometry { width, height });
        }
        Ok(Sensor { width, height })
    }

    /// Pixels in one plane.
    #[must_use]
    pub fn pixels(self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The pixel index of `e`, `None` when it lies outside the sensor.
    #[inline]
    #[must_use]
    pub fn index(self, e: &Event) -> Option<usize> {
        let (x, y) = (u32::from(e.x), u32::from(e.y));
        (x < self.width && y < self.height).then(|| y as usize * self.width as usize + x as usize)
    }
}

/// A vector of `n` copies of `value` whose memory the kernel is asked to back with
/// transparent huge pages (Linux `madvise(MADV_HUGEPAGE)` before the first touch, for
/// states of several MiB: the filters and surfaces read and write them at random, and
/// 2 MiB pages keep those accesses clear of TLB misses). Elsewhere, or when the advice is
/// refused, an ordinary vector.
pub(crate) fn state_vec<T: Copy>(value: T, n: usize) -> Vec<T> {
    let mut v = Vec::with_capacity(n);
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let bytes = n * std::mem::size_of::<T>();
        let start = v.as_ptr() as usize;
        let (first, end) = (start.next_multiple_of(HUGE), start + bytes);
        if bytes >= 2 * HUGE && first + HUGE <= end {
            let len = (end - first) / HUGE * HUGE;
            // SAFETY: `first..first + len` lies inside the vector's own allocation of `bytes`
            // bytes (start <= first, first + len <= end); MADV_HUGEPAGE is advice about how
            // to back it and changes neither its contents nor its validity.
            #[allow(unsafe_code)]
            let _ = unsafe { libc::madvise(first as *mut libc::c_void, len, libc::MADV_HUGEPAGE) };
        }
    }
    v.resize(n, value);
    v
}

/// Asks the cache for the events `ahead` events after `at`, `lines` cache lines of them (4
/// lines: 16 events), into L1 (`L2` false) or L2: the kernels read the event stream faster
/// than the hardware prefetcher fetches it. A hint: the address is never read, so it may lie
/// past the events.
#[inline(always)]
pub(crate) fn prefetch_events<const L2: bool>(at: *const Event, ahead: usize, lines: usize) {
    let p = at.wrapping_add(ahead).cast::<u8>();
    for line in 0..lines {
        if L2 {
            panoptes_simd::prefetch_l2(p.wrapping_add(64 * line));
        } else {
            panoptes_simd::prefetch_l1(p.wrapping_add(64 * line));
        }
    }
}

/// The 16 events of `chunk` (256 bytes) in four AVX-512 registers, for the kernels that
/// decode them lane-wise.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn load_events16(chunk: &[Event; 16]) -> [std::arch::x86_64::__m512i; 4] {
    use std::arch::x86_64::{__m512i, _mm512_loadu_si512};
    let src = chunk.as_ptr().cast::<__m512i>();
    // SAFETY: `chunk` is 16 events of 16 bytes, 256 readable bytes (four 64-byte loads);
    // `loadu` needs no alignment.
    #[allow(unsafe_code)]
    unsafe {
        [
            _mm512_loadu_si512(src),
            _mm512_loadu_si512(src.add(1)),
            _mm512_loadu_si512(src.add(2)),
            _mm512_loadu_si512(src.add(3)),
        ]
    }
}

/// The fields of 16 events loaded by [`load_events16`], one event per lane: the low 32 bits
/// of `t`, `x | y << 16`, and the dword whose low byte is `p` (an event's dwords are t low,
/// t high, x | y << 16, p | padding).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) fn fields16(z: [std::arch::x86_64::__m512i; 4]) -> [std::arch::x86_64::__m512i; 3] {
    use std::arch::x86_64::{_mm512_permutex2var_epi32, _mm512_setr_epi32, _mm512_shuffle_i64x2};
    let pick_t_xy = _mm512_setr_epi32(0, 4, 8, 12, 16, 20, 24, 28, 2, 6, 10, 14, 18, 22, 26, 30);
    let pick_p = _mm512_setr_epi32(3, 7, 11, 15, 19, 23, 27, 31, 3, 7, 11, 15, 19, 23, 27, 31);
    let [z0, z1, z2, z3] = z;
    let a = _mm512_permutex2var_epi32(z0, pick_t_xy, z1);
    let b = _mm512_permutex2var_epi32(z2, pick_t_xy, z3);
    let pa = _mm512_permutex2var_epi32(z0, pick_p, z1);
    let pb = _mm512_permutex2var_epi32(z2, pick_p, z3);
    [
        _mm512_shuffle_i64x2::<0x44>(a, b),
        _mm512_shuffle_i64x2::<0xEE>(a, b),
        _mm512_shuffle_i64x2::<0x44>(pa, pb),
    ]
}

pub(crate) fn check_len(need: usize, got: usize) -> Result<(), ReprError> {
    if need == got {
        Ok(())
    } else {
        Err(ReprError::OutputSize { need, got })
    }
}

/// The levels above scalar this CPU has, for the tests that compare every kernel against the
/// scalar code.
#[cfg(test)]
pub(crate) fn test_levels() -> Vec<Level> {
    panoptes_simd::available()
        .into_iter()
        .filter(|l| *l != Level::Scalar)
        .collect()
}

/// A xorshift64 generator for the tests: `rnd(n)` is a pseudo-random number below `n`
/// (`n > 0`), the same sequence for the same `seed` (non-zero).
#[cfg(test)]
pub(crate) fn test_rng(mut s: u64) -> impl FnMut(u64) -> u64 {
    move |n: u64| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s % n
    }
}
