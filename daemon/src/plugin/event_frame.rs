//! `event-frame`: renders events into a GRAY8 image every `period_us` of sensor time: 128 where
//! nothing happened, 255 where the last event was ON, 0 where it was OFF.

use panoptes_config::EventFrameConfig;
use panoptes_proto::{Stream, pixel_format};

use super::{Input, Plugin, PluginError};
use crate::publish::StreamSpec;
use crate::source::Outputs;

const NEUTRAL: u8 = 128;

/// The event renderer.
#[derive(Debug)]
pub struct EventFrame {
    width: u32,
    height: u32,
    period_us: i64,
    /// Sensor time at which the current image ends (`None` before the first event).
    window_end_us: Option<i64>,
    image: Vec<u8>,
}

impl EventFrame {
    /// Configures the renderer for a sensor of `input`'s size.
    pub fn new(c: &EventFrameConfig, input: &StreamSpec) -> Result<Self, PluginError> {
        if input.width == 0 || input.height == 0 {
            return Err(PluginError::Input(
                "event stream without a sensor size".into(),
            ));
        }
        Ok(EventFrame {
            width: input.width,
            height: input.height,
            period_us: i64::from(c.period_us),
            window_end_us: None,
            image: vec![NEUTRAL; (input.width * input.height) as usize],
        })
    }

    fn publish(&mut self, t_us: i64, out: &mut Outputs) -> Result<(), PluginError> {
        let mut loan = out.frames().loan(self.image.len())?;
        let hdr = loan.header_mut();
        hdr.t_us = t_us;
        hdr.width = self.width;
        hdr.height = self.height;
        hdr.stride = self.width;
        hdr.pixel_format = pixel_format::GRAY8;
        hdr.exposure_us = self.period_us as u32;
        loan.payload_mut().copy_from_slice(&self.image);
        loan.send()?;
        self.image.fill(NEUTRAL);
        Ok(())
    }
}

impl Plugin for EventFrame {
    fn outputs(&self) -> Vec<StreamSpec> {
        vec![StreamSpec {
            stream: Stream::Frames,
            max_len: u64::from(self.width * self.height),
            width: self.width,
            height: self.height,
            pixel_format: pixel_format::GRAY8,
        }]
    }

    fn process(&mut self, input: Input<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        let Input::Events { events, .. } = input else {
            return Ok(());
        };
        let w = self.width as usize;
        for e in events {
            let end = *self
                .window_end_us
                .get_or_insert(e.t - e.t.rem_euclid(self.period_us) + self.period_us);
            if e.t >= end {
                // Publish the finished image; skip empty periods after a gap in the stream.
                self.publish(end, out)?;
                let next = e.t - e.t.rem_euclid(self.period_us) + self.period_us;
                self.window_end_us = Some(next);
            }
            if u32::from(e.x) < self.width && u32::from(e.y) < self.height {
                self.image[e.y as usize * w + e.x as usize] = if e.p != 0 { 255 } else { 0 };
            }
        }
        Ok(())
    }
}
