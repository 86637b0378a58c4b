//! Publishing: the only module of the daemon that creates iceoryx2 publishers.
//!
//! Every stream is a pub/sub service `panoptes/<node>/<stream>` with a `#[repr(C)]` user header
//! and a slice payload, plus an event service of the same name for wake-ups. The hot path is
//! loan -> write in place -> send -> notify, with no heap allocation: [`StreamPublisher::loan`]
//! hands out a [`Loan`] that points straight into shared memory, and [`Loan::send`] stamps the
//! header (sequence number, publish time, length), sends and notifies.

use std::mem::MaybeUninit;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use iceoryx2::node::Node;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::update_connections::UpdateConnections as _;
use iceoryx2::port::{BackpressureAction, LoanError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use panoptes_config::{Overflow, Qos};
use panoptes_proto::{
    Event, EventPacketHeader, FrameHeader, ImuSample, RawPacketHeader, StatusHeader, Stream,
    Trigger,
};

use crate::clock::monotonic_ns;

mod outputs;

pub use outputs::Outputs;

/// Plain-old-data payload elements: every bit pattern is a valid value.
///
/// This is what makes it sound to hand shared memory to writers as initialised `T`: the bytes
/// of a POSIX shared-memory mapping always have defined values (the kernel zero-fills new pages,
/// and this module never exposes the payload as `MaybeUninit`, so safe code cannot
/// de-initialise it), so a `T` for which every bit pattern is valid can be read from them at
/// any time, written or not.
///
/// # Safety
/// Implement only for `Copy` types without padding whose every bit pattern is a valid value
/// (integers, floats, arrays and `#[repr(C)]` structs of them).
#[expect(
    unsafe_code,
    reason = "an unsafe marker trait: implementors vouch for their layout"
)]
pub unsafe trait Pod: Copy + core::fmt::Debug + ZeroCopySend + 'static {}
// SAFETY: u8 has no invalid bit patterns.
#[expect(unsafe_code, reason = "Pod impl")]
unsafe impl Pod for u8 {}
// SAFETY: `#[repr(C)]` of i64, u16, u16, u8, [u8; 3]: no padding (layout test), no invalid bits.
#[expect(unsafe_code, reason = "Pod impl")]
unsafe impl Pod for Event {}
// SAFETY: `#[repr(C)]` of i64, f32 arrays, f32, u32: no padding (layout test), no invalid bits.
#[expect(unsafe_code, reason = "Pod impl")]
unsafe impl Pod for ImuSample {}
// SAFETY: `#[repr(C)]` of i64, u32, u32: no padding, no invalid bits.
#[expect(unsafe_code, reason = "Pod impl")]
unsafe impl Pod for Trigger {}

/// A wire header the publisher stamps on send.
pub trait WireHeader: Copy + Default + core::fmt::Debug + ZeroCopySend + 'static {
    /// Writes the sequence number, publish time and payload length, and adds `dropped` (what
    /// the stream lost since the previous sample) to the header's drop field where it has one.
    fn stamp(&mut self, seq: u64, host_ns: u64, len: u64, dropped: u64);

    /// Fills `t_host_ns` from an exact sensor-to-host map unless the source set it.
    fn apply_time_map(&mut self, _map: &crate::clock::TimeMap) {}

    /// Whether losses are counted in payload elements (events, IMU samples) rather than in
    /// whole samples (frames).
    const DROPS_COUNT_ELEMENTS: bool;

    /// Publishers the service admits. Four for data streams: a plugin instance replacing a
    /// stalled one publishes while the stalled threads (up to three at once) still hold
    /// their revoked publishers. One for the status service, which is what refuses a second
    /// daemon in a domain.
    const MAX_PUBLISHERS: usize = 4;
}

