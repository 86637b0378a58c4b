//! `baf`: the background-activity noise filter on an `events` stream, publishing the kept
//! events as an `events` stream of its own (one packet per input packet, so other plugins can
//! take it as input and time keeps moving through quiet periods).
//!
//! Count first, then copy: the verdicts of a packet go to a buffer sized once for the input's
//! largest packet, then a sample of exactly the kept count is loaned and filled.

use panoptes_config::BafConfig;
use panoptes_proto::{Stream, flags};
use panoptes_repr::{BackgroundActivityFilter, Sensor};

use super::{Input, Plugin, PluginError};
use crate::publish::StreamSpec;
use crate::source::Outputs;

/// The filter plugin.
#[derive(Debug)]
pub struct Baf {
    filter: BackgroundActivityFilter,
    sensor: Sensor,
    max_events: u64,
    keep: Vec<bool>,
    last_t: i64,
    /// The subscriber missed input before the next packet (flag its output).
    input_lost: bool,
}

impl Baf {
    /// A filter for the sensor of `input`.
    pub fn new(c: &BafConfig, input: &StreamSpec) -> Result<Self, PluginError> {
        let sensor = Sensor::new(input.width, input.height).map_err(|e| {
            PluginError::Input(format!("event stream without a usable sensor size: {e}"))
        })?;
        let filter = BackgroundActivityFilter::new(sensor, i64::from(c.duration_us))
            .map_err(|e| PluginError::Input(e.to_string()))?;
        Ok(Baf {
            filter,
            sensor,
            max_events: input.max_len,
            keep: vec![false; input.max_len as usize],
            last_t: i64::MIN,
            input_lost: false,
        })
    }
}

impl Plugin for Baf {
    /// `duration_us`: the new support window applies from the next packet on; the pixels'
    /// history is kept (as dv-processing's `setDuration`).
    fn set(&mut self, key: &str, value: &str) -> Result<String, crate::control::SetError> {
        use crate::control::{self, SetError};
        if key != "duration_us" {
            return Err(SetError::unknown(key, &["duration_us"]));
        }
        let v: u32 = control::parse(key, value)?;
        if !(1..=10_000_000).contains(&v) {
            return Err(SetError::bad(key, format!("{v} is outside 1..=10000000")));
        }
        let old = self.filter.duration_us();
        self.filter
            .set_duration_us(i64::from(v))
            .map_err(|e| SetError::bad(key, e.to_string()))?;
        Ok(format!(
            "support window {v} us from the next packet (was {old} us)"
        ))
    }

    fn outputs(&self) -> Vec<StreamSpec> {
        vec![StreamSpec {
            stream: Stream::Events,
            max_len: self.max_events,
            width: self.sensor.width,
            height: self.sensor.height,
            pixel_format: 0,
        }]
    }

    fn input_lost(&mut self, _samples: u64) {
        self.input_lost = true;
    }

    fn process(&mut self, input: Input<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        let Input::Events { header, events } = input else {
            return Ok(());
        };
        if events.len() > self.keep.len() {
            return Err(PluginError::Input(format!(
                "packet of {} events exceeds the stream's declared maximum {}",
                events.len(),
                self.keep.len()
            )));
        }
        if let Some(first) = events.first() {
            if first.t < self.last_t {
                // The source restarted: its pixels' history no longer applies.
                self.filter.reset();
            }
            self.last_t = events[events.len() - 1].t;
        }
        let keep = &mut self.keep[..events.len()];
        let n = self.filter.decide(events, keep);
        let mut loan = out.events().loan(n)?;
        let mut first = None;
        let mut last = None;
        {
            let dst = loan.payload_mut();
            let mut i = 0;
            for (e, &k) in events.iter().zip(keep.iter()) {
                if k {
                    dst[i] = *e;
                    i += 1;
                    first.get_or_insert(e.t);
                    last = Some(e.t);
                }
            }
        }
        let h = loan.header_mut();
        // An empty output packet still carries the sensor time the input covered.
        h.t_first_us = first.unwrap_or(header.t_last_us);
        h.t_last_us = last.unwrap_or(header.t_last_us);
        h.width = self.sensor.width;
        h.height = self.sensor.height;
        h.flags = header.flags & (flags::FIRST_AFTER_OVERFLOW | flags::INPUT_LOST);
        if core::mem::take(&mut self.input_lost) {
            // Packets this plugin missed: downstream consumers learn their output is incomplete.
            h.flags |= flags::INPUT_LOST;
        }
        loan.send()?;
        Ok(())
    }
}
