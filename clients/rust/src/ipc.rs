//! iceoryx2 configuration shared by the daemon and every client: domains and nodes.
//!
//! A *domain* separates sets of processes on one machine: processes with different
//! `PANOPTES_DOMAIN` values never see each other's services. A domain only changes
//! iceoryx2's file prefix (`config.global.prefix`) to `iox2.<domain>.`: the `.` cannot occur in
//! a domain name and the default prefix is `iox2_`, so no domain's files ever start with
//! another domain's prefix (iceoryx2 lists services by prefix). Without `PANOPTES_DOMAIN` the
//! configuration is iceoryx2's own (its defaults or the `iceoryx2.toml` it finds), so iceoryx2's
//! tools see the daemon.
//!
//! ```
//! use panoptes_client::ipc;
//! let config = ipc::iceoryx_config_for(Some("doc-test"))?;
//! assert_eq!(config.global.prefix.as_str(), "iox2.doc-test.");
//! assert_eq!(ipc::domain_of(&config).as_deref(), Some("doc-test"));
//! assert!(ipc::iceoryx_config_for(Some("no spaces")).is_err());
//! # Ok::<(), panoptes_client::ClientError>(())
//! ```

use iceoryx2::config::Config;
use iceoryx2::prelude::{
    FileName, Node, NodeBuilder, NodeName, SemanticString, SignalHandlingMode,
};

/// The iceoryx2 service variant panoptes uses (inter-process), so that
/// `panoptes_client::ipc::Service` can be written like `iceoryx2::prelude::ipc::Service`.
pub use iceoryx2::service::ipc::Service;

use crate::error::{ClientError, Result};

/// The environment variable selecting the domain.
pub const DOMAIN_ENV: &str = "PANOPTES_DOMAIN";

/// The file-prefix start of every domain (`iox2.<domain>.`).
const DOMAIN_PREFIX_HEAD: &str = "iox2.";

/// The domain named by `PANOPTES_DOMAIN`, `None` when the variable is unset or empty.
///
/// The value is not validated here; [`iceoryx_config`] does that.
#[must_use]
pub fn domain() -> Option<String> {
    std::env::var(DOMAIN_ENV).ok().filter(|d| !d.is_empty())
}

/// Whether `domain` is a valid domain name: 1 to 32 characters of `[A-Za-z0-9_-]`.
#[must_use]
pub fn is_valid_domain(domain: &str) -> bool {
    (1..=32).contains(&domain.len())
        && domain
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// The iceoryx2 configuration for the domain named by `PANOPTES_DOMAIN` (see
/// [`iceoryx_config_for`]). The daemon and all clients use this one function.
///
/// # Errors
/// [`ClientError::InvalidDomain`] when `PANOPTES_DOMAIN` is set to an invalid name.
pub fn iceoryx_config() -> Result<Config> {
    iceoryx_config_for(domain().as_deref())
}

/// The iceoryx2 configuration for an explicit domain: iceoryx2's global configuration, with
/// `global.prefix` set to `iox2.<domain>.` when `domain` is `Some` and non-empty.
///
/// # Errors
/// [`ClientError::InvalidDomain`] when the domain is not 1 to 32 characters of `[A-Za-z0-9_-]`.
pub fn iceoryx_config_for(domain: Option<&str>) -> Result<Config> {
    let mut config = Config::global_config().clone();
    if let Some(domain) = domain.filter(|d| !d.is_empty()) {
        if !is_valid_domain(domain) {
            return Err(ClientError::InvalidDomain(domain.to_owned()));
        }
        let prefix = format!("{DOMAIN_PREFIX_HEAD}{domain}.");
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|_| ClientError::InvalidDomain(domain.to_owned()))?;
    }
    Ok(config)
}

/// The domain a configuration made by [`iceoryx_config_for`] belongs to (`None`: default).
#[must_use]
pub fn domain_of(config: &Config) -> Option<String> {
    let prefix = config.global.prefix.as_str();
    let rest = prefix.strip_prefix(DOMAIN_PREFIX_HEAD)?.strip_suffix('.')?;
    is_valid_domain(rest).then(|| rest.to_owned())
}

/// Creates an iceoryx2 node named `name` in the domain of `PANOPTES_DOMAIN`.
///
/// # Errors
/// Invalid domain or node name, or iceoryx2 failing to create the node.
pub fn node(name: &str) -> Result<Node<Service>> {
    node_with(name, &iceoryx_config()?)
}

/// Creates an iceoryx2 node named `name` in an explicit domain (tests use this to run side by
/// side without touching the environment).
///
/// # Errors
/// Invalid domain or node name, or iceoryx2 failing to create the node.
pub fn node_for(name: &str, domain: Option<&str>) -> Result<Node<Service>> {
    node_with(name, &iceoryx_config_for(domain)?)
}

/// Creates an iceoryx2 node named `name` with an explicit configuration.
///
/// # Errors
/// Invalid node name, or iceoryx2 failing to create the node.
pub fn node_with(name: &str, config: &Config) -> Result<Node<Service>> {
    node_with_signals(name, config, SignalHandlingMode::HandleTerminationRequests)
}

/// Creates a node in the process's domain that installs no signal handlers, for programs that
/// handle SIGINT/SIGTERM themselves (the daemon). Subscribers created from such a node, and
/// their WaitSets, install none either.
///
/// # Errors
/// As [`node`].
pub fn node_without_signal_handling(name: &str) -> Result<Node<Service>> {
    node_with_signals(name, &iceoryx_config()?, SignalHandlingMode::Disabled)
}

/// Creates a node with an explicit configuration and signal-handling mode.
///
/// # Errors
/// Invalid node name, or iceoryx2 failing to create the node.
pub fn node_with_signals(
    name: &str,
    config: &Config,
    signals: SignalHandlingMode,
) -> Result<Node<Service>> {
    let node_name = NodeName::new(name).map_err(|_| ClientError::InvalidNodeName(name.into()))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(signals)
        .create::<Service>()
        .map_err(ClientError::Node)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn domain_validation() {
        assert!(is_valid_domain("a"));
        assert!(is_valid_domain("Test_01-x"));
        assert!(is_valid_domain(&"x".repeat(32)));
        assert!(!is_valid_domain(&"x".repeat(33)));
        assert!(!is_valid_domain(""));
        assert!(!is_valid_domain("a.b"));
        assert!(!is_valid_domain("a/b"));
        assert!(matches!(
            iceoryx_config_for(Some("a b")),
            Err(ClientError::InvalidDomain(_))
        ));
    }

    #[test]
    fn no_domain_changes_nothing() {
        let config = iceoryx_config_for(None).expect("config");
        assert_eq!(&config, Config::global_config());
        let config = iceoryx_config_for(Some("")).expect("config");
        assert_eq!(&config, Config::global_config());
        assert_eq!(domain_of(&config), None);
    }

    #[test]
    fn domain_prefixes_are_prefix_free() {
        let a = iceoryx_config_for(Some("a")).expect("a");
        let ab = iceoryx_config_for(Some("a_b")).expect("a_b");
        let default = Config::global_config();
        let (pa, pab) = (a.global.prefix.as_str(), ab.global.prefix.as_str());
        assert!(!pab.starts_with(pa));
        assert!(!pa.starts_with(default.global.prefix.as_str()));
        assert_eq!(domain_of(&ab).as_deref(), Some("a_b"));
    }
}
