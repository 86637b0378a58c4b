//! dv-processing's `Accumulator`: a potential surface (H, W) f32.
//!
//! Per event, the pixel's potential first decays from the time of its previous update to the
//! event's time, then moves by `contribution` (negated for OFF events unless
//! `ignore_polarity`), clamped to [`min`, `max`]. Defaults are dv-processing 2.0's:
//! exponential decay with tau 1e6 us, contribution 0.15, potentials in [0, 1], neutral 0, no
//! synchronous decay. Like dv-processing, a pixel's "previous update" starts at time 0 and the
//! exponential decay is computed in `f32`: `(v - neutral) * exp(-(t - t_prev) / tau) + neutral`.
//! dv-processing's frame is this surface scaled to 8 bits.

use crate::fastexp;
use crate::{Event, ReprError, Sensor, check_len};
use panoptes_simd::Level;

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "aarch64")]
mod neon;

/// How a pixel's potential returns to the neutral value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Decay {
    /// No decay.
    None,
    /// Linear, `decay_param` potential units per microsecond, towards neutral.
    Linear,
    /// Exponential with time constant `decay_param` microseconds.
    #[default]
    Exponential,
    /// Reset to neutral after every rendered frame.
    Step,
}

impl Decay {
    /// Parses `none`, `linear`, `exponential` or `step`.
    #[must_use]
    pub fn parse(s: &str) -> Option<Decay> {
        Some(match s {
            "none" => Decay::None,
            "linear" => Decay::Linear,
            "exponential" => Decay::Exponential,
            "step" => Decay::Step,
            _ => return None,
        })
    }
}

/// Accumulator parameters (dv-processing's names and defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AccumulatorParams {
    /// Decay function.
    pub decay: Decay,
    /// Tau (exponential, us) or slope (linear, per us).
    pub decay_param: f64,
    /// Decay every pixel to the latest event time when a frame is rendered.
    pub synchronous_decay: bool,
    /// Potential change per event.
    pub contribution: f32,
    /// Upper clamp.
    pub max: f32,
    /// Value the decay converges to (and the initial value).
    pub neutral: f32,
    /// Lower clamp.
    pub min: f32,
    /// Every event counts as ON.
    pub ignore_polarity: bool,
}

impl Default for AccumulatorParams {
    fn default() -> Self {
        AccumulatorParams {
            decay: Decay::Exponential,
            decay_param: 1.0e6,
            synchronous_decay: false,
            contribution: 0.15,
            max: 1.0,
            neutral: 0.0,
            min: 0.0,
            ignore_polarity: false,
        }
    }
}

/// One pixel's state in 8 bytes, kept together so that an event touches one cache line and
/// a 1280x720 sensor's state is 7.4 MB.
#[derive(Debug, Clone, Copy)]
#[repr(C)]
struct Cell {
    /// Potential.
    v: f32,
    /// Time of the last decay, microseconds relative to the accumulator's base (saturated at
    /// +-2^30 us, 17.9 minutes).
    t: i32,
}

/// Relative times stay within (-RANGE, RANGE]; the base moves when a time passes RANGE.
const RANGE: i64 = 1 << 30;

/// States larger than this are prefetched by the SIMD kernels (smaller ones stay in L2).
#[cfg_attr(
    not(any(target_arch = "x86_64", target_arch = "aarch64")),
    allow(dead_code)
)]
const PREFETCH_ABOVE_BYTES: usize = 1 << 20;

/// The accumulator state.
#[derive(Debug, Clone)]
pub struct Accumulator {
    sensor: Sensor,
    params: AccumulatorParams,
    cells: Vec<Cell>,
    /// Absolute time of relative time 0, microseconds.
    base_us: i64,
    highest_t: i64,
}

impl Accumulator {
    /// An accumulator for `sensor`.
    pub fn new(sensor: Sensor, params: AccumulatorParams) -> Result<Accumulator, ReprError> {
        if params.min.is_nan() || params.max.is_nan() || params.min > params.max {
            return Err(ReprError::MinAboveMax {
                min: params.min,
                max: params.max,
            });
        }
        if matches!(params.decay, Decay::Exponential | Decay::Linear)
            && !(params.decay_param > 0.0 && params.decay_param.is_finite())
        {
            return Err(ReprError::Parameter {
                name: "decay_param",
                value: params.decay_param,
                expected: "must be a positive number",
            });
        }
        Ok(Accumulator {
            sensor,
            params,
            cells: crate::state_vec(
                Cell {
                    v: params.neutral,
                    t: 0,
                },
                sensor.pixels(),
            ),
            base_us: 0,
            highest_t: 0,
        })
    }

