//! `panoptes view --foxglove [--listen ADDR] SERVICE... | --all`: the live streams served over
//! the Foxglove WebSocket protocol (`foxglove.websocket.v1`), as the same ROS 2 messages the
//! MCAP recorder writes (schema encoding `ros2msg`, message encoding `cdr`, topics
//! `/panoptes/<node>/<stream>`), for Foxglove's Image, 3D and raw-message panels.
//!
//! - [`protocol`]: the protocol's messages and the Message Data frame;
//! - [`hub`]: channels, clients, and each client's bounded queue (a slow client's messages are
//!   dropped and counted, nothing waits for it);
//! - [`server`]: the accept thread and one thread per connection;
//! - [`streams`]: one thread per service (subscriber, conversion, fan-out);
//! - [`downscale`], [`event_image`]: the link-saving options.
//!
//! Threads: `main` (signals, stats log every `--stats-interval-s`, `--all` rescan),
//! `view-accept`, `view-client-<n>` per connection, `view-<node>-<stream>` per service.

pub mod downscale;
pub mod event_image;
pub mod hub;
pub mod protocol;
pub mod server;
pub mod streams;

use std::io::Write;
use std::net::{SocketAddr, TcpListener, ToSocketAddrs};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use panoptes_proto::Stream;
use serde_json::{Value, json};

use hub::{Client, Hub, QueueLimits};
use server::{Server, ServerMeta};
use streams::StreamOptions;

/// `panoptes view` options.
#[derive(Debug, Clone, clap::Args)]
pub struct ViewArgs {
    /// Serve the streams over the Foxglove WebSocket protocol (open the printed ws:// URL in
    /// Foxglove: "Open connection", "Foxglove WebSocket").
    #[arg(long)]
    pub foxglove: bool,
    /// Address and port to listen on. The default is loopback only; any other address lets
    /// whoever reaches it see the streams (a warning says so).
    #[arg(long, default_value = "127.0.0.1:8765", value_name = "ADDR:PORT")]
    pub listen: String,
    /// Services to show: `panoptes/<node>/<stream>` or `<node>/<stream>` (frames, events, raw,
    /// imu).
    #[arg(required_unless_present = "all", conflicts_with = "all")]
    pub services: Vec<String>,
    /// Show every frames, events, raw and imu service of the domain, including those that
    /// appear later.
    #[arg(long)]
    pub all: bool,
    /// Shrink frames by this factor (box filter: each pixel the mean of an N x N block).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub downscale: u32,
    /// Send 8-bit frames as JPEG (`sensor_msgs/msg/CompressedImage`) of this quality (1..=100);
    /// 16-bit and float frames stay `Image`.
    #[arg(long, value_name = "QUALITY", value_parser = clap::value_parser!(u8).range(1..=100))]
    pub jpeg: Option<u8>,
    /// Also render each events stream as a `mono8` image this many times a second, on the
    /// channel `/panoptes/<node>/events/image` (grey: no event, white: ON, black: OFF).
    #[arg(long, value_name = "HZ")]
    pub event_image_hz: Option<f64>,
    /// At most this many messages a second per channel: frames beyond it are skipped, the
    /// event packets of each period go out as one packet (no event is left out).
    #[arg(long, value_name = "HZ")]
    pub max_hz: Option<f64>,
    /// Per-client queue, MiB: what does not fit is dropped for that client and counted.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..=65536))]
    pub queue_mib: u32,
    /// How often per-client rates and drops are logged (and printed with `--json`), seconds.
    #[arg(long, default_value_t = 5.0, value_name = "S")]
    pub stats_interval_s: f64,
    /// Stop after this many seconds (default: until Ctrl-C / SIGTERM).
    #[arg(long, value_name = "S")]
    pub duration_s: Option<f64>,
}

/// Messages a client's queue holds at most (besides the byte limit).
const QUEUE_MESSAGES: usize = 256;

/// How often `--all` looks for new services.
const RESCAN: Duration = Duration::from_secs(2);

/// Writes the `--json` lines (one JSON object per line on stdout), from any thread.
#[derive(Debug)]
pub struct Reporter {
    json: bool,
}

impl Reporter {
    /// Prints `v` as one line when `--json` is on.
    pub fn json_line(&self, v: &Value) {
        if self.json {
            Self::print(&v.to_string());
        }
    }

    /// Prints `v` with `--json`, `human` otherwise.
    pub fn line(&self, v: &Value, human: &str) {
        Self::print(&if self.json {
            v.to_string()
        } else {
            human.to_owned()
        });
    }

    fn print(line: &str) {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "{line}");
        let _ = out.flush();
    }
}

fn subscriptions_json(client: &Client) -> Value {
    Value::Array(
        client
            .subscription_stats()
            .into_iter()
            .map(|s| {
                json!({"topic": s.topic, "subscription": s.subscription_id,
                    "queued": s.queued, "dropped": s.dropped})
            })
            .collect(),
    )
}

