//! An event camera with the log-intensity model.
//!
//! # Model
//!
//! The sensor sees a scene given directly in log intensity, `L(x, y, tau)`: the sum of three
//! drifting sinusoidal gratings (random orientation, period 12 to 48 pixels, amplitude 0.4 to
//! 0.7 log units) and a Gaussian blob (amplitude +-1 log unit) moving on a Lissajous path. Each
//! grating is evaluated separably (`A sin(kx x + psi(y, tau)) = A (sin(kx x) cos(psi) +
//! cos(kx x) sin(psi))` with per-column tables and per-row coefficients), so one pixel costs a
//! handful of multiply-adds. `tau` is *scene time*: it advances by `speed * dt`, and `speed` is
//! the knob of the rate control.
//!
//! Sensor time is cut into render steps on the grid `t_k = floor(k * 1e6 / render_hz)` us. At
//! each step every pixel compares `L` with its reference level `ref`: while `L` has moved by
//! `n >= 1` times the pixel's threshold `C_i` from `ref`, `n` events fire (ON when brighter),
//! at the times where the straight line between the step's two samples of `L` crosses
//! `ref +- k C_i` (rounded up to the microsecond, within `(t_{k-1}, t_k]`), and `ref` moves by
//! `n C_i`. `C_i = contrast_threshold + threshold_sigma * N(0, 1)` is drawn once per pixel from
//! the seed and clamped to at least `0.1 * contrast_threshold`.
//!
//! **Refractory period**: an event less than `refractory_us` after the pixel's previous emitted
//! event is dropped, but the reference level still moves as if it had fired (as in ESIM-like
//! simulators), so a fast pixel loses events rather than lagging behind the scene.
//!
//! **Background noise**: a Poisson process of `noise_rate_hz` per pixel (simulated as one
//! process of rate `noise_rate_hz * width * height` over the sensor with uniformly drawn pixels
//! and polarity). Noise events obey the refractory period, and a noise event is dropped when
//! its pixel already fired later within the same render step (this keeps each pixel's stream in
//! time order; the bias is negligible). They do not move the reference level.
//!
//! **Rate control**: at construction the expected scene event rate per unit of speed is
//! measured on the scene (`sum_i |dL_i/dtau| / C_i`), and the speed is set so that scene events
//! plus expected noise match `target_rate_ev_s`; then after every render step a smoothed ratio of
//! desired to produced scene events nudges the speed (an integral controller in log space). The
//! speed is capped so that no grating moves more than 0.6 rad per step (no temporal aliasing),
//! which bounds the reachable rate at low `render_hz`. When the noise alone reaches the target,
//! the scene is static.
//!
//! Everything is deterministic: the same parameters and the same sequence of calls give the
//! same events. The stream starts at sensor time 0, and the events do not depend on how time is
//! cut into [`advance`](EventSim::advance) windows.
//!
//! ```
//! use core::mem::MaybeUninit;
//! use panoptes_proto::Event;
//! use panoptes_sim::{EventSim, EventSimParams};
//! let mut sim = EventSim::new(EventSimParams { width: 64, height: 48, ..Default::default() })?;
//! let mut buf = Vec::new();
//! for k in 1..=10 {
//!     // The daemon loans `n` slots of shared memory here; `write_sorted` fills them.
//!     let n = sim.advance(k * 1_000);
//!     buf.resize(n, MaybeUninit::<Event>::uninit());
//!     assert_eq!(sim.write_sorted(0, &mut buf), n);
//! }
//! assert_eq!(sim.window_end_us(), 10_000);
//! // Or into initialised storage, in pieces.
//! let n = sim.advance(11_000);
//! let mut first = [Event::default(); 8];
//! let got = sim.write_sorted_init(0, &mut first);
//! assert_eq!(got, n.min(8));
//! # Ok::<(), panoptes_sim::SimError>(())
//! ```

use core::mem::MaybeUninit;

use panoptes_proto::Event;

use crate::SimError;
use crate::rng::SplitMix64;

const GRATINGS: usize = 3;
/// Per-row coefficients: `A cos(psi)`, `A sin(psi)` per grating, then the blob's row factor.
const COEFS: usize = 2 * GRATINGS + 1;
/// Pixels tested together before looking at any one of them.
const CHUNK: usize = 16;
/// Windows longer than this are sorted by comparison instead of counting.
const MAX_COUNTING_SPAN_US: i64 = 1 << 22;
/// Most a grating's phase may advance in one render step, radians.
const MAX_PHASE_PER_STEP_RAD: f64 = 0.6;
/// Smoothing of the rate measurement (per render step).
const RATE_SMOOTHING: f64 = 0.1;
/// Gain of the log-space speed controller (per render step).
const RATE_GAIN: f64 = 0.1;
/// A pixel whose brightness turns back must travel up to `2 C` before its next event, so it
/// fires less than `|dL| / C`; measured on this scene (the steady-state speed settles at about
/// 1.18 times the uncorrected estimate for every size and rate tried).
const HYSTERESIS_CORRECTION: f64 = 1.18;
/// The rate control keeps the speed within this factor of the calibrated one.
const SPEED_RANGE: f64 = 4.0;

/// Parameters of an [`EventSim`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EventSimParams {
    /// Sensor width in pixels, `1..=4096`.
    pub width: u16,
    /// Sensor height in pixels, `1..=4096`.
    pub height: u16,
    /// Mean contrast threshold, log units, `(0, 10]` (default 0.2).
    pub contrast_threshold: f32,
    /// Per-pixel spread of the threshold, log units, `[0, 10]` (default 0.03).
    pub threshold_sigma: f32,
    /// Refractory period after each emitted event of a pixel, microseconds (default 100).
    pub refractory_us: u32,
    /// Background-activity noise per pixel, Hz, `0..=10000` (default 0.1).
    pub noise_rate_hz: f32,
    /// Event rate the scene speed is steered to, events per second, `0.1e6..=50e6`.
    pub target_rate_ev_s: f64,
    /// Render steps per second of sensor time, `1..=100000` (default 1000).
    pub render_hz: u32,
    /// Seed of the scene, the thresholds and the noise.
    pub seed: u64,
}

