//! `panoptes record SERVICE... OUT.mcap`: any number of services of any stream as ROS 2
//! messages (`panoptes-ros2`) in one MCAP file (the `mcap` crate: chunked, zstd / lz4 / none,
//! with message and chunk indexes and the summary, so players seek).
//!
//! Topics are `/panoptes/<node>/<stream>` (schema encoding `ros2msg`, message encoding `cdr`;
//! which message each stream becomes: `panoptes_ros2::convert`), and
//! `/panoptes/<node>/camera_info` for a lens plugin's calibration. Log time is the receive
//! time, publish time the sample's `t_host_ns` (both host `CLOCK_MONOTONIC` nanoseconds; the
//! file's `panoptes` metadata record gives `CLOCK_REALTIME - CLOCK_MONOTONIC` at the start).
//!
//! Threads: this one (`record-rx`, the caller's) receives every service through one WaitSet
//! and converts each sample into a CDR buffer of its topic's pool; `record-mcap` writes them,
//! and zstd compresses each chunk on `compression_threads` workers. Buffers in flight are
//! bounded (256 MiB): a writer that cannot keep up makes the receiver wait, and the daemon's
//! queues then drop samples, which show as lost (sequence gaps) in the final report. The
//! open chunk is closed at least once a second, so a file cut by SIGKILL reads up to its last
//! second.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use panoptes_client::{
    CameraInfo, Events, Frames, Imu, MuxSource, Raw, RecvError, SubscribeOptions, Subscriber,
    Triggers, ipc, monotonic_ns, subscribe, subscribe_camera_info,
};
use panoptes_proto::Stream;
use panoptes_ros2::Schema;
use panoptes_ros2::convert::{self, EventsEncoder};
use panoptes_ros2::msg::Message as _;
use serde_json::json;

use super::Target;

type Node = panoptes_client::iceoryx2::prelude::Node<ipc::Service>;

/// Chunk compression of an MCAP recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum McapCompression {
    /// zstd (the default).
    #[default]
    Zstd,
    /// LZ4 frames.
    Lz4,
    /// Uncompressed chunks.
    None,
}

impl McapCompression {
    fn to_mcap(self) -> Option<mcap::Compression> {
        match self {
            McapCompression::Zstd => Some(mcap::Compression::Zstd),
            McapCompression::Lz4 => Some(mcap::Compression::Lz4),
            McapCompression::None => None,
        }
    }

    /// The name, as MCAP's chunk records spell it (`""` for none).
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            McapCompression::Zstd => "zstd",
            McapCompression::Lz4 => "lz4",
            McapCompression::None => "none",
        }
    }
}

/// How to record.
#[derive(Debug, Clone)]
pub struct McapOptions {
    /// Chunk compression.
    pub compression: McapCompression,
    /// Compression level (0: the library's default, zstd 3 / lz4 0).
    pub level: u32,
    /// zstd worker threads (0: compress on the writer thread).
    pub threads: u32,
    /// Target uncompressed chunk size, bytes (a larger message is a chunk of its own).
    pub chunk_bytes: u64,
    /// Stop after this long (`None`: until Ctrl-C / SIGTERM).
    pub duration_s: Option<f64>,
    /// How long to wait for each service to appear.
    pub timeout: Duration,
    /// One JSON object per line in the report.
    pub json: bool,
}

/// Most bytes of converted messages waiting for the writer.
const IN_FLIGHT_BYTES: usize = 256 << 20;
/// Samples taken from one service before the others get their turn.
const BURST: usize = 16;
/// The open chunk is closed after this long, so a killed recording loses at most this much.
const CHUNK_MAX_AGE: Duration = Duration::from_secs(1);

/// What to do with one kind of stream.
enum Input {
    Frames(Subscriber<Frames>),
    Events(Subscriber<Events>, EventsEncoder),
    Raw(Subscriber<Raw>),
    Imu(Subscriber<Imu>),
    Triggers(Subscriber<Triggers>),
    /// A lens plugin's calibration: views on the topic's channel, lenses on `lens_channel`.
    CameraInfo(Subscriber<CameraInfo>, usize),
}

