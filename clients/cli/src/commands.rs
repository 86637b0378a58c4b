//! The subcommands' implementations.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use panoptes_client::sched::format_cpus;
use panoptes_client::{
    Events, Frames, Imu, Raw, Received, StreamKind, SubscribeOptions, Subscriber, Triggers, ipc,
    monotonic_ns, resolve_service_name, subscribe,
};
use panoptes_proto::{
    EventPacketHeader, FrameHeader, RawPacketHeader, Stream, flags, pattern, pixel_format,
};
use serde_json::{Value, json};

use crate::image::{frame_to_image, render_events, write_png};
use crate::{Cli, Command};

/// The CLI's iceoryx2 node.
pub type Node = panoptes_client::iceoryx2::prelude::Node<ipc::Service>;

/// Runs one command; the exit code on success.
///
/// # Errors
/// Any failure, to be printed on stderr.
pub fn run(cli: &Cli) -> anyhow::Result<i32> {
    if !(cli.timeout_s.is_finite() && cli.timeout_s >= 0.0) {
        bail!("--timeout-s must be a non-negative number");
    }
    let timeout = Duration::from_secs_f64(cli.timeout_s);
    if let Command::Events { command } = &cli.command {
        // Offline: no iceoryx2 node.
        return crate::events::run(command, cli.json, &mut std::io::stdout().lock());
    }
    if let Command::Devices { biases } = cli.command {
        let out = &mut std::io::stdout().lock();
        if biases {
            return crate::devices::run_biases(cli.json, out);
        }
        return crate::devices::run(cli.json, out);
    }
    if matches!(cli.command, Command::Simd) {
        return crate::simd::run(cli.json, &mut std::io::stdout().lock());
    }
    if let Command::Bev(args) = &cli.command {
        return crate::bev::run(args, cli.json, &mut std::io::stdout().lock());
    }
    if matches!(cli.command, Command::Optics { .. } | Command::Dewarp { .. }) {
        return crate::optics::run(&cli.command, cli.json, &mut std::io::stdout().lock());
    }
    if let Command::View(args) = &cli.command {
        // It handles SIGINT / SIGTERM itself, and its threads print their own lines: stdout is
        // not held here.
        let node = ipc::node_without_signal_handling("panoptes-cli")?;
        return crate::view::run(&node, args, cli.json);
    }
    let node = ipc::node("panoptes-cli")?;
    let mut out = std::io::stdout().lock();
    match &cli.command {
        Command::List => list(&node, cli.json, &mut out),
        Command::Status => status(&node, cli.json, timeout, &mut out),
        Command::Set { source, key, value } => {
            set(&node, source, key, value, cli.json, timeout, &mut out)
        }
        Command::Echo {
            service,
            count,
            verify_pattern,
            period_us,
            sched,
        } => {
            sched.apply().context("--sched / --cpus")?;
            let echo = Echo {
                count: *count,
                verify: *verify_pattern,
                period_us: *period_us,
                json: cli.json,
                timeout,
            };
            echo.run(&node, service, &mut out)
        }
        Command::Latency {
            service,
            count,
            sched,
        } => {
            sched.apply().context("--sched / --cpus")?;
            latency(&node, service, *count, cli.json, timeout, &mut out)
        }
        Command::Snapshot {
            service,
            out: path,
            window_us,
        } => snapshot(
            &node, service, path, *window_us, cli.json, timeout, &mut out,
        ),
        Command::Record {
            args,
            all,
            duration_s,
            format,
            compression,
            compression_level,
            compression_threads,
            chunk_kib,
            sched,
        } => {
            sched.apply().context("--sched / --cpus")?;
            let targets = crate::record::Targets::parse(args, *all)?;
            if crate::record::is_mcap(&targets.out) {
                let services = crate::record::resolve(&node, &targets, timeout)?;
                let opts = crate::record::mcap::McapOptions {
                    compression: *compression,
                    level: *compression_level,
                    threads: *compression_threads,
                    chunk_bytes: chunk_kib.saturating_mul(1024).max(1024),
                    duration_s: *duration_s,
                    timeout,
                    json: cli.json,
                };
                return crate::record::mcap::record(
                    &node,
                    &services,
                    &targets.out,
                    &opts,
                    &mut out,
                );
            }
            let aedat4 = targets
                .out
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("aedat4"));
            let one_events = match targets.services.as_slice() {
                [one] => panoptes_client::resolve_service_name(one)
                    .is_ok_and(|(_, s)| s == panoptes_proto::Stream::Events),
                _ => false,
            };
            if aedat4 && !one_events {
                if targets.services.is_empty() {
                    bail!(
                        "record: --all records into a .mcap file; name the services of an .aedat4 recording"
                    );
                }
                return crate::record::aedat4::record(
                    &node,
                    &targets.services,
                    &targets.out,
                    *duration_s,
                    cli.json,
                    timeout,
                    &mut out,
                );
            }
            let [service] = targets.services.as_slice() else {
                bail!(
                    "record: {} takes one events service; record several services (or --all) into a .mcap file (or several\n                     events, frames, imu and triggers services into an .aedat4 file)",
                    targets.out.display()
                );
            };
            crate::events::record(
                &node,
                service,
                &targets.out,
                *duration_s,
                *format,
                cli.json,
                timeout,
                &mut out,
            )
        }
        Command::View(_)
        | Command::Events { .. }
        | Command::Bev(_)
        | Command::Optics { .. }
        | Command::Dewarp { .. }
        | Command::Simd
        | Command::Devices { .. } => {
            unreachable!("handled above")
        }
    }
}

