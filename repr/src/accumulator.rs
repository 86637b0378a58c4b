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

/// One pixel's state, kept together so that an event touches one cache line.
#[derive(Debug, Clone, Copy)]
struct Cell {
    /// Time of the last decay, microseconds.
    t: i64,
    /// Potential.
    v: f32,
}

/// `exp(-dt / tau)` for integer `dt` below 2^24 us as the product of two table entries
/// (`dt = hi * 4096 + lo`): two L1-resident loads and a multiply per event instead of a
/// polynomial, within 2 ulp of the exact value.
#[derive(Debug, Clone)]
struct DecayTable {
    lo: Vec<f32>,
    hi: Vec<f32>,
}

const TABLE_BITS: u32 = 12;
const TABLE_LEN: usize = 1 << TABLE_BITS;

impl DecayTable {
    fn new(tau_us: f64) -> DecayTable {
        let entry = |dt: f64| (-dt / tau_us).exp() as f32;
        DecayTable {
            lo: (0..TABLE_LEN).map(|i| entry(i as f64)).collect(),
            hi: (0..TABLE_LEN)
                .map(|i| entry((i * TABLE_LEN) as f64))
                .collect(),
        }
    }

    #[inline]
    fn factor(&self, dt: i64, tau_us: f32) -> f32 {
        let d = dt.max(0) as u64;
        if d < 1 << (2 * TABLE_BITS) {
            let d = d as usize;
            self.hi[d >> TABLE_BITS] * self.lo[d & (TABLE_LEN - 1)]
        } else {
            fastexp::exp(-(dt as f32) / tau_us)
        }
    }
}

/// The accumulator state.
#[derive(Debug, Clone)]
pub struct Accumulator {
    sensor: Sensor,
    params: AccumulatorParams,
    cells: Vec<Cell>,
    highest_t: i64,
    table: Option<DecayTable>,
}

impl Accumulator {
    /// An accumulator for `sensor`.
    pub fn new(sensor: Sensor, params: AccumulatorParams) -> Result<Accumulator, ReprError> {
        let bad = |name, reason: String| Err(ReprError::Parameter { name, reason });
        if params.min.is_nan() || params.max.is_nan() || params.min > params.max {
            return bad(
                "min",
                format!("must not exceed max ({} > {})", params.min, params.max),
            );
        }
        if matches!(params.decay, Decay::Exponential | Decay::Linear)
            && !(params.decay_param > 0.0 && params.decay_param.is_finite())
        {
            return bad(
                "decay_param",
                format!("must be a positive number (got {})", params.decay_param),
            );
        }
        Ok(Accumulator {
            sensor,
            params,
            cells: vec![
                Cell {
                    t: 0,
                    v: params.neutral
                };
                sensor.pixels()
            ],
            highest_t: 0,
            table: (params.decay == Decay::Exponential)
                .then(|| DecayTable::new(params.decay_param)),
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
            t: 0,
            v: self.params.neutral,
        });
        self.highest_t = 0;
    }

    #[inline]
    fn decay_to(
        params: &AccumulatorParams,
        table: Option<&DecayTable>,
        v: f32,
        from: i64,
        to: i64,
    ) -> f32 {
        let dt = to - from;
        match params.decay {
            Decay::Exponential => {
                let tau = params.decay_param as f32;
                let f = match table {
                    Some(t) => t.factor(dt, tau),
                    None => fastexp::exp(-(dt as f32) / tau),
                };
                (v - params.neutral) * f + params.neutral
            }
            Decay::Linear => {
                let d = (dt as f64 * params.decay_param) as f32;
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
        let p = self.params;
        let decays = matches!(p.decay, Decay::Exponential | Decay::Linear);
        let table = self.table.as_ref();
        for e in events {
            let Some(i) = self.sensor.index(e) else {
                continue;
            };
            let cell = &mut self.cells[i];
            let mut v = cell.v;
            if decays {
                v = Self::decay_to(&p, table, v, cell.t, e.t);
                cell.t = e.t;
            }
            // Branch-free sign (polarity is unpredictable).
            let sign = i32::from(p.ignore_polarity || e.p != 0) * 2 - 1;
            let c = p.contribution * sign as f32;
            let v = v + c;
            // Comparisons rather than f32::max/min: no NaN fix-ups on the hot path.
            cell.v = if v > p.max {
                p.max
            } else if v < p.min {
                p.min
            } else {
                v
            };
        }
        if let Some(last) = events.last() {
            self.highest_t = last.t;
        }
    }

    /// Writes the potential surface into `out` (applying synchronous decay or the step reset
    /// when configured).
    pub fn render(&mut self, out: &mut [f32]) -> Result<(), ReprError> {
        check_len(self.len(), out.len())?;
        let p = self.params;
        if p.synchronous_decay && matches!(p.decay, Decay::Exponential | Decay::Linear) {
            let to = self.highest_t;
            for cell in &mut self.cells {
                cell.v = Self::decay_to(&p, self.table.as_ref(), cell.v, cell.t, to);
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
}
