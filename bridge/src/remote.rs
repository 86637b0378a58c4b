//! The client side of a remote bridge: what `panoptes --zenoh ENDPOINT list / echo / latency`
//! use on a machine without panoptes services of its own.
//!
//! The session is a zenoh client connected to ENDPOINT only (no listening, no scouting).
//! Exports are found by the liveliness token each one declares on its key expression.

use std::borrow::Cow;
use std::time::Duration;

use panoptes_proto::{SERVICE_PREFIX, Stream, parse_service_name};
use zenoh::Wait as _;

use crate::BridgeError;
use crate::wire::{self, Wire};

/// A stream a remote bridge exports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemoteService {
    /// The key expression, `[<prefix>/]panoptes/<node>/<stream>`.
    pub key: String,
    /// The service name on the exporting host, `panoptes/<node>/<stream>`.
    pub service: String,
    /// The prefix, when the export has one.
    pub prefix: Option<String>,
    /// The node.
    pub node: String,
    /// The stream.
    pub stream: Stream,
}

/// Splits a key expression `[<prefix>/]panoptes/<node>/<stream>` into its parts.
///
/// ```
/// use panoptes_bridge::remote::parse_key;
/// let s = parse_key("robot1/panoptes/pano/frames").expect("a panoptes key");
/// assert_eq!((s.service.as_str(), s.prefix.as_deref()), ("panoptes/pano/frames", Some("robot1")));
/// assert!(parse_key("robot1/other/pano/frames").is_none());
/// ```
#[must_use]
pub fn parse_key(key: &str) -> Option<RemoteService> {
    let chunks: Vec<&str> = key.split('/').collect();
    if chunks.len() < 3 || chunks[chunks.len() - 3] != SERVICE_PREFIX {
        return None;
    }
    let at = chunks.len() - 3;
    let service = chunks[at..].join("/");
    let (node, stream) = parse_service_name(&service)?;
    let node = node.to_owned();
    Some(RemoteService {
        key: key.to_owned(),
        prefix: (at > 0).then(|| chunks[..at].join("/")),
        node,
        stream,
        service,
    })
}

/// The key expression to subscribe to for a name given on the command line: a full key
/// (`robot1/panoptes/pano/frames`) as it is; a service (`panoptes/pano/frames`, or short
/// `pano/frames`) under any prefix (`**/panoptes/pano/frames`).
///
/// # Errors
/// [`BridgeError::ServiceName`] when the name is neither.
pub fn subscription_key(name: &str) -> Result<(String, Stream), BridgeError> {
    if let Some(s) = parse_key(name) {
        if s.prefix.is_some() {
            return Ok((s.key, s.stream));
        }
        return Ok((format!("**/{}", s.service), s.stream));
    }
    let (full, stream) = panoptes_client::resolve_service_name(name)
        .map_err(|_| BridgeError::ServiceName(name.to_owned()))?;
    Ok((format!("**/{full}"), stream))
}

/// A zenoh client session connected to one bridge.
#[derive(Debug)]
pub struct Remote {
    session: zenoh::Session,
}

/// One sample received from a remote bridge.
#[derive(Debug)]
pub struct RemoteSample {
    /// The key it came on.
    pub key: String,
    /// Header and payload bytes.
    pub bytes: Vec<u8>,
    /// The original publish time on `CLOCK_REALTIME` (the exporting bridge's attachment).
    pub publish_realtime_ns: Option<u64>,
}

impl RemoteSample {
    /// The header and how many payload elements follow.
    ///
    /// # Errors
    /// [`wire::WireError`] when the bytes are not such a sample.
    pub fn header<H: Wire, E: Wire>(&self) -> Result<(H, usize), wire::WireError> {
        wire::decode_header::<H, E>(&self.bytes)
    }
}

/// A subscription to a remote stream.
#[derive(Debug)]
pub struct RemoteSubscriber {
    sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
}

impl RemoteSubscriber {
    /// The next sample, or `None` after `timeout`.
    ///
    /// # Errors
    /// [`BridgeError::Zenoh`] when the session closed.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<RemoteSample>, BridgeError> {
        match self.sub.recv_timeout(timeout) {
            Ok(Some(s)) => {
                let bytes = match s.payload().to_bytes() {
                    Cow::Borrowed(b) => b.to_vec(),
                    Cow::Owned(v) => v,
                };
                let publish_realtime_ns = s.attachment().and_then(|a| {
                    let a = a.to_bytes();
                    let b: [u8; 8] = a.get(..8)?.try_into().ok()?;
                    Some(u64::from_le_bytes(b))
                });
                Ok(Some(RemoteSample {
                    key: s.key_expr().to_string(),
                    bytes,
                    publish_realtime_ns,
                }))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(BridgeError::Zenoh {
                what: "receiving".to_owned(),
                source: e,
            }),
        }
    }
}

impl Remote {
    /// Connects to the bridge at `endpoint` (`tcp/host:7447`).
    ///
    /// # Errors
    /// A bad endpoint, or no bridge answering there within zenoh's connect timeout.
    pub fn connect(endpoint: &str) -> Result<Remote, BridgeError> {
        let err = |what: &str, e: zenoh::Error| BridgeError::Zenoh {
            what: format!("{what} {endpoint}"),
            source: e,
        };
        let mut config = zenoh::Config::default();
        let endpoints = serde_json::to_string(&[endpoint]).unwrap_or_default();
        for (k, v) in [
            ("mode", "\"client\""),
            ("connect/endpoints", endpoints.as_str()),
            ("listen/endpoints", "[]"),
            ("scouting/multicast/enabled", "false"),
        ] {
            config
                .insert_json5(k, v)
                .map_err(|e| err("configuring a client of", e))?;
        }
        let session = zenoh::open(config)
            .wait()
            .map_err(|e| err("connecting to", e))?;
        Ok(Remote { session })
    }

    /// The streams exported there (their liveliness tokens), sorted by key.
    ///
    /// # Errors
    /// zenoh failures.
    pub fn list(&self, timeout: Duration) -> Result<Vec<RemoteService>, BridgeError> {
        let replies = self
            .session
            .liveliness()
            .get("**")
            .timeout(timeout)
            .wait()
            .map_err(|e| BridgeError::Zenoh {
                what: "querying liveliness tokens".to_owned(),
                source: e,
            })?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result()
                && let Some(s) = parse_key(sample.key_expr().as_str())
            {
                out.push(s);
            }
        }
        out.sort_by(|a, b| a.key.cmp(&b.key));
        out.dedup_by(|a, b| a.key == b.key);
        Ok(out)
    }

    /// Subscribes to `name` (see [`subscription_key`]).
    ///
    /// # Errors
    /// A bad name or zenoh failures.
    pub fn subscribe(&self, name: &str) -> Result<(RemoteSubscriber, Stream), BridgeError> {
        let (key, stream) = subscription_key(name)?;
        let sub = self
            .session
            .declare_subscriber(key.clone())
            .with(zenoh::handlers::FifoChannel::new(256))
            .wait()
            .map_err(|e| BridgeError::Zenoh {
                what: format!("subscribing to {key}"),
                source: e,
            })?;
        Ok((RemoteSubscriber { sub }, stream))
    }
}