impl Default for EventSimParams {
    fn default() -> Self {
        Self {
            width: 346,
            height: 260,
            contrast_threshold: 0.2,
            threshold_sigma: 0.03,
            refractory_us: 100,
            noise_rate_hz: 0.1,
            target_rate_ev_s: 1e6,
            render_hz: 1000,
            seed: 0,
        }
    }
}

impl EventSimParams {
    /// Checks every field against its documented range.
    ///
    /// # Errors
    /// The [`SimError`] variant naming the first offending field.
    pub fn validate(&self) -> Result<(), SimError> {
        let p = self;
        if !(1..=4096).contains(&p.width) || !(1..=4096).contains(&p.height) {
            return Err(SimError::InvalidSensorSize {
                width: p.width,
                height: p.height,
            });
        }
        let c_ok = p.contrast_threshold.is_finite()
            && p.contrast_threshold > 0.0
            && p.contrast_threshold <= 10.0;
        let s_ok = p.threshold_sigma.is_finite() && (0.0..=10.0).contains(&p.threshold_sigma);
        if !c_ok || !s_ok {
            return Err(SimError::InvalidThreshold {
                contrast_threshold: p.contrast_threshold,
                threshold_sigma: p.threshold_sigma,
            });
        }
        if !p.noise_rate_hz.is_finite() || !(0.0..=10_000.0).contains(&p.noise_rate_hz) {
            return Err(SimError::InvalidNoiseRate {
                noise_rate_hz: p.noise_rate_hz,
            });
        }
        if !p.target_rate_ev_s.is_finite() || !(0.1e6..=50e6).contains(&p.target_rate_ev_s) {
            return Err(SimError::InvalidTargetRate {
                target_rate_ev_s: p.target_rate_ev_s,
            });
        }
        if !(1..=100_000).contains(&p.render_hz) {
            return Err(SimError::InvalidRenderRate {
                render_hz: p.render_hz,
            });
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Grating {
    amp: f64,
    ky: f64,
    /// Temporal frequency, radians per unit of scene time.
    omega: f64,
    phase: f64,
}

#[derive(Debug, Clone, Copy)]
struct Blob {
    amp: f64,
    sigma_px: f64,
    center: [f64; 2],
    swing: [f64; 2],
    omega: [f64; 2],
    phase: [f64; 2],
}

impl Blob {
    fn position(&self, tau: f64) -> [f64; 2] {
        core::array::from_fn(|a| {
            self.center[a] + self.swing[a] * (self.omega[a] * tau + self.phase[a]).sin()
        })
    }

    /// Largest speed of the blob, pixels per unit of scene time.
    fn max_speed(&self) -> f64 {
        self.swing[0] * self.omega[0].abs() + self.swing[1] * self.omega[1].abs()
    }
}

/// The scene's log intensity at one scene time, in separable form.
#[derive(Debug, Clone)]
struct Field {
    rows: Vec<[f32; COEFS]>,
    gx: Vec<f32>,
}

impl Field {
    fn new(width: usize, height: usize) -> Self {
        Self {
            rows: vec![[0.0; COEFS]; height],
            gx: vec![0.0; width],
        }
    }

    /// Fills the coefficients for scene time `tau`: the row phases advance by a fixed angle
    /// per row, so they come from a rotation recurrence (re-anchored every 64 rows) instead of
    /// one `sin_cos` per row and grating; the blob's factors are exact within
    /// [`BLOB_EXTENT_SIGMAS`] of its centre and zero beyond (below 4e-6 of its amplitude).
    fn compute(&mut self, gratings: &[Grating; GRATINGS], blob: &Blob, tau: f64) {
        const ANCHOR_ROWS: usize = 64;
        for (g, gr) in gratings.iter().enumerate() {
            let (step_s, step_c) = gr.ky.sin_cos();
            let (mut s, mut c) = (0.0, 0.0);
            for (y, row) in self.rows.iter_mut().enumerate() {
                if y % ANCHOR_ROWS == 0 {
                    (s, c) = (gr.ky * y as f64 + gr.phase - gr.omega * tau).sin_cos();
                } else {
                    (s, c) = (s * step_c + c * step_s, c * step_c - s * step_s);
                }
                row[2 * g] = (gr.amp * c) as f32;
                row[2 * g + 1] = (gr.amp * s) as f32;
            }
        }
        let [bx, by] = blob.position(tau);
        let inv = 1.0 / (2.0 * blob.sigma_px * blob.sigma_px);
        let reach = BLOB_EXTENT_SIGMAS * blob.sigma_px;
        for (y, row) in self.rows.iter_mut().enumerate() {
            let dy = y as f64 - by;
            row[COEFS - 1] = if dy.abs() < reach {
                (blob.amp * (-dy * dy * inv).exp()) as f32
            } else {
                0.0
            };
        }
        for (x, g) in self.gx.iter_mut().enumerate() {
            let dx = x as f64 - bx;
            *g = if dx.abs() < reach {
                (-dx * dx * inv).exp() as f32
            } else {
                0.0
            };
        }
    }
}

/// The blob is cut off this many standard deviations from its centre.
const BLOB_EXTENT_SIGMAS: f64 = 5.0;

/// Per-column tables `sin(kx x)`, `cos(kx x)` of each grating.
type Columns = [Vec<f32>; 2 * GRATINGS];

#[inline]
fn eval_row(cols: &Columns, gx: &[f32], co: &[f32; COEFS], out: &mut [f32]) {
    let w = out.len();
    let (s0, c0, s1, c1, s2, c2) = (
        &cols[0][..w],
        &cols[1][..w],
        &cols[2][..w],
        &cols[3][..w],
        &cols[4][..w],
        &cols[5][..w],
    );
    let gx = &gx[..w];
    for x in 0..w {
        out[x] = ((s0[x] * co[0] + c0[x] * co[1]) + (s1[x] * co[2] + c1[x] * co[3]))
            + ((s2[x] * co[4] + c2[x] * co[5]) + gx[x] * co[6]);
    }
}

/// The same sum as [`eval_row`] (same association, so the same bits), for one pixel.
#[inline]
fn eval_pixel(cols: &Columns, gx: &[f32], co: &[f32; COEFS], x: usize) -> f32 {
    ((cols[0][x] * co[0] + cols[1][x] * co[1]) + (cols[2][x] * co[2] + cols[3][x] * co[3]))
        + ((cols[4][x] * co[4] + cols[5][x] * co[5]) + gx[x] * co[6])
}

/// Evaluates the [`CHUNK`] pixels from column `x0` into `l` and returns the bit mask of
/// those that moved from their reference `r` by at least their threshold `t`.
#[inline(always)]
fn crossing_mask(
    cols: &Columns,
    gx: &[f32],
    co: &[f32; COEFS],
    x0: usize,
    r: &[f32],
    t: &[f32],
    l: &mut [f32; CHUNK],
) -> u32 {
    let x1 = x0 + CHUNK;
    let (s0, c0, s1, c1, s2, c2, g) = (
        &cols[0][x0..x1],
        &cols[1][x0..x1],
        &cols[2][x0..x1],
        &cols[3][x0..x1],
        &cols[4][x0..x1],
        &cols[5][x0..x1],
        &gx[x0..x1],
    );
    let (r, t) = (&r[..CHUNK], &t[..CHUNK]);
    let mut mask = 0u32;
    for k in 0..CHUNK {
        let v = ((s0[k] * co[0] + c0[k] * co[1]) + (s1[k] * co[2] + c1[k] * co[3]))
            + ((s2[k] * co[4] + c2[k] * co[5]) + g[k] * co[6]);
        l[k] = v;
        mask |= u32::from((v - r[k]).abs() >= t[k]) << k;
    }
    mask
}

/// Where a step's events go: the current window or, past its end, the next one.
#[derive(Debug)]
struct Sink<'a> {
    t_end: i64,
    win: &'a mut Vec<Event>,
    carry: &'a mut Vec<Event>,
}

impl Sink<'_> {
    #[inline]
    fn push(&mut self, e: Event) {
        if e.t <= self.t_end {
            self.win.push(e);
        } else {
            self.carry.push(e);
        }
    }
}

/// One pixel's crossings within step `(t0, t1]`; returns the new reference and the number of
/// events emitted.
#[allow(clippy::too_many_arguments)] // reason: a hot inner helper; a struct would only rename them
#[inline]
fn crossings(
    l0: f32,
    l1: f32,
    r: f32,
    c: f32,
    (t0, t1): (i64, i64),
    refractory_us: i64,
    last_t: &mut i64,
    (x, y): (u16, u16),
    sink: &mut Sink<'_>,
) -> (f32, u64) {
    let (sign, p) = if l1 > r {
        (1.0f32, 1u8)
    } else {
        (-1.0f32, 0u8)
    };
    let n = (((l1 - r).abs() / c) as u32).max(1);
    let denom = l1 - l0;
    let inv = if denom == 0.0 { 0.0 } else { 1.0 / denom };
    let dt = (t1 - t0) as f32;
    let mut emitted = 0;
    for k in 1..=n {
        let level = r + sign * k as f32 * c;
        let f = if denom == 0.0 {
            1.0
        } else {
            ((level - l0) * inv).clamp(0.0, 1.0)
        };
        // ceil of a non-negative value without a libm call.
        let v = f * dt;
        let whole = v as i64;
        let t = (t0 + whole + i64::from((whole as f32) < v)).clamp(t0 + 1, t1);
        if t - *last_t >= refractory_us {
            sink.push(Event::new(t, x, y, p));
            *last_t = t;
            emitted += 1;
        }
    }
    (r + sign * n as f32 * c, emitted)
}

/// Sorts `events` (all with `start < t <= start + span`) by time, stably, handing each to
/// `put(sorted_index, event)`.
fn counting_sort(
    events: &[Event],
    start: i64,
    span: i64,
    hist: &mut Vec<u32>,
    mut put: impl FnMut(usize, Event),
) {
    hist.clear();
    hist.resize(span.max(0) as usize + 1, 0);
    for e in events {
        hist[(e.t - start - 1) as usize] += 1;
    }
    let mut acc = 0u32;
    for h in hist.iter_mut() {
        let c = *h;
        *h = acc;
        acc += c;
    }
    for e in events {
        let slot = &mut hist[(e.t - start - 1) as usize];
        put(*slot as usize, *e);
        *slot += 1;
    }
}

/// End time of render step `k`, microseconds.
fn step_time_us(k: u64, render_hz: u32) -> i64 {
    (u128::from(k) * 1_000_000 / u128::from(render_hz)) as i64
}

/// The event camera. See the [module docs](self) for the model.
#[derive(Debug, Clone)]
pub struct EventSim {
    params: EventSimParams,
    width: usize,
    height: usize,
    gratings: [Grating; GRATINGS],
    blob: Blob,
    cols: Columns,
    cur: Field,
    prev: Field,
    /// Row stride of the per-pixel arrays: `width` rounded up to a multiple of [`CHUNK`];
    /// padding pixels have an infinite threshold and never fire.
    stride: usize,
    ref_level: Vec<f32>,
    thr: Vec<f32>,
    last_t: Vec<i64>,
    noise_rng: SplitMix64,
    /// Mean interval of the sensor-wide noise process, microseconds (infinite without noise).
    noise_interval_us: f64,
    next_noise_us: f64,
    tau: f64,
    speed: f64,
    speed_min: f64,
    speed_max: f64,
    /// Anti-aliasing limit of the speed.
    speed_cap: f64,
    desired_scene_rate_ev_s: f64,
    acc_events: f64,
    acc_desired: f64,
    step_index: u64,
    step_t_us: i64,
    window_start_us: i64,
    window_end_us: i64,
    win: Vec<Event>,
    carry: Vec<Event>,
    sorted: Vec<Event>,
    sorted_valid: bool,
    hist: Vec<u32>,
    total_events: u64,
}

impl EventSim {
    /// Validates `params` and allocates everything the simulation needs.
    ///
    /// # Errors
    /// See [`EventSimParams::validate`].
    pub fn new(params: EventSimParams) -> Result<Self, SimError> {
        params.validate()?;
        let (width, height) = (usize::from(params.width), usize::from(params.height));
        let stride = width.div_ceil(CHUNK) * CHUNK;
        let n_pix = width * height;

        let mut rng = SplitMix64::derived(params.seed, 10);
        let mut kx = [0.0f64; GRATINGS];
        let omegas = [1.0, rng.uniform(0.6, 0.9), rng.uniform(0.4, 0.8)];
        let gratings: [Grating; GRATINGS] = core::array::from_fn(|g| {
            let period_px = rng.uniform(12.0, 48.0);
            let angle = rng.uniform(0.0, core::f64::consts::TAU);
            let k = core::f64::consts::TAU / period_px;
            kx[g] = k * angle.cos();
            Grating {
                amp: rng.uniform(0.4, 0.7),
                ky: k * angle.sin(),
                omega: omegas[g] * if rng.below(2) == 0 { 1.0 } else { -1.0 },
                phase: rng.uniform(0.0, core::f64::consts::TAU),
            }
        });
        let (wf, hf) = (width as f64, height as f64);
        let blob = Blob {
            amp: if rng.below(2) == 0 { 1.0 } else { -1.0 },
            sigma_px: (wf.min(hf) / 10.0).max(1.5),
            center: [wf / 2.0, hf / 2.0],
            swing: [0.35 * wf, 0.35 * hf],
            omega: [rng.uniform(0.1, 0.2), rng.uniform(0.1, 0.2)],
            phase: [
                rng.uniform(0.0, core::f64::consts::TAU),
                rng.uniform(0.0, core::f64::consts::TAU),
            ],
        };
        let cols: Columns = core::array::from_fn(|j| {
            let k = kx[j / 2];
            (0..stride)
                .map(|x| {
                    let a = k * x as f64;
                    (if j % 2 == 0 { a.sin() } else { a.cos() }) as f32
                })
                .collect()
        });

        let mut thr_rng = SplitMix64::derived(params.seed, 11);
        let c = f64::from(params.contrast_threshold);
        let sigma = f64::from(params.threshold_sigma);
        let thr: Vec<f32> = (0..height * stride)
            .map(|i| {
                if i % stride < width {
                    (c + sigma * thr_rng.normal()).max(0.1 * c) as f32
                } else {
                    f32::INFINITY
                }
            })
            .collect();

        let mut cur = Field::new(stride, height);
        cur.compute(&gratings, &blob, 0.0);
        let prev = cur.clone();
        // Start in the steady state of a moving pixel: its last event level lies uniformly
        // within one threshold behind the current brightness (behind = against the direction
        // the brightness is about to move).
        let mut ahead = Field::new(stride, height);
        ahead.compute(&gratings, &blob, 1e-3);
        let mut lrow = vec![0.0f32; stride];
        let mut lahead = vec![0.0f32; stride];
        let mut ref_level = vec![0.0f32; height * stride];
        for y in 0..height {
            eval_row(&cols, &cur.gx, &cur.rows[y], &mut lrow);
            eval_row(&cols, &ahead.gx, &ahead.rows[y], &mut lahead);
            for (x, r) in ref_level[y * stride..y * stride + width]
                .iter_mut()
                .enumerate()
            {
                let back = thr[y * stride + x] * thr_rng.next_f64() as f32;
                *r = if lahead[x] >= lrow[x] {
                    lrow[x] - back
                } else {
                    lrow[x] + back
                };
            }
        }

        let mut noise_rng = SplitMix64::derived(params.seed, 12);
        let noise_total_hz = f64::from(params.noise_rate_hz) * n_pix as f64;
        let noise_interval_us = if noise_total_hz > 0.0 {
            1e6 / noise_total_hz
        } else {
            f64::INFINITY
        };
        let next_noise_us = noise_rng.exponential() * noise_interval_us;

        let dt_s = 1.0 / f64::from(params.render_hz);
        let max_omega = gratings
            .iter()
            .map(|g| g.omega.abs())
            .fold(0.0f64, f64::max);
        let speed_max = (MAX_PHASE_PER_STEP_RAD / (max_omega * dt_s))
            .min(0.5 * blob.sigma_px / (blob.max_speed() * dt_s).max(1e-12));
        let desired = params.target_rate_ev_s - noise_total_hz;

        let mut sim = Self {
            params,
            width,
            height,
            gratings,
            blob,
            cols,
            cur,
            prev,
            stride,
            ref_level,
            thr,
            last_t: vec![i64::MIN / 4; height * stride],
            noise_rng,
            noise_interval_us,
            next_noise_us,
            tau: 0.0,
            speed: 0.0,
            speed_min: 0.0,
            speed_max,
            speed_cap: speed_max,
            desired_scene_rate_ev_s: desired.max(0.0),
            acc_events: 0.0,
            acc_desired: 0.0,
            step_index: 0,
            step_t_us: 0,
            window_start_us: 0,
            window_end_us: 0,
            win: Vec::with_capacity((params.target_rate_ev_s * 0.004) as usize + 1024),
            carry: Vec::with_capacity(
                (params.target_rate_ev_s * 2.0 * dt_s).min(1e8) as usize + 1024,
            ),
            sorted: Vec::new(),
            sorted_valid: false,
            hist: Vec::with_capacity(1 << 17),
            total_events: 0,
        };
        if sim.desired_scene_rate_ev_s > 0.0 {
            let per_speed = sim.rate_per_unit_speed();
            let s0 = if per_speed > 0.0 {
                sim.desired_scene_rate_ev_s / per_speed
            } else {
                sim.speed_max
            };
            sim.set_speed_bounds(s0);
        }
        Ok(sim)
    }