impl Input {
    fn mux(&mut self) -> &mut dyn MuxSource {
        match self {
            Input::Frames(s) => s,
            Input::Events(s, _) => s,
            Input::Raw(s) => s,
            Input::Imu(s) => s,
            Input::Triggers(s) => s,
            Input::CameraInfo(s, _) => s,
        }
    }

    fn lost(&self) -> u64 {
        match self {
            Input::Frames(s) => s.lost(),
            Input::Events(s, _) => s.lost(),
            Input::Raw(s) => s.lost(),
            Input::Imu(s) => s.lost(),
            Input::Triggers(s) => s.lost(),
            Input::CameraInfo(s, _) => s.lost(),
        }
    }

    fn restarts(&self) -> u64 {
        match self {
            Input::Frames(s) => s.restarts(),
            Input::Events(s, _) => s.restarts(),
            Input::Raw(s) => s.restarts(),
            Input::Imu(s) => s.restarts(),
            Input::Triggers(s) => s.restarts(),
            Input::CameraInfo(s, _) => s.restarts(),
        }
    }
}

/// One recorded topic and its counters.
struct Topic {
    service: String,
    node: String,
    /// Index of its (first) channel in [`Channels`].
    channel: usize,
    input: Input,
    /// Set once a sample had no ROS 2 message: the topic is dropped, the reason reported.
    skipped: Option<String>,
    source_dropped: u64,
    errors: u64,
    last_error: Option<String>,
    free: Vec<Vec<u8>>,
}

/// The MCAP channels: topic names, services, and what went into each.
#[derive(Default)]
struct Channels {
    names: Vec<(String, String)>,
    stats: Vec<ChannelStats>,
}

#[derive(Default, Clone, Copy)]
struct ChannelStats {
    schema: Option<Schema>,
    messages: u64,
    bytes: u64,
    /// A channel that only exists if its service turns up (a lens plugin's calibration).
    optional: bool,
}

impl Channels {
    fn add(&mut self, topic: String, service: String, optional: bool) -> usize {
        self.names.push((topic, service));
        self.stats.push(ChannelStats {
            optional,
            ..ChannelStats::default()
        });
        self.names.len() - 1
    }
}

/// A converted message on its way to the writer.
struct Outgoing {
    /// The topic whose buffer pool the buffer returns to.
    topic: usize,
    channel: usize,
    schema: Schema,
    log_ns: u64,
    publish_ns: u64,
    data: Vec<u8>,
}

/// Bytes in flight between the threads.
#[derive(Default)]
struct Budget {
    used: Mutex<usize>,
    freed: Condvar,
}

impl Budget {
    /// Waits until `n` more bytes fit (or nothing is in flight), or `stop` is set.
    fn acquire(&self, n: usize, stop: &AtomicBool) {
        let mut used = self
            .used
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        while *used > 0 && *used + n > IN_FLIGHT_BYTES && !stop.load(Ordering::Relaxed) {
            used = self
                .freed
                .wait_timeout(used, Duration::from_millis(100))
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .0;
        }
        *used += n;
    }

    fn release(&self, n: usize) {
        let mut used = self
            .used
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        *used = used.saturating_sub(n);
        self.freed.notify_all();
    }
}