impl WireHeader for FrameHeader {
    const DROPS_COUNT_ELEMENTS: bool = false;
    fn apply_time_map(&mut self, map: &crate::clock::TimeMap) {
        if self.t_host_ns == 0 {
            self.t_host_ns = map.host_ns(self.t_us);
        }
    }
    fn stamp(&mut self, seq: u64, host_ns: u64, len: u64, dropped: u64) {
        self.seq = seq;
        self.host_ns = host_ns;
        self.payload_len = len;
        self.dropped_before += dropped;
        if self.dropped_before > 0 {
            self.flags |= panoptes_proto::flags::FIRST_AFTER_OVERFLOW;
        }
    }
}
impl WireHeader for EventPacketHeader {
    const DROPS_COUNT_ELEMENTS: bool = true;
    fn apply_time_map(&mut self, map: &crate::clock::TimeMap) {
        if self.t_host_ns == 0 {
            self.t_host_ns = map.host_ns(self.t_first_us);
        }
    }
    fn stamp(&mut self, seq: u64, host_ns: u64, len: u64, dropped: u64) {
        self.seq = seq;
        self.host_ns = host_ns;
        self.count = len;
        self.dropped_before += dropped;
        if self.dropped_before > 0 {
            self.flags |= panoptes_proto::flags::FIRST_AFTER_OVERFLOW;
        }
    }
}
impl WireHeader for RawPacketHeader {
    const DROPS_COUNT_ELEMENTS: bool = false;
    fn apply_time_map(&mut self, map: &crate::clock::TimeMap) {
        if self.t_host_ns == 0 && self.t_first_us >= 0 {
            self.t_host_ns = map.host_ns(self.t_first_us);
        }
    }
    fn stamp(&mut self, seq: u64, host_ns: u64, len: u64, dropped: u64) {
        self.seq = seq;
        self.host_ns = host_ns;
        self.len = len;
        if dropped > 0 {
            self.flags |= panoptes_proto::flags::FIRST_AFTER_OVERFLOW;
        }
    }
}
impl WireHeader for StatusHeader {
    const DROPS_COUNT_ELEMENTS: bool = false;
    const MAX_PUBLISHERS: usize = 1;
    fn stamp(&mut self, seq: u64, host_ns: u64, len: u64, _dropped: u64) {
        self.seq = seq;
        self.host_ns = host_ns;
        self.len = len;
    }
}

/// Counters of one stream, shared with the status reporter (lock-free).
#[derive(Debug, Default)]
pub struct StreamStats {
    /// Samples sent.
    pub published: AtomicU64,
    /// Payload bytes sent.
    pub bytes: AtomicU64,
    /// Payload elements sent (events for event streams, frames for frame streams).
    pub elements: AtomicU64,
    /// Deliveries discarded because a subscriber's buffer was full (drop-newest streams only).
    pub drops: AtomicU64,
    /// Full subscriber queues met during the current send (the backpressure handler's calls;
    /// an upper bound of that send's drops).
    pub full_queues: AtomicU64,
    /// Loans that failed (no free sample: subscribers hold too many).
    pub loan_failures: AtomicU64,
    /// Subscribers connected at the last send.
    pub subscribers: AtomicU64,
    /// Elements the source lost before publishing (skipped frames, truncated packets, failed
    /// sends), also reported to subscribers in the next header's `dropped_before`.
    pub source_drops: AtomicU64,
    /// Whether `drops` is exact for this stream (drop-newest overflow). With drop-oldest,
    /// iceoryx2 overwrites a slow subscriber's oldest sample without telling the publisher;
    /// subscribers then see the loss as a gap in sequence numbers.
    pub drops_counted: bool,
    /// The source's clock fit when it is fitted on this stream (`panoptes status`).
    pub clock: crate::clock::SharedFit,
}

/// Failure to create a stream's services or ports (startup path, carries context).
#[derive(Debug, thiserror::Error)]
pub enum CreateError {
    /// The service name is not a valid iceoryx2 service name.
    #[error("invalid service name {name:?}")]
    Name {
        /// The name.
        name: String,
        /// iceoryx2's reason.
        #[source]
        source: iceoryx2::service::service_name::ServiceNameError,
    },
    /// The pub/sub or event service could not be created or opened.
    #[error(
        "cannot create or open service {service} (another panoptesd in this domain, or \
         subscribers still holding a service created with other settings?)"
    )]
    Service {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: ServiceOpenError,
    },
    /// The stream's shared memory would not fit in what `/dev/shm` has free: creating it
    /// would succeed (tmpfs files are sparse) and the process would die of SIGBUS later, when
    /// a sample touches a page the file system cannot provide.
    #[error(
        "{service} needs {} of shared memory ({samples} samples of {} each: max_subscribers x \
         (buffer + borrowed) + history + max_loaned), but /dev/shm has only {} free{}; lower \
         that stream's qos or its frame size, or enlarge /dev/shm",
        human_bytes(*need_bytes),
        human_bytes(*sample_bytes),
        human_bytes(*free_bytes),
        if *committed_bytes > 0 {
            format!(" after the {} this daemon's other streams will use", human_bytes(*committed_bytes))
        } else {
            String::new()
        }
    )]
    SharedMemory {
        /// Service name.
        service: String,
        /// Bytes the stream's sample pool takes.
        need_bytes: u64,
        /// Samples in the pool.
        samples: u64,
        /// Bytes per sample (header and largest payload).
        sample_bytes: u64,
        /// Bytes free in /dev/shm now.
        free_bytes: u64,
        /// Bytes of this domain's existing segments not yet backed by memory.
        committed_bytes: u64,
    },
    /// A publisher or notifier could not be created.
    #[error(
        "cannot create a publisher on {service} (is another panoptesd running in this domain?)"
    )]
    Port {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: PortCreateError,
    },
}