    /// The parameters.
    #[must_use]
    pub fn params(&self) -> &AccumulatorParams {
        &self.params
    }

    /// Elements of a rendered frame: H x W.
    #[must_use]
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Always false.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Resets every potential to neutral and every update time to 0.
    pub fn reset(&mut self) {
        self.cells.fill(Cell {
            v: self.params.neutral,
            t: 0,
        });
        self.base_us = 0;
        self.highest_t = 0;
    }

    /// Moves the base so that times from `from_us` to `to_us` are representable when they
    /// span less than 2^30 us (else as many as fit from `from_us`): saturated times only
    /// matter for ages beyond 17.9 minutes.
    fn rebase_for(&mut self, from_us: i64, to_us: i64) {
        let fits = |t: i64, base: i64| t - base <= RANGE && t - base > -RANGE;
        if fits(from_us, self.base_us) && fits(to_us, self.base_us) {
            return;
        }
        let new_base = from_us + RANGE - 1;
        let delta = new_base - self.base_us;
        for cell in &mut self.cells {
            cell.t = (i64::from(cell.t) - delta).clamp(-RANGE + 1, RANGE) as i32;
        }
        self.base_us = new_base;
    }

    /// The factor of an exponential decay over `dt` us (0 when time went backwards):
    /// [`fastexp::exp`] of `-(dt / tau)` in `f32`, as dv-processing computes it with `expf`.
    #[inline(always)]
    fn exp_factor(dt: i32, tau: f32) -> f32 {
        fastexp::exp(-(dt.max(0) as f32) / tau)
    }

    #[inline]
    fn decay_to(params: &AccumulatorParams, v: f32, dt: i32) -> f32 {
        match params.decay {
            Decay::Exponential => {
                let f = Self::exp_factor(dt, params.decay_param as f32);
                (v - params.neutral) * f + params.neutral
            }
            Decay::Linear => {
                let d = (f64::from(dt) * params.decay_param) as f32;
                if v >= params.neutral {
                    (v - d).max(params.neutral)
                } else {
                    (v + d).min(params.neutral)
                }
            }
            Decay::None | Decay::Step => v,
        }
    }

    /// Adds `events` (time-ordered).
    pub fn accumulate(&mut self, events: &[Event]) {
        self.accumulate_at(events, panoptes_simd::selected());
    }

