//! The host clock of panoptes headers: `CLOCK_MONOTONIC` in nanoseconds.
//!
//! ```
//! let a = panoptes_client::monotonic_ns();
//! let b = panoptes_client::monotonic_ns();
//! assert!(b >= a && a > 0);
//! ```

use rustix::time::{ClockId, clock_gettime};

/// `CLOCK_MONOTONIC` now, in nanoseconds: the clock of every header's `host_ns`.
#[must_use]
pub fn monotonic_ns() -> u64 {
    let ts = clock_gettime(ClockId::Monotonic);
    // CLOCK_MONOTONIC is never negative; u64 nanoseconds last 584 years of uptime.
    u64::try_from(ts.tv_sec).unwrap_or(0) * 1_000_000_000 + u64::try_from(ts.tv_nsec).unwrap_or(0)
}
