//! `panoptes-soak`: runs the real `panoptesd` under a sustained load (issue 10, item 10) and
//! checks that nothing is lost and nothing grows.
//!
//! The daemon runs a simulated event camera at `--rate-mev-s` (20 Mev/s by default), a
//! simulated panoramic camera at `--width` x `--height` and `--fps` (3840x1920 at 30 by
//! default) and plugins on both (a preview downscale, the background-activity filter, a
//! 10 ms time surface and an event histogram). This process subscribes to the raw streams
//! (keeping up: it only checks sequence numbers) and samples the daemon's resident memory
//! (`/proc/<pid>/status`) every second. After `--warmup-s`, the daemon's private resident
//! memory (VmRSS minus RssShmem: heap, stacks, code) may grow by less than `--max-growth-kib`
//! (2 MiB), this process's subscribers may lose nothing (no sequence gaps) and no publisher
//! may fail a loan. The drops the status report counts on the event stream are reported: they
//! belong to the daemon's own plugins when the machine cannot keep up with the load. The shared-memory part is reported too but not held to
//! the limit: it is the sample pools, sized at start, whose pages count as resident the first
//! time a sample lands on them, so it rises towards the pools' fixed size and stops. One JSON
//! summary line on stdout; exit 1 when a check fails.
//!
//! ```text
//! cargo build --release -p panoptes-daemon -p panoptes-tests
//! target/release/panoptes-soak --minutes 10
//! # the full rate on a 2-core machine: a recording played 68.34 x (20 Mev/s) and test frames
//! target/release/panoptes-soak --minutes 10 --test-frames \
//!     --replay ../shared/fixtures/events/moving_edges_evt3.raw --replay-speed 68.34
//! ```

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use clap::Parser;
use panoptes_client::{SubscribeOptions, subscribe_events, subscribe_frames};

/// Soak the daemon: sustained events and 4K frames with plugins; memory and loss checked.
#[derive(Debug, Parser)]
struct Args {
    /// Length of the measured part, minutes (after the warm-up).
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Warm-up before the baseline is taken, seconds.
    #[arg(long, default_value_t = 30.0)]
    warmup_s: f64,
    /// Event rate of the simulated event camera, Mev/s.
    #[arg(long, default_value_t = 20.0)]
    rate_mev_s: f64,
    /// Panoramic frame width.
    #[arg(long, default_value_t = 3840)]
    width: u32,
    /// Panoramic frame height.
    #[arg(long, default_value_t = 1920)]
    height: u32,
    /// Panoramic frame rate.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Largest allowed growth of the daemon's resident memory after the warm-up, KiB.
    #[arg(long, default_value_t = 2048)]
    max_growth_kib: u64,
    /// The daemon binary (default: `panoptesd` next to this program).
    #[arg(long)]
    daemon: Option<PathBuf>,
    /// Play this event recording (looping) instead of simulating events: the replay source
    /// costs far less CPU than the event simulator, so a 2-core machine reaches the full rate.
    #[arg(long)]
    replay: Option<PathBuf>,
    /// Playback speed of `--replay` (the recording's own rate times this is the event rate).
    #[arg(long, default_value_t = 1.0)]
    replay_speed: f64,
    /// Frames from the deterministic test pattern (`test-frames`, RGB8) instead of rendering
    /// the simulated panoramic scene.
    #[arg(long)]
    test_frames: bool,
    /// Print a progress line to stderr every this many seconds (0: never).
    #[arg(long, default_value_t = 10)]
    progress_s: u64,
}

fn config(a: &Args) -> String {
    let frames = if a.test_frames {
        format!(
            "kind = \"test-frames\"\nformat = \"rgb8\"\nwidth = {}\nheight = {}\nfps = {}\n",
            a.width, a.height, a.fps
        )
    } else {
        format!(
            "kind = \"sim-panoramic\"\nwidth = {}\nheight = {}\nfps = {}\n",
            a.width, a.height, a.fps
        )
    };
    let events = match &a.replay {
        // Packets of 1 ms of wall-clock time: `packet_us` is in the recording's time.
        Some(path) => format!(
            "kind = \"replay\"\npath = {:?}\nspeed = {}\nloop = true\npacket_us = {}\n",
            path.display().to_string(),
            a.replay_speed,
            (1000.0 * a.replay_speed).round().clamp(100.0, 1_000_000.0) as u32
        ),
        None => format!(
            "kind = \"sim-events\"\nwidth = 1280\nheight = 720\nrate_mev_s = {}\npacket_us = 1000\n",
            a.rate_mev_s
        ),
    };
    format!(
        r#"# panoptes-soak
[daemon]
status_interval_ms = 500
stats_log_interval_s = 30

[[source]]
name = "pano"
{frames}
[[source]]
name = "dvs"
{events}
[[plugin]]
name = "pano-preview"
kind = "downscale"
input = "pano"
factor = 4

[[plugin]]
name = "dvs-clean"
kind = "baf"
input = "dvs"

[[plugin]]
name = "dvs-ts"
kind = "timesurface"
input = "dvs-clean"
period_us = 10000

[[plugin]]
name = "dvs-hist"
kind = "histogram"
input = "dvs"
period_us = 33333
"#
    )
}