    /// Sets the speed to the calibrated `s0` and lets the control move it within a factor of
    /// [`SPEED_RANGE`] (the calibration is good to about 25%; the bound prevents wind-up while
    /// the first crossings build up), never above the anti-aliasing cap.
    fn set_speed_bounds(&mut self, s0: f64) {
        self.speed_max = (s0 * SPEED_RANGE).min(self.speed_cap);
        self.speed_min = (s0 / SPEED_RANGE).min(self.speed_max);
        self.speed = s0.clamp(self.speed_min, self.speed_max);
    }

    /// Expected scene events per second at speed 1: `sum_i |dL_i/dtau| / C_i`, estimated by
    /// finite differences at a few scene times on a subset of rows, divided by
    /// [`HYSTERESIS_CORRECTION`].
    fn rate_per_unit_speed(&mut self) -> f64 {
        const DTAU: f64 = 1e-3;
        const SAMPLES: usize = 4;
        let row_step = (self.width * self.height / 50_000).clamp(1, self.height.max(1));
        let mut a = Field::new(self.stride, self.height);
        let mut b = Field::new(self.stride, self.height);
        let mut la = vec![0.0f32; self.stride];
        let mut lb = vec![0.0f32; self.stride];
        let mut sum = 0.0f64;
        for s in 0..SAMPLES {
            let tau = s as f64 * 3.7;
            a.compute(&self.gratings, &self.blob, tau);
            b.compute(&self.gratings, &self.blob, tau + DTAU);
            for y in (0..self.height).step_by(row_step) {
                eval_row(&self.cols, &a.gx, &a.rows[y], &mut la);
                eval_row(&self.cols, &b.gx, &b.rows[y], &mut lb);
                let thr = &self.thr[y * self.stride..(y + 1) * self.stride];
                for ((&p, &q), &c) in la.iter().zip(&lb).zip(thr) {
                    sum += f64::from((q - p).abs() / c);
                }
            }
        }
        sum * row_step as f64 / (SAMPLES as f64 * DTAU) / HYSTERESIS_CORRECTION
    }