fn options(timeout: Duration) -> SubscribeOptions {
    SubscribeOptions {
        wait_for_service: Some(timeout),
        ..SubscribeOptions::default()
    }
}

fn no_data(service: &str, timeout: Duration) -> anyhow::Error {
    anyhow::anyhow!(
        "no data on {service} within {} s (is its source running?)",
        timeout.as_secs_f64()
    )
}

fn list(node: &Node, json: bool, out: &mut impl Write) -> anyhow::Result<i32> {
    let services = panoptes_client::list_services(node)?;
    if json {
        for s in &services {
            let v = json!({
                "service": s.service,
                "stream": s.stream.as_str(),
                "node": s.node,
                "publishers": s.publishers,
                "subscribers": s.subscribers,
            });
            writeln!(out, "{v}")?;
        }
    } else {
        writeln!(
            out,
            "{:<40} {:<9} {:<20} {:>4} {:>4}",
            "SERVICE", "STREAM", "NODE", "PUBS", "SUBS"
        )?;
        for s in &services {
            writeln!(
                out,
                "{:<40} {:<9} {:<20} {:>4} {:>4}",
                s.service,
                s.stream.as_str(),
                s.node,
                s.publishers,
                s.subscribers
            )?;
        }
    }
    Ok(0)
}

/// `panoptes set SOURCE KEY VALUE`.
fn set(
    node: &Node,
    target: &str,
    key: &str,
    value: &str,
    json: bool,
    timeout: Duration,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    // Bias files are read and written by the daemon: give it the path from here.
    let absolute;
    let value = if ["bias_file", "bias_file_save"].contains(&key) {
        absolute = std::path::absolute(value.trim())
            .map_or_else(|_| value.to_owned(), |p| p.display().to_string());
        absolute.as_str()
    } else {
        value
    };
    match panoptes_client::set_parameter(node, target, key, value, timeout) {
        Ok(done) => {
            if json {
                let v = serde_json::json!({
                    "source": target, "key": key, "value": value, "ok": true, "message": done,
                });
                writeln!(out, "{v}")?;
            } else {
                writeln!(out, "{target}: {key} = {value}: {done}")?;
            }
            Ok(0)
        }
        Err(panoptes_client::ClientError::Refused { code, message }) => {
            if json {
                let v = serde_json::json!({
                    "source": target, "key": key, "value": value, "ok": false, "code": code,
                    "message": message,
                });
                writeln!(out, "{v}")?;
            }
            eprintln!("panoptes set: {target}: {message}");
            Ok(1)
        }
        Err(e) => Err(e.into()),
    }
}

