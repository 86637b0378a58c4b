//! Typed zero-copy subscribers, the receive loop, sequence tracking and reconnection.
//!
//! A [`Subscriber`] opens a panoptes data service and its wake-up event service (it never
//! creates them and never requests QoS), waits on an iceoryx2 WaitSet (no busy polling) and
//! hands out views ([`FrameRef`], [`EventsRef`], ...) that borrow the shared-memory sample:
//! dropping the view releases it.
//!
//! Reconnection is automatic. While the service does not exist the subscriber retries opening
//! it every [`SubscribeOptions::retry_interval`]; once open it keeps the service alive, so a
//! restarted daemon opens the *same* service and iceoryx2 connects the new publisher to the
//! existing subscriber (dead publishers are cleaned when the new daemon creates its node). If
//! receiving ever fails with a connection failure, the subscriber drops its ports and re-opens
//! them. A publisher restart (new publisher id, or a sequence number going back) counts as a
//! restart, not as lost samples.
//!
//! ```
//! use std::time::Duration;
//! use panoptes_client::{ipc, subscribe_frames, SubscribeOptions, testing};
//!
//! let domain = testing::unique_domain("doc");
//! let publisher = testing::TestPublisher::<panoptes_client::Frames>::create(
//!     Some(&domain), "panoptes/cam/frames", 1, 1024)?;
//! let node = ipc::node_for("doc-client", Some(&domain))?;
//! let mut frames = subscribe_frames(&node, "cam/frames", &SubscribeOptions::default())?;
//! publisher.send_pattern_frame(0, 64)?;
//! let frame = frames.recv_timeout(Duration::from_secs(5))?.expect("a frame");
//! assert_eq!(frame.header().seq, 0);
//! assert_eq!(frame.data().len(), 64);
//! assert_eq!(panoptes_proto::pattern::check_frame(0, frame.data()), None);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use core::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::ReceiveError;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::waitset::WaitSetRunResult;
use panoptes_proto::{
    CameraCalibration, CameraInfoHeader, Event, EventPacketHeader, FrameHeader, ImuSample,
    RawPacketHeader, StatusHeader, Stream, Trigger,
};

use crate::error::{ClientError, OpenError, RecvError, Result};
use crate::ipc;

mod sealed {
    pub trait Sealed {}
}

/// The kind of a stream: its user header and payload element types (implemented by
/// [`Frames`], [`Events`], [`Raw`], [`Imu`] and [`Triggers`]; sealed).
pub trait StreamKind: sealed::Sealed + 'static {
    /// The iceoryx2 user header.
    type Header: Debug + Copy + Default + ZeroCopySend + 'static;
    /// The payload slice element.
    type Element: Debug + Copy + ZeroCopySend + 'static;
    /// The stream this kind subscribes to (`None` for the daemon's status service).
    const STREAM: Option<Stream>;
    /// The header's sequence number.
    fn seq(header: &Self::Header) -> u64;
    /// How many payload elements the header says are valid.
    fn len(header: &Self::Header) -> u64;
}

