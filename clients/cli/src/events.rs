//! `panoptes events info` and `panoptes events convert`: offline work on event files, streaming
//! with bounded memory, with progress on stderr for long files.

use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use panoptes_codec::{Event, Geometry, Summary};
use serde_json::json;

use crate::{EventsCommand, RawFormat, ReprKind};
use panoptes_codec::npy::NpyData;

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
        EventsCommand::Info { file, topic } => info(&Input::new(file, topic), json, out),
        EventsCommand::Convert {
            input,
            output,
            topic,
            format,
            width,
            height,
        } => convert(
            &Input::new(input, topic),
            output,
            *format,
            *width,
            *height,
            json,
            out,
        ),
        EventsCommand::Render {
            input,
            topic,
            repr,
            out: path,
            start_us,
            end_us,
            bins,
            norm,
            tau_us,
            decay,
            decay_param,
            contribution,
            width,
            height,
        } => {
            let params = RenderParams {
                repr: *repr,
                start_us: start_us.unwrap_or(i64::MIN),
                end_us: end_us.unwrap_or(i64::MAX),
                explicit_end: end_us.is_some(),
                bins: *bins,
                norm: panoptes_repr::VoxelNorm::parse(norm).ok_or_else(|| {
                    anyhow::anyhow!("--norm: expected `e2vid` or `tonic`, got `{norm}`")
                })?,
                tau_us: *tau_us,
                accumulator: panoptes_repr::AccumulatorParams {
                    decay: panoptes_repr::accumulator::Decay::parse(decay).ok_or_else(|| {
                        anyhow::anyhow!(
                            "--decay: expected exponential, linear, step or none, got `{decay}`"
                        )
                    })?,
                    decay_param: *decay_param,
                    contribution: *contribution,
                    ..panoptes_repr::AccumulatorParams::default()
                },
            };
            render(
                &Input::new(input, topic),
                path,
                &params,
                *width,
                *height,
                json,
                out,
            )
        }
        EventsCommand::Filter {
            input,
            output,
            topic,
            baf_us,
            format,
            width,
            height,
        } => filter(
            &Input::new(input, topic),
            output,
            *baf_us,
            *format,
            *width,
            *height,
            json,
            out,
        ),
    }
}

/// An input event file and, for MCAP, the EventPacket topic to read.
#[derive(Debug, Clone, Copy)]
struct Input<'a> {
    path: &'a Path,
    topic: Option<&'a str>,
}

impl<'a> Input<'a> {
    fn new(path: &'a Path, topic: &'a Option<String>) -> Input<'a> {
        Input {
            path,
            topic: topic.as_deref(),
        }
    }

    fn display(&self) -> std::path::Display<'a> {
        self.path.display()
    }

    fn is_mcap(&self) -> bool {
        self.path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
    }

    /// Opens the file (an MCAP file through `panoptes-ros2`); `--topic` is refused for the
    /// other formats, which have none.
    fn open(&self) -> anyhow::Result<panoptes_codec::Opened> {
        let opened = if self.is_mcap() {
            panoptes_ros2::read::open_events(self.path, self.topic)
        } else {
            if self.topic.is_some() {
                anyhow::bail!(
                    "--topic: {} is not an MCAP file (only .mcap files have topics)",
                    self.display()
                );
            }
            panoptes_codec::open(self.path)
        };
        opened.with_context(|| format!("opening {}", self.display()))
    }
}

/// The sensor size: `--width`/`--height` when given, else what the file declares.
fn geometry_of(
    input: &Path,
    declared: Option<Geometry>,
    width: Option<u32>,
    height: Option<u32>,
) -> anyhow::Result<Geometry> {
    Ok(match (width, height, declared) {
        (Some(width), Some(height), _) => Geometry { width, height },
        (None, None, Some(g)) => g,
        (w, h, g) => anyhow::bail!(
            "{} does not declare its sensor size completely: pass --width and --height (have {:?})",
            input.display(),
            (w.or(g.map(|g| g.width)), h.or(g.map(|g| g.height)))
        ),
    })
}