fn status(node: &Node, json: bool, timeout: Duration, out: &mut impl Write) -> anyhow::Result<i32> {
    let report = panoptes_client::fetch_status(node, timeout)?;
    let all = report
        .sources
        .iter()
        .map(|s| ("source", s))
        .chain(report.plugins.iter().map(|p| ("plugin", p)));
    if json {
        for (role, n) in all {
            let mut v = serde_json::to_value(n)?;
            if let Value::Object(map) = &mut v {
                map.insert("role".into(), Value::from(role));
                // The daemon's SIMD level, on every node line (the lines are per node).
                map.insert("simd".into(), Value::from(report.simd.as_str()));
            }
            writeln!(out, "{v}")?;
        }
        return Ok(0);
    }
    writeln!(
        out,
        "panoptesd {} (pid {}, domain {}, up {:.0} s, simd {}, cpu {})",
        report.version,
        report.pid,
        report.domain.as_deref().unwrap_or("default"),
        report.uptime_s,
        if report.simd.is_empty() {
            "?"
        } else {
            &report.simd
        },
        if report.cpu.is_empty() {
            "?"
        } else {
            &report.cpu
        },
    )?;
    writeln!(
        out,
        "{:<7} {:<16} {:<14} {:<10} {:<32} {:>9} {:>10} {:>8} {:>4} {:>8}",
        "ROLE", "NAME", "KIND", "STATE", "SERVICE", "RATE_HZ", "MB/S", "DROPS", "SUBS", "RESTARTS"
    )?;
    for (role, n) in all {
        let state = match &n.error {
            Some(e) => format!("{} ({e})", n.state),
            None => n.state.clone(),
        };
        if n.streams.is_empty() {
            writeln!(out, "{role:<7} {:<16} {:<14} {state:<10}", n.name, n.kind)?;
        }
        if n.input_lost > 0 {
            writeln!(
                out,
                "{role:<7} {:<16} fell behind its input {}: {} input sample(s) lost",
                n.name,
                n.input.as_deref().unwrap_or("-"),
                n.input_lost
            )?;
        }
        // Restarts, with how many of them were stalls.
        let restarts = if n.stalls > 0 {
            format!("{} ({} stalled)", n.restarts, n.stalls)
        } else {
            n.restarts.to_string()
        };
        for s in &n.streams {
            writeln!(
                out,
                "{role:<7} {:<16} {:<14} {state:<10} {:<32} {:>9.2} {:>10.3} {:>8} {:>4} {:>8}",
                n.name,
                n.kind,
                s.service,
                s.rate_hz,
                s.bytes_per_s / 1e6,
                s.drops.map_or_else(|| "-".to_owned(), |d| d.to_string()),
                s.subscribers,
                restarts
            )?;
            if let Some(c) = &s.clock {
                writeln!(
                    out,
                    "{:<7} {:<16} clock fit: offset {} ns, drift {:+.2} ppm, residual {:.1} us, {} restart(s)",
                    "", "", c.offset_ns, c.drift_ppm, c.residual_us, c.restarts
                )?;
            }
        }
        if !n.sched.is_empty() {
            let threads: Vec<String> = n
                .threads
                .iter()
                .map(|t| format!("{} {} cpus {}", t.name, t.sched, format_cpus(&t.cpus)))
                .collect();
            writeln!(
                out,
                "{:<7} {:<16} sched {} cpus {}; threads: {}",
                "",
                "",
                n.sched,
                format_cpus(&n.cpus),
                threads.join(", ")
            )?;
        }
        if let Some(w) = &n.sched_warning {
            writeln!(out, "{:<7} {:<16} warning: {w}", "", "")?;
        }
    }
    if report.dead_nodes_cleaned > 0 {
        writeln!(
            out,
            "reclaimed the resources of {} dead client node(s)",
            report.dead_nodes_cleaned
        )?;
    }
    Ok(0)
}

/// Header fields as JSON, named exactly as in the header structs.
pub trait HeaderJson {
    /// The JSON object.
    fn to_json(&self) -> Value;
}