macro_rules! kind {
    ($(#[$doc:meta])* $name:ident, $header:ty, $element:ty, $stream:expr, $len:ident) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub struct $name;
        impl sealed::Sealed for $name {}
        impl StreamKind for $name {
            type Header = $header;
            type Element = $element;
            const STREAM: Option<Stream> = $stream;
            fn seq(header: &$header) -> u64 {
                header.seq
            }
            fn len(header: &$header) -> u64 {
                header.$len
            }
        }
    };
}

kind!(
    /// `frames`: [`FrameHeader`] + `[u8]` (`payload_len` bytes valid).
    Frames, FrameHeader, u8, Some(Stream::Frames), payload_len
);
kind!(
    /// `events`: [`EventPacketHeader`] + `[Event]` (`count` elements).
    Events, EventPacketHeader, Event, Some(Stream::Events), count
);
kind!(
    /// `raw`: [`RawPacketHeader`] + `[u8]` (`len` bytes).
    Raw, RawPacketHeader, u8, Some(Stream::Raw), len
);
kind!(
    /// `imu`: [`EventPacketHeader`] + `[ImuSample]` (`count` elements).
    Imu, EventPacketHeader, ImuSample, Some(Stream::Imu), count
);
kind!(
    /// `triggers`: [`EventPacketHeader`] + `[Trigger]` (`count` elements).
    Triggers, EventPacketHeader, Trigger, Some(Stream::Triggers), count
);
kind!(
    /// The daemon's status service: [`StatusHeader`] + `[u8]` of JSON (`len` bytes).
    Status, StatusHeader, u8, None, len
);
kind!(
    /// A lens plugin's calibration (`panoptes/<node>/camera_info`): [`CameraInfoHeader`] +
    /// `[CameraCalibration]` (`count` elements).
    CameraInfo, CameraInfoHeader, CameraCalibration, None, count
);

/// A subscriber of frames.
pub type FrameSubscriber = Subscriber<Frames>;
/// A subscriber of event packets.
pub type EventSubscriber = Subscriber<Events>;
/// A subscriber of raw sensor packets.
pub type RawSubscriber = Subscriber<Raw>;
/// A subscriber of IMU packets.
pub type ImuSubscriber = Subscriber<Imu>;
/// A subscriber of trigger packets.
pub type TriggerSubscriber = Subscriber<Triggers>;

/// A received frame (zero-copy; dropping it releases the shared-memory sample).
pub type FrameRef = Received<Frames>;
/// A received event packet.
pub type EventsRef = Received<Events>;
/// A received raw packet.
pub type RawRef = Received<Raw>;
/// A received IMU packet.
pub type ImuRef = Received<Imu>;
/// A received trigger packet.
pub type TriggersRef = Received<Triggers>;

/// Options of [`subscribe`] and friends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SubscribeOptions {
    /// The subscriber's buffer size (clamped to what the service supports); `None`: the
    /// service's maximum.
    pub buffer_size: Option<usize>,
    /// `Some(d)`: creating the subscriber waits up to `d` for the service to appear and fails
    /// with [`ClientError::ServiceNotFound`] after that. `None`: return at once; the subscriber
    /// connects as soon as the service appears.
    pub wait_for_service: Option<Duration>,
    /// How often a subscriber without its service retries opening it.
    pub retry_interval: Duration,
}

impl Default for SubscribeOptions {
    fn default() -> Self {
        SubscribeOptions {
            buffer_size: None,
            wait_for_service: Some(Duration::from_secs(5)),
            retry_interval: Duration::from_millis(100),
        }
    }
}

/// Sequence statistics of one subscriber.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqStats {
    /// Samples received.
    pub received: u64,
    /// Samples missing according to the sequence numbers (gaps within one publisher's run).
    pub lost: u64,
    /// Publisher restarts seen (a new publisher id, or the sequence number going back).
    pub restarts: u64,
    /// The last sequence number received.
    pub last_seq: Option<u64>,
}

#[derive(Debug, Default, Clone, Copy)]
struct SeqTracker {
    last: Option<(u128, u64)>,
    stats: SeqStats,
}

/// What one sample meant for the sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SeqEvent {
    First,
    InOrder,
    Gap(u64),
    Restart,
}

impl SeqTracker {
    fn observe(&mut self, publisher: u128, seq: u64) -> SeqEvent {
        self.stats.received += 1;
        self.stats.last_seq = Some(seq);
        let event = match self.last {
            None => SeqEvent::First,
            Some((p, _)) if p != publisher => SeqEvent::Restart,
            Some((_, last)) if seq <= last => SeqEvent::Restart,
            Some((_, last)) if seq == last + 1 => SeqEvent::InOrder,
            Some((_, last)) => SeqEvent::Gap(seq - last - 1),
        };
        match event {
            SeqEvent::Restart => self.stats.restarts += 1,
            SeqEvent::Gap(n) => self.stats.lost += n,
            SeqEvent::First | SeqEvent::InOrder => {}
        }
        self.last = Some((publisher, seq));
        event
    }
}

