//! `[[export]]`: one local service to one zenoh key expression.
//!
//! Two threads per export. The reader is one more iceoryx2 subscriber of the service: it takes
//! each sample as it comes, applies `max_hz` and `downscale`, writes header and payload into a
//! pooled buffer and hands it to a queue of `queue` samples; when the queue is full (the link is
//! slower than the stream) the sample is dropped and counted, so the reader never falls behind
//! the daemon and the daemon never waits for the network. The sender puts the queued buffers on
//! the zenoh publisher (reliable, blocking congestion control: zenoh itself drops nothing, the
//! bridge's queue is the one place where the link's losses happen and are counted). Frames drop
//! the oldest queued frame (the remote gets the newest), every other stream the newest sample
//! (the remote gets a contiguous run and sees the gap in `seq`).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use panoptes_client::{
    Events, Frames, Imu, Raw, Received, SubscribeOptions, Subscriber, Triggers, ipc, monotonic_ns,
    subscribe,
};
use panoptes_proto::{FrameHeader, Stream};
use serde_json::{Value, json};
use zenoh::Wait as _;
use zenoh::qos::CongestionControl;

use crate::config::ExportConfig;
use crate::kinds::{BridgeHeader, BridgeKind};
use crate::pool::{Pool, PooledBuf};
use crate::wire::{self, Wire};
use crate::{BridgeError, realtime_ns};

/// Counters of one export (lock-free; read by the stats report).
#[derive(Debug, Default)]
pub struct ExportStats {
    /// Whether the local subscriber exists.
    pub subscribed: AtomicBool,
    /// Whether a remote subscriber matches the key (at the last check).
    pub remote: AtomicBool,
    /// Samples taken from the local service.
    pub received: AtomicU64,
    /// Samples put on the zenoh publisher.
    pub sent: AtomicU64,
    /// Bytes put (headers and payloads).
    pub bytes_sent: AtomicU64,
    /// Samples skipped by `max_hz`.
    pub rate_skipped: AtomicU64,
    /// Samples dropped because the link was slower than the stream (the queue was full).
    pub queue_drops: AtomicU64,
    /// Samples the local subscriber missed (gaps in `seq`: the daemon overwrote or discarded
    /// them before the bridge took them).
    pub upstream_lost: AtomicU64,
    /// Sum of the `dropped_before` of the samples received (the source's own losses).
    pub upstream_dropped_before: AtomicU64,
    /// Publisher restarts seen on the local service.
    pub publisher_restarts: AtomicU64,
    /// Frames sent unscaled because `downscale` does not apply to their format.
    pub unscaled: AtomicU64,
    /// Puts zenoh refused.
    pub send_errors: AtomicU64,
}

impl ExportStats {
    /// The counters as JSON.
    #[must_use]
    pub fn to_json(&self, cfg: &ExportConfig) -> Value {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        json!({
            "service": cfg.service, "key": cfg.key,
            "subscribed": self.subscribed.load(Ordering::Relaxed),
            "remote": self.remote.load(Ordering::Relaxed),
            "received": l(&self.received), "sent": l(&self.sent), "bytes_sent": l(&self.bytes_sent),
            "rate_skipped": l(&self.rate_skipped), "queue_drops": l(&self.queue_drops),
            "upstream_lost": l(&self.upstream_lost),
            "upstream_dropped_before": l(&self.upstream_dropped_before),
            "publisher_restarts": l(&self.publisher_restarts), "unscaled": l(&self.unscaled),
            "send_errors": l(&self.send_errors),
        })
    }
}

/// The attachment of every exported sample: the original publish time (the header's
/// `host_ns`) on `CLOCK_REALTIME`, ns, little-endian, so a receiver on another host with a
/// synchronised clock can measure the latency (`panoptes --zenoh ... latency`).
pub const ATTACHMENT_LEN: usize = 8;

/// A running export.
#[derive(Debug)]
pub struct Export {
    /// Its configuration.
    pub config: ExportConfig,
    /// Its counters.
    pub stats: Arc<ExportStats>,
    threads: Vec<JoinHandle<()>>,
}

