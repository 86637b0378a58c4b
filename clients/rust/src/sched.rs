//! Scheduling policy and CPU placement of threads: what a low-latency subscriber calls on its
//! receiving thread, and what the daemon applies to each node's threads (the same code).
//!
//! Policies are spelled as in the configuration (`"fifo:50"`, `"rr:10"`, `"other"`,
//! `"nice:5"`, `"batch"`, `"idle"`; parsed by [`panoptes_proto::sched`]). Real-time policies need
//! `CAP_SYS_NICE` or an `RLIMIT_RTPRIO` of at least the priority; without them the call fails
//! with [`SchedError::Denied`] and the thread keeps its policy. Linux only (elsewhere every call
//! returns [`SchedError::Unsupported`]).
//!
//! ```no_run
//! // On the thread that receives the events:
//! panoptes_client::sched::apply("fifo:50")?;
//! panoptes_client::sched::apply_cpus(&[1])?;
//! let now = panoptes_client::sched::thread_sched(panoptes_client::sched::current_tid())?;
//! assert_eq!(now.spelled(), "fifo:50");
//! # Ok::<(), panoptes_client::sched::SchedError>(())
//! ```

pub use panoptes_proto::sched::{
    CpusError, MAX_CPUS, SchedParseError, SchedPolicy, check_cpus, format_cpus, parse_cpus,
};

/// A thread id (Linux `gettid`; the process id for the main thread).
pub type Tid = i32;

/// Failure to read or change a thread's scheduling.
#[derive(Debug, thiserror::Error)]
pub enum SchedError {
    /// The policy string did not parse.
    #[error("{0}")]
    Parse(#[from] SchedParseError),
    /// The CPU list did not parse or is not acceptable.
    #[error("{0}")]
    Cpus(#[from] CpusError),
    /// The process may not use this (EPERM): the thread keeps what it had.
    #[error("{what}: not permitted ({why})")]
    Denied {
        /// What was attempted (`SCHED_FIFO priority 50`, `CPUs 0,1`, `mlockall`).
        what: String,
        /// Which limit or capability is missing.
        why: String,
    },
    /// Another system error.
    #[error("{what}: {source}")]
    Os {
        /// What was attempted.
        what: String,
        /// The system's error.
        source: std::io::Error,
    },
    /// Not available on this operating system.
    #[error("thread scheduling is only supported on Linux")]
    Unsupported,
}

impl SchedError {
    /// Whether the process lacks the permission (as opposed to a bad value).
    #[must_use]
    pub fn is_denied(&self) -> bool {
        matches!(self, SchedError::Denied { .. })
    }
}

/// A thread's scheduling as the kernel reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ThreadSched {
    /// `fifo`, `rr`, `other`, `batch`, `idle` (or `deadline`, `unknown`).
    pub policy: &'static str,
    /// The real-time priority (1..=99 for `fifo` / `rr`, 0 otherwise).
    pub priority: i32,
    /// The nice value (-20..=19; meaningful for `other` and `batch`).
    pub nice: i32,
    /// The CPUs the thread may run on.
    pub cpus: Vec<usize>,
}

impl ThreadSched {
    /// The policy as the configuration spells it: `fifo:50`, `rr:10`, `other` (nice 0),
    /// `nice:5`, `batch`, `idle`.
    #[must_use]
    pub fn spelled(&self) -> String {
        match self.policy {
            "fifo" | "rr" => format!("{}:{}", self.policy, self.priority),
            "other" if self.nice != 0 => format!("nice:{}", self.nice),
            other => other.to_owned(),
        }
    }
}

/// Applies `policy` (e.g. `"fifo:50"`) to the calling thread; returns it parsed.
///
/// # Errors
/// A bad policy string, [`SchedError::Denied`] without the permission, or another system error.
pub fn apply(policy: &str) -> Result<SchedPolicy, SchedError> {
    let policy: SchedPolicy = policy.parse()?;
    apply_policy(current_tid(), policy)?;
    Ok(policy)
}

/// Restricts the calling thread to `cpus`.
///
/// # Errors
/// A bad list (empty, out of range), no online CPU in it (`EINVAL`), or a system error.
pub fn apply_cpus(cpus: &[usize]) -> Result<(), SchedError> {
    apply_cpus_to(current_tid(), cpus)
}

#[cfg(target_os = "linux")]
mod sys {
    use std::io;