/// iceoryx2's reason for not creating or opening one of a stream's two services.
#[derive(Debug, thiserror::Error)]
pub enum ServiceOpenError {
    /// The publish-subscribe service.
    #[error("publish-subscribe service: {0:?}")]
    PublishSubscribe(
        #[from] iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
    ),
    /// The event service of the same name.
    #[error("event service: {0:?}")]
    Event(#[from] iceoryx2::service::builder::event::EventOpenOrCreateError),
}

/// iceoryx2's reason for not creating one of a stream's two ports.
#[derive(Debug, thiserror::Error)]
pub enum PortCreateError {
    /// The publisher.
    #[error("publisher: {0:?}")]
    Publisher(#[from] iceoryx2::port::publisher::PublisherCreateError),
    /// The notifier.
    #[error("notifier: {0:?}")]
    Notifier(#[from] iceoryx2::port::notifier::NotifierCreateError),
}

/// `n` bytes as B, KiB, MiB, GiB, TiB or PiB.
fn human_bytes(n: u64) -> String {
    const UNITS: [&str; 6] = ["B", "KiB", "MiB", "GiB", "TiB", "PiB"];
    let mut v = n as f64;
    let mut unit = 0;
    while v >= 1024.0 && unit + 1 < UNITS.len() {
        v /= 1024.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{n} B")
    } else {
        format!("{v:.1} {}", UNITS[unit])
    }
}

/// The size of the sample pool iceoryx2 0.10 preallocates for a publisher of `max_len`
/// elements with `qos`: (samples, bytes per sample).
#[must_use]
pub fn pool_size<T, H>(qos: &Qos, max_len: u64) -> (u64, u64) {
    let borrowed = qos.buffer.clamp(1, 4);
    let samples =
        (qos.max_subscribers * (qos.buffer + borrowed) + qos.history + qos.max_loaned) as u64;
    // Header, payload, and up to 64 bytes of alignment and bookkeeping per chunk.
    let sample = (size_of::<H>() as u64)
        .saturating_add(max_len.max(1).saturating_mul(size_of::<T>() as u64))
        .saturating_add(64);
    (samples, sample)
}

/// Refuses a stream whose sample pool would not fit in `/dev/shm` next to the parts of this
/// domain's existing segments that are not backed by memory yet (tmpfs files are sparse, so
/// they still claim their size as they fill). Without a `/dev/shm` to inspect, accepts.
fn check_shared_memory<T, H>(service: &str, qos: &Qos, max_len: u64) -> Result<(), CreateError> {
    let (samples, sample_bytes) = pool_size::<T, H>(qos, max_len);
    let need_bytes = samples.saturating_mul(sample_bytes);
    let Some((free_bytes, committed_bytes)) = shm_free_and_committed() else {
        return Ok(());
    };
    if need_bytes.saturating_add(committed_bytes) > free_bytes {
        return Err(CreateError::SharedMemory {
            service: service.to_owned(),
            need_bytes,
            samples,
            sample_bytes,
            free_bytes,
            committed_bytes,
        });
    }
    Ok(())
}

/// Free bytes of `/dev/shm`, and the bytes this domain's segments there still claim beyond
/// what is already backed by memory.
fn shm_free_and_committed() -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt as _;
    let st = rustix::fs::statvfs("/dev/shm").ok()?;
    let free = st.f_bavail.saturating_mul(st.f_frsize);
    let prefix = panoptes_client::ipc::iceoryx_config()
        .ok()?
        .global
        .prefix
        .as_str()
        .to_owned();
    let mut committed = 0u64;
    for entry in std::fs::read_dir("/dev/shm").ok()?.flatten() {
        if !entry.file_name().to_string_lossy().starts_with(&prefix) {
            continue;
        }
        if let Ok(meta) = entry.metadata() {
            committed += meta
                .size()
                .saturating_sub(meta.blocks().saturating_mul(512));
        }
    }
    Some((free, committed))
}

std::thread_local! {
    /// The flag that revokes the publishers created on this thread (see [`revoke_on`]).
    static REVOKE: core::cell::RefCell<Option<Arc<AtomicBool>>> =
        const { core::cell::RefCell::new(None) };
}

/// Publishers created on the calling thread from now on refuse to send once `flag` is set.
/// The runtime gives every node thread its stop flag: a plugin instance that stalled and was
/// replaced can then never publish again, even if it wakes up in the middle of a send.
pub fn revoke_on(flag: Arc<AtomicBool>) {
    REVOKE.with(|r| *r.borrow_mut() = Some(flag));
}

/// Failure on the hot path (`Copy`, no allocation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PublishError {
    /// No sample could be loaned.
    #[error("loan failed: {0}")]
    Loan(LoanError),
    /// The sample could not be sent.
    #[error("send failed: {0}")]
    Send(SendError),
    /// This publisher's node was stopped or replaced (it stalled): it sends nothing more.
    #[error("the node was stopped or replaced; not sending")]
    Revoked,
}

/// Everything needed to create a stream.
#[derive(Debug, Clone)]
pub struct StreamSpec {
    /// Which stream.
    pub stream: Stream,
    /// Largest payload in elements (bytes for frames/raw, events for events), used to size the
    /// shared memory up front.
    pub max_len: u64,
    /// Sensor or image width (informational, for plugins consuming this stream).
    pub width: u32,
    /// Sensor or image height.
    pub height: u32,
    /// Pixel format code for frame streams.
    pub pixel_format: u32,
}

/// A publisher of one stream: `[T]` payload with header `H`.
#[derive(Debug)]
pub struct StreamPublisher<T: Pod, H: WireHeader> {
    /// Samples held for memory filled in place (see [`StreamPublisher::hold`]); first, so they
    /// are released (after their guard) before the ports.
    held: Held<T, H>,
    /// The QoS's `max_loaned`: loans and held samples together.
    max_loaned: usize,
    service_name: String,
    factory: PubSubFactory<ipc::Service, [T], H>,
    publisher: Publisher<ipc::Service, [T], H>,
    notifier: Notifier<ipc::Service>,
    stats: Arc<StreamStats>,
    seq: u64,
    /// Lost elements not yet reported in a header.
    pending_dropped: u64,
    /// Set: this publisher sends nothing more (see [`revoke_on`]).
    revoked: Option<Arc<AtomicBool>>,
    /// The source's exact sensor-to-host map, if it has one (fills `t_host_ns`).
    time_map: Option<crate::clock::TimeMap>,
}

/// A loaned, not yet sent sample of `[T]` with header `H`.
type UninitSample<T, H> = SampleMutUninit<ipc::Service, [MaybeUninit<T>], H>;

/// Samples a publisher holds for memory filled in place, and the stop of what fills them.
struct Held<T: Pod, H: WireHeader> {
    slots: Vec<Option<UninitSample<T, H>>>,
    guard: Option<Box<dyn FnMut() + Send>>,
}

impl<T: Pod, H: WireHeader> Held<T, H> {
    fn run_guard(&mut self) {
        if let Some(g) = self.guard.as_mut() {
            g();
        }
    }

