//! `panoptes events info` and `panoptes events convert`: offline work on event files, streaming
//! with bounded memory, with progress on stderr for long files.

use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use panoptes_codec::{Event, Geometry, Summary};
use serde_json::json;

use crate::{EventsCommand, RawFormat};

fn output_format(format: RawFormat) -> panoptes_codec::OutputFormat {
    match format {
        RawFormat::Evt2 => panoptes_codec::OutputFormat::Evt2,
        RawFormat::Evt21 => panoptes_codec::OutputFormat::Evt21,
        RawFormat::Evt3 => panoptes_codec::OutputFormat::Evt3,
    }
}

/// `panoptes record`: writes every received packet to `path` as it arrives (bounded memory),
/// until Ctrl-C / SIGTERM or `duration_s`, then finishes the file cleanly and reports what it
/// wrote and what it lost.
///
/// # Errors
/// No such service, a non-events service, an unwritable file.
#[allow(clippy::too_many_arguments, reason = "one argument per CLI option")]
pub fn record(
    node: &panoptes_client::iceoryx2::node::Node<panoptes_client::ipc::Service>,
    service: &str,
    path: &Path,
    duration_s: Option<f64>,
    format: RawFormat,
    json: bool,
    timeout: Duration,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    use panoptes_client::{RecvError, SubscribeOptions, subscribe_events};
    // Ctrl-C / SIGTERM end the recording cleanly: the file is finished, not cut off.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))
            .context("installing the signal handler")?;
    }
    let stopping = || stop.load(std::sync::atomic::Ordering::Relaxed);
    let options = SubscribeOptions {
        wait_for_service: Some(timeout),
        ..SubscribeOptions::default()
    };
    let mut sub = subscribe_events(node, service, &options)?;
    // The first packet gives the sensor size the file header needs.
    let first = match sub.recv_timeout(timeout) {
        Ok(Some(p)) => p,
        Ok(None) if stopping() => return Ok(130),
        Ok(None) => anyhow::bail!("no events on {service} within {timeout:?}"),
        Err(RecvError::Interrupted) => return Ok(130),
        Err(e) => return Err(e.into()),
    };
    let geometry = Geometry {
        width: first.header().width,
        height: first.header().height,
    };
    let mut writer = panoptes_codec::create(path, output_format(format), geometry)
        .with_context(|| format!("creating {}", path.display()))?;
    let started = Instant::now();
    let deadline = duration_s.map(|s| started + Duration::from_secs_f64(s.max(0.0)));
    let (mut events, mut packets) = (first.events().len() as u64, 1u64);
    writer.write(first.events())?;
    let mut dropped_by_source = first.header().dropped_before;
    drop(first);
    let mut progress = Progress::new("recording", 0);
    loop {
        let wait = deadline.map_or(Duration::from_millis(200), |d| {
            d.saturating_duration_since(Instant::now())
                .min(Duration::from_millis(200))
        });
        if stopping() || deadline.is_some_and(|d| Instant::now() >= d) {
            break;
        }
        match sub.recv_timeout(wait) {
            Ok(Some(p)) => {
                writer
                    .write(p.events())
                    .with_context(|| format!("writing {}", path.display()))?;
                events += p.events().len() as u64;
                packets += 1;
                dropped_by_source += p.header().dropped_before;
            }
            Ok(None) => {}
            // Ctrl-C / SIGTERM: finish the file below.
            Err(RecvError::Interrupted) => break,
            Err(e) => return Err(e.into()),
        }
        progress.update(events, 0);
    }
    writer
        .finish()
        .with_context(|| format!("finishing {}", path.display()))?;
    progress.done();
    let lost_packets = sub.lost();
    let secs = started.elapsed().as_secs_f64();
    let v = json!({"service": service, "out": path, "packets": packets, "events": events,
        "lost_packets": lost_packets, "source_dropped_events": dropped_by_source,
        "seconds": secs, "width": geometry.width, "height": geometry.height});
    if json {
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "wrote {events} events in {packets} packets to {} in {secs:.1} s ({lost_packets} packets lost, {dropped_by_source} events dropped at the source)",
            path.display()
        )?;
    }
    Ok(0)
}

/// Events read per chunk: bounded memory whatever the file size.
const CHUNK: usize = 1 << 20;

/// Runs an `events` subcommand; the exit code on success.
///
/// # Errors
/// Unreadable or corrupt input, unwritable output.
pub fn run(command: &EventsCommand, json: bool, out: &mut impl Write) -> anyhow::Result<i32> {
    match command {
        EventsCommand::Info { file } => info(file, json, out),
        EventsCommand::Convert {
            input,
            output,
            format,
            width,
            height,
        } => convert(input, output, *format, *width, *height, json, out),
    }
}