/// Records `targets` into `path` until Ctrl-C / SIGTERM or the duration, then finishes the
/// file and reports per topic what was written and lost.
///
/// # Errors
/// A service that does not appear, an unwritable file, a failed write.
pub fn record(
    node: &Node,
    targets: &[Target],
    path: &Path,
    opts: &McapOptions,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the signal handler")?;
    }
    let mut channels = Channels::default();
    let mut topics = open_topics(node, targets, opts.timeout, &mut channels)?;

    let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let writer = mcap::WriteOptions::new()
        .compression(opts.compression.to_mcap())
        .compression_level(opts.level)
        .compression_threads(opts.threads)
        .chunk_size(Some(opts.chunk_bytes))
        .profile("ros2")
        .library(concat!("panoptes ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::with_capacity(1 << 20, file))
        .with_context(|| format!("starting {}", path.display()))?;
    let names = channels.names.clone();
    let (tx, rx) = sync_channel::<Outgoing>(4096);
    let (back_tx, back_rx) = sync_channel::<(usize, Vec<u8>)>(8192);
    let budget = Arc::new(Budget::default());
    let writer_budget = Arc::clone(&budget);
    let writer_thread = std::thread::Builder::new()
        .name("record-mcap".into())
        .spawn(move || write_loop(writer, &names, &rx, &back_tx, &writer_budget))
        .context("starting the writer thread")?;

    let started = Instant::now();
    let deadline = opts
        .duration_s
        .map(|s| started + Duration::from_secs_f64(s.max(0.0)));
    let mut sender = Sender {
        tx: &tx,
        budget: &budget,
        stop: &stop,
        writer_gone: false,
        channels: &mut channels,
    };
    let received = receive_loop(&mut topics, &mut sender, &back_rx, &stop, deadline);
    drop(tx);
    let written = writer_thread
        .join()
        .map_err(|_| anyhow::anyhow!("the MCAP writer thread panicked"))?;
    let secs = started.elapsed().as_secs_f64();
    received?;
    let summary = written.with_context(|| format!("writing {}", path.display()))?;
    let file_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    report(
        &topics, &channels, path, opts, secs, file_bytes, &summary, out,
    )?;
    Ok(0)
}

fn open_topics(
    node: &Node,
    targets: &[Target],
    timeout: Duration,
    channels: &mut Channels,
) -> anyhow::Result<Vec<Topic>> {
    let options = SubscribeOptions {
        wait_for_service: Some(timeout),
        ..SubscribeOptions::default()
    };
    let mut topics = Vec::new();
    let mut frame_nodes: Vec<&str> = Vec::new();
    for t in targets {
        let input = match t.stream {
            Stream::Frames => Input::Frames(subscribe(node, &t.service, &options)?),
            Stream::Events => {
                Input::Events(subscribe(node, &t.service, &options)?, EventsEncoder::new())
            }
            Stream::Raw => Input::Raw(subscribe(node, &t.service, &options)?),
            Stream::Imu => Input::Imu(subscribe(node, &t.service, &options)?),
            Stream::Triggers => Input::Triggers(subscribe(node, &t.service, &options)?),
        };
        let channel = channels.add(
            format!("/panoptes/{}/{}", t.node, t.stream.as_str()),
            t.service.clone(),
            false,
        );
        topics.push(topic(t.service.clone(), &t.node, channel, input));
        if t.stream == Stream::Frames && !frame_nodes.contains(&t.node.as_str()) {
            frame_nodes.push(&t.node);
        }
    }
    // The calibration of each recorded frames node that is a lens plugin: subscribed without
    // waiting (most nodes have none); history 1 delivers the current one on connection.
    let lazy = SubscribeOptions {
        wait_for_service: None,
        retry_interval: Duration::from_millis(500),
        ..SubscribeOptions::default()
    };
    for n in frame_nodes {
        let service = panoptes_proto::camera_info_service_name(n);
        let sub = subscribe_camera_info(node, n, &lazy)?;
        let views = channels.add(format!("/panoptes/{n}/camera_info"), service.clone(), true);
        let lenses = channels.add(
            format!("/panoptes/{n}/lens/camera_info"),
            service.clone(),
            true,
        );
        topics.push(topic(service, n, views, Input::CameraInfo(sub, lenses)));
    }
    Ok(topics)
}

fn topic(service: String, node: &str, channel: usize, input: Input) -> Topic {
    Topic {
        service,
        node: node.to_owned(),
        channel,
        input,
        skipped: None,
        source_dropped: 0,
        errors: 0,
        last_error: None,
        free: Vec::new(),
    }
}

/// Receives and converts until stopped; the error of a failed receive.
fn receive_loop(
    topics: &mut [Topic],
    sender: &mut Sender<'_>,
    back: &Receiver<(usize, Vec<u8>)>,
    stop: &AtomicBool,
    deadline: Option<Instant>,
) -> anyhow::Result<()> {
    let mut mux = panoptes_client::Mux::new()?;
    loop {
        if stop.load(Ordering::Relaxed) || deadline.is_some_and(|d| Instant::now() >= d) {
            return Ok(());
        }
        while let Ok((i, buf)) = back.try_recv() {
            if let Some(t) = topics.get_mut(i) {
                t.free.push(buf);
            }
        }
        let mut got = false;
        for (i, t) in topics.iter_mut().enumerate() {
            for _ in 0..BURST {
                match poll(t, i, sender) {
                    Ok(true) => got = true,
                    Ok(false) => break,
                    Err(RecvError::Interrupted) => return Ok(()),
                    Err(e) => return Err(e).context(t.service.clone()),
                }
            }
            if sender.writer_gone {
                return Ok(());
            }
        }
        if got {
            continue;
        }
        let wait = deadline.map_or(Duration::from_millis(200), |d| {
            d.saturating_duration_since(Instant::now())
                .min(Duration::from_millis(200))
        });
        let mut sources: Vec<&mut dyn MuxSource> = topics
            .iter_mut()
            .filter(|t| t.skipped.is_none())
            .map(|t| t.input.mux())
            .collect();
        match mux.wait(&mut sources, wait) {
            Ok(_) => {}
            Err(RecvError::Interrupted) => return Ok(()),
            Err(e) => return Err(e.into()),
        }
    }
}

struct Sender<'a> {
    tx: &'a SyncSender<Outgoing>,
    budget: &'a Budget,
    stop: &'a AtomicBool,
    writer_gone: bool,
    channels: &'a mut Channels,
}