/// One received sample: header and payload, borrowed from shared memory.
pub struct Received<K: StreamKind> {
    sample: Sample<ipc::Service, [K::Element], K::Header>,
    lost_before: u64,
    restart: bool,
}

impl<K: StreamKind> Debug for Received<K> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Received")
            .field("header", self.header())
            .field("payload_elements", &self.payload().len())
            .field("lost_before", &self.lost_before)
            .field("restart", &self.restart)
            .finish()
    }
}

impl<K: StreamKind> Received<K> {
    /// The user header.
    #[must_use]
    pub fn header(&self) -> &K::Header {
        self.sample.user_header()
    }

    /// The valid payload elements (the length the header states, bounded by the slice).
    #[must_use]
    pub fn payload(&self) -> &[K::Element] {
        let all = self.sample.payload();
        let n = usize::try_from(K::len(self.header())).unwrap_or(usize::MAX);
        &all[..n.min(all.len())]
    }

    /// The whole shared-memory slice, including any bytes beyond the header's length.
    #[must_use]
    pub fn full_payload(&self) -> &[K::Element] {
        self.sample.payload()
    }

    /// Samples missing between the previous sample and this one (0 after a restart).
    #[must_use]
    pub fn lost_before(&self) -> u64 {
        self.lost_before
    }

    /// Whether this is the first sample of a new publisher (daemon restart, or a reset
    /// sequence) after samples of another one.
    #[must_use]
    pub fn after_restart(&self) -> bool {
        self.restart
    }

    /// The iceoryx2 id of the publisher that sent it.
    #[must_use]
    pub fn publisher_id(&self) -> u128 {
        self.sample.origin().value()
    }
}

impl Received<Frames> {
    /// The image bytes (`payload_len` bytes).
    #[must_use]
    pub fn data(&self) -> &[u8] {
        self.payload()
    }
}

impl Received<Raw> {
    /// The sensor words (`len` bytes).
    #[must_use]
    pub fn data(&self) -> &[u8] {
        self.payload()
    }
}

impl Received<Events> {
    /// The events (`count` elements).
    #[must_use]
    pub fn events(&self) -> &[Event] {
        self.payload()
    }
}

impl Received<Imu> {
    /// The IMU samples (`count` elements).
    #[must_use]
    pub fn samples(&self) -> &[ImuSample] {
        self.payload()
    }
}

impl Received<Triggers> {
    /// The trigger edges (`count` elements).
    #[must_use]
    pub fn triggers(&self) -> &[Trigger] {
        self.payload()
    }
}

impl Received<CameraInfo> {
    /// The calibrations (`count` elements).
    #[must_use]
    pub fn calibrations(&self) -> &[CameraCalibration] {
        self.payload()
    }
}

/// A subscriber of the calibration a lens plugin `node` publishes
/// ([`panoptes_proto::camera_info_service_name`]). With `wait_for_service: None` it connects
/// whenever the plugin publishes one; history 1 hands it the current calibration at once.
///
/// # Errors
/// An invalid node name, the service not appearing within the wait, iceoryx2 failures.
pub fn subscribe_camera_info(
    node: &Node<ipc::Service>,
    lens_node: &str,
    options: &SubscribeOptions,
) -> Result<Subscriber<CameraInfo>> {
    let service = panoptes_proto::camera_info_service_name(lens_node);
    Subscriber::open_named(node, service, options, true)
}

impl Received<Status> {
    /// The JSON text bytes.
    #[must_use]
    pub(crate) fn json(&self) -> &[u8] {
        self.payload()
    }
}

/// Expands `pano/frames` to `panoptes/pano/frames` and checks the form
/// `panoptes/<node>/<stream>`.
///
/// ```
/// use panoptes_client::resolve_service_name;
/// let (full, stream) = resolve_service_name("pano/frames")?;
/// assert_eq!(full, "panoptes/pano/frames");
/// assert_eq!(stream, panoptes_proto::Stream::Frames);
/// assert!(resolve_service_name("pano/nope").is_err());
/// # Ok::<(), panoptes_client::ClientError>(())
/// ```
///
/// # Errors
/// [`ClientError::InvalidServiceName`] for anything else.
pub fn resolve_service_name(name: &str) -> Result<(String, Stream)> {
    if let Some((_, stream)) = panoptes_proto::parse_service_name(name) {
        return Ok((name.to_owned(), stream));
    }
    let full = format!("{}/{name}", panoptes_proto::SERVICE_PREFIX);
    match panoptes_proto::parse_service_name(&full) {
        Some((_, stream)) => Ok((full, stream)),
        None => Err(ClientError::InvalidServiceName(name.to_owned())),
    }
}