impl HeaderJson for FrameHeader {
    fn to_json(&self) -> Value {
        json!({
            "seq": self.seq, "t_us": self.t_us, "host_ns": self.host_ns,
            "payload_len": self.payload_len, "dropped_before": self.dropped_before,
            "width": self.width, "height": self.height, "stride": self.stride,
            "pixel_format": self.pixel_format, "exposure_us": self.exposure_us,
            "flags": self.flags, "planes": self.planes, "t_end_us": self.t_end_us,
            "t_host_ns": self.t_host_ns, "arrival_ns": self.arrival_ns,
        })
    }
}

impl HeaderJson for EventPacketHeader {
    fn to_json(&self) -> Value {
        json!({
            "seq": self.seq, "count": self.count, "t_first_us": self.t_first_us,
            "t_last_us": self.t_last_us, "host_ns": self.host_ns,
            "dropped_before": self.dropped_before, "width": self.width, "height": self.height,
            "flags": self.flags, "t_host_ns": self.t_host_ns, "arrival_ns": self.arrival_ns,
        })
    }
}

impl HeaderJson for RawPacketHeader {
    fn to_json(&self) -> Value {
        json!({
            "seq": self.seq, "host_ns": self.host_ns, "t_first_us": self.t_first_us,
            "t_last_us": self.t_last_us, "len": self.len, "format": self.format,
            "width": self.width, "height": self.height, "flags": self.flags,
            "t_host_ns": self.t_host_ns, "arrival_ns": self.arrival_ns,
        })
    }
}

/// `key=value` text of a JSON object (the human form of `echo`).
#[must_use]
pub fn human_line(v: &Value) -> String {
    match v {
        Value::Object(map) => map
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(" "),
        other => other.to_string(),
    }
}

/// The pattern check of one sample: `None` when the sample carries no pattern to check,
/// `Some(None)` when it matches, `Some(Some(i))` for the first mismatching element.
trait PatternCheck: StreamKind + Sized {
    fn check(sample: &Received<Self>, period_us: u64) -> Option<Option<usize>>;
    fn describe(header: &Self::Header) -> Value;
}

impl PatternCheck for Frames {
    fn check(sample: &Received<Self>, _: u64) -> Option<Option<usize>> {
        let h = sample.header();
        (h.flags & flags::TEST_PATTERN != 0).then(|| pattern::check_frame(h.seq, sample.data()))
    }
    fn describe(h: &FrameHeader) -> Value {
        h.to_json()
    }
}

impl PatternCheck for Events {
    fn check(sample: &Received<Self>, period_us: u64) -> Option<Option<usize>> {
        let h = sample.header();
        let (w, hh) = (u16::try_from(h.width).ok()?, u16::try_from(h.height).ok()?);
        Some(pattern::check_events(
            h.seq,
            sample.events(),
            period_us,
            w,
            hh,
        ))
    }
    fn describe(h: &EventPacketHeader) -> Value {
        h.to_json()
    }
}

impl PatternCheck for Raw {
    fn check(_: &Received<Self>, _: u64) -> Option<Option<usize>> {
        None
    }
    fn describe(h: &RawPacketHeader) -> Value {
        h.to_json()
    }
}

impl PatternCheck for Imu {
    fn check(_: &Received<Self>, _: u64) -> Option<Option<usize>> {
        None
    }
    fn describe(h: &EventPacketHeader) -> Value {
        h.to_json()
    }
}

impl PatternCheck for Triggers {
    fn check(_: &Received<Self>, _: u64) -> Option<Option<usize>> {
        None
    }
    fn describe(h: &EventPacketHeader) -> Value {
        h.to_json()
    }
}

struct Echo {
    count: u64,
    verify: bool,
    period_us: u64,
    json: bool,
    timeout: Duration,
}