impl Sender<'_> {
    /// Counts and sends one message of topic `topic` on `channel`.
    fn emit(
        &mut self,
        topic: usize,
        channel: usize,
        schema: Schema,
        log_ns: u64,
        publish_ns: u64,
        data: Vec<u8>,
    ) {
        let stats = &mut self.channels.stats[channel];
        stats.schema = Some(schema);
        stats.messages += 1;
        stats.bytes += data.len() as u64;
        let n = data.len();
        self.budget.acquire(n, self.stop);
        let msg = Outgoing {
            topic,
            channel,
            schema,
            log_ns,
            publish_ns,
            data,
        };
        if self.tx.send(msg).is_err() {
            self.budget.release(n);
            self.writer_gone = true;
        }
    }
}

/// Takes one sample of topic `t` (index `i`), converts and sends it; whether there was one.
fn poll(t: &mut Topic, i: usize, sender: &mut Sender<'_>) -> Result<bool, RecvError> {
    use panoptes_ros2::schema::{CAMERA_INFO, EVENT_PACKET, IMU};
    if t.skipped.is_some() {
        return Ok(false);
    }
    let log_ns = monotonic_ns();
    let frame_id = t.node.as_str();
    let ch = t.channel;
    let mut buf = t.free.pop().unwrap_or_default();
    let converted: Result<(Schema, u64), panoptes_ros2::ConvertError> = match &mut t.input {
        Input::Frames(s) => {
            let Some(f) = s.try_recv()? else {
                t.free.push(buf);
                return Ok(false);
            };
            let h = *f.header();
            t.source_dropped += h.dropped_before;
            convert::encode_frame(&h, f.data(), frame_id, &mut buf)
                .map(|s| (s, convert::stamp_ns(h.t_host_ns, h.host_ns)))
        }
        Input::Raw(s) => {
            let Some(r) = s.try_recv()? else {
                t.free.push(buf);
                return Ok(false);
            };
            let h = *r.header();
            convert::encode_raw(&h, r.data(), frame_id, &mut buf)
                .map(|s| (s, convert::stamp_ns(h.t_host_ns, h.host_ns)))
        }
        Input::Events(s, enc) => {
            let Some(p) = s.try_recv()? else {
                t.free.push(buf);
                return Ok(false);
            };
            let h = *p.header();
            t.source_dropped += h.dropped_before;
            enc.encode(&h, p.events(), frame_id, &mut buf)
                .map(|()| (EVENT_PACKET, convert::stamp_ns(h.t_host_ns, h.host_ns)))
        }
        Input::Imu(s) => {
            let Some(p) = s.try_recv()? else {
                t.free.push(buf);
                return Ok(false);
            };
            let h = *p.header();
            t.source_dropped += h.dropped_before;
            t.free.push(buf);
            for sample in p.samples() {
                let mut buf = t.free.pop().unwrap_or_default();
                let publish_ns = convert::encode_imu(&h, sample, frame_id, &mut buf);
                sender.emit(i, ch, IMU, log_ns, publish_ns, buf);
            }
            return Ok(true);
        }
        Input::Triggers(s) => {
            let Some(p) = s.try_recv()? else {
                t.free.push(buf);
                return Ok(false);
            };
            let h = *p.header();
            t.source_dropped += h.dropped_before;
            t.free.push(buf);
            let mut rest = p.triggers();
            while !rest.is_empty() {
                let mut buf = t.free.pop().unwrap_or_default();
                let (n, publish_ns) = convert::encode_triggers(&h, rest, frame_id, &mut buf);
                sender.emit(i, ch, EVENT_PACKET, log_ns, publish_ns, buf);
                rest = &rest[n.clamp(1, rest.len())..];
            }
            return Ok(true);
        }
        Input::CameraInfo(s, lens_channel) => {
            let Some(c) = s.try_recv()? else {
                t.free.push(buf);
                return Ok(false);
            };
            t.free.push(buf);
            let stamp_ns = c.header().host_ns;
            let lens_frame = format!("{}_lens", t.node);
            for cal in c.calibrations() {
                let (channel, frame) = if cal.role == panoptes_proto::calibration_role::LENS {
                    (*lens_channel, lens_frame.as_str())
                } else {
                    (ch, frame_id)
                };
                let mut buf = t.free.pop().unwrap_or_default();
                convert::camera_info(cal, stamp_ns, frame).encode(&mut buf);
                sender.emit(i, channel, CAMERA_INFO, log_ns, stamp_ns, buf);
            }
            return Ok(true);
        }
    };
    match converted {
        Ok((schema, publish_ns)) => sender.emit(i, ch, schema, log_ns, publish_ns, buf),
        Err(
            e @ (panoptes_ros2::ConvertError::PixelFormat { .. }
            | panoptes_ros2::ConvertError::RawFormat { .. }),
        ) => {
            // A stream with no ROS 2 message at all: drop the topic, say why at the end.
            t.skipped = Some(e.to_string());
        }
        Err(e) => {
            t.errors += 1;
            t.last_error = Some(format!("{:#}", anyhow::Error::from(e)));
            t.free.push(buf);
        }
    }
    Ok(true)
}