/// The sensor of an event file: `--width`/`--height`, else what the file declares.
fn sensor_of(
    input: &Input<'_>,
    width: Option<u32>,
    height: Option<u32>,
) -> anyhow::Result<(Geometry, panoptes_repr::Sensor)> {
    let declared = input.open()?.reader.geometry();
    let g = geometry_of(input.path, declared, width, height)?;
    let sensor = panoptes_repr::Sensor::new(g.width, g.height)
        .map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
    Ok((g, sensor))
}

/// Calls `f` with every batch of events of `input` in file order (bounded memory), with
/// progress output. Batches have any size: the readers lend their own decoded buffers
/// without a copy where they can (RAW, AEDAT4), in batches that stay in cache while `f` uses
/// them. Consumers whose output depends on how the events are split use [`Rechunk`].
fn for_each_chunk(
    input: &Input<'_>,
    label: &'static str,
    mut f: impl FnMut(&[Event]) -> anyhow::Result<()>,
) -> anyhow::Result<panoptes_codec::Opened> {
    let mut opened = input.open()?;
    let mut scratch: Vec<Event> = Vec::new();
    let mut count = 0u64;
    let mut progress = Progress::new(label, opened.file_len);
    loop {
        let batch = opened
            .reader
            .next_batch(&mut scratch)
            .with_context(|| format!("reading {}", input.display()))?;
        if batch.is_empty() {
            break;
        }
        count += batch.len() as u64;
        f(batch)?;
        progress.update(count, opened.bytes_read());
    }
    progress.done();
    Ok(opened)
}

/// Regroups batches of any size into chunks of exactly [`CHUNK`] events (the last one
/// shorter), for consumers whose output depends on the split (writers cut their vectorised
/// runs and packets at call boundaries; the accumulator rebases its time per call): their
/// output then depends on the events alone, not on how a reader batches them.
struct Rechunk {
    buf: Vec<Event>,
}

impl Rechunk {
    fn new() -> Rechunk {
        Rechunk { buf: Vec::new() }
    }

    fn push(
        &mut self,
        mut events: &[Event],
        f: &mut impl FnMut(&[Event]) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        while !events.is_empty() {
            if self.buf.is_empty() && events.len() >= CHUNK {
                f(&events[..CHUNK])?;
                events = &events[CHUNK..];
                continue;
            }
            if self.buf.capacity() == 0 {
                self.buf.reserve_exact(CHUNK);
            }
            let n = (CHUNK - self.buf.len()).min(events.len());
            self.buf.extend_from_slice(&events[..n]);
            events = &events[n..];
            if self.buf.len() == CHUNK {
                f(&self.buf)?;
                self.buf.clear();
            }
        }
        Ok(())
    }

    fn finish(&mut self, f: &mut impl FnMut(&[Event]) -> anyhow::Result<()>) -> anyhow::Result<()> {
        if !self.buf.is_empty() {
            f(&self.buf)?;
            self.buf.clear();
        }
        Ok(())
    }
}

/// [`for_each_chunk`] with `f` called on chunks of exactly [`CHUNK`] events (see [`Rechunk`]).
fn for_each_exact_chunk(
    input: &Input<'_>,
    label: &'static str,
    mut f: impl FnMut(&[Event]) -> anyhow::Result<()>,
) -> anyhow::Result<panoptes_codec::Opened> {
    let mut re = Rechunk::new();
    let opened = for_each_chunk(input, label, |b| re.push(b, &mut f))?;
    re.finish(&mut f)?;
    Ok(opened)
}

/// Worker threads for reading an AEDAT4 file: more than one when more than one CPU is
/// available (the packets' LZ4 decompression is then spread over them).
fn aedat_threads() -> usize {
    std::thread::available_parallelism()
        .map_or(1, usize::from)
        .min(4)
}

