//! Bulk-in streams: a producer thread fills a ring of buffers, the consumer borrows them.
//!
//! The ring holds `n_buffers` buffers of `buffer_len` bytes, all allocated when the stream
//! starts. The producer (the USB thread of [`RusbTransport`](crate::RusbTransport), or the
//! emulator thread of [`EmulatedTransport`](crate::EmulatedTransport)) takes a free buffer,
//! fills it and queues it. When every buffer is queued or held by the consumer, the producer
//! reads into a throw-away buffer instead: the data is lost, the loss is counted
//! ([`StreamStats::overflow_buffers`]) and the next buffer that reaches the consumer carries
//! [`StreamBuffer::first_after_overflow`] and the number of buffers lost before it. Never
//! silent.
//!
//! Nothing allocates after [`BulkStream`] construction: buffers move between two queues of
//! fixed capacity.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::TransferError;

/// Parameters of a bulk-in stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamConfig {
    /// Bulk IN endpoint address (with the 0x80 direction bit, e.g. `0x82`).
    pub endpoint: u8,
    /// Bytes per buffer (one transfer each).
    pub buffer_len: usize,
    /// Buffers in the ring, at least 1.
    pub n_buffers: usize,
    /// Timeout of one transfer; the producer retries after it, so it only bounds how quickly
    /// a stop is noticed.
    pub transfer_timeout: Duration,
}

impl StreamConfig {
    /// A stream on `endpoint` with `n_buffers` buffers of `buffer_len` bytes and a 100 ms
    /// transfer timeout.
    #[must_use]
    pub fn new(endpoint: u8, buffer_len: usize, n_buffers: usize) -> Self {
        Self {
            endpoint,
            buffer_len,
            n_buffers,
            transfer_timeout: Duration::from_millis(100),
        }
    }
}

/// Why a stream could not start or ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum StreamError {
    /// `buffer_len` or `n_buffers` is zero.
    #[error("a stream needs at least one buffer of at least one byte")]
    InvalidConfig,
    /// The transport already runs a stream on this endpoint.
    #[error("a stream is already running on endpoint {0:#04x}")]
    AlreadyStreaming(u8),
    /// The producer thread could not be spawned.
    #[error("the stream thread could not be spawned")]
    Spawn,
    /// A transfer failed with something other than a timeout; the stream has ended.
    #[error("the stream ended: {0}")]
    Transfer(TransferError),
    /// The stream was stopped.
    #[error("the stream was stopped")]
    Stopped,
}

/// Counters of a stream, readable at any time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StreamStats {
    /// Buffers delivered into the ring.
    pub buffers: u64,
    /// Bytes delivered into the ring.
    pub bytes: u64,
    /// Buffers read into the throw-away buffer because the ring was full (data lost).
    pub overflow_buffers: u64,
    /// Bytes lost that way.
    pub overflow_bytes: u64,
}

#[derive(Debug)]
struct Filled {
    data: Vec<u8>,
    len: usize,
    dropped_before: u64,
}

#[derive(Debug)]
struct Queues {
    free: VecDeque<Vec<u8>>,
    filled: VecDeque<Filled>,
    /// Buffers lost since the last delivered one.
    pending_dropped: u64,
    /// Set when the producer ended with an error.
    error: Option<TransferError>,
    /// Set when the producer ended (error or stop).
    ended: bool,
}

/// State shared by the producer and the consumer.
#[derive(Debug)]
pub(crate) struct Ring {
    queues: Mutex<Queues>,
    ready: Condvar,
    stop: AtomicBool,
    buffers: AtomicU64,
    bytes: AtomicU64,
    overflow_buffers: AtomicU64,
    overflow_bytes: AtomicU64,
}