/// Resident memory of `pid` from /proc: (VmRSS, RssAnon, RssShmem) in KiB.
fn rss_kib(pid: u32) -> Option<(u64, u64, u64)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<u64>().ok())
    };
    Some((field("VmRSS:")?, field("RssAnon:")?, field("RssShmem:")?))
}

#[derive(Debug, Default)]
struct Loss {
    received: AtomicU64,
    elements: AtomicU64,
    lost: AtomicU64,
    restarts: AtomicU64,
}

/// Subscribes to `service` on its own thread until `stop`, counting what arrives and what the
/// sequence numbers say is missing.
fn subscriber(
    domain: String,
    service: &'static str,
    events: bool,
    stop: Arc<AtomicBool>,
    loss: Arc<Loss>,
) -> std::thread::JoinHandle<anyhow::Result<()>> {
    std::thread::Builder::new()
        .name(format!("sub-{service}"))
        .spawn(move || {
            let node = panoptes_client::ipc::node_for("panoptes-soak", Some(&domain))?;
            let options = SubscribeOptions {
                wait_for_service: Some(Duration::from_secs(30)),
                ..SubscribeOptions::default()
            };
            let tick = Duration::from_millis(200);
            if events {
                let mut sub = subscribe_events(&node, service, &options)?;
                while !stop.load(Ordering::Relaxed) {
                    if let Some(p) = sub.recv_timeout(tick)? {
                        loss.received.fetch_add(1, Ordering::Relaxed);
                        loss.elements
                            .fetch_add(p.events().len() as u64, Ordering::Relaxed);
                    }
                }
                loss.lost.store(sub.lost(), Ordering::Relaxed);
                loss.restarts.store(sub.restarts(), Ordering::Relaxed);
            } else {
                let mut sub = subscribe_frames(&node, service, &options)?;
                while !stop.load(Ordering::Relaxed) {
                    if sub.recv_timeout(tick)?.is_some() {
                        loss.received.fetch_add(1, Ordering::Relaxed);
                        loss.elements.fetch_add(1, Ordering::Relaxed);
                    }
                }
                loss.lost.store(sub.lost(), Ordering::Relaxed);
                loss.restarts.store(sub.restarts(), Ordering::Relaxed);
            }
            Ok(())
        })
        .expect("spawn subscriber thread")
}

struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.0.id().to_string())
            .status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn median(v: &mut [u64]) -> u64 {
    v.sort_unstable();
    v.get(v.len() / 2).copied().unwrap_or(0)
}

