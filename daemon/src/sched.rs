//! Scheduling policy and CPU placement of each node's threads (`sched`, `cpus` of a
//! `[[source]]` / `[[plugin]]`, and `panoptes set NODE sched|cpus`), and `[daemon]
//! lock_memory`.
//!
//! A node's threads are its own (`src-<name>` / `plg-<name>`) and the threads that feed it:
//! those that appeared while the node was built (band workers of a remapper, table threads),
//! found by comparing the process's thread list before and after, and those its own thread
//! creates later (the USB event thread of a camera source once it streams), which inherit the
//! policy and CPUs from it at creation (Linux copies both into a new thread) and which the
//! source names ([`Source::feeder_threads`](crate::source::Source::feeder_threads)), so that
//! a later `panoptes set` reaches them too.
//!
//! A policy the process may not use (EPERM: no `CAP_SYS_NICE`, `RLIMIT_RTPRIO` 0, systemd's
//! `RestrictRealtime=yes`) is a warning naming the node, the policy and the reason, logged once
//! per node and value and kept for `panoptes status`; the thread keeps the normal policy.

use std::sync::Mutex;

use panoptes_client::sched::{self, SchedError, SchedPolicy, Tid};
use panoptes_client::{NodeStatus, ThreadStatus};
use tracing::{info, warn};

use crate::control::SetError;

/// The keys every node takes through `panoptes set`, whatever its kind.
pub const SET_KEYS: &[&str] = &["sched", "cpus"];

/// The wanted scheduling of one node and the threads it applies to.
#[derive(Debug)]
pub struct NodeSched {
    node: String,
    state: Mutex<State>,
}

#[derive(Debug, Default)]
struct State {
    policy: Option<SchedPolicy>,
    cpus: Option<Vec<usize>>,
    /// The node's own thread, once it runs.
    node_tid: Option<Tid>,
    /// Threads that feed the node (ended ones are dropped when found gone).
    helpers: Vec<Tid>,
    /// Warnings logged so far (each once).
    logged: Vec<String>,
    /// The latest problem, for the status report.
    warning: Option<String>,
}

/// The threads of this process that are not in `before` (sorted, as [`sched::thread_ids`])
/// and that the calling thread could have started: with its policy, nice value and CPUs (a
/// thread inherits them at creation). This leaves out threads that other nodes' threads
/// started meanwhile when those nodes have a `sched` or `cpus` of their own; a thread started
/// meanwhile by a node with the daemon's defaults cannot be told apart and is adopted too.
#[must_use]
pub fn new_threads(before: &[Tid]) -> Vec<Tid> {
    let me = sched::thread_sched(sched::current_tid()).ok();
    sched::thread_ids()
        .into_iter()
        .filter(|t| before.binary_search(t).is_err())
        .filter(|&t| me.is_none() || sched::thread_sched(t).ok() == me)
        .collect()
}

