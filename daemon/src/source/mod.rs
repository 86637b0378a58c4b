//! Sources: where data enters the daemon.
//!
//! A source first describes its streams ([`Source::streams`]); the runtime creates one
//! publisher per stream ([`Outputs`]) and then calls [`Source::step`] in a loop on the source's
//! own named thread. A step waits until data is due (a simulated sensor paces itself by the
//! wall clock; a USB driver waits for transfers), then writes it straight into loaned samples.

pub mod davis346;
pub mod evk4;
pub mod replay;
pub mod sim_events;
pub mod sim_panoramic;
pub mod sim_surround;
pub mod test_frames;
pub mod uvc;
pub mod v4l2;
pub mod video;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::prelude::ipc;
use panoptes_config::{QosTable, SourceConfig, SourceKind};
use panoptes_proto::Stream;

use crate::publish::{
    CreateError, EventPublisher, FramePublisher, ImuPublisher, PublishError, RawPublisher,
    StreamSpec, StreamStats, TriggerPublisher,
};

/// How often an idle node refreshes its publishers' connections.
pub const IDLE_TICK: Duration = Duration::from_millis(10);

/// A source failed.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The source's parameters were rejected when building it.
    #[error("invalid parameters: {0}")]
    Params(String),
    /// Publishing failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
    /// The device or input failed.
    #[error("device error: {0}")]
    Device(String),
}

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

/// Builds the source a config entry describes; relative paths in it are taken from `base`
/// (the configuration file's directory).
pub fn build(
    config: &SourceConfig,
    base: Option<&std::path::Path>,
) -> Result<Box<dyn Source>, SourceError> {
    Ok(match &config.kind {
        SourceKind::SimPanoramic(c) => Box::new(sim_panoramic::SimPanoramic::new(c)?),
        SourceKind::SimEvents(c) => Box::new(sim_events::SimEvents::new(c)?),
        SourceKind::TestFrames(c) => Box::new(test_frames::TestFrames::new(c)),
        SourceKind::Replay(c) => Box::new(replay::Replay::new(c, base)?),
        SourceKind::Davis346(c) => Box::new(davis346::Davis346Source::new(c)?),
        SourceKind::Evk4(c) => Box::new(evk4::Evk4Source::new(c, base)?),
        SourceKind::Uvc(c) => Box::new(uvc::UvcSource::new(c)?),
        SourceKind::V4l2(c) => Box::new(v4l2::V4l2Source::new(c)?),
        SourceKind::SimSurround(c) => Box::new(sim_surround::SimSurround::new(c, base)?),
    })
}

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

/// The publishers of one node, one per declared stream.
#[derive(Debug, Default)]
pub struct Outputs {
    frames: Option<FramePublisher>,
    events: Option<EventPublisher>,
    raw: Option<RawPublisher>,
    imu: Option<ImuPublisher>,
    triggers: Option<TriggerPublisher>,
}

impl Outputs {
    /// Creates the services and publishers of `node_name`'s streams.
    pub fn create(
        node: &Node<ipc::Service>,
        node_name: &str,
        specs: &[StreamSpec],
        qos: &QosTable,
    ) -> Result<Outputs, CreateError> {
        let mut out = Outputs::default();
        for spec in specs {
            let name = panoptes_proto::service_name(node_name, spec.stream);
            let q = qos.resolved(spec.stream);
            match spec.stream {
                Stream::Frames => {
                    out.frames = Some(FramePublisher::create(node, &name, &q, spec.max_len)?);
                }
                Stream::Events => {
                    out.events = Some(EventPublisher::create(node, &name, &q, spec.max_len)?);
                }
                Stream::Raw => out.raw = Some(RawPublisher::create(node, &name, &q, spec.max_len)?),
                Stream::Imu => out.imu = Some(ImuPublisher::create(node, &name, &q, spec.max_len)?),
                Stream::Triggers => {
                    out.triggers = Some(TriggerPublisher::create(node, &name, &q, spec.max_len)?);
                }
            }
        }
        Ok(out)
    }

    /// Counters of every stream, with their service names.
    #[must_use]
    pub fn stats(&self) -> Vec<(String, Stream, Arc<StreamStats>)> {
        let mut v = Vec::new();
        if let Some(p) = &self.frames {
            v.push((p.service_name().to_owned(), Stream::Frames, p.stats()));
        }
        if let Some(p) = &self.events {
            v.push((p.service_name().to_owned(), Stream::Events, p.stats()));
        }
        if let Some(p) = &self.raw {
            v.push((p.service_name().to_owned(), Stream::Raw, p.stats()));
        }
        if let Some(p) = &self.imu {
            v.push((p.service_name().to_owned(), Stream::Imu, p.stats()));
        }
        if let Some(p) = &self.triggers {
            v.push((p.service_name().to_owned(), Stream::Triggers, p.stats()));
        }
        v
    }

