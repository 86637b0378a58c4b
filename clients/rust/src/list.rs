//! Discovery: the panoptes data services of a domain.
//!
//! ```
//! use panoptes_client::{ipc, list_services, testing};
//! let domain = testing::unique_domain("list-doc");
//! let _p = testing::TestPublisher::<panoptes_client::Frames>::create(
//!     Some(&domain), "panoptes/cam/frames", 0, 64)?;
//! let node = ipc::node_for("list-doc", Some(&domain))?;
//! let services = list_services(&node)?;
//! assert_eq!(services.len(), 1);
//! assert_eq!(services[0].service, "panoptes/cam/frames");
//! assert_eq!(services[0].publishers, 1);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use iceoryx2::prelude::*;
use iceoryx2::service::static_config::messaging_pattern::MessagingPattern;
use panoptes_proto::{
    Event, EventPacketHeader, FrameHeader, ImuSample, RawPacketHeader, Stream, Trigger,
};

use crate::error::{ClientError, Result};
use crate::ipc;

/// One panoptes data service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceInfo {
    /// The full service name (`panoptes/<node>/<stream>`).
    pub service: String,
    /// The source or plugin name.
    pub node: String,
    /// The stream.
    pub stream: Stream,
    /// Publishers registered now.
    pub publishers: u64,
    /// Subscribers registered now.
    pub subscribers: u64,
}

/// The panoptes data services (publish-subscribe services named `panoptes/<node>/<stream>`)
/// of `node`'s domain, sorted by name.
///
/// Publisher and subscriber counts come from opening each service briefly; a service that
/// cannot be opened with this client's types (another wire-format version) reports 0.
///
/// # Errors
/// [`ClientError::List`] when iceoryx2 cannot list the services.
pub fn list_services(node: &Node<ipc::Service>) -> Result<Vec<ServiceInfo>> {
    let mut names: Vec<(String, String, Stream)> = Vec::new();
    ipc::Service::list(node.config(), |details| {
        if let MessagingPattern::PublishSubscribe(_) = details.static_details.messaging_pattern() {
            let name = details.static_details.name().as_str();
            if let Some((n, stream)) = panoptes_proto::parse_service_name(name) {
                names.push((name.to_owned(), n.to_owned(), stream));
            }
        }
        CallbackProgression::Continue
    })
    .map_err(ClientError::List)?;
    names.sort_by(|a, b| a.0.cmp(&b.0));
    names.dedup_by(|a, b| a.0 == b.0);
    Ok(names
        .into_iter()
        .map(|(service, n, stream)| {
            let (publishers, subscribers) = counts(node, &service, stream).unwrap_or_else(|| {
                tracing::warn!(%service, "cannot open the service to count its ports");
                (0, 0)
            });
            ServiceInfo {
                service,
                node: n,
                stream,
                publishers,
                subscribers,
            }
        })
        .collect())
}

fn counts(node: &Node<ipc::Service>, service: &str, stream: Stream) -> Option<(u64, u64)> {
    let name = ServiceName::new(service).ok()?;
    let builder = node.service_builder(&name);
    macro_rules! count {
        ($elem:ty, $header:ty) => {{
            let f = builder
                .publish_subscribe::<[$elem]>()
                .user_header::<$header>()
                .open()
                .ok()?;
            let d = f.dynamic_config();
            (d.number_of_publishers(), d.number_of_subscribers())
        }};
    }
    let (p, s) = match stream {
        Stream::Frames => count!(u8, FrameHeader),
        Stream::Events => count!(Event, EventPacketHeader),
        Stream::Raw => count!(u8, RawPacketHeader),
        Stream::Imu => count!(ImuSample, EventPacketHeader),
        Stream::Triggers => count!(Trigger, EventPacketHeader),
    };
    Some((p as u64, s as u64))
}