#[expect(clippy::too_many_lines, reason = "one linear script")]
fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let daemon = match &args.daemon {
        Some(p) => p.clone(),
        None => std::env::current_exe()?
            .parent()
            .context("exe dir")?
            .join("panoptesd"),
    };
    let domain =
        std::env::var("PANOPTES_DOMAIN").unwrap_or_else(|_| format!("soak-{}", std::process::id()));
    let dir = std::env::temp_dir().join(format!("panoptes-soak-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let cfg = dir.join("soak.toml");
    std::fs::write(&cfg, config(&args))?;
    let log = std::fs::File::create(dir.join("panoptesd.log"))?;
    let child = Command::new(&daemon)
        .arg("--config")
        .arg(&cfg)
        .env("PANOPTES_DOMAIN", &domain)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting {}", daemon.display()))?;
    let pid = child.id();
    let mut guard = Guard(child);
    let stop = Arc::new(AtomicBool::new(false));
    let (ev_loss, fr_loss) = (Arc::new(Loss::default()), Arc::new(Loss::default()));
    let ev = subscriber(
        domain.clone(),
        "panoptes/dvs/events",
        true,
        stop.clone(),
        ev_loss.clone(),
    );
    let fr = subscriber(
        domain.clone(),
        "panoptes/pano/frames",
        false,
        stop.clone(),
        fr_loss.clone(),
    );

    let start = Instant::now();
    let warmup = Duration::from_secs_f64(args.warmup_s);
    let total = warmup + Duration::from_secs_f64(args.minutes * 60.0);
    let mut samples: Vec<(f64, u64, u64, u64)> = Vec::new();
    let mut base_received = None;
    let mut last_progress = Instant::now();
    while start.elapsed() < total {
        std::thread::sleep(Duration::from_secs(1));
        if let Ok(Some(status)) = guard.0.try_wait() {
            bail!(
                "panoptesd exited with {status}; log in {}",
                dir.join("panoptesd.log").display()
            );
        }
        let t = start.elapsed().as_secs_f64();
        if let Some((rss, anon, shmem)) = rss_kib(pid) {
            samples.push((t, rss, anon, shmem));
        }
        if start.elapsed() >= warmup && base_received.is_none() {
            base_received = Some((
                ev_loss.elements.load(Ordering::Relaxed),
                fr_loss.received.load(Ordering::Relaxed),
                Instant::now(),
            ));
        }
        if args.progress_s > 0 && last_progress.elapsed() >= Duration::from_secs(args.progress_s) {
            last_progress = Instant::now();
            let (_, rss, anon, shmem) = samples.last().copied().unwrap_or_default();
            eprintln!(
                "soak {t:.0}/{:.0} s: rss {rss} KiB (anon {anon}, shmem {shmem}), {} events, \
                 {} frames",
                total.as_secs_f64(),
                ev_loss.elements.load(Ordering::Relaxed),
                fr_loss.received.load(Ordering::Relaxed)
            );
        }
    }
    // The status report's view of the raw streams (drops are exact for events).
    let node = panoptes_client::ipc::node_for("panoptes-soak-status", Some(&domain))?;
    let report = panoptes_client::fetch_status(&node, Duration::from_secs(5))?;
    stop.store(true, Ordering::Relaxed);
    ev.join()
        .map_err(|_| anyhow::anyhow!("events subscriber panicked"))??;
    fr.join()
        .map_err(|_| anyhow::anyhow!("frames subscriber panicked"))??;
    let (ev_base, fr_base, t_base) = base_received.context("no measured part")?;
    let measured_s = t_base.elapsed().as_secs_f64();
    let ev_rate = (ev_loss.elements.load(Ordering::Relaxed) - ev_base) as f64 / measured_s;
    let fr_rate = (fr_loss.received.load(Ordering::Relaxed) - fr_base) as f64 / measured_s;

    let after: Vec<&(f64, u64, u64, u64)> =
        samples.iter().filter(|s| s.0 >= args.warmup_s).collect();
    let n = after.len();
    let k = (n / 5).clamp(1, 10);
    // Private memory: VmRSS - RssShmem.
    let private = |s: &&(f64, u64, u64, u64)| s.1.saturating_sub(s.3);
    let mut first: Vec<u64> = after.iter().take(k).map(private).collect();
    let mut last: Vec<u64> = after.iter().rev().take(k).map(private).collect();
    let baseline = median(&mut first);
    let end = median(&mut last);
    let peak = after.iter().map(private).max().unwrap_or(0);
    let growth_kib = end.saturating_sub(baseline);
    let shmem_start = after.first().map_or(0, |s| s.3);
    let shmem_end = after.last().map_or(0, |s| s.3);
    let mut drops = 0u64;
    let mut loan_failures = 0u64;
    for node in report.sources.iter().chain(&report.plugins) {
        for s in &node.streams {
            if s.service == "panoptes/dvs/events" {
                drops += s.drops.unwrap_or(0);
            }
            loan_failures += s.loan_failures;
        }
    }
    let failures = [
        (
            growth_kib >= args.max_growth_kib,
            "private resident memory grew",
        ),
        (ev_loss.lost.load(Ordering::Relaxed) > 0, "events lost"),
        (fr_loss.lost.load(Ordering::Relaxed) > 0, "frames lost"),
        (loan_failures > 0, "a publisher could not loan a sample"),
        (
            ev_loss.restarts.load(Ordering::Relaxed) + fr_loss.restarts.load(Ordering::Relaxed) > 0,
            "a publisher restarted",
        ),
    ];
    let failed: Vec<&str> = failures.iter().filter(|f| f.0).map(|f| f.1).collect();
    println!(
        "{}",
        serde_json::json!({
            "measured_s": measured_s,
            "warmup_s": args.warmup_s,
            "rate_mev_s_configured": if args.replay.is_some() { serde_json::Value::Null } else { args.rate_mev_s.into() },
            "events_from": args.replay.as_ref().map_or_else(|| "sim-events".to_owned(), |p| format!("replay x{} of {}", args.replay_speed, p.display())),
            "frames_from": if args.test_frames { "test-frames" } else { "sim-panoramic" },
            "events_per_s": ev_rate,
            "frames_per_s": fr_rate,
            "frame": format!("{}x{}", args.width, args.height),
            "events_received": ev_loss.elements.load(Ordering::Relaxed),
            "frames_received": fr_loss.received.load(Ordering::Relaxed),
            "events_lost": ev_loss.lost.load(Ordering::Relaxed),
            "frames_lost": fr_loss.lost.load(Ordering::Relaxed),
            "status_event_drops_all_subscribers": drops,
            "loan_failures": loan_failures,
            "private_rss_baseline_kib": baseline,
            "private_rss_end_kib": end,
            "private_rss_peak_kib": peak,
            "private_rss_growth_kib": growth_kib,
            "shmem_rss_start_kib": shmem_start,
            "shmem_rss_end_kib": shmem_end,
            "rss_samples": n,
            "ok": failed.is_empty(),
            "failed": failed,
        })
    );
    drop(guard);
    let _ = std::fs::remove_dir_all(&dir);
    if !failed.is_empty() {
        bail!("soak failed: {}", failed.join(", "));
    }
    Ok(())
}