    fn release(&mut self) {
        if self.slots.iter().any(Option::is_some) {
            self.run_guard();
            for s in &mut self.slots {
                *s = None;
            }
        }
    }
}

impl<T: Pod, H: WireHeader> Drop for Held<T, H> {
    fn drop(&mut self) {
        self.release();
    }
}

impl<T: Pod, H: WireHeader> core::fmt::Debug for Held<T, H> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Held")
            .field("held", &self.slots.iter().filter(|s| s.is_some()).count())
            .field("guard", &self.guard.is_some())
            .finish()
    }
}

/// Frames: `[u8]` + [`FrameHeader`].
pub type FramePublisher = StreamPublisher<u8, FrameHeader>;
/// Events: `[Event]` + [`EventPacketHeader`].
pub type EventPublisher = StreamPublisher<Event, EventPacketHeader>;
/// Raw sensor words: `[u8]` + [`RawPacketHeader`].
pub type RawPublisher = StreamPublisher<u8, RawPacketHeader>;
/// IMU samples.
pub type ImuPublisher = StreamPublisher<ImuSample, EventPacketHeader>;
/// Trigger edges.
pub type TriggerPublisher = StreamPublisher<Trigger, EventPacketHeader>;
/// The daemon status (JSON bytes).
pub type StatusPublisher = StreamPublisher<u8, StatusHeader>;