    /// Sets the exact sensor-to-host map of every stream (simulated and replayed sources):
    /// headers the source leaves with `t_host_ns` 0 get it from the map.
    pub fn set_time_map(&mut self, map: crate::clock::TimeMap) {
        let m = Some(map);
        if let Some(p) = &mut self.frames {
            p.set_time_map(m);
        }
        if let Some(p) = &mut self.events {
            p.set_time_map(m);
        }
        if let Some(p) = &mut self.raw {
            p.set_time_map(m);
        }
        if let Some(p) = &mut self.imu {
            p.set_time_map(m);
        }
        if let Some(p) = &mut self.triggers {
            p.set_time_map(m);
        }
    }

    /// Connects new subscribers of every stream (and hands them the history).
    pub fn update_connections(&self) {
        if let Some(p) = &self.frames {
            p.update_connections();
        }
        if let Some(p) = &self.events {
            p.update_connections();
        }
        if let Some(p) = &self.raw {
            p.update_connections();
        }
        if let Some(p) = &self.imu {
            p.update_connections();
        }
        if let Some(p) = &self.triggers {
            p.update_connections();
        }
    }

    /// Sleeps until `deadline` while keeping connections fresh: a subscriber that joins while
    /// the source waits (a slow camera, a 0.2 fps stream) gets the latest sample within
    /// [`IDLE_TICK`], not at the next frame. Returns false when the daemon is stopping.
    pub fn sleep_until(&self, ctx: &SourceContext, deadline: Instant) -> bool {
        loop {
            if ctx.stopping() {
                return false;
            }
            let now = Instant::now();
            if now >= deadline {
                return true;
            }
            std::thread::sleep((deadline - now).min(IDLE_TICK));
            self.update_connections();
            // Waiting for the next frame is healthy: liveness, not frame rate, feeds the
            // watchdog (a 0.1 fps camera must not look stalled).
            ctx.beat();
        }
    }

    /// For a source paced at `period` since `start`: if `frame`'s slot is more than a period
    /// late (the host could not keep up), skips to the latest due slot and records the skipped
    /// frames as dropped, so subscribers see `dropped_before` instead of a growing lag.
    pub fn skip_late_frames(
        &mut self,
        start: Instant,
        period: Duration,
        frame: &mut u64,
    ) -> Instant {
        let due = start + period.mul_f64(*frame as f64);
        let now = Instant::now();
        if now > due + period {
            let behind = ((now - due).as_secs_f64() / period.as_secs_f64()) as u64;
            *frame += behind;
            if let Some(p) = self.frames.as_mut() {
                p.note_dropped(behind);
            }
            return start + period.mul_f64(*frame as f64);
        }
        due
    }

    /// Records `n` frames this node will not publish (a plugin skipped input frames it could
    /// not keep up with): counted in the frames stream's `source_drops` and reported in the
    /// next frame's `dropped_before`. Nothing when the node publishes no frames.
    pub fn note_frames_skipped(&mut self, n: u64) {
        if let Some(p) = self.frames.as_mut() {
            p.note_dropped(n);
        }
    }

    /// The frames publisher. Panics if the node did not declare a frames stream (a bug in the
    /// node, contained by the runtime's supervisor).
    pub fn frames(&mut self) -> &mut FramePublisher {
        self.frames
            .as_mut()
            .expect("node publishes frames without declaring the stream")
    }

    /// The events publisher (see [`Outputs::frames`]).
    pub fn events(&mut self) -> &mut EventPublisher {
        self.events
            .as_mut()
            .expect("node publishes events without declaring the stream")
    }

    /// The raw publisher (see [`Outputs::frames`]).
    pub fn raw(&mut self) -> &mut RawPublisher {
        self.raw
            .as_mut()
            .expect("node publishes raw without declaring the stream")
    }

    /// The IMU publisher (see [`Outputs::frames`]).
    pub fn imu(&mut self) -> &mut ImuPublisher {
        self.imu
            .as_mut()
            .expect("node publishes imu without declaring the stream")
    }

    /// The triggers publisher (see [`Outputs::frames`]).
    pub fn triggers(&mut self) -> &mut TriggerPublisher {
        self.triggers
            .as_mut()
            .expect("node publishes triggers without declaring the stream")
    }
}