struct Connection<K: StreamKind> {
    // Field order is drop order: ports before their services.
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, [K::Element], K::Header>,
    listener: Option<Listener<ipc::Service>>,
    pubsub: PubSubFactory<ipc::Service, [K::Element], K::Header>,
    _event: Option<EventFactory<ipc::Service>>,
}

/// Whether an open error means "not there (yet)": worth retrying silently.
fn is_absent(e: OpenError) -> bool {
    matches!(
        e,
        OpenError::DoesNotExist
            | OpenError::PublishSubscribe(
                PublishSubscribeOpenError::DoesNotExist
                    | PublishSubscribeOpenError::IsMarkedForDestruction
                    | PublishSubscribeOpenError::HangsInCreation
            )
            | OpenError::Event(EventOpenError::DoesNotExist | EventOpenError::HangsInCreation)
    )
}

fn open_connection<K: StreamKind>(
    node: &Node<ipc::Service>,
    name: &ServiceName,
    buffer_size: Option<usize>,
    require_event: bool,
) -> core::result::Result<Connection<K>, OpenError> {
    let pubsub = node
        .service_builder(name)
        .publish_subscribe::<[K::Element]>()
        .user_header::<K::Header>()
        .open()
        .map_err(|e| match e {
            PublishSubscribeOpenError::DoesNotExist => OpenError::DoesNotExist,
            PublishSubscribeOpenError::ExceedsMaxNumberOfNodes => OpenError::NodeLimit,
            e => OpenError::PublishSubscribe(e),
        })?;
    let event = match node.service_builder(name).event().open() {
        Ok(event) => Some(event),
        Err(EventOpenError::DoesNotExist) if !require_event => None,
        Err(EventOpenError::DoesNotExist) => return Err(OpenError::DoesNotExist),
        Err(e) => return Err(OpenError::Event(e)),
    };
    let mut builder = pubsub.subscriber_builder();
    if let Some(n) = buffer_size {
        let max = pubsub.static_config().subscriber_max_buffer_size();
        builder = builder.buffer_size(n.clamp(1, max.max(1)));
    }
    let subscriber = builder.create().map_err(|e| match e {
        SubscriberCreateError::ExceedsMaxSupportedSubscribers => OpenError::SubscriberLimit {
            max: pubsub.static_config().max_subscribers() as u64,
        },
        e => OpenError::Subscriber(e),
    })?;
    let listener = match &event {
        Some(event) => Some(
            event
                .listener_builder()
                .create()
                .map_err(OpenError::Listener)?,
        ),
        None => None,
    };
    Ok(Connection {
        subscriber,
        listener,
        pubsub,
        _event: event,
    })
}

/// Something [`Mux::wait`] can wait on (every [`Subscriber`]; sealed).
///
/// The methods are the building blocks of the wait loop; applications normally only pass
/// subscribers to [`Mux::wait`].
pub trait MuxSource: sealed::Sealed {
    /// Re-opens the service when it is not open and the retry interval has passed.
    ///
    /// # Errors
    /// [`RecvError::Reopen`] when the service exists but cannot be opened.
    fn poll_connection(&mut self) -> core::result::Result<(), RecvError>;
    /// Whether samples are waiting right now.
    fn has_data(&self) -> bool;
    /// The wake-up listener, when connected to a service that has one.
    fn listener(&self) -> Option<&Listener<ipc::Service>>;
    /// Consumes all pending wake-ups.
    ///
    /// # Errors
    /// [`RecvError::Listener`] when the listener fails.
    fn drain_listener(&self) -> core::result::Result<(), RecvError>;
    /// How often to re-check when no listener can wake the wait up.
    fn retry_interval(&self) -> Duration;
}