impl<T: Pod, H: WireHeader> StreamPublisher<T, H> {
    /// Creates (or re-opens, after a restart under live subscribers) the service `name` with
    /// `qos`, its event service, a publisher sized for `max_len` elements and a notifier.
    pub fn create(
        node: &Node<ipc::Service>,
        name: &str,
        qos: &Qos,
        max_len: u64,
    ) -> Result<Self, CreateError> {
        let service_name: ServiceName = name.try_into().map_err(|source| CreateError::Name {
            name: name.to_owned(),
            source,
        })?;
        let svc_err = |e: ServiceOpenError| CreateError::Service {
            service: name.to_owned(),
            source: e,
        };
        let port_err = |e: PortCreateError| CreateError::Port {
            service: name.to_owned(),
            source: e,
        };
        let factory = node
            .service_builder(&service_name)
            .publish_subscribe::<[T]>()
            .user_header::<H>()
            .max_publishers(H::MAX_PUBLISHERS)
            .max_subscribers(qos.max_subscribers)
            // Every client subscriber brings its own node; leave room for the daemon's nodes.
            .max_nodes(qos.max_subscribers + 4)
            .subscriber_max_buffer_size(qos.buffer)
            .subscriber_max_borrowed_samples(qos.buffer.clamp(1, 4))
            .history_size(qos.history)
            .enable_safe_overflow(qos.overflow == Overflow::DropOldest)
            .open_or_create()
            .map_err(|e| svc_err(e.into()))?;
        check_shared_memory::<T, H>(name, qos, max_len)?;
        let stats = Arc::new(StreamStats {
            drops_counted: qos.overflow == Overflow::DropNewest,
            ..StreamStats::default()
        });
        let mut builder = factory
            .publisher_builder()
            .initial_max_slice_len(max_len.max(1) as usize)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(qos.max_loaned);
        if qos.overflow == Overflow::DropNewest {
            // A full subscriber buffer: discard this delivery for that subscriber only and count
            // it, so drops are exact and the publisher never blocks.
            let drops = Arc::clone(&stats);
            builder = builder
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .set_backpressure_handler(move |_info: &iceoryx2::port::BackpressureInfo| {
                    // Only a suspect: iceoryx2 still tries once more after this, and the
                    // subscriber may have made room meanwhile (see `Loan::send`).
                    drops.full_queues.fetch_add(1, Ordering::Relaxed);
                    BackpressureAction::DiscardData
                });
        }
        let publisher = builder.create().map_err(|e| port_err(e.into()))?;
        let event = node
            .service_builder(&service_name)
            .event()
            .max_listeners(qos.max_subscribers + 2)
            .max_nodes(qos.max_subscribers + 4)
            .open_or_create()
            .map_err(|e| svc_err(e.into()))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| port_err(e.into()))?;
        Ok(StreamPublisher {
            held: Held {
                slots: Vec::new(),
                guard: None,
            },
            max_loaned: qos.max_loaned,
            service_name: name.to_owned(),
            factory,
            publisher,
            notifier,
            stats,
            seq: 0,
            pending_dropped: 0,
            revoked: REVOKE.with(|r| r.borrow().clone()),
            time_map: None,
        })
    }

    /// The service name.
    #[must_use]
    pub fn service_name(&self) -> &str {
        &self.service_name
    }

    /// The counters shared with the status reporter.
    #[must_use]
    pub fn stats(&self) -> Arc<StreamStats> {
        Arc::clone(&self.stats)
    }

    /// Sequence number the next sample will carry.
    #[must_use]
    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    /// Connects subscribers that arrived since the last send and delivers the history to them
    /// (iceoryx2 does this only on `send` or here); called while a source waits for data.
    pub fn update_connections(&self) {
        let _ = self.publisher.update_connections();
        self.stats.subscribers.store(
            self.factory.dynamic_config().number_of_subscribers() as u64,
            Ordering::Relaxed,
        );
    }

    /// Sets the exact sensor-to-host map that fills the `t_host_ns` of headers left at 0.
    pub fn set_time_map(&mut self, map: Option<crate::clock::TimeMap>) {
        self.time_map = map;
    }

    /// Records `n` elements the source lost (skipped, truncated); the next sample's header
    /// reports them in `dropped_before`.
    pub fn note_dropped(&mut self, n: u64) {
        if n > 0 {
            self.pending_dropped += n;
            self.stats.source_drops.fetch_add(n, Ordering::Relaxed);
        }
    }

    /// Loans a sample of exactly `len` elements in shared memory. Counts loan failures.
    pub fn loan(&mut self, len: usize) -> Result<Loan<'_, T, H>, PublishError> {
        // iceoryx2 has already written `H::default()` into the user header.
        match self.publisher.loan_slice_uninit(len) {
            Ok(sample) => Ok(Loan {
                sample,
                owner: self,
                len,
            }),
            Err(e) => {
                self.stats.loan_failures.fetch_add(1, Ordering::Relaxed);
                self.note_dropped(if H::DROPS_COUNT_ELEMENTS {
                    len as u64
                } else {
                    1
                });
                Err(PublishError::Loan(e))
            }
        }
    }

    /// The QoS's `max_loaned`: how many samples loans and [`hold`](Self::hold) may have out
    /// at once.
    #[must_use]
    pub fn max_loaned(&self) -> usize {
        self.max_loaned
    }

    /// Loans a sample of `len` elements and keeps it here in `slot`, for memory that something
    /// else fills in place (a USB transfer lands in a `raw` sample): returns the payload's
    /// address, stable until the sample is sent ([`send_held`](Self::send_held)) or released.
    /// A failure loses nothing (the caller fills other memory instead), so it is not counted.
    /// A sample already in `slot` is released first (after the guard).
    ///
    /// Whoever writes through the address must be stopped before the sample is freed: install
    /// that stop with [`set_hold_guard`](Self::set_hold_guard); every release (and dropping
    /// the publisher) calls it first.
    pub fn hold(&mut self, slot: usize, len: usize) -> Result<std::ptr::NonNull<T>, PublishError> {
        if slot >= self.held.slots.len() {
            // Only the first time a slot is used: no allocation in steady state.
            self.held.slots.resize_with(slot + 1, || None);
        } else if self.held.slots[slot].is_some() {
            self.held.run_guard();
            self.held.slots[slot] = None;
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(PublishError::Loan)?;
        let ptr = std::ptr::NonNull::from(&mut *sample.payload_mut()).cast::<T>();
        self.held.slots[slot] = Some(sample);
        Ok(ptr)
    }

    /// Whether a sample is held in `slot`.
    #[must_use]
    pub fn is_held(&self, slot: usize) -> bool {
        self.held.slots.get(slot).is_some_and(Option::is_some)
    }

    /// The sample held in `slot` as a [`Loan`] of its first `len` elements (the filled part):
    /// write its header, then [`Loan::send`]. `None` when nothing is held there.
    pub fn send_held(&mut self, slot: usize, len: usize) -> Option<Loan<'_, T, H>> {
        let sample = self.held.slots.get_mut(slot)?.take()?;
        let len = len.min(sample.payload().len());
        Some(Loan {
            sample,
            owner: self,
            len,
        })
    }

    /// Installs `guard`, the stop of whatever fills the held samples, after releasing every
    /// sample held so far (through the previous guard).
    pub fn set_hold_guard(&mut self, guard: Box<dyn FnMut() + Send>) {
        self.release_held();
        self.held.guard = Some(guard);
    }

    /// Calls the guard, then releases every held sample.
    pub fn release_held(&mut self) {
        self.held.release();
    }

    /// Copies `header` and `payload` into a new sample and sends it (for small, cold data such
    /// as the status report; hot paths write into a [`Loan`]).
    pub fn send_copy(&mut self, header: H, payload: &[T]) -> Result<u64, PublishError> {
        let mut loan = self.loan(payload.len())?;
        *loan.header_mut() = header;
        loan.payload_mut().copy_from_slice(payload);
        loan.send()
    }
}