/// The `client_closed` line of a client that went away (called by its thread before it leaves
/// the hub).
pub fn report_client_closed(reporter: &Reporter, client: &Client, reason: &str) {
    let s = &client.stats;
    reporter.json_line(&json!({
        "event": "client_closed",
        "client": client.id,
        "addr": client.addr.to_string(),
        "reason": reason,
        "sent_messages": s.sent_messages.load(Ordering::Relaxed),
        "sent_bytes": s.sent_bytes.load(Ordering::Relaxed),
        "dropped_messages": s.dropped_messages.load(Ordering::Relaxed),
        "dropped_bytes": s.dropped_bytes.load(Ordering::Relaxed),
        "subscriptions": subscriptions_json(client),
    }));
}

fn positive_hz(name: &str, v: Option<f64>) -> anyhow::Result<Option<f64>> {
    match v {
        Some(hz) if !(hz.is_finite() && hz > 0.0) => bail!("{name} must be a positive number"),
        v => Ok(v),
    }
}

fn listen_addr(text: &str) -> anyhow::Result<SocketAddr> {
    text.to_socket_addrs()
        .with_context(|| format!("--listen {text}: not an address:port"))?
        .next()
        .with_context(|| format!("--listen {text}: the name has no address"))
}

/// The services of `--all` now: every frames, events, raw and imu service.
fn discover(node: &super::commands::Node) -> anyhow::Result<Vec<(String, String, Stream)>> {
    Ok(panoptes_client::list_services(node)?
        .into_iter()
        .filter(|s| s.stream != Stream::Triggers)
        .map(|s| (s.service, s.node, s.stream))
        .collect())
}

/// Runs `panoptes view`; the exit code.
///
/// # Errors
/// Bad options, an address that cannot be listened on, an invalid service name.
pub fn run(node: &super::commands::Node, args: &ViewArgs, json: bool) -> anyhow::Result<i32> {
    if !args.foxglove {
        bail!("choose how to view: --foxglove (the Foxglove WebSocket protocol)");
    }
    let options = StreamOptions {
        downscale: args.downscale as usize,
        jpeg: args.jpeg,
        event_image_hz: positive_hz("--event-image-hz", args.event_image_hz)?,
        max_hz: positive_hz("--max-hz", args.max_hz)?,
    };
    if !(args.stats_interval_s.is_finite() && args.stats_interval_s > 0.0) {
        bail!("--stats-interval-s must be a positive number");
    }
    let mut services: Vec<(String, String, Stream)> = Vec::new();
    for s in &args.services {
        let (full, stream) = panoptes_client::resolve_service_name(s)?;
        let (node_name, _) = panoptes_proto::parse_service_name(&full)
            .with_context(|| format!("{s}: not a panoptes service name"))?;
        let node_name = node_name.to_owned();
        if stream == Stream::Triggers {
            bail!("{full}: triggers are not shown by the live view");
        }
        if !services.iter().any(|(f, ..)| *f == full) {
            services.push((full, node_name, stream));
        }
    }
    if args.all {
        services = discover(node)?;
    }

    let addr = listen_addr(&args.listen)?;
    let listener = TcpListener::bind(addr).with_context(|| format!("listening on {addr}"))?;
    let local = listener.local_addr().context("the listening address")?;
    if !local.ip().is_loopback() {
        tracing::warn!(
            %local,
            "listening on a non-loopback address: anyone who can reach it sees the streams"
        );
    }

    // Ctrl-C / SIGTERM stop the server cleanly.
    let signalled = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&signalled))
            .context("installing the signal handler")?;
    }
    let stop = Arc::new(AtomicBool::new(false));
    let hub = Arc::new(Hub::new(QueueLimits {
        max_bytes: args.queue_mib as usize * (1 << 20),
        max_messages: QUEUE_MESSAGES,
    }));
    let reporter = Arc::new(Reporter { json });
    let meta = ServerMeta {
        name: format!("panoptes {}", env!("CARGO_PKG_VERSION")),
        session_id: format!("{}-{}", std::process::id(), streams::wall_ns()),
        metadata: vec![(
            "domain",
            panoptes_client::ipc::domain().unwrap_or_else(|| "default".into()),
        )],
        reporter: Arc::clone(&reporter),
    };
    let server = Server::start(listener, Arc::clone(&hub), meta, Arc::clone(&stop))
        .context("starting the WebSocket server")?;

    let mut threads: Vec<(String, JoinHandle<()>)> = Vec::new();
    let start_streams = |list: &[(String, String, Stream)],
                         threads: &mut Vec<(String, JoinHandle<()>)>|
     -> anyhow::Result<()> {
        for (service, node_name, stream) in list {
            if threads.iter().any(|(s, _)| s == service) {
                continue;
            }
            let t = streams::spawn(
                service.clone(),
                node_name.clone(),
                *stream,
                Arc::clone(&hub),
                options,
                Arc::clone(&stop),
            )
            .with_context(|| format!("starting the thread of {service}"))?;
            tracing::info!(%service, "viewing");
            threads.push((service.clone(), t));
        }
        Ok(())
    };
    start_streams(&services, &mut threads)?;

    // Bound to every interface: this machine reaches it on loopback (others by its address).
    let url = if local.ip().is_unspecified() {
        format!("ws://localhost:{}", local.port())
    } else {
        format!("ws://{local}")
    };
    reporter.line(
        &json!({"event": "listening", "url": url,
            "services": services.iter().map(|s| &s.0).collect::<Vec<_>>()}),
        &format!(
            "Foxglove live view: open {url} in Foxglove (Open connection > Foxglove WebSocket); \
             {} service(s){}; Ctrl-C stops",
            services.len(),
            if args.all {
                ", more as they appear"
            } else {
                ""
            }
        ),
    );

    let started = Instant::now();
    let deadline = args
        .duration_s
        .map(|s| started + Duration::from_secs_f64(s.max(0.0)));
    let interval = Duration::from_secs_f64(args.stats_interval_s);
    let mut stats = StatsLog::default();
    let mut next_stats = started + interval;
    let mut next_scan = started + RESCAN;
    while !signalled.load(Ordering::Relaxed) && deadline.is_none_or(|d| Instant::now() < d) {
        std::thread::sleep(Duration::from_millis(20));
        let now = Instant::now();
        if now >= next_stats {
            stats.log(&hub, &reporter);
            next_stats = now + interval;
        }
        if args.all && now >= next_scan {
            match discover(node) {
                Ok(found) => start_streams(&found, &mut threads)?,
                Err(e) => tracing::warn!("listing services: {e:#}"),
            }
            next_scan = now + RESCAN;
        }
    }
    stop.store(true, Ordering::Relaxed);
    server.stop();
    for (service, t) in threads {
        if t.join().is_err() {
            tracing::error!(%service, "stream thread panicked");
        }
    }
    reporter.json_line(&json!({"event": "stopped", "seconds": started.elapsed().as_secs_f64()}));
    Ok(0)
}