impl Echo {
    fn run(&self, node: &Node, service: &str, out: &mut impl Write) -> anyhow::Result<i32> {
        let (full, stream) = resolve_service_name(service)?;
        match stream {
            Stream::Frames => self.run_kind::<Frames>(node, &full, out),
            Stream::Events => self.run_kind::<Events>(node, &full, out),
            Stream::Raw => self.run_kind::<Raw>(node, &full, out),
            Stream::Imu => self.run_kind::<Imu>(node, &full, out),
            Stream::Triggers => self.run_kind::<Triggers>(node, &full, out),
        }
    }

    fn run_kind<K: PatternCheck>(
        &self,
        node: &Node,
        service: &str,
        out: &mut impl Write,
    ) -> anyhow::Result<i32> {
        let mut sub: Subscriber<K> = subscribe(node, service, &options(self.timeout))?;
        let (mut checked, mut mismatched) = (0u64, 0u64);
        for _ in 0..self.count {
            let sample = sub
                .recv_timeout(self.timeout)?
                .ok_or_else(|| no_data(service, self.timeout))?;
            let mut v = K::describe(sample.header());
            if self.verify {
                let result = K::check(&sample, self.period_us);
                if let (Some(r), Value::Object(map)) = (result, &mut v) {
                    checked += 1;
                    map.insert("pattern_ok".into(), Value::from(r.is_none()));
                    if let Some(i) = r {
                        mismatched += 1;
                        map.insert("pattern_mismatch_at".into(), Value::from(i));
                    }
                }
            }
            if self.json {
                writeln!(out, "{v}")?;
            } else {
                writeln!(out, "{}", human_line(&v))?;
            }
        }
        out.flush()?;
        if self.verify {
            if checked == 0 {
                bail!("--verify-pattern: none of the samples carries the test pattern");
            }
            if mismatched > 0 {
                bail!("{mismatched} of {checked} samples do not match the test pattern");
            }
        }
        Ok(0)
    }
}

/// `p`-quantile (0..=1) of sorted values, nearest rank.
#[must_use]
pub fn quantile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn latency(
    node: &Node,
    service: &str,
    count: u64,
    json: bool,
    timeout: Duration,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let (full, stream) = resolve_service_name(service)?;
    let start_ns = monotonic_ns();
    let (mut lat_us, mut arrival_us) = match stream {
        Stream::Frames => measure::<Frames>(node, &full, count, timeout, start_ns, |h| {
            (h.host_ns, h.arrival_ns)
        })?,
        Stream::Events => measure::<Events>(node, &full, count, timeout, start_ns, |h| {
            (h.host_ns, h.arrival_ns)
        })?,
        Stream::Raw => measure::<Raw>(node, &full, count, timeout, start_ns, |h| {
            (h.host_ns, h.arrival_ns)
        })?,
        Stream::Imu => measure::<Imu>(node, &full, count, timeout, start_ns, |h| {
            (h.host_ns, h.arrival_ns)
        })?,
        Stream::Triggers => measure::<Triggers>(node, &full, count, timeout, start_ns, |h| {
            (h.host_ns, h.arrival_ns)
        })?,
    };
    lat_us.sort_by(f64::total_cmp);
    arrival_us.sort_by(f64::total_cmp);
    let (p50, p99, p999) = (
        quantile(&lat_us, 0.5),
        quantile(&lat_us, 0.99),
        quantile(&lat_us, 0.999),
    );
    let max = lat_us.last().copied().unwrap_or(f64::NAN);
    let arrival = (!arrival_us.is_empty()).then(|| {
        (
            quantile(&arrival_us, 0.5),
            quantile(&arrival_us, 0.99),
            quantile(&arrival_us, 0.999),
            arrival_us.last().copied().unwrap_or(f64::NAN),
        )
    });
    if json {
        let mut v = json!({
            "n": lat_us.len(), "p50_us": p50, "p99_us": p99, "p999_us": p999, "max_us": max
        });
        if let (Some((a50, a99, a999, amax)), Value::Object(map)) = (arrival, &mut v) {
            map.insert("arrival_n".into(), Value::from(arrival_us.len()));
            map.insert("arrival_p50_us".into(), Value::from(a50));
            map.insert("arrival_p99_us".into(), Value::from(a99));
            map.insert("arrival_p999_us".into(), Value::from(a999));
            map.insert("arrival_max_us".into(), Value::from(amax));
        }
        writeln!(out, "{v}")?;
    } else {
        write!(
            out,
            "{full}: n={} p50={p50:.1} us p99={p99:.1} us p99.9={p999:.1} us max={max:.1} us",
            lat_us.len()
        )?;
        if let Some((a50, a99, a999, amax)) = arrival {
            write!(
                out,
                "; arrival -> receive: p50={a50:.1} us p99={a99:.1} us p99.9={a999:.1} us \
                 max={amax:.1} us"
            )?;
        }
        writeln!(out)?;
    }
    Ok(0)
}