/// Progress on stderr at most twice a second, only for runs long enough to need it.
struct Progress {
    label: &'static str,
    started: Instant,
    last: Instant,
    total_bytes: u64,
}

impl Progress {
    fn new(label: &'static str, total_bytes: u64) -> Progress {
        let now = Instant::now();
        Progress {
            label,
            started: now,
            last: now,
            total_bytes,
        }
    }

    fn update(&mut self, events: u64, bytes: u64) {
        let now = Instant::now();
        if now.duration_since(self.last) < Duration::from_millis(500)
            || now.duration_since(self.started) < Duration::from_secs(1)
        {
            return;
        }
        self.last = now;
        let rate = events as f64 / now.duration_since(self.started).as_secs_f64() / 1e6;
        if self.total_bytes > 0 {
            let pct = 100.0 * bytes as f64 / self.total_bytes as f64;
            eprint!(
                "\r{}: {pct:5.1} %, {events} events, {rate:.1} Mev/s   ",
                self.label
            );
        } else {
            eprint!("\r{}: {events} events, {rate:.1} Mev/s   ", self.label);
        }
    }

    fn done(&self) {
        if self.last != self.started {
            eprintln!();
        }
    }
}

fn info(file: &Path, json: bool, out: &mut impl Write) -> anyhow::Result<i32> {
    let mut opened =
        panoptes_codec::open(file).with_context(|| format!("opening {}", file.display()))?;
    let mut summary = Summary::default();
    let mut buf: Vec<Event> = Vec::with_capacity(CHUNK);
    let mut progress = Progress::new("reading", opened.file_len);
    loop {
        buf.clear();
        let n = opened
            .reader
            .read(&mut buf, CHUNK)
            .with_context(|| format!("reading {}", file.display()))?;
        if n == 0 {
            break;
        }
        summary.add(&buf);
        progress.update(summary.count, opened.bytes_read());
    }
    progress.done();
    let geometry = opened.reader.geometry();
    let v = json!({
        "format": opened.format,
        "width": geometry.map(|g| g.width),
        "height": geometry.map(|g| g.height),
        "count": summary.count,
        "t_first": summary.t_first,
        "t_last": summary.t_last,
        "sum_dt": summary.sum_dt,
        "sum_x": summary.sum_x,
        "sum_y": summary.sum_y,
        "on_count": summary.on_count,
    });
    if json {
        writeln!(out, "{v}")?;
    } else {
        for (k, val) in v.as_object().into_iter().flatten() {
            writeln!(out, "{k:<9} {val}")?;
        }
    }
    Ok(0)
}

fn convert(
    input: &Path,
    output: &Path,
    format: RawFormat,
    width: Option<u32>,
    height: Option<u32>,
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let mut opened =
        panoptes_codec::open(input).with_context(|| format!("opening {}", input.display()))?;
    let geometry = match (width, height, opened.reader.geometry()) {
        (Some(width), Some(height), _) => Geometry { width, height },
        (None, None, Some(g)) => g,
        (w, h, g) => anyhow::bail!(
            "{} does not declare its sensor size completely: pass --width and --height (have {:?})",
            input.display(),
            (w.or(g.map(|g| g.width)), h.or(g.map(|g| g.height)))
        ),
    };
    let mut writer = panoptes_codec::create(output, output_format(format), geometry)
        .with_context(|| format!("creating {}", output.display()))?;
    let mut buf: Vec<Event> = Vec::with_capacity(CHUNK);
    let mut count = 0u64;
    let mut progress = Progress::new("converting", opened.file_len);
    loop {
        buf.clear();
        let n = opened
            .reader
            .read(&mut buf, CHUNK)
            .with_context(|| format!("reading {}", input.display()))?;
        if n == 0 {
            break;
        }
        writer
            .write(&buf)
            .with_context(|| format!("writing {}", output.display()))?;
        count += n as u64;
        progress.update(count, opened.bytes_read());
    }
    writer
        .finish()
        .with_context(|| format!("finishing {}", output.display()))?;
    progress.done();
    let v = json!({"input": input, "output": output, "events": count,
        "width": geometry.width, "height": geometry.height});
    if json {
        writeln!(out, "{v}")?;
    } else {
        writeln!(out, "wrote {} events to {}", count, output.display())?;
    }
    Ok(0)
}