/// The writer thread: channels on first use, messages in arrival order, a chunk closed at
/// least every [`CHUNK_MAX_AGE`]; finishes the file when the receiver hangs up.
fn write_loop(
    mut w: mcap::Writer<BufWriter<File>>,
    topics: &[(String, String)],
    rx: &Receiver<Outgoing>,
    back: &SyncSender<(usize, Vec<u8>)>,
    budget: &Budget,
) -> mcap::McapResult<mcap::Summary> {
    let realtime_offset = realtime_minus_monotonic_ns();
    let mut meta = std::collections::BTreeMap::new();
    meta.insert(
        "realtime_minus_monotonic_ns".to_owned(),
        realtime_offset.to_string(),
    );
    meta.insert(
        "services".to_owned(),
        topics
            .iter()
            .map(|(_, s)| s.as_str())
            .collect::<Vec<_>>()
            .join(","),
    );
    w.write_metadata(&mcap::records::Metadata {
        name: "panoptes".to_owned(),
        metadata: meta,
    })?;
    let mut schemas: HashMap<&'static str, u16> = HashMap::new();
    let mut channels: Vec<Option<(u16, u32)>> = vec![None; topics.len()];
    let mut chunk_since: Option<Instant> = None;
    let result: mcap::McapResult<()> = (|| {
        loop {
            let msg = match rx.recv_timeout(Duration::from_millis(250)) {
                Ok(m) => m,
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                    if chunk_since.is_some_and(|t| t.elapsed() >= CHUNK_MAX_AGE) {
                        w.flush()?;
                        chunk_since = None;
                    }
                    continue;
                }
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
            };
            let (channel, seq) = match channels[msg.channel] {
                Some(c) => c,
                None => {
                    let schema_id = match schemas.get(msg.schema.name) {
                        Some(&id) => id,
                        None => {
                            let id = w.add_schema(
                                msg.schema.name,
                                msg.schema.encoding,
                                msg.schema.definition.as_bytes(),
                            )?;
                            schemas.insert(msg.schema.name, id);
                            id
                        }
                    };
                    let (topic, service) = &topics[msg.channel];
                    let mut md = std::collections::BTreeMap::new();
                    md.insert("panoptes_service".to_owned(), service.clone());
                    let id = w.add_channel(
                        schema_id,
                        topic,
                        panoptes_ros2::schema::MESSAGE_ENCODING,
                        &md,
                    )?;
                    (id, 0)
                }
            };
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: channel,
                    sequence: seq,
                    log_time: msg.log_ns,
                    publish_time: msg.publish_ns,
                },
                &msg.data,
            )?;
            channels[msg.channel] = Some((channel, seq.wrapping_add(1)));
            budget.release(msg.data.len());
            // The receiver may be gone (stopping): the buffer is simply dropped then.
            let _ = back.try_send((msg.topic, msg.data));
            let since = *chunk_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= CHUNK_MAX_AGE {
                w.flush()?;
                chunk_since = None;
            }
        }
        Ok(())
    })();
    // Whatever happened, release the receiver (it may wait for budget) and finish the file.
    budget.release(usize::MAX);
    result?;
    w.finish()
}