/// Counts the bytes read through it (for progress output on the reading thread).
struct CountingRead<R> {
    inner: R,
    n: std::rc::Rc<std::cell::Cell<u64>>,
}

impl<R: std::io::Read> std::io::Read for CountingRead<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.n.set(self.n.get() + n as u64);
        Ok(n)
    }
}

/// Like [`for_each_chunk`], and for an AEDAT4 file with more than one CPU available through
/// [`panoptes_codec::aedat::Aedat4Reader::read_events_parallel`] (same events, order and
/// errors). With `exact_chunks`, `f` gets the same chunks as from [`for_each_chunk`] (events
/// copied into one buffer of `CHUNK`), else any split (one packet's events per call, no copy).
/// Returns the format name and the declared geometry.
fn for_each_batch(
    input: &Input<'_>,
    label: &'static str,
    exact_chunks: bool,
    mut f: impl FnMut(&[Event]) -> anyhow::Result<()>,
) -> anyhow::Result<(&'static str, Option<Geometry>)> {
    let threads = aedat_threads();
    let opened = input.open()?;
    if opened.format != "aedat4" || threads <= 1 {
        drop(opened);
        let opened = if exact_chunks {
            for_each_exact_chunk(input, label, f)?
        } else {
            for_each_chunk(input, label, f)?
        };
        return Ok((opened.format, opened.reader.geometry()));
    }
    let (format, file_len) = (opened.format, opened.file_len);
    drop(opened);
    let bytes_read = std::rc::Rc::new(std::cell::Cell::new(0u64));
    let file =
        std::fs::File::open(input.path).with_context(|| format!("opening {}", input.display()))?;
    let mut reader = panoptes_codec::aedat::Aedat4Reader::new(std::io::BufReader::with_capacity(
        1 << 20,
        CountingRead {
            inner: file,
            n: std::rc::Rc::clone(&bytes_read),
        },
    ))
    .with_context(|| format!("opening {}", input.display()))?;
    let geometry = panoptes_codec::EventReader::geometry(&reader);
    let mut progress = Progress::new(label, file_len);
    let mut count = 0u64;
    let mut failed: Option<anyhow::Error> = None;
    let mut buf: Vec<Event> = Vec::with_capacity(if exact_chunks { CHUNK } else { 0 });
    let mut call = |events: &[Event], failed: &mut Option<anyhow::Error>| {
        if failed.is_none()
            && let Err(e) = f(events)
        {
            *failed = Some(e);
        }
    };
    reader
        .read_events_parallel(threads, |mut events| {
            if failed.is_some() {
                return;
            }
            count += events.len() as u64;
            if !exact_chunks {
                call(events, &mut failed);
            } else {
                while !events.is_empty() {
                    let n = (CHUNK - buf.len()).min(events.len());
                    buf.extend_from_slice(&events[..n]);
                    events = &events[n..];
                    if buf.len() == CHUNK {
                        call(&buf, &mut failed);
                        buf.clear();
                    }
                }
            }
            progress.update(count, bytes_read.get());
        })
        .with_context(|| format!("reading {}", input.display()))?;
    if let Some(e) = failed {
        return Err(e);
    }
    if !buf.is_empty() {
        f(&buf)?;
    }
    progress.done();
    Ok((format, geometry))
}

/// What `panoptes events render` computes.
#[derive(Debug)]
struct RenderParams {
    repr: ReprKind,
    start_us: i64,
    end_us: i64,
    explicit_end: bool,
    bins: u32,
    norm: panoptes_repr::VoxelNorm,
    tau_us: f64,
    accumulator: panoptes_repr::AccumulatorParams,
}

/// The events of `chunk` inside [start, end) (files are time-ordered).
fn in_window(chunk: &[Event], start: i64, end: i64) -> &[Event] {
    let a = chunk.partition_point(|e| e.t < start);
    let b = chunk.partition_point(|e| e.t < end);
    &chunk[a..b.max(a)]
}