    /// The parameters.
    #[must_use]
    pub fn params(&self) -> &EventSimParams {
        &self.params
    }

    /// Start (exclusive) of the current window, microseconds.
    #[must_use]
    pub fn window_start_us(&self) -> i64 {
        self.window_start_us
    }

    /// End (inclusive) of the current window: the `t_end_us` of the last
    /// [`advance`](Self::advance) that moved time forward.
    #[must_use]
    pub fn window_end_us(&self) -> i64 {
        self.window_end_us
    }

    /// Number of events in the current window.
    #[must_use]
    pub fn window_len(&self) -> usize {
        self.win.len()
    }

    /// The current window's events in generation order (not sorted; for tests and tools).
    #[must_use]
    pub fn window_events(&self) -> &[Event] {
        &self.win
    }

    /// Current scene speed (scene-time units per second of sensor time) set by the rate
    /// control.
    #[must_use]
    pub fn scene_speed(&self) -> f64 {
        self.speed
    }

    /// Events produced so far over all windows.
    #[must_use]
    pub fn total_events(&self) -> u64 {
        self.total_events
    }

    /// Changes the target rate (same range as [`EventSimParams::target_rate_ev_s`]); the rate
    /// control follows within a few tens of render steps.
    ///
    /// # Errors
    /// [`SimError::InvalidTargetRate`].
    pub fn set_target_rate(&mut self, target_rate_ev_s: f64) -> Result<(), SimError> {
        let params = EventSimParams {
            target_rate_ev_s,
            ..self.params
        };
        params.validate()?;
        let noise = f64::from(self.params.noise_rate_hz) * (self.width * self.height) as f64;
        let desired = (target_rate_ev_s - noise).max(0.0);
        if self.desired_scene_rate_ev_s > 0.0 && desired > 0.0 && self.speed > 0.0 {
            let ratio = desired / self.desired_scene_rate_ev_s;
            self.speed_min *= ratio;
            self.speed_max = (self.speed_max * ratio).min(self.speed_cap);
            self.speed = (self.speed * ratio).clamp(self.speed_min, self.speed_max);
        } else if desired > 0.0 {
            let per_speed = self.rate_per_unit_speed();
            let s0 = if per_speed > 0.0 {
                desired / per_speed
            } else {
                self.speed_max
            };
            self.set_speed_bounds(s0);
        } else {
            self.speed = 0.0;
        }
        self.params = params;
        self.desired_scene_rate_ev_s = desired;
        self.acc_events = 0.0;
        self.acc_desired = 0.0;
        Ok(())
    }