    use super::{SchedError, SchedPolicy, ThreadSched, Tid};

    /// The calling thread's id.
    #[must_use]
    #[allow(unsafe_code, reason = "gettid")]
    pub fn current_tid() -> Tid {
        // SAFETY: gettid has no preconditions and cannot fail.
        unsafe { libc::gettid() }
    }

    fn rlimit(resource: libc::__rlimit_resource_t) -> Option<u64> {
        let mut limit = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        #[allow(unsafe_code, reason = "getrlimit")]
        // SAFETY: `limit` is a valid, writable rlimit.
        let r = unsafe { libc::getrlimit(resource, &raw mut limit) };
        (r == 0).then_some(limit.rlim_cur)
    }

    fn limit_text(value: Option<u64>) -> String {
        match value {
            Some(libc::RLIM_INFINITY) => "unlimited".to_owned(),
            Some(v) => v.to_string(),
            None => "unknown".to_owned(),
        }
    }

    fn denied_or_os(what: String, why: impl FnOnce() -> String) -> SchedError {
        let e = io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::EPERM) {
            SchedError::Denied { what, why: why() }
        } else {
            SchedError::Os { what, source: e }
        }
    }

    fn set_scheduler(tid: Tid, policy: i32, priority: i32, what: &str) -> Result<(), SchedError> {
        let param = libc::sched_param {
            sched_priority: priority,
        };
        #[allow(unsafe_code, reason = "sched_setscheduler")]
        // SAFETY: `param` is a valid sched_param that outlives the call.
        let r = unsafe { libc::sched_setscheduler(tid, policy, &raw const param) };
        if r == 0 {
            return Ok(());
        }
        Err(denied_or_os(what.to_owned(), || {
            if priority > 0 {
                format!(
                    "needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {priority} (RLIMIT_RTPRIO is {}); \
                     systemd's RestrictRealtime=yes forbids it",
                    limit_text(rlimit(libc::RLIMIT_RTPRIO))
                )
            } else {
                "leaving a real-time policy needs CAP_SYS_NICE or RLIMIT_RTPRIO > 0".to_owned()
            }
        }))
    }

    fn set_nice(tid: Tid, nice: i32) -> Result<(), SchedError> {
        #[allow(unsafe_code, reason = "setpriority")]
        // SAFETY: plain integer arguments; on Linux PRIO_PROCESS with a thread id changes only
        // that thread.
        let r =
            unsafe { libc::setpriority(libc::PRIO_PROCESS, u32::try_from(tid).unwrap_or(0), nice) };
        if r == 0 {
            return Ok(());
        }
        Err(denied_or_os(format!("nice {nice}"), || {
            format!(
                "lowering the nice value needs CAP_SYS_NICE or RLIMIT_NICE >= {} \
                 (RLIMIT_NICE is {})",
                20 - nice,
                limit_text(rlimit(libc::RLIMIT_NICE))
            )
        }))
    }

    fn get_nice(tid: Tid) -> Result<i32, SchedError> {
        #[allow(unsafe_code, reason = "getpriority and errno")]
        // SAFETY: errno is thread-local and writable; getpriority takes plain integers. It may
        // return -1 legitimately, hence errno cleared before and checked after.
        let (nice, errno) = unsafe {
            *libc::__errno_location() = 0;
            let nice = libc::getpriority(libc::PRIO_PROCESS, u32::try_from(tid).unwrap_or(0));
            (nice, *libc::__errno_location())
        };
        if nice == -1 && errno != 0 {
            return Err(SchedError::Os {
                what: format!("getpriority of thread {tid}"),
                source: io::Error::from_raw_os_error(errno),
            });
        }
        Ok(nice)
    }

