//! Plugins: in-process consumers of one stream that publish streams of their own.
//!
//! A plugin is built once from its config and the description of its input stream
//! ([`build`]; all allocation happens here). The runtime then subscribes to the input on the
//! plugin's own thread and calls [`Plugin::process`] with each borrowed input sample; the
//! plugin writes its results straight into loaned output samples. Stopping a plugin is dropping
//! it. A plugin that panics is contained and rebuilt by the runtime's supervisor.

pub mod baf;
pub mod bev;
pub mod dewarp;
pub mod downscale;
pub mod dual_fisheye;
pub mod event_frame;
pub mod event_remap;
pub mod fault;
pub mod lens;
pub mod repr;

use panoptes_config::{PluginConfig, PluginKind};
use panoptes_proto::{Event, EventPacketHeader, FrameHeader, Stream};

use crate::publish::{PublishError, StreamSpec};
use crate::source::Outputs;

/// A plugin failed.
#[derive(Debug, thiserror::Error)]
pub enum PluginError {
    /// The plugin cannot work on this input.
    #[error("unsupported input: {0}")]
    Input(String),
    /// Publishing failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
}

/// One borrowed input sample (lives in shared memory for the duration of the call).
#[derive(Debug, Clone, Copy)]
pub enum Input<'a> {
    /// A frame.
    Frame {
        /// Its header.
        header: &'a FrameHeader,
        /// Its bytes (`payload_len` of them).
        data: &'a [u8],
    },
    /// An event packet.
    Events {
        /// Its header.
        header: &'a EventPacketHeader,
        /// Its events.
        events: &'a [Event],
    },
}

/// An in-process consumer of one stream.
pub trait Plugin: Send {
    /// The streams this plugin publishes.
    fn outputs(&self) -> Vec<StreamSpec>;

    /// Processes one input sample, publishing zero or more outputs. Must not allocate.
    fn process(&mut self, input: Input<'_>, out: &mut Outputs) -> Result<(), PluginError>;

    /// The plugin's subscriber missed `samples` input samples right before the next `process`
    /// call (it fell a whole input buffer behind). The runtime counts and logs them; a plugin
    /// marks what it publishes from the incomplete input ([`panoptes_proto::flags::INPUT_LOST`]).
    fn input_lost(&mut self, _samples: u64) {}

    /// New activity statistics for the status report, if this plugin makes them.
    fn take_activity(&mut self) -> Option<panoptes_client::ActivityStatus> {
        None
    }

    /// Changes a runtime parameter (`panoptes set`), called on the plugin's thread between two
    /// `process` calls. Returns what was done, for the reply. Slow work (a new lookup table)
    /// must be started here and swapped in later without blocking `process`.
    ///
    /// # Errors
    /// Unknown key, bad value.
    fn set(&mut self, key: &str, _value: &str) -> Result<String, crate::control::SetError> {
        Err(crate::control::SetError::unknown(key, &[]))
    }
}

/// The stream a plugin kind consumes.
#[must_use]
pub fn input_stream(kind: &PluginKind) -> Stream {
    kind.input_stream()
}

/// Builds the plugin a config entry describes, for an input described by `input`.
pub fn build(config: &PluginConfig, input: &StreamSpec) -> Result<Box<dyn Plugin>, PluginError> {
    Ok(match &config.kind {
        PluginKind::Downscale(c) => Box::new(downscale::Downscale::new(c, input)?),
        PluginKind::EventFrame(c) => Box::new(event_frame::EventFrame::new(c, input)?),
        PluginKind::Histogram(c) => repr::histogram(c, input)?,
        PluginKind::Voxel(c) => repr::voxel(c, input)?,
        PluginKind::TimeSurface(c) => repr::timesurface(c, input)?,
        PluginKind::Accumulator(c) => repr::accumulator(c, input)?,
        PluginKind::Activity(c) => repr::activity(c, input)?,
        PluginKind::Baf(c) => Box::new(baf::Baf::new(c, input)?),
        PluginKind::Dewarp(c) => Box::new(dewarp::LensRemap::dewarp(c, input)?),
        PluginKind::Equirect(c) => Box::new(dewarp::LensRemap::equirect(c, input)?),
        PluginKind::DualFisheye(c) => Box::new(dual_fisheye::Stitcher::new(c, input)?),
        PluginKind::EventRemap(c) => Box::new(event_remap::EventRemap::new(c, input)?),
        PluginKind::FaultInject(c) => Box::new(fault::FaultInject::new(c, input)?),
        PluginKind::Bev(_) => {
            return Err(PluginError::Input(
                "bev reads several inputs (the runtime starts it with bev::build)".into(),
            ));
        }
    })
}