    /// Simulates sensor time from the end of the previous window (0 at first) up to `t_end_us`
    /// (every render step in between, so a huge jump costs its full simulation) and keeps
    /// the events with `t` in `(previous end, t_end_us]` as the current window; returns their
    /// count. A `t_end_us` not after the previous end gives an empty window and leaves time
    /// where it was. Allocates nothing once the internal buffers have reached the largest
    /// window so far.
    pub fn advance(&mut self, t_end_us: i64) -> usize {
        self.win.clear();
        self.sorted_valid = false;
        self.window_start_us = self.window_end_us;
        if t_end_us <= self.window_end_us {
            return 0;
        }
        self.window_end_us = t_end_us;
        for e in &self.carry {
            if e.t <= t_end_us {
                self.win.push(*e);
            }
        }
        self.carry.retain(|e| e.t > t_end_us);
        while self.step_t_us < t_end_us {
            self.step(t_end_us);
        }
        self.total_events += self.win.len() as u64;
        self.win.len()
    }

    /// Writes the current window's events sorted by time, from sorted index `skip` on, as many
    /// as fit in `out`; returns how many were written (0 when `skip >= window_len()`). With
    /// `skip == 0` and room for the whole window the events are scattered straight into `out`
    /// (a counting sort on the microsecond offset, O(n + window length in us)); otherwise they
    /// go through an internal sorted buffer built once per window, which gives exactly the same
    /// order. Ties keep generation order (pixel scan order, then noise); windows longer than
    /// 2^22 us are sorted by `(t, y, x, p)` instead. Allocates nothing unless the window holds
    /// more events, or spans more microseconds, than any before.
    pub fn write_sorted(&mut self, skip: usize, out: &mut [MaybeUninit<Event>]) -> usize {
        self.write_sorted_with(skip, out, |o, e| {
            o.write(e);
        })
    }

