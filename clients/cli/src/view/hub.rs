//! The live view's shared state: the advertised channels, the connected clients and the fan-out
//! of encoded messages into each client's bounded queue.
//!
//! A stream thread never waits for a client: [`Hub::publish`] puts a shared reference to the
//! encoded message into the queue of every client subscribed to the channel, or, when that
//! queue is over its limits, drops it for that client and counts the drop (per client and per
//! subscription). Control messages (`advertise`, `unadvertise`, `status`) are queued apart and
//! never dropped.
//!
//! ```
//! use std::sync::Arc;
//! use std::time::Duration;
//! use panoptes_cli::view::hub::{Hub, Outgoing, QueueLimits};
//! let hub = Hub::new(QueueLimits { max_bytes: 100, max_messages: 2 });
//! let channel = hub.add_channel("/panoptes/cam/frames".into(), "cdr",
//!     "sensor_msgs/msg/Image", "", "ros2msg");
//! let client = hub.connect("127.0.0.1:9".parse()?);
//! client.subscribe(&hub, 5, channel.info.id)?;
//! assert_eq!(channel.subscribers(), 1);
//! hub.publish(&channel, 1, &Arc::new(vec![0u8; 10]));
//! let Some(Outgoing::Data(m)) = client.next(Duration::ZERO) else { panic!() };
//! assert_eq!((m.subscription_id, m.log_time_ns, m.data.len()), (5, 1, 10));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU32, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use super::protocol::{self, ChannelInfo};

/// One advertised channel and how many client subscriptions it has.
#[derive(Debug)]
pub struct Channel {
    /// What was advertised.
    pub info: ChannelInfo,
    subscribers: AtomicUsize,
}

impl Channel {
    /// Client subscriptions now (a stream thread skips encoding while this is 0).
    #[must_use]
    pub fn subscribers(&self) -> usize {
        self.subscribers.load(Ordering::Relaxed)
    }
}

/// Per-client queue limits: a message that would take a client's queue past either is dropped
/// for that client (an empty queue always takes one message, whatever its size).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueueLimits {
    /// Bytes of queued message payloads.
    pub max_bytes: usize,
    /// Queued messages.
    pub max_messages: usize,
}

/// One queued Message Data.
#[derive(Debug, Clone)]
pub struct Queued {
    /// The client's subscription id.
    pub subscription_id: u32,
    /// Receive time, nanoseconds (the frame's timestamp field).
    pub log_time_ns: u64,
    /// The encoded message, shared with the other clients' queues.
    pub data: Arc<Vec<u8>>,
}

/// What a client thread sends next.
#[derive(Debug, Clone)]
pub enum Outgoing {
    /// A JSON text message.
    Text(String),
    /// A binary Message Data.
    Data(Queued),
}

/// Counters of one client (monotonic; rates are differences between two reads).
#[derive(Debug, Default)]
pub struct ClientStats {
    /// Message Data sent.
    pub sent_messages: AtomicU64,
    /// Payload bytes of the Message Data sent.
    pub sent_bytes: AtomicU64,
    /// Messages dropped because the client's queue was full.
    pub dropped_messages: AtomicU64,
    /// Payload bytes of the dropped messages.
    pub dropped_bytes: AtomicU64,
}

/// A subscription's counters, for the logs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SubscriptionStats {
    /// The topic.
    pub topic: String,
    /// The client's subscription id.
    pub subscription_id: u32,
    /// Messages queued for sending.
    pub queued: u64,
    /// Messages dropped for this client.
    pub dropped: u64,
}

#[derive(Debug)]
struct Subscription {
    id: u32,
    channel: Arc<Channel>,
    queued: u64,
    dropped: u64,
}

#[derive(Debug, Default)]
struct ClientState {
    subscriptions: Vec<Subscription>,
    text: VecDeque<String>,
    data: VecDeque<Queued>,
    queued_bytes: usize,
}