/// A typed subscriber of one panoptes service; see the [module docs](self).
pub struct Subscriber<K: StreamKind> {
    // Field order is drop order: the connection before the node that owns it.
    conn: Option<Connection<K>>,
    waitset: Option<WaitSet<ipc::Service>>,
    service: String,
    service_name: ServiceName,
    options: SubscribeOptions,
    require_event: bool,
    last_attempt: Option<Instant>,
    seq: SeqTracker,
    node: Node<ipc::Service>,
}

impl<K: StreamKind> Debug for Subscriber<K> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Subscriber")
            .field("service", &self.service)
            .field("connected", &self.conn.is_some())
            .field("stats", &self.seq.stats)
            .finish_non_exhaustive()
    }
}

impl<K: StreamKind> sealed::Sealed for Subscriber<K> {}

/// Creates a subscriber of `service` (full `panoptes/<node>/<stream>` or short
/// `<node>/<stream>` name) in `node`'s domain.
///
/// The subscriber owns a node of its own with `node`'s name and configuration, so it has no
/// lifetime ties to `node`.
///
/// # Errors
/// Invalid name, a service of another stream kind, the service not appearing within
/// [`SubscribeOptions::wait_for_service`], or iceoryx2 failures.
pub fn subscribe<K: StreamKind>(
    node: &Node<ipc::Service>,
    service: &str,
    options: &SubscribeOptions,
) -> Result<Subscriber<K>> {
    let (full, stream) = resolve_service_name(service)?;
    if let Some(expected) = K::STREAM
        && expected != stream
    {
        return Err(ClientError::WrongStream {
            service: full,
            expected: expected.as_str(),
        });
    }
    Subscriber::open_named(node, full, options, true)
}

/// [`subscribe`] for `frames` services.
///
/// # Errors
/// See [`subscribe`].
pub fn subscribe_frames(
    node: &Node<ipc::Service>,
    service: &str,
    options: &SubscribeOptions,
) -> Result<FrameSubscriber> {
    subscribe(node, service, options)
}

/// [`subscribe`] for `events` services.
///
/// # Errors
/// See [`subscribe`].
pub fn subscribe_events(
    node: &Node<ipc::Service>,
    service: &str,
    options: &SubscribeOptions,
) -> Result<EventSubscriber> {
    subscribe(node, service, options)
}

/// [`subscribe`] for `raw` services.
///
/// # Errors
/// See [`subscribe`].
pub fn subscribe_raw(
    node: &Node<ipc::Service>,
    service: &str,
    options: &SubscribeOptions,
) -> Result<RawSubscriber> {
    subscribe(node, service, options)
}