impl Ring {
    fn lock(&self) -> MutexGuard<'_, Queues> {
        // A poisoned lock only means the other side panicked; the queues stay consistent
        // because every critical section is a few pushes and pops.
        self.queues
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// The producer's side of a ring: used by transport threads.
#[derive(Debug)]
pub(crate) struct Producer {
    ring: Arc<Ring>,
    spare: Vec<u8>,
    buffer_len: usize,
}

/// A cheap handle on the stop flag of a ring, for wait loops inside a transfer.
#[derive(Debug, Clone)]
pub(crate) struct StopHandle(Arc<Ring>);

impl StopHandle {
    /// Whether the consumer asked the producer to stop.
    pub(crate) fn is_set(&self) -> bool {
        self.0.stop.load(Ordering::Acquire)
    }
}

impl Producer {
    /// A handle on the stop flag.
    pub(crate) fn stop_handle(&self) -> StopHandle {
        StopHandle(Arc::clone(&self.ring))
    }

    /// Whether the consumer asked the producer to stop.
    pub(crate) fn should_stop(&self) -> bool {
        self.ring.stop.load(Ordering::Acquire)
    }

    /// Runs one transfer: `fill` reads into a free buffer (or the throw-away one when the
    /// ring is full) and returns the byte count. A zero-byte or timed-out transfer delivers
    /// nothing. Returns `false` when the producer must end (stop requested or a hard error,
    /// which is recorded for the consumer).
    pub(crate) fn transfer(
        &mut self,
        fill: impl FnOnce(&mut [u8]) -> Result<usize, TransferError>,
    ) -> bool {
        if self.should_stop() {
            return false;
        }
        let taken = self.ring.lock().free.pop_front();
        let overflow = taken.is_none();
        let mut buf = taken.unwrap_or_else(|| std::mem::take(&mut self.spare));
        let result = fill(&mut buf[..self.buffer_len]);
        match result {
            Ok(0) | Err(TransferError::Timeout) => {
                self.give_back(buf, overflow);
                true
            }
            Ok(n) => {
                let n = n.min(self.buffer_len);
                if overflow {
                    self.spare = buf;
                    self.ring.overflow_buffers.fetch_add(1, Ordering::Relaxed);
                    self.ring
                        .overflow_bytes
                        .fetch_add(n as u64, Ordering::Relaxed);
                    self.ring.lock().pending_dropped += 1;
                } else {
                    self.ring.buffers.fetch_add(1, Ordering::Relaxed);
                    self.ring.bytes.fetch_add(n as u64, Ordering::Relaxed);
                    let mut q = self.ring.lock();
                    let dropped_before = std::mem::take(&mut q.pending_dropped);
                    q.filled.push_back(Filled {
                        data: buf,
                        len: n,
                        dropped_before,
                    });
                    drop(q);
                    self.ring.ready.notify_one();
                }
                true
            }
            Err(e) => {
                self.give_back(buf, overflow);
                let mut q = self.ring.lock();
                q.error = Some(e);
                false
            }
        }
    }

    fn give_back(&mut self, buf: Vec<u8>, overflow: bool) {
        if overflow {
            self.spare = buf;
        } else {
            self.ring.lock().free.push_back(buf);
        }
    }
}

impl Drop for Producer {
    fn drop(&mut self) {
        let mut q = self.ring.lock();
        q.ended = true;
        drop(q);
        self.ring.ready.notify_all();
    }
}

/// A running bulk-in stream: the consumer's handle. Dropping it stops the producer and joins
/// its thread.
#[derive(Debug)]
pub struct BulkStream {
    ring: Arc<Ring>,
    thread: Option<JoinHandle<()>>,
    config: StreamConfig,
}

impl BulkStream {
    /// Allocates the ring and starts the producer thread `name`, which runs `body` with the
    /// producer side until it returns.
    pub(crate) fn spawn(
        name: String,
        config: StreamConfig,
        body: impl FnOnce(Producer) + Send + 'static,
    ) -> Result<Self, StreamError> {
        if config.buffer_len == 0 || config.n_buffers == 0 {
            return Err(StreamError::InvalidConfig);
        }
        let mut free = VecDeque::with_capacity(config.n_buffers);
        for _ in 0..config.n_buffers {
            free.push_back(vec![0u8; config.buffer_len]);
        }
        let ring = Arc::new(Ring {
            queues: Mutex::new(Queues {
                free,
                filled: VecDeque::with_capacity(config.n_buffers),
                pending_dropped: 0,
                error: None,
                ended: false,
            }),
            ready: Condvar::new(),
            stop: AtomicBool::new(false),
            buffers: AtomicU64::new(0),
            bytes: AtomicU64::new(0),
            overflow_buffers: AtomicU64::new(0),
            overflow_bytes: AtomicU64::new(0),
        });
        let producer = Producer {
            ring: Arc::clone(&ring),
            spare: vec![0u8; config.buffer_len],
            buffer_len: config.buffer_len,
        };
        let thread = std::thread::Builder::new()
            .name(name)
            .spawn(move || body(producer))
            .map_err(|_| StreamError::Spawn)?;
        Ok(Self {
            ring,
            thread: Some(thread),
            config,
        })
    }