/// One connected client, shared by its connection thread, the stream threads and the stats log.
#[derive(Debug)]
pub struct Client {
    /// Its number (in connection order).
    pub id: u64,
    /// Its address.
    pub addr: SocketAddr,
    /// Its counters.
    pub stats: ClientStats,
    state: Mutex<ClientState>,
    wake: Condvar,
}

/// Why a subscribe request was refused (sent back as an error status).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SubscribeError {
    /// No such channel (never advertised, or unadvertised).
    #[error("subscribe: no channel {0}")]
    NoChannel(u32),
    /// The subscription id is already in use by this client.
    #[error("subscribe: subscription id {0} is already in use")]
    IdInUse(u32),
    /// The client already has a subscription to this channel.
    #[error("subscribe: channel {channel} already has subscription {subscription}")]
    AlreadySubscribed {
        /// The channel.
        channel: u32,
        /// The existing subscription.
        subscription: u32,
    },
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicking thread leaves plain data behind: keep serving.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Client {
    fn new(id: u64, addr: SocketAddr) -> Client {
        Client {
            id,
            addr,
            stats: ClientStats::default(),
            state: Mutex::new(ClientState::default()),
            wake: Condvar::new(),
        }
    }

    /// Queues a text message (never dropped).
    pub fn push_text(&self, text: String) {
        lock(&self.state).text.push_back(text);
        self.wake.notify_one();
    }

    /// Subscribes `subscription` to `channel`.
    ///
    /// # Errors
    /// [`SubscribeError`]: unknown channel, id in use, channel already subscribed.
    pub fn subscribe(
        &self,
        hub: &Hub,
        subscription: u32,
        channel: u32,
    ) -> Result<(), SubscribeError> {
        let found = hub
            .channel(channel)
            .ok_or(SubscribeError::NoChannel(channel))?;
        let mut state = lock(&self.state);
        if state.subscriptions.iter().any(|s| s.id == subscription) {
            return Err(SubscribeError::IdInUse(subscription));
        }
        if let Some(s) = state
            .subscriptions
            .iter()
            .find(|s| s.channel.info.id == channel)
        {
            return Err(SubscribeError::AlreadySubscribed {
                channel,
                subscription: s.id,
            });
        }
        found.subscribers.fetch_add(1, Ordering::Relaxed);
        state.subscriptions.push(Subscription {
            id: subscription,
            channel: found,
            queued: 0,
            dropped: 0,
        });
        Ok(())
    }

    /// Ends subscription `subscription` (and drops its queued messages); false when the client
    /// had no such subscription.
    pub fn unsubscribe(&self, subscription: u32) -> bool {
        let mut state = lock(&self.state);
        let Some(i) = state
            .subscriptions
            .iter()
            .position(|s| s.id == subscription)
        else {
            return false;
        };
        let s = state.subscriptions.swap_remove(i);
        s.channel.subscribers.fetch_sub(1, Ordering::Relaxed);
        state.forget_data_of(|id| id == subscription);
        true
    }

    /// The next message to send: text messages first, then data in arrival order. Waits up to
    /// `timeout` when there is none.
    pub fn next(&self, timeout: Duration) -> Option<Outgoing> {
        let mut state = lock(&self.state);
        if state.text.is_empty() && state.data.is_empty() && !timeout.is_zero() {
            state = self
                .wake
                .wait_timeout(state, timeout)
                .unwrap_or_else(PoisonError::into_inner)
                .0;
        }
        if let Some(t) = state.text.pop_front() {
            return Some(Outgoing::Text(t));
        }
        let m = state.data.pop_front()?;
        state.queued_bytes -= m.data.len();
        Some(Outgoing::Data(m))
    }

    /// The counters of each subscription.
    #[must_use]
    pub fn subscription_stats(&self) -> Vec<SubscriptionStats> {
        lock(&self.state)
            .subscriptions
            .iter()
            .map(|s| SubscriptionStats {
                topic: s.channel.info.topic.clone(),
                subscription_id: s.id,
                queued: s.queued,
                dropped: s.dropped,
            })
            .collect()
    }

    /// Messages waiting in the queue now.
    #[must_use]
    pub fn queued_messages(&self) -> usize {
        lock(&self.state).data.len()
    }
}