fn render(
    input: &Input<'_>,
    path: &Path,
    p: &RenderParams,
    width: Option<u32>,
    height: Option<u32>,
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let (g, sensor) = sensor_of(input, width, height)?;
    let (h, w) = (g.height as usize, g.width as usize);
    let mut n_events = 0u64;
    let mut first_last: Option<(i64, i64)> = None;
    let (shape, array): (Vec<usize>, NpyData) = match p.repr {
        ReprKind::Histogram => {
            let hist = panoptes_repr::Histogram::new(sensor);
            let mut counts = vec![0u32; hist.len()];
            for_each_chunk(input, "rendering", |c| {
                let win = in_window(c, p.start_us, p.end_us);
                n_events += win.len() as u64;
                Ok(hist.add(win, &mut counts)?)
            })?;
            (vec![2, h, w], NpyData::U32(counts))
        }
        ReprKind::Voxel => {
            let mut grid = panoptes_repr::VoxelGrid::new(sensor, p.bins, p.norm)?;
            // Pass 1: the window's first and last event times.
            for_each_chunk(input, "scanning", |c| {
                let win = in_window(c, p.start_us, p.end_us);
                if let (Some(a), Some(b)) = (win.first(), win.last()) {
                    let fl = first_last.get_or_insert((a.t, b.t));
                    fl.1 = b.t;
                }
                Ok(())
            })?;
            let mut values = vec![0f32; grid.len()];
            grid.begin();
            if let Some((t_first, t_last)) = first_last {
                for_each_chunk(input, "rendering", |c| {
                    let win = in_window(c, p.start_us, p.end_us);
                    n_events += win.len() as u64;
                    grid.add(win, t_first, t_last);
                    Ok(())
                })?;
            }
            grid.finish(&mut values)?;
            (vec![p.bins as usize, h, w], NpyData::F32(values))
        }
        ReprKind::Timesurface => {
            let mut ts = panoptes_repr::TimeSurface::new(sensor);
            let mut last_t = None;
            for_each_chunk(input, "rendering", |c| {
                let win = in_window(c, p.start_us, p.end_us);
                n_events += win.len() as u64;
                if let Some(e) = win.last() {
                    last_t = Some(e.t);
                }
                ts.update(win);
                Ok(())
            })?;
            let t_ref = if p.explicit_end {
                p.end_us
            } else {
                last_t.unwrap_or(0)
            };
            let mut values = vec![0f32; ts.len()];
            ts.render(t_ref, p.tau_us, &mut values)?;
            (vec![2, h, w], NpyData::F32(values))
        }
        ReprKind::Accumulator => {
            let mut acc = panoptes_repr::Accumulator::new(sensor, p.accumulator)?;
            // Exact chunks: the accumulator rebases its time per call.
            for_each_exact_chunk(input, "rendering", |c| {
                let win = in_window(c, p.start_us, p.end_us);
                n_events += win.len() as u64;
                acc.accumulate(win);
                Ok(())
            })?;
            let mut values = vec![0f32; acc.len()];
            acc.render(&mut values)?;
            (vec![h, w], NpyData::F32(values))
        }
    };
    panoptes_codec::npy::write(path, &shape, &array)
        .with_context(|| format!("writing {}", path.display()))?;
    let v = json!({"input": input.path, "out": path, "repr": format!("{:?}", p.repr).to_lowercase(),
        "shape": shape, "events": n_events});
    if json {
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "wrote {:?} array of {n_events} events to {}",
            shape,
            path.display()
        )?;
    }
    Ok(0)
}

