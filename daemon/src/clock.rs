//! The host clock stamped into every header: `CLOCK_MONOTONIC`, nanoseconds.

/// `CLOCK_MONOTONIC` now, in nanoseconds (the clock of every `host_ns` field).
#[must_use]
pub fn monotonic_ns() -> u64 {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