    /// [`write_sorted`](Self::write_sorted) into initialised storage (same paths, same order).
    pub fn write_sorted_init(&mut self, skip: usize, out: &mut [Event]) -> usize {
        self.write_sorted_with(skip, out, |o, e| *o = e)
    }

    fn write_sorted_with<T>(
        &mut self,
        skip: usize,
        out: &mut [T],
        put: impl Fn(&mut T, Event),
    ) -> usize {
        let n = self.win.len();
        if skip >= n || out.is_empty() {
            return 0;
        }
        let span = self.window_end_us - self.window_start_us;
        if skip == 0 && out.len() >= n && !self.sorted_valid && span <= MAX_COUNTING_SPAN_US {
            let out = &mut out[..n];
            counting_sort(
                &self.win,
                self.window_start_us,
                span,
                &mut self.hist,
                |i, e| put(&mut out[i], e),
            );
            return n;
        }
        self.ensure_sorted();
        let m = (n - skip).min(out.len());
        for (o, e) in out.iter_mut().zip(&self.sorted[skip..skip + m]) {
            put(o, *e);
        }
        m
    }

    fn ensure_sorted(&mut self) {
        if self.sorted_valid {
            return;
        }
        let n = self.win.len();
        self.sorted.clear();
        self.sorted.resize(n, Event::default());
        let span = self.window_end_us - self.window_start_us;
        if span <= MAX_COUNTING_SPAN_US {
            let sorted = &mut self.sorted;
            counting_sort(
                &self.win,
                self.window_start_us,
                span,
                &mut self.hist,
                |i, e| sorted[i] = e,
            );
        } else {
            self.sorted.copy_from_slice(&self.win);
            self.sorted.sort_unstable_by_key(|e| (e.t, e.y, e.x, e.p));
        }
        self.sorted_valid = true;
    }

    /// Simulates the next render step; events past `t_end` go to the carry buffer.
    fn step(&mut self, t_end: i64) {
        let k = self.step_index + 1;
        let t0 = self.step_t_us;
        let t1 = step_time_us(k, self.params.render_hz);
        let dt_us = t1 - t0;
        self.tau += self.speed * dt_us as f64 * 1e-6;
        core::mem::swap(&mut self.cur, &mut self.prev);
        self.cur.compute(&self.gratings, &self.blob, self.tau);
        let scene_events = self.scan((t0, t1), t_end);
        self.noise((t0, t1), t_end);
        self.control(scene_events, dt_us);
        self.step_index = k;
        self.step_t_us = t1;
    }

    /// Compares every pixel with its reference and emits the scene's events of one step.
    fn scan(&mut self, (t0, t1): (i64, i64), t_end: i64) -> u64 {
        let Self {
            stride,
            cols,
            cur,
            prev,
            ref_level,
            thr,
            last_t,
            win,
            carry,
            params,
            ..
        } = self;
        let stride = *stride;
        let refractory_us = i64::from(params.refractory_us);
        let mut sink = Sink { t_end, win, carry };
        let mut count = 0u64;
        for (y, ((refs, ths), lts)) in ref_level
            .chunks_exact_mut(stride)
            .zip(thr.chunks_exact(stride))
            .zip(last_t.chunks_exact_mut(stride))
            .enumerate()
        {
            let co = &cur.rows[y];
            let prev_co = &prev.rows[y];
            for (xc, ((rc, tc), lc)) in refs
                .chunks_exact_mut(CHUNK)
                .zip(ths.chunks_exact(CHUNK))
                .zip(lts.chunks_exact_mut(CHUNK))
                .enumerate()
            {
                let x0 = xc * CHUNK;
                let mut l = [0.0f32; CHUNK];
                let mut mask = crossing_mask(cols, &cur.gx, co, x0, rc, tc, &mut l);
                if mask == 0 {
                    continue;
                }
                // Load the chunk's last-event times up front: their cache misses then overlap
                // instead of each waiting behind the branches of the previous pixel.
                let mut last = [0i64; CHUNK];
                last.copy_from_slice(lc);
                while mask != 0 {
                    let k = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    let x = x0 + k;
                    let l0 = eval_pixel(cols, &prev.gx, prev_co, x);
                    let (new_ref, n) = crossings(
                        l0,
                        l[k],
                        rc[k],
                        tc[k],
                        (t0, t1),
                        refractory_us,
                        &mut last[k],
                        (x as u16, y as u16),
                        &mut sink,
                    );
                    rc[k] = new_ref;
                    count += n;
                }
                lc.copy_from_slice(&last);
            }
        }
        count
    }

    /// Emits the background-noise events of one step.
    fn noise(&mut self, (t0, t1): (i64, i64), t_end: i64) {
        let n_pix = (self.width * self.height) as u64;
        let refractory_us = i64::from(self.params.refractory_us);
        let mut sink = Sink {
            t_end,
            win: &mut self.win,
            carry: &mut self.carry,
        };
        while self.next_noise_us <= t1 as f64 {
            let i = self.noise_rng.below(n_pix) as usize;
            let p = (self.noise_rng.next_u64() >> 63) as u8;
            let t = (self.next_noise_us.ceil() as i64).clamp(t0 + 1, t1);
            let (x, y) = (i % self.width, i / self.width);
            let last = &mut self.last_t[y * self.stride + x];
            if t - *last >= refractory_us {
                sink.push(Event::new(t, x as u16, y as u16, p));
                *last = t;
            }
            self.next_noise_us += self.noise_rng.exponential() * self.noise_interval_us;
        }
    }