fn measure<K: StreamKind>(
    node: &Node,
    service: &str,
    count: u64,
    timeout: Duration,
    start_ns: u64,
    stamps: impl Fn(&K::Header) -> (u64, u64),
) -> anyhow::Result<(Vec<f64>, Vec<f64>)> {
    let mut sub: Subscriber<K> = subscribe(node, service, &options(timeout))?;
    let capacity = usize::try_from(count).unwrap_or(0);
    let mut lat = Vec::with_capacity(capacity);
    let mut arrival = Vec::with_capacity(capacity);
    while (lat.len() as u64) < count {
        let sample = sub
            .recv_timeout(timeout)?
            .ok_or_else(|| no_data(service, timeout))?;
        let now = monotonic_ns();
        let (sent, arrived) = stamps(sample.header());
        // Samples published before we subscribed (history) say nothing about latency.
        if sent >= start_ns {
            lat.push(now.saturating_sub(sent) as f64 / 1000.0);
            // 0: the source stamps no USB arrival (simulators, plugins).
            if arrived != 0 {
                arrival.push(now.saturating_sub(arrived) as f64 / 1000.0);
            }
        }
    }
    Ok((lat, arrival))
}

fn snapshot(
    node: &Node,
    service: &str,
    path: &std::path::Path,
    window_us: u64,
    json: bool,
    timeout: Duration,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let (full, stream) = resolve_service_name(service)?;
    let (image, what) = match stream {
        Stream::Frames => {
            let mut sub: Subscriber<Frames> = subscribe(node, &full, &options(timeout))?;
            let frame = sub
                .recv_timeout(timeout)?
                .ok_or_else(|| no_data(&full, timeout))?;
            let h = *frame.header();
            let image = frame_to_image(&h, frame.data())
                .with_context(|| format!("converting frame {} of {full}", h.seq))?;
            (image, pixel_format::name(h.pixel_format))
        }
        Stream::Events => {
            let mut sub: Subscriber<Events> = subscribe(node, &full, &options(timeout))?;
            let mut events = Vec::new();
            let mut t0: Option<i64> = None;
            let deadline = Instant::now() + timeout;
            let (width, height) = loop {
                let left = deadline.saturating_duration_since(Instant::now());
                let packet = sub
                    .recv_timeout(left)?
                    .ok_or_else(|| no_data(&full, timeout))?;
                let h = *packet.header();
                let first = *t0.get_or_insert(h.t_first_us);
                let end = first.saturating_add(i64::try_from(window_us).unwrap_or(i64::MAX));
                events.extend(packet.events().iter().filter(|e| e.t < end).copied());
                if h.t_last_us >= end || h.count == 0 && window_us == 0 {
                    break (h.width, h.height);
                }
            };
            (render_events(&events, width, height), "events")
        }
        other => bail!("snapshot needs a frames or events service, not {other}"),
    };
    write_png(path, &image)?;
    let (w, h) = image.size();
    if json {
        let v = json!({"service": full, "out": path.display().to_string(),
            "width": w, "height": h, "format": what});
        writeln!(out, "{v}")?;
    } else {
        writeln!(out, "wrote {} ({w}x{h}, {what})", path.display())?;
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), 50.0);
        assert_eq!(quantile(&v, 0.99), 99.0);
        assert_eq!(quantile(&[3.0], 0.99), 3.0);
        assert!(quantile(&[], 0.5).is_nan());
    }
}