impl<K: StreamKind> Subscriber<K> {
    pub(crate) fn open_named(
        node: &Node<ipc::Service>,
        service: String,
        options: &SubscribeOptions,
        require_event: bool,
    ) -> Result<Self> {
        let service_name = ServiceName::new(&service)
            .map_err(|_| ClientError::InvalidServiceName(service.clone()))?;
        let own_node = ipc::node_with_signals(
            node.name().as_str(),
            node.config(),
            node.signal_handling_mode(),
        )?;
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(node.signal_handling_mode())
            .create::<ipc::Service>()
            .map_err(ClientError::WaitSet)?;
        let mut this = Subscriber {
            conn: None,
            waitset: Some(waitset),
            service,
            service_name,
            options: options.clone(),
            require_event,
            last_attempt: None,
            seq: SeqTracker::default(),
            node: own_node,
        };
        let Some(wait) = options.wait_for_service else {
            // Lazy: connect now if possible, later otherwise.
            if let Err(e) = this.try_connect()
                && !is_absent(e)
            {
                return Err(this.open_error(e));
            }
            return Ok(this);
        };
        let deadline = Instant::now().checked_add(wait);
        loop {
            match this.try_connect() {
                Ok(()) => return Ok(this),
                Err(e) if is_absent(e) => {}
                Err(e) => return Err(this.open_error(e)),
            }
            let remaining = deadline.map_or(Duration::MAX, |d| {
                d.saturating_duration_since(Instant::now())
            });
            if remaining.is_zero() {
                return Err(ClientError::ServiceNotFound {
                    service: this.service.clone(),
                    domain: ipc::domain_of(this.node.config()),
                });
            }
            match this.node.wait(remaining.min(options.retry_interval)) {
                Ok(()) => {}
                Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) => {
                    return Err(RecvError::Interrupted.into());
                }
                // Any other signal: check again.
                Err(_) => {}
            }
        }
    }

    fn open_error(&self, source: OpenError) -> ClientError {
        ClientError::Open {
            service: self.service.clone(),
            source,
        }
    }

    fn try_connect(&mut self) -> core::result::Result<(), OpenError> {
        self.last_attempt = Some(Instant::now());
        let conn = open_connection::<K>(
            &self.node,
            &self.service_name,
            self.options.buffer_size,
            self.require_event,
        )?;
        tracing::debug!(service = %self.service, "connected");
        self.conn = Some(conn);
        Ok(())
    }

    /// The full service name.
    #[must_use]
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Whether the service is currently open.
    #[must_use]
    pub fn is_connected(&self) -> bool {
        self.conn.is_some()
    }

    /// Publishers currently registered at the service (0 when not connected).
    #[must_use]
    pub fn publisher_count(&self) -> usize {
        self.conn
            .as_ref()
            .map_or(0, |c| c.pubsub.dynamic_config().number_of_publishers())
    }

    /// Sequence statistics so far.
    #[must_use]
    pub fn stats(&self) -> SeqStats {
        self.seq.stats
    }

    /// Samples missing according to the sequence numbers (publisher restarts excluded).
    #[must_use]
    pub fn lost(&self) -> u64 {
        self.seq.stats.lost
    }

    /// Publisher restarts seen.
    #[must_use]
    pub fn restarts(&self) -> u64 {
        self.seq.stats.restarts
    }

    /// Takes the next waiting sample without blocking.
    ///
    /// # Errors
    /// [`RecvError::Receive`] when the application holds too many samples, or
    /// [`RecvError::Reopen`] when a vanished service cannot be re-opened.
    pub fn try_recv(&mut self) -> core::result::Result<Option<Received<K>>, RecvError> {
        self.poll_connection()?;
        let Some(conn) = &self.conn else {
            return Ok(None);
        };
        match conn.subscriber.receive() {
            Ok(Some(sample)) => {
                let seq = K::seq(sample.user_header());
                let event = self.seq.observe(sample.origin().value(), seq);
                Ok(Some(Received {
                    sample,
                    lost_before: match event {
                        SeqEvent::Gap(n) => n,
                        _ => 0,
                    },
                    restart: event == SeqEvent::Restart,
                }))
            }
            Ok(None) => Ok(None),
            Err(ReceiveError::ConnectionFailure(e)) => {
                tracing::warn!(service = %self.service, error = ?e,
                    "connection failure, re-opening the service");
                self.conn = None;
                Ok(None)
            }
            Err(e) => Err(RecvError::Receive(e)),
        }
    }

    /// Waits up to `timeout` for the next sample (on a WaitSet, without busy polling).
    ///
    /// `Ok(None)` after the timeout. Re-opens the service transparently when it went away.
    ///
    /// # Errors
    /// [`RecvError::Interrupted`] on SIGINT/SIGTERM, and the errors of [`Self::try_recv`].
    pub fn recv_timeout(
        &mut self,
        timeout: Duration,
    ) -> core::result::Result<Option<Received<K>>, RecvError> {
        let deadline = Instant::now().checked_add(timeout);
        loop {
            if let Some(sample) = self.try_recv()? {
                return Ok(Some(sample));
            }
            let remaining = remaining(deadline);
            if remaining.is_zero() {
                return Ok(None);
            }
            // Connected: block on our own listener. That is one system call with no WaitSet
            // attach/detach and no allocation per wait, which keeps a caught-up consumer (a
            // daemon plugin, a 1 kHz event reader) allocation-free.
            if let Some(listener) = self.conn.as_ref().and_then(|c| c.listener.as_ref()) {
                match listener.timed_wait(|_| {}, remaining) {
                    Ok(_) => continue,
                    Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal)
                        if self.node.signal_handling_mode()
                            == iceoryx2::prelude::SignalHandlingMode::HandleTerminationRequests =>
                    {
                        return Err(RecvError::Interrupted);
                    }
                    Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => continue,
                    Err(e) => return Err(RecvError::Listener(e)),
                }
            }
            let Some(waitset) = self.waitset.take() else {
                return Err(RecvError::Wait(
                    iceoryx2::waitset::WaitSetRunError::InternalError,
                ));
            };
            let result = wait_sources(&waitset, &mut [self], remaining);
            self.waitset = Some(waitset);
            result?;
        }
    }
}

