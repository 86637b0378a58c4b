//! The daemon's status report, published as JSON on `panoptes/daemon/status` (history 1).
//!
//! The daemon fills a [`StatusReport`] and publishes `serde_json::to_vec(&report)` as the
//! `[u8]` payload with a [`panoptes_proto::StatusHeader`] (`len` = JSON bytes); clients read the
//! latest one with [`fetch_status`].
//!
//! ```
//! use panoptes_client::{StatusReport, NodeStatus, StreamStatus};
//! let report = StatusReport {
//!     version: "0.1.0".into(),
//!     pid: 42,
//!     sources: vec![NodeStatus {
//!         name: "pano".into(),
//!         kind: "sim-camera".into(),
//!         state: "running".into(),
//!         streams: vec![StreamStatus { service: "panoptes/pano/frames".into(),
//!             stream: "frames".into(), rate_hz: 30.0, ..Default::default() }],
//!         ..Default::default()
//!     }],
//!     ..Default::default()
//! };
//! let json = serde_json::to_string(&report)?;
//! let back: StatusReport = serde_json::from_str(&json)?;
//! assert_eq!(back, report);
//! # Ok::<(), serde_json::Error>(())
//! ```

use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{ClientError, Result};
use crate::ipc;
use crate::subscriber::{Status, SubscribeOptions, Subscriber};

/// The daemon's state, as published on the status service.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct StatusReport {
    /// The daemon's version (`CARGO_PKG_VERSION`).
    pub version: String,
    /// The daemon's process id.
    pub pid: u32,
    /// The domain the daemon runs in (`None`: default).
    pub domain: Option<String>,
    /// Seconds since the daemon started.
    pub uptime_s: f64,
    /// Host `CLOCK_MONOTONIC` when the report was made, nanoseconds.
    pub host_ns: u64,
    /// The configured sources.
    pub sources: Vec<NodeStatus>,
    /// The configured plugins.
    pub plugins: Vec<NodeStatus>,
    /// Nodes of dead processes (clients killed with SIGKILL) whose resources the daemon
    /// reclaimed since it started.
    #[serde(default)]
    pub dead_nodes_cleaned: u64,
    /// The SIMD level the daemon's kernels run at (`PANOPTES_SIMD` capped to what the CPU has:
    /// `avx512`, `avx2`, `neon` or `scalar`); empty from a daemon that predates it.
    #[serde(default)]
    pub simd: String,
    /// The daemon's CPU model, for bug reports; empty from a daemon that predates it.
    #[serde(default)]
    pub cpu: String,
}

/// One source or plugin.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct NodeStatus {
    /// The configured name (the `<node>` of its service names).
    pub name: String,
    /// The source or plugin kind (`"sim-camera"`, ...).
    pub kind: String,
    /// `"starting"`, `"running"`, `"failed"`, `"stopped"` or `"restarting"`.
    pub state: String,
    /// The last error, when failed or restarting.
    pub error: Option<String>,
    /// How often it was restarted (after a failure, a panic or a stall).
    pub restarts: u64,
    /// How often it stalled (stayed inside one call longer than the daemon's
    /// `stall_timeout_ms`) and was replaced by a fresh instance.
    pub stalls: u64,
    /// For plugins: input samples the plugin did not process: missed because it fell a whole
    /// input buffer behind (gaps in the input's sequence numbers) and, for multi-input plugins,
    /// frames skipped for a newer one or too old to pair. A frame plugin reports the output
    /// frames this cost in the next frame's `dropped_before` (and its stream's
    /// `source_drops`); what an event plugin published from the incomplete input carries
    /// [`flags::INPUT_LOST`](panoptes_proto::flags::INPUT_LOST).
    pub input_lost: u64,
    /// For plugins: the input service.
    pub input: Option<String>,
    /// Its output streams.
    pub streams: Vec<StreamStatus>,
    /// For `activity` plugins: the latest interval's event rate and per-pixel activity.
    pub activity: Option<ActivityStatus>,
    /// The node thread's scheduling policy as the kernel reports it, spelled as the
    /// configuration's `sched` (`"fifo:50"`, `"rr:10"`, `"other"`, `"nice:5"`, `"batch"`,
    /// `"idle"`); empty from a daemon that predates it.
    pub sched: String,
    /// The node thread's real-time priority (1..=99 under `fifo` / `rr`, else 0).
    pub sched_priority: i32,
    /// The node thread's nice value.
    pub nice: i32,
    /// The CPUs the node thread may run on.
    pub cpus: Vec<usize>,
    /// The node's thread and the threads that feed it (USB event thread, band workers, table
    /// thread), each as the kernel has it.
    pub threads: Vec<ThreadStatus>,
    /// Why the configured `sched` / `cpus` could not be applied (for example a real-time policy
    /// without `CAP_SYS_NICE`), if so.
    pub sched_warning: Option<String>,
}