    /// [`Self::accumulate`] with the kernel of `level` where it applies (the scalar code
    /// where the CPU lacks `level`, for other decays, or for states whose indices exceed
    /// `i32`).
    pub(crate) fn accumulate_at(&mut self, events: &[Event], level: Level) {
        let (Some(first), Some(last)) = (events.first(), events.last()) else {
            return;
        };
        if last.t - first.t >= RANGE {
            // More than 2^30 us in one call: in parts that each fit the relative times.
            let cut = events.partition_point(|e| e.t - first.t < RANGE).max(1);
            self.accumulate_at(&events[..cut], level);
            self.accumulate_at(&events[cut..], level);
            return;
        }
        self.rebase_for(first.t, last.t);
        let p = self.params;
        let base = self.base_us;
        let level = if p.decay == Decay::Exponential && self.cells.len() <= i32::MAX as usize {
            crate::kernel_level(level)
        } else {
            Level::Scalar
        };
        let big = self.cells.len() * size_of::<Cell>() > PREFETCH_ABOVE_BYTES;
        let (cells, sensor) = (&mut self.cells[..], self.sensor);
        let done = match level {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `kernel_level` checked that this CPU has the level (x86-64-v4 includes
            // AVX-512F), and the cell indices fit i32 (checked above).
            #[allow(unsafe_code)]
            Level::Avx512 => unsafe {
                if big {
                    x86::accumulate::<true>(cells, sensor, &p, base, events)
                } else {
                    x86::accumulate::<false>(cells, sensor, &p, base, events)
                }
            },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above (x86-64-v3: AVX2, BMI1/2, POPCNT).
            #[allow(unsafe_code)]
            Level::Avx2 => unsafe {
                if big {
                    avx2::accumulate::<true>(cells, sensor, &p, base, events)
                } else {
                    avx2::accumulate::<false>(cells, sensor, &p, base, events)
                }
            },
            #[cfg(target_arch = "aarch64")]
            // SAFETY: NEON is baseline on aarch64 (and `kernel_level` checked it); the cell
            // indices fit i32 (checked above).
            #[allow(unsafe_code)]
            Level::Neon => unsafe {
                if big {
                    neon::accumulate::<true>(cells, sensor, &p, base, events)
                } else {
                    neon::accumulate::<false>(cells, sensor, &p, base, events)
                }
            },
            _ => {
                let _ = big;
                0
            }
        };
        for e in &events[done..] {
            one(cells, sensor, &p, base, e);
        }
        self.highest_t = last.t;
    }

    /// Writes the potential surface into `out` (applying synchronous decay or the step reset
    /// when configured).
    pub fn render(&mut self, out: &mut [f32]) -> Result<(), ReprError> {
        check_len(self.len(), out.len())?;
        let p = self.params;
        if p.synchronous_decay && matches!(p.decay, Decay::Exponential | Decay::Linear) {
            let to = self.highest_t;
            self.rebase_for(to, to);
            let to = (to - self.base_us) as i32;
            for cell in &mut self.cells {
                cell.v = Self::decay_to(&p, cell.v, to.saturating_sub(cell.t));
                cell.t = to;
            }
        }
        for (o, cell) in out.iter_mut().zip(&self.cells) {
            *o = cell.v;
        }
        if p.decay == Decay::Step {
            for cell in &mut self.cells {
                cell.v = p.neutral;
            }
        }
        Ok(())
    }
}

/// Decays (for the decaying functions) and contributes one event whose time relative to `base`
/// fits `i32`.
#[inline(always)]
fn one(cells: &mut [Cell], sensor: Sensor, p: &AccumulatorParams, base: i64, e: &Event) {
    let Some(i) = sensor.index(e) else {
        return;
    };
    let cell = &mut cells[i];
    let mut v = cell.v;
    if matches!(p.decay, Decay::Exponential | Decay::Linear) {
        let t = (e.t - base) as i32;
        v = Accumulator::decay_to(p, v, t.saturating_sub(cell.t));
        cell.t = t;
    }
    // Branch-free sign (polarity is unpredictable).
    let sign = i32::from(p.ignore_polarity || e.p != 0) * 2 - 1;
    let c = p.contribution * sign as f32;
    cell.v = clamp(v + c, p.min, p.max);
}

/// The AVX-512 kernel of the exponential decay: 16 events per step (cells gathered, decayed
/// with [`fastexp::exp`]'s exact operations, contributed, clamped and scattered back), or the
/// scalar [`one`] for a step where two events inside the sensor share a pixel. Bit-identical
/// to the scalar code.
#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::{
        __m512, __m512i, _CMP_GT_OQ, _CMP_LT_OQ, _mm512_add_epi32, _mm512_add_ps,
        _mm512_alignr_epi32, _mm512_and_si512, _mm512_castps_si512, _mm512_castsi512_ps,
        _mm512_castsi512_si256, _mm512_cmp_ps_mask, _mm512_cmpeq_epi32_mask,
        _mm512_cmplt_epu32_mask, _mm512_cvtepi32_ps, _mm512_div_ps, _mm512_extracti64x4_epi64,
        _mm512_mask_i32gather_epi64, _mm512_mask_i32scatter_epi64, _mm512_mask_mov_epi32,
        _mm512_mask_mov_ps, _mm512_max_epi32, _mm512_max_ps, _mm512_min_ps, _mm512_mul_ps,
        _mm512_mullo_epi32, _mm512_permutex2var_epi32, _mm512_set1_epi32, _mm512_set1_ps,
        _mm512_setr_epi32, _mm512_setzero_ps, _mm512_setzero_si512, _mm512_slli_epi32,
        _mm512_srli_epi32, _mm512_sub_epi32, _mm512_sub_ps, _mm512_test_epi32_mask,
        _mm512_xor_si512,
    };

    use std::arch::x86_64::{_mm512_maskz_mov_epi32, _mm512_storeu_si512};

    use super::{AccumulatorParams, Cell, one};

    /// Steps of 16 events between a prefetch and the gather it serves.
    const PREFETCH: usize = 4;
    /// Steps of 16 events between an event prefetch and its load (small states).
    const EVENTS_AHEAD: usize = 16;
    use crate::fastexp as fx;
    use crate::{Event, Sensor};

    /// Whether two of the 16 lanes of `idx` are equal: each lane against the lanes 1 to 8 on
    /// (cyclically), which covers every pair (a lane 9 to 15 on is 1 to 7 back), with 16
    /// single-uop rotations and comparisons, cheaper here than `vpconflictd`.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn has_duplicate(idx: __m512i) -> bool {
        let eq = |r: __m512i| _mm512_cmpeq_epi32_mask(idx, r);
        let m = eq(_mm512_alignr_epi32::<1>(idx, idx))
            | eq(_mm512_alignr_epi32::<2>(idx, idx))
            | eq(_mm512_alignr_epi32::<3>(idx, idx))
            | eq(_mm512_alignr_epi32::<4>(idx, idx))
            | eq(_mm512_alignr_epi32::<5>(idx, idx))
            | eq(_mm512_alignr_epi32::<6>(idx, idx))
            | eq(_mm512_alignr_epi32::<7>(idx, idx))
            | eq(_mm512_alignr_epi32::<8>(idx, idx));
        m != 0
    }

    /// [`crate::fastexp::exp`] of 16 lanes, operation for operation.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn exp16(x: __m512) -> __m512 {
        let ps = _mm512_set1_ps;
        // max(MIN_X, x) keeps a NaN as f32::clamp does (the second operand when either is NaN).
        let xc = _mm512_min_ps(ps(fx::MAX_X), _mm512_max_ps(ps(fx::MIN_X), x));
        let round = ps(fx::ROUND);
        let big = _mm512_add_ps(_mm512_mul_ps(xc, ps(fx::LOG2_E)), round);
        let n = _mm512_sub_ps(big, round);
        let n_int = _mm512_sub_epi32(
            _mm512_castps_si512(big),
            _mm512_set1_epi32(fx::ROUND.to_bits() as i32),
        );
        let r = _mm512_sub_ps(
            _mm512_sub_ps(xc, _mm512_mul_ps(n, ps(fx::LN2_HI))),
            _mm512_mul_ps(n, ps(fx::LN2_LO)),
        );
        let c = fx::C;
        let r2 = _mm512_mul_ps(r, r);
        let r4 = _mm512_mul_ps(r2, r2);
        let lin = |a: f32, b: f32| _mm512_add_ps(ps(a), _mm512_mul_ps(ps(b), r));
        let (p01, p23, p45, p67) = (
            lin(c[0], c[1]),
            lin(c[2], c[3]),
            lin(c[4], c[5]),
            lin(c[6], c[7]),
        );
        let p = _mm512_add_ps(
            _mm512_add_ps(p01, _mm512_mul_ps(p23, r2)),
            _mm512_mul_ps(_mm512_add_ps(p45, _mm512_mul_ps(p67, r2)), r4),
        );
        let scale = _mm512_castsi512_ps(_mm512_slli_epi32::<23>(_mm512_add_epi32(
            n_int,
            _mm512_set1_epi32(127),
        )));
        let below = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(x, ps(fx::MIN_X));
        _mm512_mask_mov_ps(_mm512_mul_ps(p, scale), below, _mm512_setzero_ps())
    }

    /// Accumulates the events of whole 16-event steps (exponential decay; every time relative
    /// to `base` fits `i32`, as the caller has rebased); returns how many events it consumed.
    ///
    /// `PREFETCH_CELLS`: prefetch the cells of later steps (for a state beyond L2; for a
    /// smaller one the hints only cost).
    #[target_feature(enable = "avx512f")]
    pub(super) fn accumulate<const PREFETCH_CELLS: bool>(
        cells: &mut [Cell],
        sensor: Sensor,
        p: &AccumulatorParams,
        base_us: i64,
        events: &[Event],
    ) -> usize {
        let (chunks, _) = events.as_chunks::<16>();
        let (w, h) = (sensor.width, sensor.height);
        let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
        let odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
        let lo_pairs = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
        let hi_pairs =
            _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
        // Lanes outside the sensor get distinct negative indices (never a false conflict).
        let outside = _mm512_setr_epi32(
            -1, -2, -3, -4, -5, -6, -7, -8, -9, -10, -11, -12, -13, -14, -15, -16,
        );
        let base = _mm512_set1_epi32(base_us as i32);
        let (wv, hv) = (_mm512_set1_epi32(w as i32), _mm512_set1_epi32(h as i32));
        let low16 = _mm512_set1_epi32(0xFFFF);
        let byte = _mm512_set1_epi32(0xFF);
        let sign = _mm512_set1_epi32(i32::MIN);
        let tau = _mm512_set1_ps(p.decay_param as f32);
        let neutral = _mm512_set1_ps(p.neutral);
        let (min, max) = (_mm512_set1_ps(p.min), _mm512_set1_ps(p.max));
        let plus = _mm512_set1_ps(p.contribution);
        let minus = _mm512_set1_ps(-p.contribution);
        let all_on = if p.ignore_polarity { u16::MAX } else { 0 };
        let ptr = cells.as_mut_ptr().cast::<i64>();
        let mut ahead = [0i32; 16];
        // One step's times (relative to the base), polarities, in-sensor mask and cells
        // (distinct negative indices outside the sensor).
        let decode = |chunk: &[Event; 16]| {
            let [t, xy, pol] = crate::fields16(crate::load_events16(chunk));
            let t = _mm512_sub_epi32(t, base);
            let x = _mm512_and_si512(xy, low16);
            let y = _mm512_srli_epi32::<16>(xy);
            let inside = _mm512_cmplt_epu32_mask(x, wv) & _mm512_cmplt_epu32_mask(y, hv);
            let idx = _mm512_add_epi32(_mm512_mullo_epi32(y, wv), x);
            (t, pol, inside, _mm512_mask_mov_epi32(outside, inside, idx))
        };
        let Some(first) = chunks.first() else {
            return 0;
        };
        let mut current = decode(first);
        for (n, chunk) in chunks.iter().enumerate() {
            let (t, pol, inside, idx) = current;
            let (i0, i1) = (
                _mm512_castsi512_si256(idx),
                _mm512_extracti64x4_epi64::<1>(idx),
            );
            let (k0, k1) = (inside as u8, (inside >> 8) as u8);
            // Two events of the step on one pixel: this step goes one event at a time.
            let updated = if has_duplicate(idx) {
                for e in chunk {
                    one(cells, sensor, p, base_us, e);
                }
                None
            } else {
                let zero = _mm512_setzero_si512();
                // SAFETY: only lanes inside the sensor are read, whose index y * w + x is
                // below w * h = `cells.len()`; a `Cell` is 8 bytes (`repr(C)`: v, then t).
                #[allow(unsafe_code)]
                let (g0, g1) = unsafe {
                    (
                        _mm512_mask_i32gather_epi64::<8>(zero, k0, i0, ptr.cast_const()),
                        _mm512_mask_i32gather_epi64::<8>(zero, k1, i1, ptr.cast_const()),
                    )
                };
                let v = _mm512_castsi512_ps(_mm512_permutex2var_epi32(g0, even, g1));
                let t_cell = _mm512_permutex2var_epi32(g0, odd, g1);
                let dt = _mm512_max_epi32(_mm512_sub_epi32(t, t_cell), zero);
                let arg = _mm512_div_ps(
                    _mm512_castsi512_ps(_mm512_xor_si512(
                        _mm512_castps_si512(_mm512_cvtepi32_ps(dt)),
                        sign,
                    )),
                    tau,
                );
                let f = exp16(arg);
                let v = _mm512_add_ps(_mm512_mul_ps(_mm512_sub_ps(v, neutral), f), neutral);
                let on = _mm512_test_epi32_mask(pol, byte) | all_on;
                let v = _mm512_add_ps(v, _mm512_mask_mov_ps(minus, on, plus));
                let v = _mm512_mask_mov_ps(v, _mm512_cmp_ps_mask::<_CMP_LT_OQ>(v, min), min);
                let v = _mm512_mask_mov_ps(v, _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, max), max);
                let v = _mm512_castps_si512(v);
                Some((
                    _mm512_permutex2var_epi32(v, lo_pairs, t),
                    _mm512_permutex2var_epi32(v, hi_pairs, t),
                ))
            };
            // Everything the next steps read from the events comes before this step's
            // scatters (a scatter holds back the loads after it; the next step's gathers must
            // wait for it anyway, its cells may be this step's).
            // Prefetch the cells of the step PREFETCH steps ahead (the state of a large
            // sensor is beyond the caches, and the gathers wait for their misses).
            if let Some(next) = chunks.get(n + PREFETCH)
                && PREFETCH_CELLS
            {
                let [_, xy, _] = crate::fields16(crate::load_events16(next));
                let x = _mm512_and_si512(xy, low16);
                let y = _mm512_srli_epi32::<16>(xy);
                let inside = _mm512_cmplt_epu32_mask(x, wv) & _mm512_cmplt_epu32_mask(y, hv);
                let idx =
                    _mm512_maskz_mov_epi32(inside, _mm512_add_epi32(_mm512_mullo_epi32(y, wv), x));
                // SAFETY: `ahead` is 64 writable bytes; `storeu` needs no alignment.
                #[allow(unsafe_code)]
                unsafe {
                    _mm512_storeu_si512(ahead.as_mut_ptr().cast::<__m512i>(), idx);
                }
                for &i in &ahead {
                    // A prefetch is a hint: it never faults, and `i` < `cells.len()` anyway.
                    panoptes_simd::prefetch_l1(cells.as_ptr().wrapping_add(i as usize));
                }
            }
            // (With the cells prefetched, the events PREFETCH steps ahead are read above: the
            // hint goes further, so that those reads do not wait either.)
            crate::prefetch_events::<false>(chunk.as_ptr(), 16 * EVENTS_AHEAD, 4);
            let next = chunks.get(n + 1).map(&decode);
            if let Some((q0, q1)) = updated {
                // SAFETY: as for the gathers; no two written lanes share a cell (no
                // conflict), and `cells` is exclusively borrowed.
                #[allow(unsafe_code)]
                unsafe {
                    _mm512_mask_i32scatter_epi64::<8>(ptr, k0, i0, q0);
                    _mm512_mask_i32scatter_epi64::<8>(ptr, k1, i1, q1);
                }
            }
            match next {
                Some(v) => current = v,
                None => break,
            }
        }
        chunks.len() * 16
    }
}