#[allow(clippy::too_many_arguments)]
fn filter(
    input: &Input<'_>,
    output: &Path,
    baf_us: i64,
    format: RawFormat,
    width: Option<u32>,
    height: Option<u32>,
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let (g, sensor) = sensor_of(input, width, height)?;
    let mut baf = panoptes_repr::BackgroundActivityFilter::new(sensor, baf_us)
        .map_err(|e| anyhow::anyhow!("--baf-us: {e}"))?;
    let mut writer = panoptes_codec::create(output, output_format(format), g)
        .with_context(|| format!("creating {}", output.display()))?;
    // The filter runs on each batch as it is decoded; what it keeps of each CHUNK input
    // events is written in one call (so the output does not depend on the reader's batches).
    let mut kept: Vec<Event> = Vec::new();
    let (mut total, mut n_kept) = (0u64, 0u64);
    let mut in_chunk = 0usize;
    let mut write = |kept: &mut Vec<Event>| {
        n_kept += kept.len() as u64;
        let r = writer
            .write(kept)
            .with_context(|| format!("writing {}", output.display()));
        kept.clear();
        r
    };
    for_each_chunk(input, "filtering", |mut c| {
        total += c.len() as u64;
        while !c.is_empty() {
            let n = (CHUNK - in_chunk).min(c.len());
            baf.filter(&c[..n], &mut kept);
            c = &c[n..];
            in_chunk += n;
            if in_chunk == CHUNK {
                write(&mut kept)?;
                in_chunk = 0;
            }
        }
        Ok(())
    })?;
    if in_chunk > 0 {
        write(&mut kept)?;
    }
    writer
        .finish()
        .with_context(|| format!("finishing {}", output.display()))?;
    let v = json!({"input": input.path, "output": output, "events": total, "kept": n_kept,
        "removed": total - n_kept, "baf_us": baf_us});
    if json {
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "kept {n_kept} of {total} events, wrote {}",
            output.display()
        )?;
    }
    Ok(0)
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

fn info(file: &Input<'_>, json: bool, out: &mut impl Write) -> anyhow::Result<i32> {
    let mut summary = Summary::default();
    let (format, geometry) = for_each_batch(file, "reading", false, |c| {
        summary.add(c);
        Ok(())
    })?;
    // The sums are exact 128-bit integers; JSON numbers have no size limit, but serde_json's
    // Value holds 64 bits only (a damaged file's timestamps overflow that), so the line is
    // written field by field, each value rendered by itself.
    let opt = |v: Option<String>| v.unwrap_or_else(|| "null".to_owned());
    let fields: [(&str, String); 10] = [
        ("format", serde_json::Value::from(format).to_string()),
        ("width", opt(geometry.map(|g| g.width.to_string()))),
        ("height", opt(geometry.map(|g| g.height.to_string()))),
        ("count", summary.count.to_string()),
        ("t_first", opt(summary.t_first.map(|t| t.to_string()))),
        ("t_last", opt(summary.t_last.map(|t| t.to_string()))),
        ("sum_dt", summary.sum_dt.to_string()),
        ("sum_x", summary.sum_x.to_string()),
        ("sum_y", summary.sum_y.to_string()),
        ("on_count", summary.on_count.to_string()),
    ];
    if json {
        let body: Vec<String> = fields.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
        writeln!(out, "{{{}}}", body.join(","))?;
    } else {
        for (k, val) in &fields {
            writeln!(out, "{k:<9} {val}")?;
        }
    }
    Ok(0)
}

fn convert(
    input: &Input<'_>,
    output: &Path,
    format: RawFormat,
    width: Option<u32>,
    height: Option<u32>,
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let declared = input.open()?.reader.geometry();
    let geometry = geometry_of(input.path, declared, width, height)?;
    let mut writer = panoptes_codec::create(output, output_format(format), geometry)
        .with_context(|| format!("creating {}", output.display()))?;
    let mut count = 0u64;
    for_each_batch(input, "converting", true, |c| {
        count += c.len() as u64;
        writer
            .write(c)
            .with_context(|| format!("writing {}", output.display()))
    })?;
    writer
        .finish()
        .with_context(|| format!("finishing {}", output.display()))?;
    let v = json!({"input": input.path, "output": output, "events": count,
        "width": geometry.width, "height": geometry.height});
    if json {
        writeln!(out, "{v}")?;
    } else {
        writeln!(out, "wrote {} events to {}", count, output.display())?;
    }
    Ok(0)
}
