//! `panoptes-bridge`: panoptes streams to other hosts and back, over Zenoh.
//!
//! An `[[export]]` subscribes to a local iceoryx2 service like any client and puts every
//! sample on the zenoh key expression `[<prefix>/]panoptes/<node>/<stream>`: the sample's
//! `#[repr(C)]` header followed by its payload, the bytes that lie in shared memory
//! ([`wire`]). An `[[import]]` on another host subscribes to that key and publishes the same
//! bytes into its own iceoryx2 service of the same name, so its local clients read it as if
//! the daemon ran there. Losses are counted where they happen and reported every
//! `stats_interval_s` ([`Bridge::stats_json`]); a slow link makes the exporting bridge drop,
//! never the daemon wait ([`export`]).
//!
//! - [`config`]: the file (`FILE:LINE:COLUMN: key: reason` errors, zenoh's own keys passed on)
//! - [`export`], [`import`]: the two directions
//! - [`remote`]: the client side of `panoptes --zenoh ENDPOINT list / echo / latency`
//! - [`wire`]: the bytes of a sample; [`downscale`]: the box filter of `downscale = N`

pub mod config;
pub mod downscale;
pub mod export;
pub mod import;
pub mod kinds;
pub mod pool;
pub mod remote;
pub mod wire;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use iceoryx2::node::{Node, NodeState};
use iceoryx2::prelude::{CallbackProgression, ipc};
use serde_json::{Value, json};
use zenoh::Wait as _;

pub use config::BridgeConfig;

/// What can stop the bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// zenoh failed.
    #[error("zenoh: {what}: {source}")]
    Zenoh {
        /// What the bridge was doing.
        what: String,
        /// zenoh's error.
        #[source]
        source: zenoh::Error,
    },
    /// The client library failed (domain, node, subscriber).
    #[error(transparent)]
    Client(#[from] panoptes_client::ClientError),
    /// Receiving from a local service failed.
    #[error(transparent)]
    Recv(#[from] panoptes_client::RecvError),
    /// An import's service is published by a local process.
    #[error(
        "refusing to import {service}: {publishers} local publisher(s) already publish it in {} \
         (a panoptesd on this host?); an import never overwrites a local service: remove this \
         [[import]], give the remote stream another name, or run the bridge in another \
         PANOPTES_DOMAIN",
        domain.as_deref().map_or_else(|| "the default domain".to_owned(), |d| format!("domain {d}"))
    )]
    LocalService {
        /// The service.
        service: String,
        /// Live publishers found.
        publishers: usize,
        /// The domain.
        domain: Option<String>,
    },
    /// iceoryx2 refused a service or port.
    #[error("cannot create {service}: {reason}")]
    Iceoryx {
        /// The service.
        service: String,
        /// iceoryx2's error.
        reason: String,
    },
    /// Not a valid iceoryx2 service name.
    #[error("invalid service name {0:?}")]
    ServiceName(String),
    /// A thread could not be started.
    #[error("cannot start a thread: {0}")]
    Thread(#[source] std::io::Error),
    /// An import's thread ended before its ports existed.
    #[error("the import thread of {0} ended before it started")]
    ThreadDied(String),
}

/// `CLOCK_REALTIME`, ns since the Unix epoch.
#[must_use]
pub fn realtime_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Removes the resources of the dead nodes of a domain (a killed bridge's or daemon's
/// publishers would otherwise still count); returns how many were cleaned.
pub fn sweep_dead_nodes(config: &iceoryx2::config::Config) -> usize {
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    dead.into_iter()
        .filter_map(|view| view.try_remove_stale_resources().ok())
        .count()
}

/// A running bridge: the zenoh session, its exports and imports.
#[derive(Debug)]
pub struct Bridge {
    session: zenoh::Session,
    exports: Vec<export::Export>,
    imports: Vec<import::Import>,
    stop: Arc<AtomicBool>,
}

impl Bridge {
    /// Opens the zenoh session of `config` and starts every export and import.
    ///
    /// # Errors
    /// The session cannot be opened, an import is refused ([`BridgeError::LocalService`]), or
    /// any port cannot be created.
    pub fn start(config: BridgeConfig, stop: Arc<AtomicBool>) -> Result<Bridge, BridgeError> {
        let session = zenoh::open(config.zenoh)
            .wait()
            .map_err(|e| BridgeError::Zenoh {
                what: "opening the session".to_owned(),
                source: e,
            })?;
        let mut bridge = Bridge {
            session,
            exports: Vec::new(),
            imports: Vec::new(),
            stop,
        };
        for cfg in config.imports {
            let i = import::Import::start(cfg, &bridge.session, Arc::clone(&bridge.stop))?;
            bridge.imports.push(i);
        }
        for cfg in config.exports {
            let e = export::Export::start(cfg, &bridge.session, Arc::clone(&bridge.stop))?;
            bridge.exports.push(e);
        }
        Ok(bridge)
    }

    /// The zenoh session id.
    #[must_use]
    pub fn zid(&self) -> String {
        self.session.zid().to_string()
    }

    /// Every counter: `{"exports": [...], "imports": [...], "zid": ...}`.
    #[must_use]
    pub fn stats_json(&self) -> Value {
        json!({
            "zid": self.zid(),
            "exports": self.exports.iter().map(|e| e.stats.to_json(&e.config)).collect::<Vec<_>>(),
            "imports": self.imports.iter().map(|i| i.stats.to_json(&i.config)).collect::<Vec<_>>(),
        })
    }

    /// Stops the threads (the stop flag must be set) and closes the session.
    pub fn join(self) {
        for e in self.exports {
            e.join();
        }
        for i in self.imports {
            i.join();
        }
        let _ = self.session.close().wait();
    }
}