impl ClientState {
    fn forget_data_of(&mut self, gone: impl Fn(u32) -> bool) {
        let mut freed = 0;
        self.data.retain(|m| {
            let keep = !gone(m.subscription_id);
            if !keep {
                freed += m.data.len();
            }
            keep
        });
        self.queued_bytes -= freed;
    }
}

/// The channels and clients of one server.
#[derive(Debug)]
pub struct Hub {
    channels: Mutex<Vec<Arc<Channel>>>,
    clients: Mutex<Vec<Arc<Client>>>,
    next_channel: AtomicU32,
    next_client: AtomicU64,
    limits: QueueLimits,
}

impl Hub {
    /// An empty hub.
    #[must_use]
    pub fn new(limits: QueueLimits) -> Hub {
        Hub {
            channels: Mutex::new(Vec::new()),
            clients: Mutex::new(Vec::new()),
            next_channel: AtomicU32::new(1),
            next_client: AtomicU64::new(1),
            limits,
        }
    }

    /// Adds a channel with a new id and advertises it to every connected client.
    #[must_use]
    pub fn add_channel(
        &self,
        topic: String,
        encoding: &'static str,
        schema_name: &'static str,
        schema: &'static str,
        schema_encoding: &'static str,
    ) -> Arc<Channel> {
        let channel = Arc::new(Channel {
            info: ChannelInfo {
                id: self.next_channel.fetch_add(1, Ordering::Relaxed),
                topic,
                encoding,
                schema_name,
                schema,
                schema_encoding,
            },
            subscribers: AtomicUsize::new(0),
        });
        lock(&self.channels).push(Arc::clone(&channel));
        let text = protocol::advertise([&channel.info]);
        for c in lock(&self.clients).iter() {
            c.push_text(text.clone());
        }
        channel
    }

    /// Removes a channel: its subscriptions end and every client is sent `unadvertise`.
    pub fn remove_channel(&self, channel: &Arc<Channel>) {
        lock(&self.channels).retain(|c| !Arc::ptr_eq(c, channel));
        let text = protocol::unadvertise(&[channel.info.id]);
        for c in lock(&self.clients).iter() {
            {
                let mut state = lock(&c.state);
                let gone: Vec<u32> = state
                    .subscriptions
                    .iter()
                    .filter(|s| Arc::ptr_eq(&s.channel, channel))
                    .map(|s| s.id)
                    .collect();
                state
                    .subscriptions
                    .retain(|s| !Arc::ptr_eq(&s.channel, channel));
                state.forget_data_of(|id| gone.contains(&id));
                channel.subscribers.fetch_sub(gone.len(), Ordering::Relaxed);
            }
            c.push_text(text.clone());
        }
    }

    /// The channel with id `id`.
    #[must_use]
    pub fn channel(&self, id: u32) -> Option<Arc<Channel>> {
        lock(&self.channels)
            .iter()
            .find(|c| c.info.id == id)
            .cloned()
    }

    /// What is advertised now (for a new client's first `advertise`).
    #[must_use]
    pub fn channel_infos(&self) -> Vec<ChannelInfo> {
        lock(&self.channels)
            .iter()
            .map(|c| c.info.clone())
            .collect()
    }

    /// Registers a newly connected client.
    #[must_use]
    pub fn connect(&self, addr: SocketAddr) -> Arc<Client> {
        let client = Arc::new(Client::new(
            self.next_client.fetch_add(1, Ordering::Relaxed),
            addr,
        ));
        lock(&self.clients).push(Arc::clone(&client));
        client
    }