/// `CLOCK_REALTIME - CLOCK_MONOTONIC` now, nanoseconds: add it to the file's times for wall
/// clock time.
fn realtime_minus_monotonic_ns() -> i128 {
    let mono = i128::from(monotonic_ns());
    let real = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128);
    real - mono
}

#[allow(clippy::too_many_arguments, reason = "the pieces of one report")]
fn report(
    topics: &[Topic],
    channels: &Channels,
    path: &Path,
    opts: &McapOptions,
    secs: f64,
    file_bytes: u64,
    summary: &mcap::Summary,
    out: &mut impl Write,
) -> anyhow::Result<()> {
    let mut messages = 0;
    let mut bytes = 0;
    for (c, ((name, service), st)) in channels.names.iter().zip(&channels.stats).enumerate() {
        messages += st.messages;
        bytes += st.bytes;
        if st.optional && st.messages == 0 {
            continue;
        }
        // The topic's counters go with its first channel.
        let t = topics.iter().find(|t| t.channel == c);
        let lost = t.map_or(0, |t| t.input.lost());
        let restarts = t.map_or(0, |t| t.input.restarts());
        let source_dropped = t.map_or(0, |t| t.source_dropped);
        let errors = t.map_or(0, |t| t.errors);
        let last_error = t.and_then(|t| t.last_error.as_deref());
        let skipped = t.and_then(|t| t.skipped.as_deref());
        if opts.json {
            let v = json!({"topic": name, "service": service,
                "schema": st.schema.map(|s| s.name), "messages": st.messages, "bytes": st.bytes,
                "lost": lost, "restarts": restarts, "source_dropped": source_dropped,
                "errors": errors, "last_error": last_error, "skipped": skipped});
            writeln!(out, "{v}")?;
        } else if let Some(why) = skipped {
            writeln!(out, "{name}: not recorded: {why}")?;
        } else {
            writeln!(
                out,
                "{name}: {} messages ({}), {:.1} MB, {lost} lost, {source_dropped} dropped at the source, {errors} errors{}",
                st.messages,
                st.schema.map_or("-", |s| s.name),
                st.bytes as f64 / 1e6,
                last_error
                    .map(|e| format!(" (last: {e})"))
                    .unwrap_or_default()
            )?;
        }
    }
    let chunks = summary.chunk_indexes.len();
    if opts.json {
        let v = json!({"out": path, "messages": messages, "bytes": bytes,
            "file_bytes": file_bytes, "chunks": chunks, "seconds": secs,
            "compression": opts.compression.as_str(),
            "mb_per_s": bytes as f64 / 1e6 / secs.max(1e-9)});
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "wrote {messages} messages ({:.1} MB, {:.1} MB/s) to {} ({:.1} MB {}, {chunks} chunks) in {secs:.1} s",
            bytes as f64 / 1e6,
            bytes as f64 / 1e6 / secs.max(1e-9),
            path.display(),
            file_bytes as f64 / 1e6,
            opts.compression.as_str(),
        )?;
    }
    if topics
        .iter()
        .all(|t| t.skipped.is_some() || matches!(t.input, Input::CameraInfo(..)))
    {
        bail!("none of the services has a ROS 2 message");
    }
    Ok(())
}
