//! `[[import]]`: one zenoh key expression republished as a local iceoryx2 service.
//!
//! The service is created as the daemon creates its own (the stream's default QoS, the same
//! header and payload types, four publishers admitted, an event service of the same name for
//! wake-ups), so local clients cannot tell it from a local daemon's. Headers go out exactly as
//! they came (sequence numbers, `dropped_before`, timestamps); samples the link lost show as
//! gaps in `seq`, which the bridge also counts. An import refuses a service that already has a
//! publisher: it never overwrites what a local daemon publishes.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use panoptes_client::{Events, Frames, Imu, Raw, StreamKind, Triggers, ipc};
use panoptes_config::{Overflow, Qos};
use panoptes_proto::Stream;
use serde_json::{Value, json};
use zenoh::Wait as _;

use crate::BridgeError;
use crate::config::ImportConfig;
use crate::kinds::{BridgeHeader, BridgeKind};
use crate::wire::{self, Wire};

/// Counters of one import.
#[derive(Debug, Default)]
pub struct ImportStats {
    /// Messages received from zenoh.
    pub received: AtomicU64,
    /// Samples published locally.
    pub published: AtomicU64,
    /// Bytes received.
    pub bytes: AtomicU64,
    /// Samples missing according to `seq` (lost on the link or dropped by the exporting
    /// bridge, or lost before it).
    pub link_lost: AtomicU64,
    /// Times the sequence started again (the remote publisher or bridge restarted).
    pub remote_restarts: AtomicU64,
    /// Sum of the `dropped_before` of the samples received (the remote source's own losses).
    pub dropped_before: AtomicU64,
    /// Messages that were not a sample of this stream (wrong size).
    pub decode_errors: AtomicU64,
    /// Loans or sends that failed locally.
    pub publish_failures: AtomicU64,
    /// Local subscribers connected at the last send.
    pub subscribers: AtomicU64,
    /// Other publishers seen on the service (a local daemon started after the bridge).
    pub foreign_publishers: AtomicU64,
}

impl ImportStats {
    /// The counters as JSON.
    #[must_use]
    pub fn to_json(&self, cfg: &ImportConfig) -> Value {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        json!({
            "service": cfg.service, "key": cfg.key,
            "received": l(&self.received), "published": l(&self.published), "bytes": l(&self.bytes),
            "link_lost": l(&self.link_lost), "remote_restarts": l(&self.remote_restarts),
            "dropped_before": l(&self.dropped_before), "decode_errors": l(&self.decode_errors),
            "publish_failures": l(&self.publish_failures), "subscribers": l(&self.subscribers),
            "foreign_publishers": l(&self.foreign_publishers),
        })
    }
}

/// A running import.
#[derive(Debug)]
pub struct Import {
    /// Its configuration.
    pub config: ImportConfig,
    /// Its counters.
    pub stats: Arc<ImportStats>,
    thread: JoinHandle<()>,
}

impl Import {
    /// Creates the local service (refusing one that a local process publishes), subscribes to
    /// the key and starts the thread.
    ///
    /// # Errors
    /// [`BridgeError::LocalService`] when the service has a publisher already; iceoryx2 and
    /// zenoh failures.
    pub fn start(
        config: ImportConfig,
        session: &zenoh::Session,
        stop: Arc<AtomicBool>,
    ) -> Result<Import, BridgeError> {
        let stats = Arc::new(ImportStats::default());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let subscriber = session
            .declare_subscriber(config.key.clone())
            .with(zenoh::handlers::FifoChannel::new(64))
            .wait()
            .map_err(|e| BridgeError::Zenoh {
                what: format!("declaring the subscriber of {}", config.key),
                source: e,
            })?;
        let (cfg, s) = (config.clone(), Arc::clone(&stats));
        let name = config
            .service
            .trim_start_matches("panoptes/")
            .replace('/', ".");
        let thread = std::thread::Builder::new()
            .name(format!("im-{name}"))
            .spawn(move || {
                let result = match cfg.stream {
                    Stream::Frames => run::<Frames>(&cfg, &subscriber, &s, &stop, &ready_tx),
                    Stream::Events => run::<Events>(&cfg, &subscriber, &s, &stop, &ready_tx),
                    Stream::Raw => run::<Raw>(&cfg, &subscriber, &s, &stop, &ready_tx),
                    Stream::Imu => run::<Imu>(&cfg, &subscriber, &s, &stop, &ready_tx),
                    Stream::Triggers => run::<Triggers>(&cfg, &subscriber, &s, &stop, &ready_tx),
                };
                if let Err(e) = result {
                    let _ = ready_tx.send(Err(e));
                }
            })
            .map_err(BridgeError::Thread)?;
        // The iceoryx2 ports live on the import's thread; wait until they exist (or failed).
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => return Err(BridgeError::ThreadDied(config.service.clone())),
        }
        Ok(Import {
            config,
            stats,
            thread,
        })
    }

    /// Waits for the thread (after the stop flag was set).
    pub fn join(self) {
        let _ = self.thread.join();
    }
}

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

struct Ports<K: StreamKind> {
    publisher: Publisher<ipc::Service, [K::Element], K::Header>,
    notifier: Notifier<ipc::Service>,
    factory: PortFactory<ipc::Service, [K::Element], K::Header>,
    _node: Node<ipc::Service>,
}