/// The periodic per-client rates and drops.
#[derive(Debug, Default)]
struct StatsLog {
    /// Per client id: (time, sent messages, sent bytes, dropped messages) at the last log.
    last: Vec<(u64, Instant, u64, u64, u64)>,
    /// When the last log was.
    last_log: Option<Instant>,
}

impl StatsLog {
    fn log(&mut self, hub: &Hub, reporter: &Reporter) {
        let now = Instant::now();
        let clients = hub.clients();
        self.last
            .retain(|(id, ..)| clients.iter().any(|c| c.id == *id));
        for c in &clients {
            let s = &c.stats;
            let (sent, bytes, dropped) = (
                s.sent_messages.load(Ordering::Relaxed),
                s.sent_bytes.load(Ordering::Relaxed),
                s.dropped_messages.load(Ordering::Relaxed),
            );
            let (dt, dsent, dbytes, ddropped) =
                match self.last.iter_mut().find(|(id, ..)| *id == c.id) {
                    Some(entry) => {
                        let d = (
                            now.duration_since(entry.1).as_secs_f64(),
                            sent - entry.2,
                            bytes - entry.3,
                            dropped - entry.4,
                        );
                        *entry = (c.id, now, sent, bytes, dropped);
                        d
                    }
                    None => {
                        // Connected since the last log: its counters started at 0 then.
                        self.last.push((c.id, now, sent, bytes, dropped));
                        let since = self
                            .last_log
                            .map_or(0.0, |t| now.duration_since(t).as_secs_f64());
                        (since, sent, bytes, dropped)
                    }
                };
            let dt = dt.max(1e-9);
            let (rate, mb_s, drop_rate) = (
                dsent as f64 / dt,
                dbytes as f64 / dt / 1e6,
                ddropped as f64 / dt,
            );
            tracing::info!(
                addr = %c.addr,
                client = c.id,
                "{rate:.1} msg/s, {mb_s:.2} MB/s, {drop_rate:.1} dropped/s \
                 (total: {sent} sent, {dropped} dropped; {} queued)",
                c.queued_messages()
            );
            reporter.json_line(&json!({
                "event": "client_stats",
                "client": c.id,
                "addr": c.addr.to_string(),
                "interval_s": dt,
                "rate_hz": rate,
                "mb_per_s": mb_s,
                "drop_rate_hz": drop_rate,
                "sent_messages": sent,
                "sent_bytes": bytes,
                "dropped_messages": dropped,
                "queued": c.queued_messages(),
                "subscriptions": subscriptions_json(c),
            }));
        }
        self.last_log = Some(now);
    }
}