/// How long a USB camera source waits for an unplugged camera inside its step before the
/// runtime is told (which then restarts the node with back-off).
pub const REOPEN_WINDOW: Duration = Duration::from_secs(3);
/// Reopen attempts of an unplugged emulated camera.
pub const REOPEN_POLL_EMULATED: Duration = Duration::from_millis(2);
/// Reopen attempts of an unplugged USB camera.
pub const REOPEN_POLL_USB: Duration = Duration::from_millis(200);

/// Calls `open` every [`REOPEN_POLL_EMULATED`] (`emulated`) or [`REOPEN_POLL_USB`] until it
/// succeeds, for up to [`REOPEN_WINDOW`] and while the node is not stopping. The error is
/// the last attempt's (`None`: stopping before any attempt failed).
pub fn reopen(
    ctx: &SourceContext,
    emulated: bool,
    mut open: impl FnMut() -> Result<(), SourceError>,
) -> Result<(), Option<SourceError>> {
    let poll = if emulated {
        REOPEN_POLL_EMULATED
    } else {
        REOPEN_POLL_USB
    };
    let deadline = Instant::now() + REOPEN_WINDOW;
    let mut last = None;
    while !ctx.stopping() && Instant::now() < deadline {
        match open() {
            Ok(()) => return Ok(()),
            Err(e) => last = Some(e),
        }
        std::thread::sleep(poll);
    }
    Err(last)
}

/// The hotplug watch of a USB camera matching `filter` (`camera` names it in the logs); `None`
/// without USB (the open says so, and the runtime retries with back-off) or without hotplug
/// and device listing (an unplugged camera is then looked for by [`reopen`]'s polls).
pub fn watch_usb(
    camera: &str,
    filter: &panoptes_usb::DeviceFilter,
) -> Option<panoptes_usb::DeviceWatcher> {
    match panoptes_usb::DeviceWatcher::new(filter) {
        Ok(w) => {
            tracing::info!(mode = ?w.mode(), "{camera}: watching USB for the camera");
            Some(w)
        }
        Err(e @ panoptes_usb::OpenError::NoUsb(_)) => {
            tracing::debug!(error = %e, "{camera}: no USB hotplug watch");
            None
        }
        Err(e) => {
            tracing::warn!(
                error = %e,
                "{camera}: no USB hotplug watch; an unplugged camera is looked for by polling"
            );
            None
        }
    }
}

/// Longest wait for a hotplug arrival between two attempts of [`reopen_watched`] (a safety
/// net should an event be missed).
pub const REOPEN_WATCH_WAIT: Duration = Duration::from_secs(1);
/// After an arrival, attempts follow each other this quickly for [`REOPEN_AFTER_ARRIVAL`] (a
/// device that just appeared may need a moment before it can be opened: udev permissions).
pub const REOPEN_POLL_ARRIVED: Duration = Duration::from_millis(20);
/// See [`REOPEN_POLL_ARRIVED`].
pub const REOPEN_AFTER_ARRIVAL: Duration = Duration::from_millis(500);

/// [`reopen`] driven by a hotplug `watcher` (USB cameras): after a failed attempt it waits for
/// the camera's arrival and tries again at once, instead of polling (one attempt per
/// [`REOPEN_WATCH_WAIT`] at most without an arrival). Without a watcher, [`reopen`].
pub fn reopen_watched(
    ctx: &SourceContext,
    emulated: bool,
    watcher: Option<&panoptes_usb::DeviceWatcher>,
    mut open: impl FnMut() -> Result<(), SourceError>,
) -> Result<(), Option<SourceError>> {
    let Some(w) = watcher else {
        return reopen(ctx, emulated, open);
    };
    let deadline = Instant::now() + REOPEN_WINDOW;
    let mut last = None;
    let mut seen = w.arrivals();
    let mut quick_until = None::<Instant>;
    while !ctx.stopping() && Instant::now() < deadline {
        match open() {
            Ok(()) => return Ok(()),
            Err(e) => last = Some(e),
        }
        if quick_until.is_some_and(|t| Instant::now() < t) {
            std::thread::sleep(REOPEN_POLL_ARRIVED);
            continue;
        }
        // Wait for an arrival in short slices, so a stop is honoured.
        let until = (Instant::now() + REOPEN_WATCH_WAIT).min(deadline);
        while !ctx.stopping() {
            let now = Instant::now();
            if now >= until {
                break;
            }
            let n = w.wait_arrival(seen, (until - now).min(REOPEN_POLL_EMULATED * 25));
            if n > seen {
                seen = n;
                quick_until = Some(Instant::now() + REOPEN_AFTER_ARRIVAL);
                break;
            }
        }
    }
    Err(last)
}