    /// Steers the scene speed towards the desired scene event rate.
    fn control(&mut self, scene_events: u64, dt_us: i64) {
        if self.desired_scene_rate_ev_s <= 0.0 {
            self.speed = 0.0;
            return;
        }
        let desired = self.desired_scene_rate_ev_s * dt_us as f64 * 1e-6;
        self.acc_events = self.acc_events * (1.0 - RATE_SMOOTHING) + scene_events as f64;
        self.acc_desired = self.acc_desired * (1.0 - RATE_SMOOTHING) + desired;
        let factor = if self.acc_events > 0.0 {
            (self.acc_desired / self.acc_events).powf(RATE_GAIN)
        } else {
            1.25
        };
        self.speed = (self.speed * factor.clamp(0.8, 1.25)).clamp(self.speed_min, self.speed_max);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly on any error")]
mod tests {
    use super::*;

    fn params(width: u16, height: u16, rate: f64) -> EventSimParams {
        EventSimParams {
            width,
            height,
            target_rate_ev_s: rate,
            seed: 5,
            ..EventSimParams::default()
        }
    }

    /// Runs `windows` windows of `window_us` and returns all events via the one-shot path.
    fn run(sim: &mut EventSim, windows: usize, window_us: i64) -> Vec<Event> {
        let mut all = Vec::new();
        for _ in 0..windows {
            let t_end = sim.window_end_us() + window_us;
            let n = sim.advance(t_end);
            let mut buf = vec![Event::default(); n];
            assert_eq!(sim.write_sorted_init(0, &mut buf), n);
            all.extend_from_slice(&buf);
        }
        all
    }

    fn rate_of(p: EventSimParams, warmup_us: i64, measure_us: i64) -> f64 {
        let mut sim = EventSim::new(p).unwrap();
        sim.advance(warmup_us);
        let mut n = 0usize;
        let mut t = warmup_us;
        while t < warmup_us + measure_us {
            t += 1_000;
            n += sim.advance(t);
        }
        n as f64 / (measure_us as f64 * 1e-6)
    }

    #[test]
    fn several_crossings_in_one_step_are_interpolated() {
        let (mut win, mut carry) = (Vec::new(), Vec::new());
        let mut sink = Sink {
            t_end: 2_000,
            win: &mut win,
            carry: &mut carry,
        };
        let mut last = i64::MIN / 4;
        // From 0 to 0.65 over (1000, 2000] with C = 0.2: crossings at 0.2, 0.4, 0.6.
        let (r, n) = crossings(
            0.0,
            0.65,
            0.0,
            0.2,
            (1_000, 2_000),
            0,
            &mut last,
            (3, 4),
            &mut sink,
        );
        assert!((r - 0.6).abs() < 1e-6 && n == 3);
        let times: Vec<i64> = win.iter().map(|e| e.t).collect();
        assert_eq!(times, [1_308, 1_616, 1_924]);
        assert!(win.iter().all(|e| e.p == 1 && (e.x, e.y) == (3, 4)));
        // Downwards with a 400 us refractory period: the middle event is dropped, but the
        // reference still moves by all three thresholds.
        win.clear();
        let mut sink = Sink {
            t_end: 2_000,
            win: &mut win,
            carry: &mut carry,
        };
        let mut last = i64::MIN / 4;
        let (r, n) = crossings(
            0.0,
            -0.65,
            0.0,
            0.2,
            (1_000, 2_000),
            400,
            &mut last,
            (0, 0),
            &mut sink,
        );
        assert!((r + 0.6).abs() < 1e-6 && n == 2);
        let times: Vec<i64> = win.iter().map(|e| e.t).collect();
        assert_eq!(times, [1_308, 1_924]);
        assert!(win.iter().all(|e| e.p == 0));
        assert!(carry.is_empty());
    }

    #[test]
    fn validates_params() {
        let ok = params(346, 260, 1e6);
        assert!(EventSim::new(ok).is_ok());
        for bad in [
            EventSimParams { width: 0, ..ok },
            EventSimParams { height: 4097, ..ok },
            EventSimParams {
                contrast_threshold: 0.0,
                ..ok
            },
            EventSimParams {
                threshold_sigma: f32::NAN,
                ..ok
            },
            EventSimParams {
                noise_rate_hz: -1.0,
                ..ok
            },
            EventSimParams {
                target_rate_ev_s: 0.05e6,
                ..ok
            },
            EventSimParams {
                target_rate_ev_s: 51e6,
                ..ok
            },
            EventSimParams { render_hz: 0, ..ok },
        ] {
            assert!(EventSim::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn rates_track_target_346x260() {
        for rate in [0.1e6, 1e6, 5e6, 20e6] {
            let got = rate_of(params(346, 260, rate), 0, 200_000);
            assert!(
                (got / rate - 1.0).abs() < 0.2,
                "target {rate}, got {got} ev/s"
            );
        }
    }

    #[test]
    fn rate_tracks_target_1280x720_20mev() {
        let rate = 20e6;
        let got = rate_of(params(1280, 720, rate), 0, 200_000);
        assert!((got / rate - 1.0).abs() < 0.2, "target {rate}, got {got}");
    }

    #[test]
    fn stream_invariants_balance_and_refractory() {
        let p = params(346, 260, 20e6);
        let mut sim = EventSim::new(p).unwrap();
        let events = run(&mut sim, 50, 1_000);
        assert!(events.len() > 500_000);
        let mut last = vec![i64::MIN / 4; 346 * 260];
        let mut prev_t = 0;
        let mut on = 0usize;
        for e in &events {
            assert!(e.t > 0 && e.t >= prev_t);
            assert!(e.x < 346 && e.y < 260 && e.p <= 1 && e.pad == [0; 3]);
            let i = usize::from(e.y) * 346 + usize::from(e.x);
            assert!(e.t - last[i] >= 100, "refractory violated at {e:?}");
            last[i] = e.t;
            prev_t = e.t;
            on += usize::from(e.p);
        }
        let on_frac = on as f64 / events.len() as f64;
        assert!((0.4..0.6).contains(&on_frac), "ON fraction {on_frac}");
    }

    #[test]
    fn windows_are_half_open_and_independent_of_cutting() {
        let p = params(128, 96, 2e6);
        let mut a = EventSim::new(p).unwrap();
        let mut b = EventSim::new(p).unwrap();
        let ea = run(&mut a, 20, 1_000);
        // Odd windows that straddle render steps, and an empty one.
        let mut eb = Vec::new();
        let mut t = 0;
        for dt in [333, 1, 0, 2_500, 777, 6_000, 10_389] {
            t += dt;
            let n = b.advance(t);
            assert!(b.window_events().iter().all(|e| e.t > t - dt && e.t <= t));
            let mut out = vec![Event::default(); n];
            assert_eq!(b.write_sorted_init(0, &mut out), n);
            eb.extend_from_slice(&out);
        }
        assert_eq!(t, 20_000);
        // Same multiset per microsecond; the order within one microsecond may differ.
        let key = |e: &Event| (e.t, e.y, e.x, e.p);
        let mut sa = ea.clone();
        let mut sb = eb.clone();
        sa.sort_by_key(key);
        sb.sort_by_key(key);
        assert_eq!(sa, sb);
    }

    #[test]
    fn deterministic() {
        let p = params(200, 150, 5e6);
        let ea = run(&mut EventSim::new(p).unwrap(), 30, 1_000);
        let eb = run(&mut EventSim::new(p).unwrap(), 30, 1_000);
        assert!(!ea.is_empty());
        assert!(ea == eb);
        let ec = run(
            &mut EventSim::new(EventSimParams { seed: 6, ..p }).unwrap(),
            30,
            1_000,
        );
        assert!(ea != ec);
    }

    #[test]
    fn static_scene_gives_noise_only() {
        // Noise alone (2 Hz * 90k pixels = 180k ev/s) exceeds the 0.1 Mev/s target: static.
        let p = EventSimParams {
            noise_rate_hz: 2.0,
            target_rate_ev_s: 0.1e6,
            ..params(346, 260, 0.1e6)
        };
        let mut sim = EventSim::new(p).unwrap();
        let n = sim.advance(1_000_000);
        assert_eq!(sim.scene_speed(), 0.0);
        let expected = 2.0 * 346.0 * 260.0;
        assert!(
            (n as f64 / expected - 1.0).abs() < 0.03,
            "{n} events, expected {expected}"
        );
        let on = sim.window_events().iter().filter(|e| e.p == 1).count();
        assert!((on as f64 / n as f64 - 0.5).abs() < 0.02);
    }

    #[test]
    fn partial_writes_match_one_shot() {
        let p = params(160, 120, 5e6);
        let mut sim = EventSim::new(p).unwrap();
        sim.advance(3_000);
        let n = sim.advance(5_000);
        assert!(n > 1000);
        let mut one_shot = vec![Event::default(); n + 5];
        assert_eq!(sim.write_sorted_init(0, &mut one_shot), n);
        one_shot.truncate(n);
        let mut direct = vec![MaybeUninit::<Event>::uninit(); n];
        assert_eq!(sim.write_sorted(0, &mut direct), n);
        let mut pieced = Vec::new();
        let mut skip = 0;
        for size in [1usize, 7, 100, 1000].into_iter().cycle() {
            if skip >= n {
                break;
            }
            let mut chunk = vec![Event::default(); size];
            let m = sim.write_sorted_init(skip, &mut chunk);
            assert_eq!(m, size.min(n - skip));
            pieced.extend_from_slice(&chunk[..m]);
            skip += m;
        }
        assert_eq!(pieced, one_shot);
        assert!(one_shot.windows(2).all(|w| w[0].t <= w[1].t));
        assert_eq!(sim.write_sorted(n, &mut direct), 0);
    }

    #[test]
    fn sorted_output_is_a_stable_sort_of_the_window() {
        let p = params(100, 80, 3e6);
        let mut sim = EventSim::new(p).unwrap();
        sim.advance(2_000);
        let n = sim.advance(4_500);
        let mut expect = sim.window_events().to_vec();
        expect.sort_by_key(|e| e.t); // stable, like the counting sort
        let mut got = vec![Event::default(); n];
        sim.write_sorted_init(0, &mut got);
        assert_eq!(got, expect);
        // A window longer than the counting-sort limit goes through the comparison sort.
        let mut sim = EventSim::new(params(32, 24, 0.1e6)).unwrap();
        let n = sim.advance(MAX_COUNTING_SPAN_US + 10);
        let mut got = vec![Event::default(); n];
        sim.write_sorted_init(0, &mut got);
        assert!(got.windows(2).all(|w| w[0].t <= w[1].t));
    }

    #[test]
    fn no_growth_after_warmup() {
        let p = params(346, 260, 5e6);
        let mut sim = EventSim::new(p).unwrap();
        let mut out = vec![MaybeUninit::<Event>::uninit(); 100_000];
        for k in 1..=30 {
            let n = sim.advance(k * 1_000);
            sim.write_sorted(0, &mut out[..n]);
        }
        let caps = (
            sim.win.capacity(),
            sim.carry.capacity(),
            sim.hist.capacity(),
        );
        for k in 31..=60 {
            let n = sim.advance(k * 1_000);
            sim.write_sorted(0, &mut out[..n]);
        }
        assert_eq!(
            caps,
            (
                sim.win.capacity(),
                sim.carry.capacity(),
                sim.hist.capacity()
            )
        );
    }
}
