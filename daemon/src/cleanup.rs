//! Reclaiming what dead processes left behind.
//!
//! A client killed with SIGKILL leaves its iceoryx2 node behind: its subscriber ports keep
//! their places in the service (`max_subscribers`) and the samples they held stay borrowed
//! from the publisher's pool. iceoryx2 cleans dead nodes when a new node is created; the
//! daemon does not wait for that and sweeps its domain every [`SWEEP_EVERY`], so the places
//! and samples of a killed client come back within a second even when no other process starts.

use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeState, NodeView as _};
use iceoryx2::prelude::{CallbackProgression, ipc};
use tracing::{info, warn};

/// How often the main loop sweeps for dead nodes.
pub const SWEEP_EVERY: Duration = Duration::from_secs(1);

/// Removes the stale resources of every dead node of the domain `config` describes; returns
/// how many nodes were cleaned.
pub fn sweep_dead_nodes(config: &Config) -> u64 {
    let mut dead = Vec::new();
    let listed = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        warn!("listing the domain's nodes failed: {e:?}");
        return 0;
    }
    let mut cleaned = 0;
    for view in dead {
        let name = view
            .details()
            .as_ref()
            .map_or_else(|| "<unnamed>".to_owned(), |d| d.name().to_string());
        let id = format!("{:?}", view.id());
        match view.try_remove_stale_resources() {
            Ok(()) => {
                cleaned += 1;
                info!(node = %name, id, "reclaimed the resources of a dead process's node");
            }
            Err(e) => warn!(node = %name, id, "cleaning a dead node failed: {e:?}"),
        }
    }
    cleaned
}
