//! Rust client library of panoptes: typed zero-copy subscribers for the frames and events the
//! daemon publishes into iceoryx2 shared memory, discovery, status, and domains.
//!
//! - [`ipc`]: the one iceoryx2 configuration function every panoptes process uses
//!   (`PANOPTES_DOMAIN`), and node creation.
//! - [`subscribe_frames`], [`subscribe_events`], [`subscribe_raw`], [`subscribe`]: typed
//!   subscribers whose views ([`FrameRef`], [`EventsRef`]) borrow shared memory; [`Mux`] waits
//!   on several at once. Subscribers reconnect by themselves when the daemon restarts.
//! - [`list_services`], [`fetch_status`] / [`StatusReport`].
//! - [`set_parameter`]: change a runtime parameter of a source or plugin (`panoptes set`).
//! - [`sched`]: real-time policy and CPU placement of the calling thread (`sched::apply("fifo:50")`).
//! - [`monotonic_ns`]: the clock of the headers' `host_ns`.
//! - [`testing`]: a publisher that creates services like the daemon, for tests.
//!
//! ```
//! use std::time::Duration;
//! use panoptes_client::{ipc, subscribe_events, SubscribeOptions, testing, Events};
//!
//! let domain = testing::unique_domain("lib-doc");
//! let publisher = testing::TestPublisher::<Events>::create(
//!     Some(&domain), "panoptes/dvs/events", 0, 256)?;
//! let node = ipc::node_for("lib-doc", Some(&domain))?;
//! let mut events = subscribe_events(&node, "panoptes/dvs/events", &SubscribeOptions::default())?;
//! publisher.send_pattern_events(0, 100, 1000, 346, 260)?;
//! let packet = events.recv_timeout(Duration::from_secs(5))?.expect("a packet");
//! assert_eq!(packet.header().count, 100);
//! assert_eq!(panoptes_proto::pattern::check_events(0, packet.events(), 1000, 346, 260), None);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod control;
pub mod error;
pub mod ipc;
pub mod list;
pub mod sched;
pub mod status;
pub mod subscriber;
pub mod testing;
pub mod time;

pub use control::set_parameter;
pub use error::{ClientError, OpenError, RecvError, Result};
pub use list::{ServiceInfo, list_services};
pub use status::{
    ActivityStatus, ClockFitStatus, NodeStatus, StatusReport, StreamStatus, ThreadStatus,
    fetch_status,
};
pub use subscriber::{
    CameraInfo, EventSubscriber, Events, EventsRef, FrameRef, FrameSubscriber, Frames, Imu, ImuRef,
    ImuSubscriber, Mux, MuxSource, Raw, RawRef, RawSubscriber, Ready, Received, SeqStats, Status,
    StreamKind, SubscribeOptions, Subscriber, TriggerSubscriber, Triggers, TriggersRef,
    resolve_service_name, subscribe, subscribe_camera_info, subscribe_events, subscribe_frames,
    subscribe_raw,
};
pub use time::monotonic_ns;

pub use iceoryx2;
pub use panoptes_proto as proto;