    pub fn apply_policy(tid: Tid, policy: SchedPolicy) -> Result<(), SchedError> {
        match policy {
            SchedPolicy::Fifo(p) => set_scheduler(
                tid,
                libc::SCHED_FIFO,
                i32::from(p),
                &format!("SCHED_FIFO priority {p}"),
            ),
            SchedPolicy::Rr(p) => set_scheduler(
                tid,
                libc::SCHED_RR,
                i32::from(p),
                &format!("SCHED_RR priority {p}"),
            ),
            SchedPolicy::Other => {
                set_scheduler(tid, libc::SCHED_OTHER, 0, "SCHED_OTHER")?;
                set_nice(tid, 0)
            }
            SchedPolicy::Nice(n) => {
                set_scheduler(tid, libc::SCHED_OTHER, 0, "SCHED_OTHER")?;
                set_nice(tid, i32::from(n))
            }
            SchedPolicy::Batch => set_scheduler(tid, libc::SCHED_BATCH, 0, "SCHED_BATCH"),
            SchedPolicy::Idle => set_scheduler(tid, libc::SCHED_IDLE, 0, "SCHED_IDLE"),
        }
    }

    pub fn apply_cpus_to(tid: Tid, cpus: &[usize]) -> Result<(), SchedError> {
        let cpus = super::check_cpus(
            &cpus
                .iter()
                .map(|&c| i64::try_from(c).unwrap_or(i64::MAX))
                .collect::<Vec<_>>(),
        )?;
        #[allow(unsafe_code, reason = "cpu_set_t is plain data")]
        // SAFETY: an all-zero cpu_set_t is the empty set.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        for &c in &cpus {
            #[allow(unsafe_code, reason = "CPU_SET")]
            // SAFETY: `c < MAX_CPUS` (checked above), the number of bits of a cpu_set_t.
            unsafe {
                libc::CPU_SET(c, &mut set);
            }
        }
        #[allow(unsafe_code, reason = "sched_setaffinity")]
        // SAFETY: `set` is a valid cpu_set_t of the size passed.
        let r = unsafe {
            libc::sched_setaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &raw const set)
        };
        if r == 0 {
            return Ok(());
        }
        let what = format!("CPUs {}", super::format_cpus(&cpus));
        let e = io::Error::last_os_error();
        Err(match e.raw_os_error() {
            Some(libc::EINVAL) => SchedError::Os {
                what: format!("{what}: none of them is online or allowed (cgroup cpuset)"),
                source: e,
            },
            Some(libc::EPERM) => SchedError::Denied {
                what,
                why: "needs CAP_SYS_NICE".to_owned(),
            },
            _ => SchedError::Os { what, source: e },
        })
    }

    #[allow(unsafe_code, reason = "CPU_ISSET")]
    fn is_set(set: &libc::cpu_set_t, cpu: usize) -> bool {
        // SAFETY: callers pass `cpu < MAX_CPUS`, the number of bits of a cpu_set_t.
        unsafe { libc::CPU_ISSET(cpu, set) }
    }

    pub fn thread_sched(tid: Tid) -> Result<ThreadSched, SchedError> {
        let os = |what: &str| SchedError::Os {
            what: format!("{what} of thread {tid}"),
            source: io::Error::last_os_error(),
        };
        #[allow(unsafe_code, reason = "sched_getscheduler")]
        // SAFETY: plain integer argument.
        let policy = unsafe { libc::sched_getscheduler(tid) };
        if policy < 0 {
            return Err(os("sched_getscheduler"));
        }
        let mut param = libc::sched_param { sched_priority: 0 };
        #[allow(unsafe_code, reason = "sched_getparam")]
        // SAFETY: `param` is a valid, writable sched_param.
        let r = unsafe { libc::sched_getparam(tid, &raw mut param) };
        if r != 0 {
            return Err(os("sched_getparam"));
        }
        #[allow(unsafe_code, reason = "cpu_set_t is plain data")]
        // SAFETY: an all-zero cpu_set_t is the empty set.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        #[allow(unsafe_code, reason = "sched_getaffinity")]
        // SAFETY: `set` is a valid, writable cpu_set_t of the size passed.
        let r = unsafe {
            libc::sched_getaffinity(tid, std::mem::size_of::<libc::cpu_set_t>(), &raw mut set)
        };
        if r != 0 {
            return Err(os("sched_getaffinity"));
        }
        let cpus = (0..super::MAX_CPUS).filter(|&c| is_set(&set, c)).collect();
        const SCHED_DEADLINE: i32 = 6;
        let policy = match policy & !libc::SCHED_RESET_ON_FORK {
            libc::SCHED_FIFO => "fifo",
            libc::SCHED_RR => "rr",
            libc::SCHED_OTHER => "other",
            libc::SCHED_BATCH => "batch",
            libc::SCHED_IDLE => "idle",
            SCHED_DEADLINE => "deadline",
            _ => "unknown",
        };
        Ok(ThreadSched {
            policy,
            priority: param.sched_priority,
            nice: get_nice(tid)?,
            cpus,
        })
    }

    pub fn lock_memory() -> Result<(), SchedError> {
        // MCL_ONFAULT (Linux 4.4): lock the pages in use now and each further page when it is
        // first touched, instead of populating every mapping at once. The daemon maps
        // gigabytes of frame pools that are partly never touched; populating them made
        // mlockall take 11 s on a 4K stitch configuration, every thread stalling meanwhile.
        #[allow(unsafe_code, reason = "mlockall")]
        // SAFETY: plain flags; locking memory has no effect on Rust's memory model.
        let mut r =
            unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) };
        if r != 0 && io::Error::last_os_error().raw_os_error() == Some(libc::EINVAL) {
            // A kernel before 4.4: no MCL_ONFAULT.
            #[allow(unsafe_code, reason = "mlockall")]
            // SAFETY: as above.
            let again = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
            r = again;
        }
        if r == 0 {
            return Ok(());
        }
        let e = io::Error::last_os_error();
        let what = "mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)".to_owned();
        match e.raw_os_error() {
            Some(libc::EPERM | libc::ENOMEM) => Err(SchedError::Denied {
                what,
                why: format!(
                    "needs CAP_IPC_LOCK or an RLIMIT_MEMLOCK above the process's size \
                     (RLIMIT_MEMLOCK is {} bytes; systemd: LimitMEMLOCK=)",
                    limit_text(rlimit(libc::RLIMIT_MEMLOCK))
                ),
            }),
            _ => Err(SchedError::Os { what, source: e }),
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod sys {
    use super::{SchedError, SchedPolicy, ThreadSched, Tid};

    pub fn current_tid() -> Tid {
        0
    }
    pub fn apply_policy(_: Tid, _: SchedPolicy) -> Result<(), SchedError> {
        Err(SchedError::Unsupported)
    }
    pub fn apply_cpus_to(_: Tid, _: &[usize]) -> Result<(), SchedError> {
        Err(SchedError::Unsupported)
    }
    pub fn thread_sched(_: Tid) -> Result<ThreadSched, SchedError> {
        Err(SchedError::Unsupported)
    }
    pub fn lock_memory() -> Result<(), SchedError> {
        Err(SchedError::Unsupported)
    }
}

/// The calling thread's id.
#[must_use]
pub fn current_tid() -> Tid {
    sys::current_tid()
}

/// Applies `policy` to thread `tid` of this process (any thread: Linux schedules threads
/// one by one). `other` and `nice:N` also set the nice value; `batch` and `idle` leave it.
///
/// # Errors
/// [`SchedError::Denied`] without the permission; [`SchedError::Os`] for another failure (a
/// thread that ended: `ESRCH`).
pub fn apply_policy(tid: Tid, policy: SchedPolicy) -> Result<(), SchedError> {
    sys::apply_policy(tid, policy)
}

/// Restricts thread `tid` of this process to `cpus`.
///
/// # Errors
/// A bad list, no online CPU in it, or a system error.
pub fn apply_cpus_to(tid: Tid, cpus: &[usize]) -> Result<(), SchedError> {
    sys::apply_cpus_to(tid, cpus)
}

/// Thread `tid`'s policy, priority, nice value and CPUs, as the kernel has them.
///
/// # Errors
/// A thread that does not exist (any more).
pub fn thread_sched(tid: Tid) -> Result<ThreadSched, SchedError> {
    sys::thread_sched(tid)
}

/// Locks the pages of the process into RAM: those in use now and each later one from its
/// first touch (`mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)`; without `MCL_ONFAULT` on
/// kernels before 4.4), so a warm hot path never takes a page fault and mappings nobody
/// touches (most of a frame pool) are not populated.
///
/// # Errors
/// [`SchedError::Denied`] when `RLIMIT_MEMLOCK` is too small and the process lacks
/// `CAP_IPC_LOCK`.
pub fn lock_memory() -> Result<(), SchedError> {
    sys::lock_memory()
}

/// The name of thread `tid` of this process (`/proc/self/task/<tid>/comm`, at most 15 bytes).
#[must_use]
pub fn thread_name(tid: Tid) -> Option<String> {
    std::fs::read_to_string(format!("/proc/self/task/{tid}/comm"))
        .ok()
        .map(|s| s.trim_end().to_owned())
}

/// The ids of this process's threads (`/proc/self/task`), ascending; empty where there is no
/// procfs.
#[must_use]
pub fn thread_ids() -> Vec<Tid> {
    let mut ids: Vec<Tid> = std::fs::read_dir("/proc/self/task")
        .map(|dir| {
            dir.flatten()
                .filter_map(|e| e.file_name().to_str()?.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    ids.sort_unstable();
    ids
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use super::*;

    #[test]
    fn policies_are_applied_and_read_back() {
        // A thread of its own, so the test harness's threads are not touched.
        std::thread::spawn(|| {
            let tid = current_tid();
            apply("nice:7").expect("raising nice is always allowed");
            let now = thread_sched(tid).expect("read back");
            assert_eq!(
                (now.policy, now.nice, now.spelled().as_str()),
                ("other", 7, "nice:7")
            );
            apply("batch").expect("batch is always allowed");
            assert_eq!(thread_sched(tid).expect("read").spelled(), "batch");
            apply("idle").expect("idle is always allowed");
            assert_eq!(thread_sched(tid).expect("read").policy, "idle");
            let first = thread_sched(tid).expect("read").cpus[0];
            apply_cpus(&[first]).expect("a CPU the thread may use");
            assert_eq!(thread_sched(tid).expect("read").cpus, vec![first]);
            assert!(matches!(apply("fifo:0"), Err(SchedError::Parse(_))));
            assert!(matches!(
                apply_cpus(&[]),
                Err(SchedError::Cpus(CpusError::Empty))
            ));
            assert!(matches!(
                apply_cpus(&[MAX_CPUS - 1]),
                Err(SchedError::Os { .. })
            ));
            // Real-time works only with the permission (the tests run as root here; either
            // outcome is checked for what it says).
            match apply("fifo:10") {
                Ok(_) => assert_eq!(thread_sched(tid).expect("read").spelled(), "fifo:10"),
                Err(e) => assert!(e.is_denied(), "{e}"),
            }
            assert!(thread_name(tid).is_some());
            assert!(thread_ids().contains(&tid));
        })
        .join()
        .expect("the test thread");
    }
}