    /// Removes a client: its subscriptions end, its queue is emptied.
    pub fn disconnect(&self, client: &Arc<Client>) {
        lock(&self.clients).retain(|c| !Arc::ptr_eq(c, client));
        let mut state = lock(&client.state);
        for s in state.subscriptions.drain(..) {
            s.channel.subscribers.fetch_sub(1, Ordering::Relaxed);
        }
        state.data.clear();
        state.queued_bytes = 0;
    }

    /// The connected clients.
    #[must_use]
    pub fn clients(&self) -> Vec<Arc<Client>> {
        lock(&self.clients).clone()
    }

    /// Queues `data` for every client subscribed to `channel`, or drops and counts it for a
    /// client whose queue is full. Never waits for a client. Returns (queued, dropped).
    pub fn publish(&self, channel: &Channel, log_time_ns: u64, data: &Arc<Vec<u8>>) -> (u32, u32) {
        let (mut queued, mut dropped) = (0, 0);
        let len = data.len();
        for c in lock(&self.clients).iter() {
            let mut state = lock(&c.state);
            let state = &mut *state;
            let Some(sub) = state
                .subscriptions
                .iter_mut()
                .find(|s| s.channel.info.id == channel.info.id)
            else {
                continue;
            };
            let fits = state.data.is_empty()
                || (state.data.len() < self.limits.max_messages
                    && state.queued_bytes + len <= self.limits.max_bytes);
            if fits {
                sub.queued += 1;
                state.data.push_back(Queued {
                    subscription_id: sub.id,
                    log_time_ns,
                    data: Arc::clone(data),
                });
                state.queued_bytes += len;
                queued += 1;
                c.wake.notify_one();
            } else {
                sub.dropped += 1;
                c.stats.dropped_messages.fetch_add(1, Ordering::Relaxed);
                c.stats
                    .dropped_bytes
                    .fetch_add(len as u64, Ordering::Relaxed);
                dropped += 1;
            }
        }
        (queued, dropped)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    fn data(c: &Client) -> Option<Queued> {
        match c.next(Duration::ZERO)? {
            Outgoing::Data(q) => Some(q),
            Outgoing::Text(t) => panic!("text {t}"),
        }
    }

    #[test]
    fn a_full_queue_drops_and_counts_for_that_client_only() {
        let hub = Hub::new(QueueLimits {
            max_bytes: 25,
            max_messages: 3,
        });
        let ch = hub.add_channel("/a".into(), "cdr", "x", "", "ros2msg");
        let slow = hub.connect(addr(1));
        let fast = hub.connect(addr(2));
        slow.subscribe(&hub, 1, ch.info.id).expect("sub");
        fast.subscribe(&hub, 9, ch.info.id).expect("sub");
        assert_eq!(ch.subscribers(), 2);
        let msg = Arc::new(vec![7u8; 10]);
        for t in 0..5 {
            hub.publish(&ch, t, &msg);
            // The fast client takes each message at once.
            let q = data(&fast).expect("fast gets every message");
            assert_eq!((q.subscription_id, q.log_time_ns), (9, t));
        }
        // The slow one holds 2 (25 bytes allow two of 10), the rest dropped and counted.
        assert_eq!(slow.queued_messages(), 2);
        assert_eq!(slow.stats.dropped_messages.load(Ordering::Relaxed), 3);
        assert_eq!(slow.stats.dropped_bytes.load(Ordering::Relaxed), 30);
        assert_eq!(fast.stats.dropped_messages.load(Ordering::Relaxed), 0);
        let s = slow.subscription_stats();
        assert_eq!((s[0].queued, s[0].dropped), (2, 3));
        assert_eq!(data(&slow).expect("first").log_time_ns, 0);
        assert_eq!(data(&slow).expect("second").log_time_ns, 1);
        assert!(data(&slow).is_none());
    }

    #[test]
    fn an_empty_queue_takes_a_message_of_any_size_and_the_count_limit_holds() {
        let hub = Hub::new(QueueLimits {
            max_bytes: 4,
            max_messages: 2,
        });
        let ch = hub.add_channel("/a".into(), "cdr", "x", "", "ros2msg");
        let c = hub.connect(addr(1));
        c.subscribe(&hub, 1, ch.info.id).expect("sub");
        assert_eq!(hub.publish(&ch, 0, &Arc::new(vec![0; 100])), (1, 0));
        assert_eq!(hub.publish(&ch, 1, &Arc::new(vec![0; 1])), (0, 1));
        assert!(data(&c).is_some());
        let small = Arc::new(vec![0; 1]);
        assert_eq!(hub.publish(&ch, 2, &small), (1, 0));
        assert_eq!(hub.publish(&ch, 3, &small), (1, 0));
        assert_eq!(hub.publish(&ch, 4, &small), (0, 1));
    }

    #[test]
    fn subscriptions_are_checked_and_counted() {
        let hub = Hub::new(QueueLimits {
            max_bytes: 1 << 20,
            max_messages: 16,
        });
        let a = hub.add_channel("/a".into(), "cdr", "x", "", "ros2msg");
        let b = hub.add_channel("/b".into(), "cdr", "x", "", "ros2msg");
        let c = hub.connect(addr(1));
        assert_eq!(c.subscribe(&hub, 0, 99), Err(SubscribeError::NoChannel(99)));
        c.subscribe(&hub, 0, a.info.id).expect("sub");
        assert_eq!(
            c.subscribe(&hub, 0, b.info.id),
            Err(SubscribeError::IdInUse(0))
        );
        assert_eq!(
            c.subscribe(&hub, 1, a.info.id),
            Err(SubscribeError::AlreadySubscribed {
                channel: a.info.id,
                subscription: 0
            })
        );
        c.subscribe(&hub, 1, b.info.id).expect("sub b");
        hub.publish(&a, 0, &Arc::new(vec![1]));
        hub.publish(&b, 0, &Arc::new(vec![2]));
        assert!(c.unsubscribe(0));
        assert!(!c.unsubscribe(0));
        assert_eq!(a.subscribers(), 0);
        // The unsubscribed channel's queued message is gone, the other stays.
        assert_eq!(data(&c).expect("b's message").subscription_id, 1);
        assert!(data(&c).is_none());
        // Ids may be reused after unsubscribing.
        c.subscribe(&hub, 0, a.info.id).expect("reuse");
        hub.disconnect(&c);
        assert_eq!((a.subscribers(), b.subscribers()), (0, 0));
        assert_eq!(hub.publish(&a, 0, &Arc::new(vec![1])), (0, 0));
    }

    #[test]
    fn channels_are_advertised_to_connected_clients_and_removed() {
        let hub = Hub::new(QueueLimits {
            max_bytes: 1 << 20,
            max_messages: 16,
        });
        let c = hub.connect(addr(1));
        let ch = hub.add_channel("/a".into(), "cdr", "x", "", "ros2msg");
        let Some(Outgoing::Text(t)) = c.next(Duration::ZERO) else {
            panic!("advertise expected");
        };
        assert!(t.contains("\"advertise\"") && t.contains("\"/a\""), "{t}");
        c.subscribe(&hub, 3, ch.info.id).expect("sub");
        hub.publish(&ch, 0, &Arc::new(vec![1]));
        hub.remove_channel(&ch);
        assert_eq!(ch.subscribers(), 0);
        let Some(Outgoing::Text(t)) = c.next(Duration::ZERO) else {
            panic!("unadvertise expected");
        };
        assert!(t.contains("unadvertise"), "{t}");
        assert!(c.next(Duration::ZERO).is_none());
        assert!(hub.channel(ch.info.id).is_none());
        assert!(hub.channel_infos().is_empty());
    }
}