impl Export {
    /// Declares the publisher and the liveliness token of `config.key` and starts the threads.
    ///
    /// # Errors
    /// zenoh refusing the publisher or token, or a thread that cannot start.
    pub fn start(
        config: ExportConfig,
        session: &zenoh::Session,
        stop: Arc<AtomicBool>,
    ) -> Result<Export, BridgeError> {
        let zerr = |e: zenoh::Error| BridgeError::Zenoh {
            what: format!("declaring the publisher of {}", config.key),
            source: e,
        };
        let publisher = session
            .declare_publisher(config.key.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr)?;
        // `panoptes --zenoh E list` finds the exports by their tokens.
        let token = session
            .liveliness()
            .declare_token(config.key.clone())
            .wait()
            .map_err(zerr)?;
        let stats = Arc::new(ExportStats::default());
        let queue = Arc::new(Queue::new(config.queue, config.stream == Stream::Frames));
        let publisher = Arc::new(publisher);
        let mut threads = Vec::new();
        let name = config
            .service
            .trim_start_matches("panoptes/")
            .replace('/', ".");
        {
            let (q, s, p, st) = (
                Arc::clone(&queue),
                Arc::clone(&stats),
                Arc::clone(&publisher),
                Arc::clone(&stop),
            );
            threads.push(
                std::thread::Builder::new()
                    .name(format!("tx-{name}"))
                    .spawn(move || {
                        let _token = token;
                        send_loop(&q, &s, &p, &st);
                    })
                    .map_err(BridgeError::Thread)?,
            );
        }
        {
            let (q, s, p, st, cfg) = (queue, Arc::clone(&stats), publisher, stop, config.clone());
            threads.push(
                std::thread::Builder::new()
                    .name(format!("ex-{name}"))
                    .spawn(move || {
                        let run = Reader {
                            cfg: &cfg,
                            queue: &q,
                            stats: &s,
                            publisher: &p,
                            stop: &st,
                        };
                        let result = match cfg.stream {
                            Stream::Frames => run.run::<Frames>(),
                            Stream::Events => run.run::<Events>(),
                            Stream::Raw => run.run::<Raw>(),
                            Stream::Imu => run.run::<Imu>(),
                            Stream::Triggers => run.run::<Triggers>(),
                        };
                        if let Err(e) = result {
                            tracing::error!(service = %cfg.service, "export stopped: {e}");
                        }
                        q.close();
                    })
                    .map_err(BridgeError::Thread)?,
            );
        }
        Ok(Export {
            config,
            stats,
            threads,
        })
    }

    /// Waits for the threads (after the stop flag was set).
    pub fn join(self) {
        for t in self.threads {
            let _ = t.join();
        }
    }
}

/// The bounded queue between reader and sender.
#[derive(Debug)]
struct Queue {
    items: Mutex<(VecDeque<(PooledBuf, u64)>, bool)>,
    ready: Condvar,
    cap: usize,
    drop_oldest: bool,
}

impl Queue {
    fn new(cap: usize, drop_oldest: bool) -> Queue {
        Queue {
            items: Mutex::new((VecDeque::with_capacity(cap + 1), false)),
            ready: Condvar::new(),
            cap,
            drop_oldest,
        }
    }

    /// Queues `buf`; whether a sample was dropped to make room (or `buf` itself).
    fn push(&self, buf: PooledBuf, realtime: u64) -> bool {
        let mut g = self.items.lock().unwrap_or_else(PoisonError::into_inner);
        let mut dropped = false;
        if g.0.len() >= self.cap {
            dropped = true;
            if self.drop_oldest {
                g.0.pop_front();
            } else {
                return true;
            }
        }
        g.0.push_back((buf, realtime));
        drop(g);
        self.ready.notify_one();
        dropped
    }

    fn pop(&self, timeout: Duration) -> Option<(PooledBuf, u64)> {
        let mut g = self.items.lock().unwrap_or_else(PoisonError::into_inner);
        if g.0.is_empty() && !g.1 {
            g = self
                .ready
                .wait_timeout(g, timeout)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
        g.0.pop_front()
    }

    fn close(&self) {
        self.items.lock().unwrap_or_else(PoisonError::into_inner).1 = true;
        self.ready.notify_all();
    }

    fn closed(&self) -> bool {
        self.items.lock().unwrap_or_else(PoisonError::into_inner).1
    }
}

fn send_loop(
    q: &Queue,
    stats: &ExportStats,
    publisher: &zenoh::pubsub::Publisher<'_>,
    stop: &AtomicBool,
) {
    loop {
        let Some((buf, realtime)) = q.pop(Duration::from_millis(100)) else {
            if stop.load(Ordering::Relaxed) || q.closed() {
                return;
            }
            continue;
        };
        let len = buf.len() as u64;
        let payload = zenoh::bytes::ZBytes::from(bytes::Bytes::from_owner(buf));
        match publisher
            .put(payload)
            .attachment(realtime.to_le_bytes())
            .wait()
        {
            Ok(()) => {
                stats.sent.fetch_add(1, Ordering::Relaxed);
                stats.bytes_sent.fetch_add(len, Ordering::Relaxed);
            }
            Err(e) => {
                let n = stats.send_errors.fetch_add(1, Ordering::Relaxed);
                if n.is_power_of_two() {
                    tracing::warn!("zenoh put failed ({} so far): {e}", n + 1);
                }
            }
        }
    }
}

struct Reader<'a> {
    cfg: &'a ExportConfig,
    queue: &'a Queue,
    stats: &'a ExportStats,
    publisher: &'a zenoh::pubsub::Publisher<'static>,
    stop: &'a AtomicBool,
}