/// A sample loaned from shared memory: write the header fields and the payload in place, then
/// [`Loan::send`]. Dropping it without sending returns the memory.
pub struct Loan<'p, T: Pod, H: WireHeader> {
    sample: SampleMutUninit<ipc::Service, [MaybeUninit<T>], H>,
    owner: &'p mut StreamPublisher<T, H>,
    len: usize,
}

impl<T: Pod, H: WireHeader> core::fmt::Debug for Loan<'_, T, H> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Loan")
            .field("service", &self.owner.service_name)
            .field("seq", &self.owner.seq)
            .field("len", &self.len)
            .finish()
    }
}

impl<T: Pod, H: WireHeader> Loan<'_, T, H> {
    /// The header; `seq`, `host_ns` and the length field are stamped by [`Loan::send`].
    pub fn header_mut(&mut self) -> &mut H {
        self.sample.user_header_mut()
    }

    /// The sequence number this sample will carry.
    #[must_use]
    pub fn seq(&self) -> u64 {
        self.owner.seq
    }

    /// The payload as `&mut [T]`, to be overwritten completely before [`Loan::send`].
    #[expect(
        unsafe_code,
        reason = "viewing shared memory of a Pod type as initialised"
    )]
    pub fn payload_mut(&mut self) -> &mut [T] {
        let uninit = self.sample.payload_mut();
        // SAFETY: the slice lies in an iceoryx2 shared-memory mapping whose bytes always have
        // defined values (see `Pod`), and every bit pattern is a valid `T`, so the memory is a
        // valid `[T]`; length and alignment come from the `[MaybeUninit<T>]` it was made from,
        // and the borrow of `self` keeps it exclusive.
        unsafe { core::slice::from_raw_parts_mut(uninit.as_mut_ptr().cast::<T>(), uninit.len()) }
    }

    /// Stamps the header, sends the sample to every subscriber and wakes them.
    /// Returns the sequence number sent.
    #[expect(unsafe_code, reason = "assume_init of a loaned Pod slice")]
    pub fn send(self) -> Result<u64, PublishError> {
        let Loan {
            mut sample,
            owner,
            len,
        } = self;
        if owner
            .revoked
            .as_ref()
            .is_some_and(|r| r.load(Ordering::Relaxed))
        {
            // Dropping the sample returns it to the pool; the sequence number is not spent.
            return Err(PublishError::Revoked);
        }
        let seq = owner.seq;
        if let Some(map) = &owner.time_map {
            sample.user_header_mut().apply_time_map(map);
        }
        sample
            .user_header_mut()
            .stamp(seq, monotonic_ns(), len as u64, owner.pending_dropped);
        // SAFETY: `T: Pod`: the shared memory behind the slice has defined bytes and every bit
        // pattern is a valid `T` (see `Pod`), so the slice is initialised whether or not the
        // writer touched every element; writers are required to, for meaningful content.
        let sample = unsafe { sample.assume_init() };
        // The sequence number is spent even if delivery fails part-way (iceoryx2 may have
        // delivered to some subscribers already): a lost sample must show as a gap.
        owner.seq += 1;
        let subscribers_before = owner.factory.dynamic_config().number_of_subscribers();
        owner.stats.full_queues.store(0, Ordering::Relaxed);
        let sent = sample.send();
        let subscribers_after = owner.factory.dynamic_config().number_of_subscribers();
        let full = owner.stats.full_queues.swap(0, Ordering::Relaxed);
        if full > 0 {
            // The handler saw `full` full queues, but iceoryx2 retries each delivery once
            // after it, and a subscriber that drained meanwhile still gets the sample. The
            // subscribers that did not get it are those connected minus the recipients; a
            // subscriber that left during the send is not a drop (the handler never saw it).
            let recipients = sent.as_ref().map_or(0, |n| *n);
            let missed = subscribers_before
                .max(subscribers_after)
                .saturating_sub(recipients) as u64;
            owner
                .stats
                .drops
                .fetch_add(full.min(missed), Ordering::Relaxed);
        }
        if let Err(e) = sent {
            owner.note_dropped(if H::DROPS_COUNT_ELEMENTS {
                len as u64
            } else {
                1
            });
            return Err(PublishError::Send(e));
        }
        owner.pending_dropped = 0;
        // Wake-ups are best effort: a listener that went away must not fail the stream.
        let _ = owner.notifier.notify();
        let stats = &owner.stats;
        stats.published.fetch_add(1, Ordering::Relaxed);
        stats
            .bytes
            .fetch_add((len * size_of::<T>()) as u64, Ordering::Relaxed);
        stats.elements.fetch_add(len as u64, Ordering::Relaxed);
        stats.subscribers.store(
            owner.factory.dynamic_config().number_of_subscribers() as u64,
            Ordering::Relaxed,
        );
        Ok(seq)
    }
}