impl<K: StreamKind> MuxSource for Subscriber<K> {
    fn poll_connection(&mut self) -> core::result::Result<(), RecvError> {
        if self.conn.is_some() {
            return Ok(());
        }
        let due = self
            .last_attempt
            .is_none_or(|t| t.elapsed() >= self.options.retry_interval);
        if !due {
            return Ok(());
        }
        match self.try_connect() {
            Ok(()) => Ok(()),
            Err(e) if is_absent(e) => Ok(()),
            Err(e) => Err(RecvError::Reopen(e)),
        }
    }

    fn has_data(&self) -> bool {
        self.conn
            .as_ref()
            .is_some_and(|c| c.subscriber.has_samples().unwrap_or(true))
    }

    fn listener(&self) -> Option<&Listener<ipc::Service>> {
        self.conn.as_ref().and_then(|c| c.listener.as_ref())
    }

    fn drain_listener(&self) -> core::result::Result<(), RecvError> {
        if let Some(listener) = self.listener() {
            listener.try_wait(|_| {}).map_err(RecvError::Listener)?;
        }
        Ok(())
    }

    fn retry_interval(&self) -> Duration {
        self.options.retry_interval
    }
}

fn remaining(deadline: Option<Instant>) -> Duration {
    deadline.map_or(Duration::MAX, |d| {
        d.saturating_duration_since(Instant::now())
    })
}

/// Which sources of a [`Mux::wait`] have data: a bit set over their indices (up to 64).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Ready(u64);

impl Ready {
    /// Whether source `index` has data.
    #[must_use]
    pub fn contains(self, index: usize) -> bool {
        index < 64 && self.0 & (1 << index) != 0
    }

    /// Whether no source has data (the wait timed out).
    #[must_use]
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The indices of the sources with data, ascending.
    pub fn iter(self) -> impl Iterator<Item = usize> {
        (0..64).filter(move |&i| self.contains(i))
    }

    fn insert(&mut self, index: usize) {
        if index < 64 {
            self.0 |= 1 << index;
        }
    }
}

/// The wait loop shared by [`Subscriber::recv_timeout`] and [`Mux::wait`].
fn wait_sources(
    waitset: &WaitSet<ipc::Service>,
    sources: &mut [&mut dyn MuxSource],
    timeout: Duration,
) -> core::result::Result<Ready, RecvError> {
    let deadline = Instant::now().checked_add(timeout);
    loop {
        let mut ready = Ready::default();
        let mut poll_interval: Option<Duration> = None;
        for (i, source) in sources.iter_mut().enumerate() {
            source.poll_connection()?;
            if source.has_data() {
                ready.insert(i);
            }
            if source.listener().is_none() {
                let interval = source.retry_interval().max(Duration::from_millis(1));
                poll_interval = Some(poll_interval.map_or(interval, |p| p.min(interval)));
            }
        }
        let remaining = remaining(deadline);
        if !ready.is_empty() || remaining.is_zero() {
            return Ok(ready);
        }
        let result = {
            let mut guards = Vec::with_capacity(sources.len());
            for source in sources.iter() {
                if let Some(listener) = source.listener() {
                    guards.push(
                        waitset
                            .attach_notification(listener)
                            .map_err(RecvError::Attach)?,
                    );
                }
            }
            let _tick = match poll_interval {
                Some(interval) => Some(
                    waitset
                        .attach_interval(interval)
                        .map_err(RecvError::Attach)?,
                ),
                None => None,
            };
            waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, remaining)
                .map_err(RecvError::Wait)?
        };
        if result == WaitSetRunResult::TerminationRequest {
            return Err(RecvError::Interrupted);
        }
        for source in sources.iter() {
            source.drain_listener()?;
        }
    }
}