/// `v` clamped to [`min`, `max`] by comparisons (no NaN fix-ups on the hot path), as the
/// SIMD kernel does it.
#[inline(always)]
fn clamp(v: f32, min: f32, max: f32) -> f32 {
    if v > max {
        max
    } else if v < min {
        min
    } else {
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contributes_decays_and_clamps() {
        let mut a = Accumulator::new(
            Sensor::new(2, 1).expect("sensor"),
            AccumulatorParams::default(),
        )
        .expect("accumulator");
        a.accumulate(&[
            Event::new(0, 0, 0, 1),
            Event::new(0, 0, 0, 1),
            Event::new(10, 1, 0, 0),
        ]);
        let mut out = vec![0.0; 2];
        a.render(&mut out).expect("render");
        assert!((out[0] - 0.3).abs() < 1e-6);
        assert_eq!(out[1], 0.0, "clamped at min");
        a.accumulate(&[Event::new(1_000_000, 0, 0, 1)]);
        a.render(&mut out).expect("render");
        let want = 0.3 * (-1.0f32).exp() + 0.15;
        assert!((out[0] - want).abs() < 1e-6, "{} vs {want}", out[0]);
        for k in 0..10 {
            a.accumulate(&[Event::new(1_000_001 + k, 0, 0, 1)]);
        }
        a.render(&mut out).expect("render");
        assert_eq!(out[0], 1.0, "clamped at max");
    }

    #[test]
    fn simd_kernel_is_bit_identical_to_the_scalar_code() {
        // Random events: a hot pixel (repeats within one 16-event step), addresses outside
        // the sensor, p values other than 0/1, epoch times with gaps up to seconds and one
        // past the 2^30 us relative range, for several parameter sets.
        let sensor = Sensor::new(41, 23).expect("sensor");
        let mut s = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move |n: u64| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s % n
        };
        let mut t = 1_589_163_147_368_868i64;
        let events: Vec<Event> = (0..40_000)
            .map(|i| {
                t += match rnd(100) {
                    0 => rnd(3_000_000) as i64,
                    _ if i == 20_000 => 3 * RANGE,
                    _ => rnd(40) as i64,
                };
                let hot = rnd(8) == 0;
                let x = if hot { 7 } else { rnd(44) as u16 };
                let y = if hot { 3 } else { rnd(25) as u16 };
                Event::new(t, x, y, [0, 1, 2, 255][rnd(4) as usize])
            })
            .collect();
        let variants = [
            AccumulatorParams::default(),
            AccumulatorParams {
                decay_param: 3_000.0,
                contribution: 0.04,
                neutral: 0.5,
                min: -1.0,
                ..AccumulatorParams::default()
            },
            AccumulatorParams {
                ignore_polarity: true,
                decay_param: 1e5,
                ..AccumulatorParams::default()
            },
            // tau 0 in f32 (NaN factors where dt is 0, 0 elsewhere) and infinite tau.
            AccumulatorParams {
                decay_param: 1e-50,
                min: -1.0,
                ..AccumulatorParams::default()
            },
            AccumulatorParams {
                decay_param: 1e300,
                contribution: 0.01,
                ..AccumulatorParams::default()
            },
        ];
        for p in variants {
            let scalar = {
                let mut a = Accumulator::new(sensor, p).expect("accumulator");
                for part in events.chunks(1000) {
                    a.accumulate_at(part, Level::Scalar);
                }
                a
            };
            assert!(scalar.cells.iter().any(|c| c.v != p.neutral));
            for level in crate::test_levels() {
                let mut simd = Accumulator::new(sensor, p).expect("accumulator");
                for part in events.chunks(1000) {
                    simd.accumulate_at(part, level);
                }
                for (k, (a, b)) in simd.cells.iter().zip(&scalar.cells).enumerate() {
                    assert_eq!(
                        (a.v.to_bits(), a.t),
                        (b.v.to_bits(), b.t),
                        "{level}, cell {k}, {p:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn step_resets_after_render_and_params_are_checked() {
        let params = AccumulatorParams {
            decay: Decay::Step,
            ..AccumulatorParams::default()
        };
        let mut a = Accumulator::new(Sensor::new(1, 1).expect("sensor"), params).expect("acc");
        a.accumulate(&[Event::new(5, 0, 0, 1)]);
        let mut out = [0.0];
        a.render(&mut out).expect("render");
        assert!((out[0] - 0.15).abs() < 1e-7);
        a.render(&mut out).expect("render");
        assert_eq!(out[0], 0.0);
        let bad = AccumulatorParams {
            decay_param: 0.0,
            ..AccumulatorParams::default()
        };
        assert!(Accumulator::new(Sensor::new(1, 1).expect("sensor"), bad).is_err());
    }

    #[test]
    fn bad_params_give_typed_errors_with_the_same_text() {
        let sensor = Sensor::new(1, 1).expect("sensor");
        let bad = AccumulatorParams {
            decay: Decay::Exponential,
            decay_param: -1.0,
            ..AccumulatorParams::default()
        };
        let err = Accumulator::new(sensor, bad).expect_err("negative decay_param");
        assert_eq!(
            err,
            ReprError::Parameter {
                name: "decay_param",
                value: -1.0,
                expected: "must be a positive number",
            }
        );
        assert_eq!(
            err.to_string(),
            "decay_param: must be a positive number (got -1)"
        );
        let bad = AccumulatorParams {
            min: 2.0,
            max: 1.0,
            ..AccumulatorParams::default()
        };
        let err = Accumulator::new(sensor, bad).expect_err("min above max");
        assert_eq!(err, ReprError::MinAboveMax { min: 2.0, max: 1.0 });
        assert_eq!(err.to_string(), "min: must not exceed max (2 > 1)");
    }
}
