//! Sources: where data enters the daemon.
//!
//! A source first describes its streams ([`Source::streams`]); the runtime creates one
//! publisher per stream ([`Outputs`]) and then calls [`Source::step`] in a loop on the source's
//! own named thread. A step waits until data is due (a simulated sensor paces itself by the
//! wall clock; a USB driver waits for transfers), then writes it straight into loaned samples.
//!
//! Each kind's module implements [`BuildSource`] for the kind's config struct; [`build`]
//! dispatches over [`SourceKind`] from the config crate's kind table
//! ([`panoptes_config::source_kinds!`]), so a new kind is its module and its `mod` line here.

pub mod davis346;
mod error;
pub mod evk4;
mod evk4_features;
pub mod pace;
pub mod reconnect;
pub mod replay;
pub mod sim_events;
pub mod sim_panoramic;
pub mod sim_surround;
pub mod test_frames;
pub mod uvc;
pub mod v4l2;
pub mod video;

pub use error::{DeviceFault, DriverError, ParamsError, SourceError};
pub use pace::Pacer;
pub use reconnect::{
    REOPEN_AFTER_ARRIVAL, REOPEN_POLL_ARRIVED, REOPEN_POLL_EMULATED, REOPEN_POLL_USB,
    REOPEN_WATCH_WAIT, REOPEN_WINDOW, Reconnect, reopen, reopen_watched, watch_usb,
};

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use panoptes_config::{SourceConfig, SourceKind};

use crate::publish::{Outputs, StreamSpec};

/// How often an idle node refreshes its publishers' connections.
pub const IDLE_TICK: Duration = Duration::from_millis(10);

/// A producer of streams. Built on the main thread from its config, then moved to its thread.
pub trait Source: Send {
    /// The streams this source publishes, with their largest payloads (sizes the shared memory).
    fn streams(&self) -> Vec<StreamSpec>;

    /// Waits until the next data is due and publishes it. Returns when there is nothing more
    /// to do for now; the runtime calls it again until shutdown ([`SourceContext::stopping`]).
    fn step(&mut self, ctx: &SourceContext, out: &mut Outputs) -> Result<(), SourceError>;

    /// Changes a runtime parameter (`panoptes set`: a bias, the ROI, rate control ...), called
    /// on the source's thread between two steps. Only what changed is written to the device.
    /// Returns what was done, for the reply.
    ///
    /// # Errors
    /// Unknown key, bad value, the device refused.
    fn set(&mut self, key: &str, _value: &str) -> Result<String, crate::control::SetError> {
        Err(crate::control::SetError::unknown(key, &[]))
    }

    /// The threads outside the node's own that feed it now (a camera's USB event thread),
    /// as kernel thread ids: the runtime gives them the node's `sched` and `cpus`, also after
    /// a reconnect started a new one and when `panoptes set` changes them. Called on the
    /// node's thread about once a second and before runtime changes, never per sample.
    fn feeder_threads(&self) -> Vec<panoptes_client::sched::Tid> {
        Vec::new()
    }
}

/// [`Source::feeder_threads`] of a USB camera source: the thread filling its bulk stream.
fn stream_feeder(stream: Option<&panoptes_usb::BulkStream>) -> Vec<panoptes_client::sched::Tid> {
    stream
        .and_then(panoptes_usb::BulkStream::producer_tid)
        .into_iter()
        .collect()
}

/// What the daemon builds from a source kind's settings: implemented for the kind's config
/// struct in the kind's module.
pub trait BuildSource {
    /// The source these settings describe; relative paths in them are taken from `base` (the
    /// configuration file's directory).
    ///
    /// # Errors
    /// The settings cannot be realised (a missing file, no such device, ...).
    fn build(&self, base: Option<&Path>) -> Result<Box<dyn Source>, SourceError>;
}

/// [`build`], one arm per line of the kind table.
macro_rules! dispatch {
    ([] $( $(#[doc = $doc:literal])* $Variant:ident($module:ident :: $Params:ident), )+) => {
        /// Builds the source a config entry describes; relative paths in it are taken from
        /// `base` (the configuration file's directory).
        ///
        /// # Errors
        /// See [`BuildSource::build`].
        pub fn build(
            config: &SourceConfig,
            base: Option<&Path>,
        ) -> Result<Box<dyn Source>, SourceError> {
            match &config.kind {
                $( SourceKind::$Variant(params) => params.build(base), )+
            }
        }
    };
}
panoptes_config::source_kinds!(dispatch);

/// What a running source (or plugin) sees of the runtime: shutdown and liveness.
#[derive(Debug, Clone)]
pub struct SourceContext {
    stop: Arc<AtomicBool>,
    heartbeat_ns: Arc<AtomicU64>,
}

impl SourceContext {
    /// A context observing `stop`.
    #[must_use]
    pub fn new(stop: Arc<AtomicBool>) -> Self {
        SourceContext {
            stop,
            heartbeat_ns: Arc::new(AtomicU64::new(0)),
        }
    }

    /// True once the daemon is shutting down (or this node is being stopped).
    #[must_use]
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Sleeps until `deadline`, waking early on shutdown. Returns false when stopping.
    pub fn sleep_until(&self, deadline: Instant) -> bool {
        loop {
            if self.stopping() {
                return false;
            }
            let now = Instant::now();
            if now >= deadline {
                return true;
            }
            std::thread::sleep((deadline - now).min(Duration::from_millis(50)));
        }
    }

    /// Records that the node made progress (read by the health check).
    pub fn beat(&self) {
        self.heartbeat_ns
            .store(crate::clock::monotonic_ns(), Ordering::Relaxed);
    }

    /// When the node last made progress (`CLOCK_MONOTONIC` ns; 0 = never).
    #[must_use]
    pub fn last_beat_ns(&self) -> u64 {
        self.heartbeat_ns.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use panoptes_config::UvcModel;
    use panoptes_uvc::ids;

    #[test]
    fn the_config_knows_the_uvc_models_by_the_uvc_crate_ids() {
        let theta = |pid| Some((ids::RICOH_VID, pid));
        assert_eq!(UvcModel::ThetaV.usb_id(), theta(ids::THETA_V_PID));
        assert_eq!(UvcModel::ThetaZ1.usb_id(), theta(ids::THETA_Z1_PID));
        assert_eq!(UvcModel::ThetaX.usb_id(), theta(ids::THETA_X_PID));
        assert_eq!(UvcModel::Generic.usb_id(), None);
    }
}
