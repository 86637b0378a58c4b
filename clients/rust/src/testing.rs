//! Test helpers: a publisher that creates services the way the daemon does, and unique domains.
//!
//! Meant for tests of this crate, of the CLI and of applications; not for production
//! publishing (the daemon has its own publishing module).
//!
//! ```
//! use panoptes_client::{testing, Frames};
//! let domain = testing::unique_domain("t");
//! assert!(panoptes_client::ipc::is_valid_domain(&domain));
//! let publisher = testing::TestPublisher::<Frames>::create(Some(&domain), "panoptes/a/frames", 1, 16)?;
//! publisher.send_pattern_frame(0, 16)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::sync::atomic::{AtomicU64, Ordering};

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use panoptes_proto::{EventPacketHeader, FrameHeader, StatusHeader, flags, pattern, pixel_format};

use crate::ipc;
use crate::status::StatusReport;
use crate::subscriber::{Events, Frames, Status, StreamKind};
use crate::time::monotonic_ns;

/// Errors of the test helpers (boxed: they are for tests only).
pub type TestError = Box<dyn std::error::Error>;

/// A domain name unique to this process and call (`t<pid>x<n><tag>`, at most 32 characters).
#[must_use]
pub fn unique_domain(tag: &str) -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let tag: String = tag
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
        .collect();
    let mut d = format!("t{}x{n}{tag}", std::process::id());
    d.truncate(32);
    d
}

/// A publisher plus notifier on one service, created like the daemon does (`open_or_create`).
pub struct TestPublisher<K: StreamKind> {
    // Drop order: ports, then services, then the node.
    publisher: Publisher<ipc::Service, [K::Element], K::Header>,
    notifier: Notifier<ipc::Service>,
    _pubsub: PubSubFactory<ipc::Service, [K::Element], K::Header>,
    _event: EventFactory<ipc::Service>,
    node: Node<ipc::Service>,
}

impl<K: StreamKind> core::fmt::Debug for TestPublisher<K> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("TestPublisher").finish_non_exhaustive()
    }
}

impl<K: StreamKind> TestPublisher<K> {
    /// Creates (or opens) `service` in `domain` with `history` samples of history and
    /// publishes slices of initially `max_len` elements (growing by powers of two).
    ///
    /// # Errors
    /// Any iceoryx2 failure.
    pub fn create(
        domain: Option<&str>,
        service: &str,
        history: usize,
        max_len: usize,
    ) -> Result<Self, TestError> {
        let node = ipc::node_for("panoptes-test-publisher", domain)?;
        let name = ServiceName::new(service)?;
        let pubsub = node
            .service_builder(&name)
            .publish_subscribe::<[K::Element]>()
            .user_header::<K::Header>()
            .history_size(history)
            .subscriber_max_buffer_size(history.max(16))
            .subscriber_max_borrowed_samples(8)
            .max_subscribers(8)
            .open_or_create()
            .map_err(|e| format!("{e:?}"))?;
        let event = node
            .service_builder(&name)
            .event()
            .open_or_create()
            .map_err(|e| format!("{e:?}"))?;
        let publisher = pubsub
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| format!("{e:?}"))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| format!("{e:?}"))?;
        Ok(TestPublisher {
            publisher,
            notifier,
            _pubsub: pubsub,
            _event: event,
            node,
        })
    }

    /// Publishes `header` with `payload` and notifies the listeners.
    ///
    /// # Errors
    /// Any iceoryx2 failure.
    pub fn send(&self, header: K::Header, payload: &[K::Element]) -> Result<(), TestError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(payload.len())
            .map_err(|e| format!("{e:?}"))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(payload);
        sample.send().map_err(|e| format!("{e:?}"))?;
        self.notifier.notify().map_err(|e| format!("{e:?}"))?;
        Ok(())
    }

    /// Delivers history to new subscribers without sending.
    pub fn update_connections(&self) {
        if let Err(e) = self.publisher.update_connections() {
            tracing::warn!(error = ?e, "update_connections failed");
        }
    }

    /// The publisher's node (for example to call `wait` in a publishing loop).
    #[must_use]
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}

/// The header of test-pattern frame `seq` of `len` GRAY8 bytes (`len` x 1 pixels).
#[must_use]
pub fn pattern_frame_header(seq: u64, len: usize) -> FrameHeader {
    let width = u32::try_from(len).unwrap_or(u32::MAX);
    FrameHeader {
        seq,
        t_us: i64::try_from(seq).unwrap_or(0) * 1000,
        host_ns: monotonic_ns(),
        payload_len: len as u64,
        width,
        height: 1,
        stride: width,
        pixel_format: pixel_format::GRAY8,
        flags: flags::TEST_PATTERN,
        ..FrameHeader::default()
    }
}

impl TestPublisher<Frames> {
    /// Publishes test-pattern frame `seq` of `len` bytes.
    ///
    /// # Errors
    /// Any iceoryx2 failure.
    pub fn send_pattern_frame(&self, seq: u64, len: usize) -> Result<(), TestError> {
        let mut data = vec![0u8; len];
        pattern::fill_frame(seq, &mut data);
        self.send(pattern_frame_header(seq, len), &data)
    }
}

impl TestPublisher<Events> {
    /// Publishes test-pattern event packet `seq` with `count` events.
    ///
    /// # Errors
    /// Any iceoryx2 failure.
    pub fn send_pattern_events(
        &self,
        seq: u64,
        count: u64,
        period_us: u64,
        width: u16,
        height: u16,
    ) -> Result<(), TestError> {
        let events: Vec<_> = (0..count)
            .map(|k| pattern::event(seq, k, period_us, count, width, height))
            .collect();
        let header = EventPacketHeader {
            seq,
            count,
            t_first_us: events.first().map_or(0, |e| e.t),
            t_last_us: events.last().map_or(0, |e| e.t),
            host_ns: monotonic_ns(),
            width: u32::from(width),
            height: u32::from(height),
            flags: flags::TEST_PATTERN,
            ..EventPacketHeader::default()
        };
        self.send(header, &events)
    }
}

/// A status publisher (service `panoptes/daemon/status`, history 1), as the daemon makes it.
pub type StatusPublisher = TestPublisher<Status>;

impl TestPublisher<Status> {
    /// Creates the status service in `domain`.
    ///
    /// # Errors
    /// Any iceoryx2 failure.
    pub fn create_status(domain: Option<&str>) -> Result<Self, TestError> {
        Self::create(domain, &panoptes_proto::status_service_name(), 1, 4096)
    }

    /// Publishes `report` as JSON.
    ///
    /// # Errors
    /// Any iceoryx2 or JSON failure.
    pub fn send_report(&self, seq: u64, report: &StatusReport) -> Result<(), TestError> {
        let json = serde_json::to_vec(report)?;
        let header = StatusHeader {
            seq,
            host_ns: monotonic_ns(),
            len: json.len() as u64,
        };
        self.send(header, &json)
    }
}