    /// The configuration the stream was started with.
    #[must_use]
    pub fn config(&self) -> &StreamConfig {
        &self.config
    }

    /// Waits up to `timeout` for the next filled buffer. `Ok(None)` on timeout.
    ///
    /// # Errors
    /// [`StreamError::Transfer`] when the producer ended on a transfer error,
    /// [`StreamError::Stopped`] when it ended otherwise; buffers queued before the end are
    /// delivered first.
    pub fn next_buffer(&self, timeout: Duration) -> Result<Option<StreamBuffer<'_>>, StreamError> {
        let q = self.ring.lock();
        let (mut q, _) = self
            .ring
            .ready
            .wait_timeout_while(q, timeout, |q| q.filled.is_empty() && !q.ended)
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(f) = q.filled.pop_front() {
            return Ok(Some(StreamBuffer {
                ring: &self.ring,
                data: Some(f.data),
                len: f.len,
                dropped_before: f.dropped_before,
            }));
        }
        if q.ended {
            return Err(q.error.map_or(StreamError::Stopped, StreamError::Transfer));
        }
        Ok(None)
    }

    /// The stream's counters so far.
    #[must_use]
    pub fn stats(&self) -> StreamStats {
        StreamStats {
            buffers: self.ring.buffers.load(Ordering::Relaxed),
            bytes: self.ring.bytes.load(Ordering::Relaxed),
            overflow_buffers: self.ring.overflow_buffers.load(Ordering::Relaxed),
            overflow_bytes: self.ring.overflow_bytes.load(Ordering::Relaxed),
        }
    }

    /// Stops the producer and joins its thread (also done on drop).
    pub fn stop(&mut self) {
        self.ring.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            // A panicking producer already recorded nothing more; the join result carries no
            // information the consumer can act on.
            let _ = t.join();
        }
    }
}

impl Drop for BulkStream {
    fn drop(&mut self) {
        self.stop();
    }
}

/// One filled buffer, borrowed from the ring; returned to it on drop.
#[derive(Debug)]
pub struct StreamBuffer<'a> {
    ring: &'a Ring,
    data: Option<Vec<u8>>,
    len: usize,
    dropped_before: u64,
}

impl StreamBuffer<'_> {
    /// The bytes the device sent in this transfer.
    #[must_use]
    pub fn bytes(&self) -> &[u8] {
        self.data.as_deref().map_or(&[], |d| &d[..self.len])
    }

    /// Whether buffers were lost (ring full) just before this one.
    #[must_use]
    pub fn first_after_overflow(&self) -> bool {
        self.dropped_before > 0
    }

    /// How many buffers were lost just before this one.
    #[must_use]
    pub fn dropped_before(&self) -> u64 {
        self.dropped_before
    }
}

impl std::ops::Deref for StreamBuffer<'_> {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        self.bytes()
    }
}

impl Drop for StreamBuffer<'_> {
    fn drop(&mut self) {
        if let Some(d) = self.data.take() {
            self.ring.lock().free.push_back(d);
        }
    }
}