/// One thread of a node.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct ThreadStatus {
    /// The thread's name (`src-dvs`, `usb-003-004`, `remap-1`; at most 15 bytes).
    pub name: String,
    /// Its Linux thread id.
    pub tid: i32,
    /// Its policy, spelled as [`NodeStatus::sched`].
    pub sched: String,
    /// The CPUs it may run on.
    pub cpus: Vec<usize>,
}

/// Event rate and per-pixel activity over one interval of sensor time (an `activity` plugin).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ActivityStatus {
    /// Sensor time covered, microseconds.
    pub span_us: i64,
    /// Events in the interval.
    pub events: u64,
    /// ON events in the interval.
    pub on_events: u64,
    /// Events per second of sensor time.
    pub rate_ev_s: f64,
    /// Pixels with at least one event.
    pub active_pixels: u64,
    /// Fraction of the sensor's pixels that were active.
    pub active_fraction: f64,
    /// Mean rate of the active pixels, events per second.
    pub mean_active_rate_hz: f64,
    /// The busiest pixel's rate, events per second.
    pub max_pixel_rate_hz: f64,
    /// The busiest pixel's column.
    pub max_pixel_x: u32,
    /// The busiest pixel's row.
    pub max_pixel_y: u32,
    /// Pixels whose rate is anomalously high.
    pub hot_pixels: u64,
}

/// One published stream.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct StreamStatus {
    /// The service name.
    pub service: String,
    /// The stream (`"frames"`, `"events"`, ...).
    pub stream: String,
    /// Samples published so far.
    pub published: u64,
    /// Samples per second (recent).
    pub rate_hz: f64,
    /// Payload bytes published so far.
    pub bytes: u64,
    /// Payload bytes per second (recent).
    pub bytes_per_s: f64,
    /// Elements per second: events per second for `events`, 0 for `frames`.
    pub elements_per_s: f64,
    /// Subscribers connected now.
    pub subscribers: u64,
    /// Samples dropped for slow subscribers; `None` when iceoryx2 cannot tell.
    pub drops: Option<u64>,
    /// Loans that failed (no free shared-memory chunk).
    pub loan_failures: u64,
    /// Samples the source itself lost before publishing (device errors, corrupt frames,
    /// skipped late frames): the sum of the `dropped_before` it reported.
    #[serde(default)]
    pub source_drops: u64,
    /// The source's map from sensor time to host `CLOCK_MONOTONIC` (the `t_host_ns` of the
    /// headers), on the stream it is fitted on (a camera's `events`); `None` elsewhere.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock: Option<ClockFitStatus>,
}

/// A camera's clock fit: `host_ns = 1000 * sensor_us + offset`, drifting.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ClockFitStatus {
    /// `host_ns - 1000 * sensor_us` now, nanoseconds.
    pub offset_ns: i64,
    /// How much faster the host clock runs than the sensor's, parts per million.
    pub drift_ppm: f64,
    /// Scatter of the arrival envelope around the fitted line (RMS), microseconds.
    pub residual_us: f64,
    /// Restarts of the fit (the sensor's time went back or jumped: reopen, replay loop).
    pub restarts: u64,
}

/// Reads the daemon's latest status report (the service keeps history 1).
///
/// # Errors
/// [`ClientError::ServiceNotFound`] when no status service appears within `timeout`,
/// [`ClientError::StatusTimeout`] when it exists but no report arrives,
/// [`ClientError::StatusDecode`] for invalid JSON.
pub fn fetch_status(node: &Node<ipc::Service>, timeout: Duration) -> Result<StatusReport> {
    let start = Instant::now();
    let options = SubscribeOptions {
        buffer_size: None,
        wait_for_service: Some(timeout),
        retry_interval: Duration::from_millis(50),
    };
    let mut subscriber = Subscriber::<Status>::open_named(
        node,
        panoptes_proto::status_service_name(),
        &options,
        false,
    )?;
    let remaining = timeout.saturating_sub(start.elapsed());
    let Some(mut latest) = subscriber.recv_timeout(remaining)? else {
        return Err(ClientError::StatusTimeout {
            domain: ipc::domain_of(node.config()),
            timeout_s: timeout.as_secs_f64(),
        });
    };
    while let Some(newer) = subscriber.try_recv()? {
        latest = newer;
    }
    Ok(serde_json::from_slice(latest.json())?)
}