impl NodeSched {
    /// The scheduling `policy` and `cpus` of node `node` (from its configuration), for its
    /// thread and `helpers`.
    #[must_use]
    pub fn new(
        node: &str,
        policy: Option<SchedPolicy>,
        cpus: Option<Vec<usize>>,
        helpers: Vec<Tid>,
    ) -> NodeSched {
        NodeSched {
            node: node.to_owned(),
            state: Mutex::new(State {
                policy,
                cpus,
                helpers,
                ..State::default()
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// On the node's thread, before anything else: applies the policy and CPUs to it and to
    /// the helpers found at build time.
    pub fn start_on_this_thread(&self) {
        let mut s = self.lock();
        s.node_tid = Some(sched::current_tid());
        let tids = s.all_tids();
        self.apply(&mut s, &tids, true, true, false);
    }

    /// Threads that appeared while the node was rebuilt (on its own thread, so they already
    /// inherited its policy): remembered for later changes, and given the policy in case the
    /// node's own thread could not take it.
    pub fn adopt(&self, tids: Vec<Tid>) {
        if tids.is_empty() {
            return;
        }
        let mut s = self.lock();
        s.helpers.extend(tids.iter().copied());
        self.apply(&mut s, &tids, true, true, false);
    }

    /// The threads that feed the node now (a camera's USB event thread, see
    /// [`Source::feeder_threads`](crate::source::Source::feeder_threads)): those not known yet
    /// are remembered for later changes and given the node's current policy and CPUs (a
    /// thread started before a `panoptes set` kept the policy it inherited).
    pub fn adopt_feeders(&self, tids: &[Tid]) {
        let mut s = self.lock();
        let new: Vec<Tid> = tids
            .iter()
            .copied()
            .filter(|t| Some(*t) != s.node_tid && !s.helpers.contains(t))
            .collect();
        if new.is_empty() {
            return;
        }
        s.helpers.extend(new.iter().copied());
        self.apply(&mut s, &new, true, true, false);
    }

    /// `panoptes set NODE sched|cpus VALUE`: `None` when `key` is not one of [`SET_KEYS`].
    pub fn set(&self, key: &str, value: &str) -> Option<Result<String, SetError>> {
        let bad = |reason: String| SetError::BadValue {
            key: key.to_owned(),
            reason,
        };
        let mut s = self.lock();
        let tids = s.all_tids();
        let result = match key {
            "sched" => match value.parse::<SchedPolicy>() {
                Err(e) => Err(bad(e.to_string())),
                Ok(policy) => {
                    let before = s.policy.replace(policy);
                    match self.apply(&mut s, &tids, true, false, true) {
                        Some(e) => {
                            s.policy = before;
                            Err(bad(e))
                        }
                        None => Ok(format!("applied to {} thread(s)", tids.len())),
                    }
                }
            },
            "cpus" => match sched::parse_cpus(value) {
                Err(e) => Err(bad(e.to_string())),
                Ok(cpus) => {
                    let before = s.cpus.replace(cpus);
                    match self.apply(&mut s, &tids, false, true, true) {
                        Some(e) => {
                            s.cpus = before;
                            Err(bad(e))
                        }
                        None => Ok(format!("applied to {} thread(s)", tids.len())),
                    }
                }
            },
            _ => return None,
        };
        if result.is_ok() {
            s.warning = None;
        }
        Some(result)
    }

    /// Applies the wanted policy and/or CPUs to `tids`. Problems with the node's own thread are
    /// warned about once and returned (the first one); helpers that ended are forgotten.
    fn apply(
        &self,
        s: &mut State,
        tids: &[Tid],
        policy: bool,
        cpus: bool,
        live: bool,
    ) -> Option<String> {
        let mut first = None;
        let mut gone = Vec::new();
        for &tid in tids {
            let mut results: Vec<(String, Result<(), SchedError>)> = Vec::new();
            if policy && let Some(p) = s.policy {
                results.push((format!("sched = \"{p}\""), sched::apply_policy(tid, p)));
            }
            if cpus && let Some(c) = &s.cpus {
                results.push((
                    format!("cpus = [{}]", sched::format_cpus(c)),
                    sched::apply_cpus_to(tid, c),
                ));
            }
            for (what, result) in results {
                let Err(e) = result else { continue };
                if let SchedError::Os { source, .. } = &e
                    && source.raw_os_error() == Some(libc_esrch())
                    && Some(tid) != s.node_tid
                {
                    gone.push(tid);
                    continue;
                }
                let thread = sched::thread_name(tid).unwrap_or_else(|| tid.to_string());
                let message = if e.is_denied() && !live {
                    format!(
                        "{what} not applied to thread {thread}: {e}; it runs with the normal policy"
                    )
                } else if e.is_denied() {
                    format!("{what} not applied to thread {thread}: {e}; it keeps its policy")
                } else {
                    format!("{what} not applied to thread {thread}: {e}")
                };
                let key = format!("{what}|{e}");
                if !s.logged.contains(&key) {
                    warn!(node = %self.node, "{message}");
                    s.logged.push(key);
                }
                s.warning = Some(message.clone());
                first.get_or_insert(message);
            }
        }
        s.helpers.retain(|t| !gone.contains(t));
        if first.is_none() && (s.policy.is_some() || s.cpus.is_some()) && tids.len() > 1 {
            info!(
                node = %self.node,
                threads = tids.len(),
                sched = %s.policy.map(|p| p.to_string()).unwrap_or_default(),
                cpus = %s.cpus.as_deref().map(sched::format_cpus).unwrap_or_default(),
                "scheduling applied"
            );
        }
        first
    }

    /// Fills the scheduling fields of `status` from the kernel (not from the configuration).
    pub fn fill_status(&self, status: &mut NodeStatus) {
        let mut s = self.lock();
        let Some(node_tid) = s.node_tid else { return };
        let mut threads = Vec::new();
        let mut gone = Vec::new();
        for tid in s.all_tids() {
            match sched::thread_sched(tid) {
                Ok(now) => {
                    if tid == node_tid {
                        status.sched = now.spelled();
                        status.sched_priority = now.priority;
                        status.nice = now.nice;
                        status.cpus.clone_from(&now.cpus);
                    }
                    threads.push(ThreadStatus {
                        name: sched::thread_name(tid).unwrap_or_default(),
                        tid,
                        sched: now.spelled(),
                        cpus: now.cpus,
                    });
                }
                Err(_) if tid != node_tid => gone.push(tid),
                Err(_) => {}
            }
        }
        s.helpers.retain(|t| !gone.contains(t));
        status.threads = threads;
        status.sched_warning.clone_from(&s.warning);
    }
}

impl State {
    fn all_tids(&self) -> Vec<Tid> {
        self.node_tid
            .iter()
            .chain(self.helpers.iter().filter(|t| Some(**t) != self.node_tid))
            .copied()
            .collect()
    }
}

/// `ESRCH`: the thread no longer exists.
fn libc_esrch() -> i32 {
    3
}

/// `[daemon] lock_memory = true`: locks the daemon's pages once it has started; a failure
/// (e.g. `RLIMIT_MEMLOCK`) is a warning.
pub fn lock_memory() {
    match sched::lock_memory() {
        Ok(()) => info!("memory locked (mlockall MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)"),
        Err(e) => warn!("lock_memory = true not applied: {e}; pages may be swapped or faulted in"),
    }
}
