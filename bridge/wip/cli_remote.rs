//! `panoptes --zenoh ENDPOINT list / echo / latency`: the same commands through a remote
//! `panoptes-bridge`, for a machine without panoptes services of its own.
//!
//! `list` prints one object per exported stream (`service`, `stream`, `node`, `key`,
//! `prefix`); `echo` prints the headers as the local `echo` does; `latency` measures from the
//! original publish (the header's `host_ns`, carried on `CLOCK_REALTIME` by the exporting
//! bridge) to receive here, so across hosts it is only as good as their clock
//! synchronisation (PTP, NTP).

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use panoptes_bridge::realtime_ns;
use panoptes_bridge::remote::{Remote, RemoteSample, RemoteSubscriber};
use panoptes_proto::{
    Event, EventPacketHeader, FrameHeader, ImuSample, RawPacketHeader, Stream, Trigger,
};
use serde_json::{Value, json};

use crate::Command;
use crate::commands::{HeaderJson, human_line, quantile};

/// Runs `list`, `echo` or `latency` against the bridge at `endpoint`.
///
/// # Errors
/// Another command, no bridge there, no data within `timeout`, or a malformed sample.
pub fn run(
    endpoint: &str,
    cli: &crate::Cli,
    timeout: Duration,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    if !matches!(
        cli.command,
        Command::List | Command::Echo { .. } | Command::Latency { .. }
    ) {
        bail!("--zenoh works with list, echo and latency only");
    }
    let remote = Remote::connect(endpoint).with_context(|| format!("--zenoh {endpoint}"))?;
    match &cli.command {
        Command::List => {
            let services = remote.list(timeout)?;
            for s in &services {
                let v = json!({
                    "service": s.service, "stream": s.stream.as_str(), "node": s.node,
                    "key": s.key, "prefix": s.prefix,
                });
                if cli.json {
                    writeln!(out, "{v}")?;
                } else {
                    writeln!(out, "{}  ({})", s.key, s.stream)?;
                }
            }
            if services.is_empty() && !cli.json {
                writeln!(out, "no exported streams at {endpoint}")?;
            }
            Ok(0)
        }
        Command::Echo { service, count, .. } => {
            let (sub, stream) = remote.subscribe(service)?;
            for _ in 0..*count {
                let sample = next(&sub, service, timeout)?;
                let mut v = describe(stream, &sample)?;
                if let Value::Object(map) = &mut v {
                    map.insert("key".into(), Value::from(sample.key.clone()));
                }
                if cli.json {
                    writeln!(out, "{v}")?;
                } else {
                    writeln!(out, "{}", human_line(&v))?;
                }
            }
            out.flush()?;
            Ok(0)
        }
        Command::Latency { service, count, .. } => {
            let (sub, _) = remote.subscribe(service)?;
            let start = realtime_ns();
            let mut lat = Vec::with_capacity(usize::try_from(*count).unwrap_or(0));
            while (lat.len() as u64) < *count {
                let sample = next(&sub, service, timeout)?;
                let now = realtime_ns();
                let Some(sent) = sample.publish_realtime_ns else {
                    bail!("{}: the sample carries no publish time (not a panoptes-bridge export?)", sample.key);
                };
                // Samples published before we subscribed say nothing about latency.
                if sent >= start {
                    lat.push(now.saturating_sub(sent) as f64 / 1000.0);
                }
            }
            lat.sort_by(f64::total_cmp);
            let (p50, p99, p999) = (quantile(&lat, 0.5), quantile(&lat, 0.99), quantile(&lat, 0.999));
            let max = lat.last().copied().unwrap_or(f64::NAN);
            if cli.json {
                writeln!(
                    out,
                    "{}",
                    json!({"n": lat.len(), "p50_us": p50, "p99_us": p99, "p999_us": p999, "max_us": max})
                )?;
            } else {
                writeln!(
                    out,
                    "{service} via {endpoint}: n={} p50={p50:.1} us p99={p99:.1} us p99.9={p999:.1} us max={max:.1} us",
                    lat.len()
                )?;
            }
            Ok(0)
        }
        _ => unreachable!("checked above"),
    }
}

fn next(sub: &RemoteSubscriber, service: &str, timeout: Duration) -> anyhow::Result<RemoteSample> {
    let deadline = Instant::now() + timeout;
    sub.recv_timeout(deadline.saturating_duration_since(Instant::now()))?
        .ok_or_else(|| {
            anyhow::anyhow!(
                "no data on {service} within {} s (is it exported, and its source running?)",
                timeout.as_secs_f64()
            )
        })
}

fn describe(stream: Stream, s: &RemoteSample) -> anyhow::Result<Value> {
    let bad = |e| anyhow::anyhow!("{}: not a {stream} sample: {e}", s.key);
    Ok(match stream {
        Stream::Frames => s.header::<FrameHeader, u8>().map_err(bad)?.0.to_json(),
        Stream::Events => s.header::<EventPacketHeader, Event>().map_err(bad)?.0.to_json(),
        Stream::Raw => s.header::<RawPacketHeader, u8>().map_err(bad)?.0.to_json(),
        Stream::Imu => s.header::<EventPacketHeader, ImuSample>().map_err(bad)?.0.to_json(),
        Stream::Triggers => s.header::<EventPacketHeader, Trigger>().map_err(bad)?.0.to_json(),
    })
}