/// Waits on several subscribers at once, in one WaitSet.
///
/// ```
/// use std::time::Duration;
/// use panoptes_client::{ipc, subscribe_events, subscribe_frames, Mux, SubscribeOptions, testing};
///
/// let domain = testing::unique_domain("mux-doc");
/// let frames_pub = testing::TestPublisher::<panoptes_client::Frames>::create(
///     Some(&domain), "panoptes/cam/frames", 0, 64)?;
/// let events_pub = testing::TestPublisher::<panoptes_client::Events>::create(
///     Some(&domain), "panoptes/dvs/events", 0, 64)?;
/// let node = ipc::node_for("mux-doc", Some(&domain))?;
/// let opts = SubscribeOptions::default();
/// let mut frames = subscribe_frames(&node, "cam/frames", &opts)?;
/// let mut events = subscribe_events(&node, "dvs/events", &opts)?;
/// let mut mux = Mux::new()?;
///
/// events_pub.send_pattern_events(0, 10, 1000, 64, 48)?;
/// let ready = mux.wait(&mut [&mut frames, &mut events], Duration::from_secs(5))?;
/// assert!(!ready.contains(0) && ready.contains(1));
/// let packet = events.try_recv()?.expect("a packet");
/// assert_eq!(packet.events().len(), 10);
/// # drop(frames_pub);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug)]
pub struct Mux {
    waitset: WaitSet<ipc::Service>,
}

impl Mux {
    /// Creates the multiplexer (one WaitSet).
    ///
    /// # Errors
    /// [`ClientError::WaitSet`] when iceoryx2 cannot create the WaitSet.
    pub fn new() -> Result<Mux> {
        Ok(Mux {
            waitset: WaitSetBuilder::new()
                .create::<ipc::Service>()
                .map_err(ClientError::WaitSet)?,
        })
    }

    /// Waits up to `timeout` until at least one of `sources` has data; returns which do
    /// (empty after the timeout). Sources whose service is gone are re-opened as needed.
    ///
    /// # Errors
    /// [`RecvError::Interrupted`] on SIGINT/SIGTERM; WaitSet and re-open failures.
    pub fn wait(
        &mut self,
        sources: &mut [&mut dyn MuxSource],
        timeout: Duration,
    ) -> core::result::Result<Ready, RecvError> {
        wait_sources(&self.waitset, sources, timeout)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_tracking() {
        let mut t = SeqTracker::default();
        assert_eq!(t.observe(1, 0), SeqEvent::First);
        assert_eq!(t.observe(1, 1), SeqEvent::InOrder);
        assert_eq!(t.observe(1, 4), SeqEvent::Gap(2));
        assert_eq!(t.observe(1, 0), SeqEvent::Restart);
        assert_eq!(t.observe(2, 7), SeqEvent::Restart);
        assert_eq!(t.observe(2, 8), SeqEvent::InOrder);
        let s = t.stats;
        assert_eq!(
            (s.received, s.lost, s.restarts, s.last_seq),
            (6, 2, 2, Some(8))
        );
    }

    #[test]
    fn ready_set() {
        let mut r = Ready::default();
        assert!(r.is_empty());
        r.insert(0);
        r.insert(5);
        r.insert(70);
        assert_eq!(r.iter().collect::<Vec<_>>(), vec![0, 5]);
    }

    #[test]
    fn service_names() {
        assert!(resolve_service_name("panoptes/a/events").is_ok());
        assert!(resolve_service_name("a/b/events").is_err());
        assert!(resolve_service_name("").is_err());
    }
}