/// How a kind's sample becomes a message (frames may be downscaled).
trait Encode: BridgeKind + Sized {
    fn encode(
        sample: &Received<Self>,
        cfg: &ExportConfig,
        stats: &ExportStats,
        out: &mut Vec<u8>,
        acc: &mut Vec<u32>,
    );
}

macro_rules! plain_encode {
    ($($k:ty),*) => {$(
        impl Encode for $k {
            fn encode(sample: &Received<Self>, _: &ExportConfig, _: &ExportStats, out: &mut Vec<u8>, _: &mut Vec<u32>) {
                wire::encode(sample.header(), sample.payload(), out);
            }
        }
    )*};
}
plain_encode!(Events, Raw, Imu, Triggers);

impl Encode for Frames {
    fn encode(
        sample: &Received<Self>,
        cfg: &ExportConfig,
        stats: &ExportStats,
        out: &mut Vec<u8>,
        acc: &mut Vec<u32>,
    ) {
        let h = sample.header();
        let plan = cfg
            .downscale
            .and_then(|n| crate::downscale::plan(h, n).map(|p| (n, p)));
        let Some((n, (oh, len))) = plan else {
            if cfg.downscale.is_some() {
                stats.unscaled.fetch_add(1, Ordering::Relaxed);
            }
            wire::encode(h, sample.payload(), out);
            return;
        };
        out.resize(FrameHeader::SIZE + len, 0);
        let (head, body) = out.split_at_mut(FrameHeader::SIZE);
        oh.put(head);
        crate::downscale::run(h, sample.payload(), n, &oh, body, acc);
    }
}

impl Reader<'_> {
    fn run<K: Encode>(&self) -> Result<(), BridgeError> {
        // Nobody remote, nothing taken from the daemon.
        while self.cfg.wait_remote && !self.remote_matches() {
            if self.stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let node = ipc::node_with_signals(
            "panoptes-bridge",
            &ipc::iceoryx_config()?,
            iceoryx2::prelude::SignalHandlingMode::Disabled,
        )?;
        let options = SubscribeOptions {
            wait_for_service: None,
            ..SubscribeOptions::default()
        };
        let mut sub: Subscriber<K> = subscribe(&node, &self.cfg.service, &options)?;
        self.stats.subscribed.store(true, Ordering::Relaxed);
        tracing::info!(service = %self.cfg.service, key = %self.cfg.key, "exporting");
        let pool = Pool::new(self.cfg.queue + 4);
        let mut acc = Vec::new();
        let min_gap = self.cfg.max_hz.map(|hz| Duration::from_secs_f64(1.0 / hz));
        let mut last_sent: Option<Instant> = None;
        let mut last_check = Instant::now();
        while !self.stop.load(Ordering::Relaxed) {
            if last_check.elapsed() > Duration::from_millis(500) {
                last_check = Instant::now();
                self.stats
                    .remote
                    .store(self.remote_matches(), Ordering::Relaxed);
            }
            let Some(sample) = sub.recv_timeout(Duration::from_millis(100))? else {
                continue;
            };
            let s = self.stats;
            s.received.fetch_add(1, Ordering::Relaxed);
            s.upstream_lost
                .fetch_add(sample.lost_before(), Ordering::Relaxed);
            if sample.after_restart() {
                s.publisher_restarts.fetch_add(1, Ordering::Relaxed);
            }
            let h = *sample.header();
            s.upstream_dropped_before
                .fetch_add(h.dropped_before(), Ordering::Relaxed);
            if let (Some(gap), Some(last)) = (min_gap, last_sent) {
                // A small tolerance, so a source at exactly max_hz is not halved by jitter.
                if last.elapsed() + gap / 20 < gap {
                    s.rate_skipped.fetch_add(1, Ordering::Relaxed);
                    continue;
                }
            }
            last_sent = Some(Instant::now());
            let mut buf = pool.take();
            K::encode(&sample, self.cfg, s, buf.vec_mut(), &mut acc);
            drop(sample);
            let realtime = realtime_ns().saturating_sub(monotonic_ns().saturating_sub(h.host_ns()));
            if self.queue.push(buf, realtime) {
                s.queue_drops.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(())
    }

    fn remote_matches(&self) -> bool {
        let m = self
            .publisher
            .matching_status()
            .wait()
            .map(|m| m.matching())
            .unwrap_or(false);
        self.stats.remote.store(m, Ordering::Relaxed);
        m
    }
}
