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

/// The accumulator state.
#[derive(Debug, Clone)]
pub struct Accumulator {
    sensor: Sensor,
    params: AccumulatorParams,
    potential: Vec<f32>,
    last_t: Vec<i64>,
    highest_t: i64,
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
            potential: vec![params.neutral; sensor.pixels()],
            last_t: vec![0; sensor.pixels()],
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
        self.potential.len()
    }

    /// Always false.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Resets every potential to neutral and every update time to 0.
    pub fn reset(&mut self) {
        self.potential.fill(self.params.neutral);
        self.last_t.fill(0);
        self.highest_t = 0;
    }

    #[inline]
    fn decay_to(params: &AccumulatorParams, v: f32, from: i64, to: i64) -> f32 {
        let dt = to - from;
        match params.decay {
            Decay::Exponential => {
                (v - params.neutral) * fastexp::exp(-(dt as f32) / params.decay_param as f32)
                    + params.neutral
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
        for e in events {
            let Some(i) = self.sensor.index(e) else {
                continue;
            };
            let mut v = self.potential[i];
            if decays {
                v = Self::decay_to(&p, v, self.last_t[i], e.t);
                self.last_t[i] = e.t;
            }
            let c = if p.ignore_polarity || e.p != 0 {
                p.contribution
            } else {
                -p.contribution
            };
            self.potential[i] = (v + c).max(p.min).min(p.max);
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
            for (v, t) in self.potential.iter_mut().zip(self.last_t.iter_mut()) {
                *v = Self::decay_to(&p, *v, *t, to);
                *t = to;
            }
        }
        out.copy_from_slice(&self.potential);
        if p.decay == Decay::Step {
            self.potential.fill(p.neutral);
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
