//! Errors of the client library.
//!
//! Following iceoryx2's own style there is one small error type per operation:
//! [`OpenError`] (opening a service and its ports), [`RecvError`] (the receive path) and the
//! composite [`ClientError`] for everything else. The hot-path types ([`RecvError`],
//! [`OpenError`]) are `Copy` and carry no `String`.
//!
//! ```
//! use panoptes_client::{ClientError, RecvError};
//! let e: ClientError = RecvError::Interrupted.into();
//! assert!(e.to_string().contains("interrupted"));
//! ```

use iceoryx2::node::NodeCreationFailure;
use iceoryx2::port::ReceiveError;
use iceoryx2::port::listener::{ListenerCreateError, ListenerWaitError};
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::service::ServiceListError;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::waitset::{WaitSetAttachmentError, WaitSetCreateError, WaitSetRunError};

/// Why a service (or one of its ports) could not be opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum OpenError {
    /// The publish-subscribe service or its event service does not exist (yet).
    #[error("the service does not exist")]
    DoesNotExist,
    /// The publish-subscribe service exists but could not be opened (for example its types
    /// differ from this client's, which means a different wire-format version).
    #[error("opening the publish-subscribe service failed: {0}")]
    PublishSubscribe(PublishSubscribeOpenError),
    /// The event (wake-up) service exists but could not be opened.
    #[error("opening the event service failed: {0}")]
    Event(EventOpenError),
    /// The service already has as many subscribers as its publisher allows (the daemon's
    /// `max_subscribers` QoS of that stream).
    #[error(
        "the service already has its maximum of {max} subscribers (raise max_subscribers in \
         the [<node>.qos.<stream>] table of the daemon's configuration)"
    )]
    SubscriberLimit {
        /// The service's maximum.
        max: u64,
    },
    /// The service already has as many processes attached as it allows.
    #[error(
        "the service already has its maximum of attached processes (subscribers plus the \
         daemon's own; raise max_subscribers in the daemon's configuration)"
    )]
    NodeLimit,
    /// The subscriber port could not be created.
    #[error("creating the subscriber failed: {0}")]
    Subscriber(SubscriberCreateError),
    /// The listener port could not be created.
    #[error("creating the listener failed: {0}")]
    Listener(ListenerCreateError),
    /// The service name is not a valid iceoryx2 service name.
    #[error("invalid service name")]
    InvalidName,
}

/// Errors of the receive path ([`crate::Subscriber::recv_timeout`], [`crate::Mux::wait`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RecvError {
    /// iceoryx2 refused to hand out another sample, typically because the application holds
    /// too many received views at once (drop some).
    #[error("receiving failed: {0}")]
    Receive(ReceiveError),
    /// Waiting on the WaitSet failed.
    #[error("waiting for data failed: {0}")]
    Wait(WaitSetRunError),
    /// Attaching a listener to the WaitSet failed.
    #[error("attaching to the WaitSet failed: {0}")]
    Attach(WaitSetAttachmentError),
    /// Draining the wake-up listener failed.
    #[error("draining the listener failed: {0}")]
    Listener(ListenerWaitError),
    /// A termination request (SIGINT or SIGTERM) arrived while waiting.
    #[error("interrupted by a termination request (SIGINT/SIGTERM)")]
    Interrupted,
    /// Re-opening a vanished service failed for a reason other than its absence.
    #[error("re-opening the service failed: {0}")]
    Reopen(OpenError),
}

/// Every error of the client library.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// `PANOPTES_DOMAIN` (or an explicit domain) is not 1 to 32 characters of `[A-Za-z0-9_-]`.
    #[error("invalid panoptes domain {0:?}: expected 1 to 32 characters of [A-Za-z0-9_-]")]
    InvalidDomain(String),
    /// The node name is not a valid iceoryx2 node name.
    #[error("invalid node name {0:?}")]
    InvalidNodeName(String),
    /// The name is not a panoptes service name (`panoptes/<node>/<stream>` or `<node>/<stream>`).
    #[error("invalid service name {0:?}: expected panoptes/<node>/<stream> or <node>/<stream>")]
    InvalidServiceName(String),
    /// The service is of another stream kind than the subscriber type asked for.
    #[error("service {service} is not a {expected} service")]
    WrongStream {
        /// The service name.
        service: String,
        /// The stream kind the caller expected.
        expected: &'static str,
    },
    /// Creating the iceoryx2 node failed.
    #[error("creating the iceoryx2 node failed: {0}")]
    Node(NodeCreationFailure),
    /// Creating a WaitSet failed.
    #[error("creating the WaitSet failed: {0}")]
    WaitSet(WaitSetCreateError),
    /// Listing services failed.
    #[error("listing services failed: {0}")]
    List(ServiceListError),
    /// The service did not appear within the timeout.
    #[error("service {service} not found in {} (is panoptesd running?)", domain_text(.domain))]
    ServiceNotFound {
        /// The service name.
        service: String,
        /// The domain that was searched (`None`: the default domain).
        domain: Option<String>,
    },
    /// The service exists but could not be opened.
    #[error("opening service {service} failed: {source}")]
    Open {
        /// The service name.
        service: String,
        /// Why.
        source: OpenError,
    },
    /// The receive path failed.
    #[error(transparent)]
    Recv(#[from] RecvError),
    /// No status report arrived within the timeout.
    #[error("no status report from panoptesd in {} within {timeout_s} s (is panoptesd running?)", domain_text(.domain))]
    StatusTimeout {
        /// The domain that was searched.
        domain: Option<String>,
        /// The timeout in seconds.
        timeout_s: f64,
    },
    /// The status report is not valid JSON of a [`crate::StatusReport`].
    #[error("invalid status report: {0}")]
    StatusDecode(#[from] serde_json::Error),
    /// A control request could not be sent or its answer not received.
    #[error("control request failed: {0}")]
    Control(String),
    /// The daemon refused the change (the code is one of `panoptes_proto::CONTROL_*`).
    #[error("{message}")]
    Refused {
        /// `panoptes_proto::CONTROL_*` code.
        code: u32,
        /// The daemon's explanation.
        message: String,
    },
}

fn domain_text(domain: &Option<String>) -> String {
    match domain {
        Some(d) => format!("domain '{d}'"),
        None => "the default domain".to_owned(),
    }
}

/// `Result` with [`ClientError`] as the default error.
pub type Result<T, E = ClientError> = core::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn not_found_message_names_the_domain() {
        let e = ClientError::ServiceNotFound {
            service: "panoptes/x/frames".into(),
            domain: Some("foo".into()),
        };
        assert_eq!(
            e.to_string(),
            "service panoptes/x/frames not found in domain 'foo' (is panoptesd running?)"
        );
        let e = ClientError::ServiceNotFound {
            service: "panoptes/x/frames".into(),
            domain: None,
        };
        assert!(e.to_string().contains("the default domain"));
    }

    #[test]
    fn hot_path_errors_are_copy() {
        fn is_copy<T: Copy>() {}
        is_copy::<RecvError>();
        is_copy::<OpenError>();
    }
}