fn open_ports<K: BridgeKind>(cfg: &ImportConfig) -> Result<Ports<K>, BridgeError> {
    let config = ipc::iceoryx_config()?;
    // A killed bridge or daemon leaves its publisher registered until someone cleans its
    // node: clean first, so only live publishers count below.
    crate::sweep_dead_nodes(&config);
    let node = ipc::node_with_signals("panoptes-bridge", &config, SignalHandlingMode::Disabled)?;
    let name = ServiceName::new(&cfg.service)
        .map_err(|_| BridgeError::ServiceName(cfg.service.clone()))?;
    let svc = |e: &dyn core::fmt::Debug| BridgeError::Iceoryx {
        service: cfg.service.clone(),
        reason: format!("{e:?}"),
    };
    if let Ok(existing) = node
        .service_builder(&name)
        .publish_subscribe::<[K::Element]>()
        .user_header::<K::Header>()
        .open()
    {
        let publishers = existing.dynamic_config().number_of_publishers();
        if publishers > 0 {
            return Err(BridgeError::LocalService {
                service: cfg.service.clone(),
                publishers,
                domain: ipc::domain_of(&config),
            });
        }
    }
    let q = Qos::default_for(cfg.stream);
    let factory = node
        .service_builder(&name)
        .publish_subscribe::<[K::Element]>()
        .user_header::<K::Header>()
        .max_publishers(4)
        .max_subscribers(q.max_subscribers)
        .max_nodes(q.max_subscribers + 4)
        .subscriber_max_buffer_size(q.buffer)
        .subscriber_max_borrowed_samples(q.buffer.clamp(1, 4))
        .history_size(q.history)
        .enable_safe_overflow(q.overflow == Overflow::DropOldest)
        .open_or_create()
        .map_err(|e| svc(&e))?;
    let mut builder = factory
        .publisher_builder()
        .initial_max_slice_len(4096)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .max_loaned_samples(q.max_loaned);
    if q.overflow == Overflow::DropNewest {
        // As the daemon: a full local subscriber loses this delivery, the bridge never blocks.
        builder = builder.backpressure_strategy(BackpressureStrategy::DiscardData);
    }
    let publisher = builder.create().map_err(|e| svc(&e))?;
    let event = node
        .service_builder(&name)
        .event()
        .max_listeners(q.max_subscribers + 2)
        .max_nodes(q.max_subscribers + 4)
        .open_or_create()
        .map_err(|e| svc(&e))?;
    let notifier = event.notifier_builder().create().map_err(|e| svc(&e))?;
    Ok(Ports {
        publisher,
        notifier,
        factory,
        _node: node,
    })
}

fn run<K: BridgeKind>(
    cfg: &ImportConfig,
    sub: &Sub,
    stats: &ImportStats,
    stop: &AtomicBool,
    ready: &std::sync::mpsc::Sender<Result<(), BridgeError>>,
) -> Result<(), BridgeError> {
    let ports = open_ports::<K>(cfg)?;
    let _ = ready.send(Ok(()));
    tracing::info!(service = %cfg.service, key = %cfg.key, "importing");
    let mut last_seq: Option<u64> = None;
    let mut warned_foreign = false;
    let mut last_check = std::time::Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if last_check.elapsed() > Duration::from_millis(500) {
            last_check = std::time::Instant::now();
            let others = ports
                .factory
                .dynamic_config()
                .number_of_publishers()
                .saturating_sub(1);
            stats
                .foreign_publishers
                .store(others as u64, Ordering::Relaxed);
            if others > 0 && !warned_foreign {
                warned_foreign = true;
                tracing::error!(service = %cfg.service,
                    "another local process now publishes this service too (a panoptesd \
                     started after the bridge?): its subscribers get both streams; stop one");
            }
        }
        let sample = match sub.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(_) => break,
        };
        let bytes = sample.payload().to_bytes();
        stats.received.fetch_add(1, Ordering::Relaxed);
        stats.bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
        let (header, n) = match wire::decode_header::<K::Header, K::Element>(&bytes) {
            Ok(v) if K::len(&v.0) == v.1 as u64 => v,
            Ok(_) | Err(_) => {
                let e = stats.decode_errors.fetch_add(1, Ordering::Relaxed);
                if e.is_power_of_two() || e == 0 {
                    tracing::warn!(service = %cfg.service, len = bytes.len(),
                        "a message on {} is not a {} sample; ignored", cfg.key, cfg.stream);
                }
                continue;
            }
        };
        let seq = header.seq();
        match last_seq {
            Some(last) if seq == last + 1 => {}
            Some(last) if seq > last => {
                stats.link_lost.fetch_add(seq - last - 1, Ordering::Relaxed);
            }
            Some(_) => {
                stats.remote_restarts.fetch_add(1, Ordering::Relaxed);
            }
            None => {}
        }
        last_seq = Some(seq);
        stats
            .dropped_before
            .fetch_add(header.dropped_before(), Ordering::Relaxed);
        let mut loan = match ports.publisher.loan_slice_uninit(n) {
            Ok(l) => l,
            Err(e) => {
                stats.publish_failures.fetch_add(1, Ordering::Relaxed);
                tracing::debug!("loan failed: {e:?}");
                continue;
            }
        };
        *loan.user_header_mut() = header;
        let written = K::fill(loan, &bytes[<K::Header as Wire>::SIZE..]);
        match written.send() {
            Ok(_) => {
                stats.published.fetch_add(1, Ordering::Relaxed);
                let _ = ports.notifier.notify();
            }
            Err(e) => {
                stats.publish_failures.fetch_add(1, Ordering::Relaxed);
                tracing::debug!("send failed: {e:?}");
            }
        }
        stats.subscribers.store(
            ports.factory.dynamic_config().number_of_subscribers() as u64,
            Ordering::Relaxed,
        );
    }
    Ok(())
}
