//! The load of `config/examples/obstacle-avoidance.toml` on this machine, with and without its
//! `sched` keys: how late the obstacle-avoidance subscriber gets its event packets while the
//! same daemon stitches 4K dual-fisheye frames and composes a 4-camera bird's-eye view.
//!
//! `panoptesd` runs that configuration in its own process and domain: the EVK4 source over its
//! USB emulator (serving, in a loop, a recording of the simulated `sim-events` scene whose own
//! rate is RATE Mev/s, written once to `target/`; `--fixture`: `moving_edges_evt3.raw` sped
//! up to RATE), its
//! background-activity filter and time surface, the simulated 3840x1920 dual-fisheye camera at
//! 30 fps with its stitch, and four simulated surround cameras with their BEV. This process is
//! the obstacle-avoidance subscriber: it subscribes to `panoptes/evk4/events` (at
//! `fifo:49` when the configuration has its `sched` keys, as the example's comments say;
//! `--sub-sched POLICY` for another) and,
//! for each packet, takes `CLOCK_MONOTONIC` right after the receive and subtracts the header's
//! `arrival_ns` (when the USB transfer that brought its events completed). Lost events are the
//! sequence gaps, the `dropped_before` of the headers, the publisher's drops and the source's
//! own drops. A second thread reads the daemon's status once a second for the frame rates,
//! drops and input losses of the stitch and the BEV over the same interval.
//!
//! `cargo bench -p panoptes-daemon --bench obstacle_latency -- [--events N] [--rate MEV_S]
//! [--mode sched|plain|both] [--sub-sched POLICY] [--fixture] [--print-config]` (defaults 100 M events at 10 Mev/s, both modes, `plain` first:
//! the example with every `sched` key and `lock_memory` removed). Results in
//! `target/bench-obstacle-latency.json`. Debug builds and `--test` run 2 M events per mode, as
//! a smoke test.

use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use panoptes_client::{NodeStatus, StatusReport, SubscribeOptions, monotonic_ns};
use panoptes_codec::evt::Evt3Decoder;
use panoptes_drivers::evk4::emulator::Recording;

/// Packets received before this much time has passed since the daemon was ready (its first
/// status report) are not measured.
const WARM_UP: Duration = Duration::from_secs(2);

fn workspace() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn fixtures() -> std::path::PathBuf {
    std::env::var_os("PANOPTES_FIXTURES")
        .map_or_else(|| workspace().join("../shared/fixtures"), Into::into)
}

/// Events per second of sensor time the recording holds.
fn recording_rate(path: &std::path::Path) -> anyhow::Result<f64> {
    let rec = Recording::load(path)?;
    let n = Evt3Decoder::new(None).count(rec.words());
    let span_s = (rec.t_last() - rec.t_first()).max(1) as f64 / 1e6;
    Ok(n as f64 / span_s)
}

/// A 1280x720 EVT 3.0 recording whose own rate is `rate_mev_s`: the simulated scene of
/// `sim-events` over `seconds` of sensor time, written once to `target/` and reused. With it
/// the emulator runs at speed 1, so the time windows of the filter and the time surface pass
/// at the pace a real camera gives them (a sparse fixture sped up 34x would run them 34x too
/// fast).
fn dense_recording(rate_mev_s: f64, seconds: u32) -> anyhow::Result<std::path::PathBuf> {
    use panoptes_codec::EventWriter as _;
    let path = workspace().join(format!(
        "target/bench-obstacle-{}mev-{seconds}s.raw",
        rate_mev_s
    ));
    if path.exists() {
        return Ok(path);
    }
    let mut sim = panoptes_sim::EventSim::new(panoptes_sim::EventSimParams {
        width: 1280,
        height: 720,
        target_rate_ev_s: rate_mev_s * 1e6,
        seed: 7,
        ..panoptes_sim::EventSimParams::default()
    })?;
    let tmp = path.with_extension("part");
    let file = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(&tmp)?);
    let mut writer = panoptes_codec::evt::RawWriter::new(
        file,
        panoptes_codec::evt::EvtFormat::Evt3,
        panoptes_codec::Geometry {
            width: 1280,
            height: 720,
        },
    )?;
    let mut window = Vec::new();
    let mut written = 0u64;
    for ms in 1..=i64::from(seconds) * 1000 {
        let n = sim.advance(ms * 1000);
        window.resize(n, panoptes_proto::Event::default());
        let got = sim.write_sorted_init(0, &mut window);
        writer.write(&window[..got])?;
        written += got as u64;
    }
    writer.finish()?;
    drop(writer);
    std::fs::rename(&tmp, &path)?;
    println!(
        "wrote {}: {written} events over {seconds} s of sensor time",
        path.display()
    );
    Ok(path)
}

/// The example configuration with the EVK4 emulated at `speed` times the recording's pace,
/// the rig path absolute, and (for `plain`) every `sched` key and `lock_memory` removed.
fn configuration(
    recording: &std::path::Path,
    speed: f64,
    with_sched: bool,
) -> anyhow::Result<String> {
    let examples = workspace().join("config/examples");
    let path = examples.join("obstacle-avoidance.toml");
    let text = std::fs::read_to_string(&path).with_context(|| path.display().to_string())?;
    let mut out = String::new();
    let (mut emulate, mut rigs) = (0, 0);
    for line in text.lines() {
        let t = line.trim();
        if t == "emulate = \"\"" {
            out.push_str(&format!(
                "emulate = {:?}\nspeed = {speed}\n",
                recording.display().to_string()
            ));
            emulate += 1;
        } else if let Some(rig) = t.strip_prefix("rig = \"").and_then(|r| r.strip_suffix('"')) {
            out.push_str(&format!(
                "rig = {:?}\n",
                examples.join(rig).display().to_string()
            ));
            rigs += 1;
        } else if !with_sched && (t.starts_with("sched =") || t.starts_with("lock_memory =")) {
            continue;
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    anyhow::ensure!(
        emulate == 1 && rigs == 5,
        "{}: expected one `emulate = \"\"` and five `rig = ...` lines, found {emulate} and {rigs}",
        path.display()
    );
    Ok(out)
}

struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.0.id().to_string())
            .status();
        let _ = self.0.wait();
    }
}

fn percentile(sorted: &[u32], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    f64::from(sorted[((sorted.len() - 1) as f64 * p).round() as usize]) / 1e3
}

/// Counters of one node between two status reports.
fn find_node<'a>(r: &'a StatusReport, name: &str) -> Option<&'a NodeStatus> {
    r.sources.iter().chain(&r.plugins).find(|n| n.name == name)
}

fn published(n: &NodeStatus) -> u64 {
    n.streams.iter().map(|s| s.published).sum()
}

fn source_drops(n: &NodeStatus) -> u64 {
    n.streams.iter().map(|s| s.source_drops).sum()
}

/// Frame rate, frames lost and input losses of `name` between `a` and `b`.
fn frames_between(a: &StatusReport, b: &StatusReport, name: &str) -> serde_json::Value {
    let (Some(x), Some(y)) = (find_node(a, name), find_node(b, name)) else {
        return serde_json::Value::Null;
    };
    let dt = (b.host_ns.saturating_sub(a.host_ns)) as f64 / 1e9;
    serde_json::json!({
        "fps": (published(y) - published(x)) as f64 / dt.max(1e-9),
        "published": published(y) - published(x),
        "input_lost": y.input_lost - x.input_lost,
        "source_drops": source_drops(y) - source_drops(x),
        "restarts": y.restarts - x.restarts,
        "sched": y.sched,
        "state": y.state,
    })
}

/// The machine's own floor, measured beside the run: a thread at `fifo:90` (above every thread
/// of the daemon and of the subscriber) handles a periodic "arrival" every 200 us (about the
/// packet rate at 10 Mev/s) and records, for each, how long after it the thread got to run.
/// A slot passed while the thread could not run counts as late as packets queued meanwhile
/// do. What it sees (the kernel's and, in a VM, the hypervisor's delays) no scheduling policy
/// of ours can remove from the event path.
fn floor_thread(done: Arc<AtomicBool>) -> std::thread::JoinHandle<Option<serde_json::Value>> {
    std::thread::spawn(move || {
        panoptes_client::sched::apply("fifo:90").ok()?;
        const PERIOD: Duration = Duration::from_micros(200);
        let mut late: Vec<u32> = Vec::with_capacity(1 << 20);
        let start = Instant::now();
        let mut slot = 1u32;
        while !done.load(Ordering::Relaxed) && late.len() + 64 < late.capacity() {
            let due = start + PERIOD * slot;
            let now = Instant::now();
            if now < due {
                std::thread::sleep(due - now);
            }
            let now = Instant::now();
            // Every slot that has passed is handled now.
            while start + PERIOD * slot <= now && late.len() < late.capacity() {
                let over = now.duration_since(start + PERIOD * slot);
                late.push(u32::try_from(over.as_nanos()).unwrap_or(u32::MAX));
                slot += 1;
            }
        }
        late.sort_unstable();
        Some(serde_json::json!({
            "n": late.len(),
            "p50_us": percentile(&late, 0.5),
            "p99_us": percentile(&late, 0.99),
            "p999_us": percentile(&late, 0.999),
            "max_us": percentile(&late, 1.0),
            "over_250us": late.iter().filter(|&&l| l > 250_000).count(),
            "over_1ms": late.iter().filter(|&&l| l > 1_000_000).count(),
        }))
    })
}

/// One run of the daemon with the example's load; returns its figures.
fn run(
    recording: &std::path::Path,
    speed: f64,
    target_events: u64,
    with_sched: bool,
    sub_sched: &str,
) -> anyhow::Result<serde_json::Value> {
    let mode = if with_sched { "sched" } else { "plain" };
    let domain = format!("obstacle{}{mode}", std::process::id());
    let cfg = std::env::temp_dir().join(format!("{domain}.toml"));
    std::fs::write(&cfg, configuration(recording, speed, with_sched)?)?;
    let _daemon = Killed(
        Command::new(env!("CARGO_BIN_EXE_panoptesd"))
            .arg("--config")
            .arg(&cfg)
            .env("PANOPTES_DOMAIN", &domain)
            .env("RUST_LOG", "warn,iceoryx2_bb_loggers=error")
            .stdin(Stdio::null())
            .spawn()
            .context("panoptesd")?,
    );
    // The status thread (started before this thread takes its policy, so it keeps the normal
    // one): the first report once the measurement runs, and the latest one.
    let done = Arc::new(AtomicBool::new(false));
    let measuring = Arc::new(AtomicBool::new(false));
    let status = {
        let (done, measuring, domain) = (Arc::clone(&done), Arc::clone(&measuring), domain.clone());
        std::thread::spawn(move || -> anyhow::Result<(StatusReport, StatusReport)> {
            let node = panoptes_client::ipc::node_for("obstacle-status", Some(&domain))?;
            let (mut first, mut last, mut error) = (None, None, None);
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(1000));
                let r = match panoptes_client::fetch_status(&node, Duration::from_secs(3)) {
                    Ok(r) => r,
                    Err(e) => {
                        error = Some(e.to_string());
                        continue;
                    }
                };
                if measuring.load(Ordering::Relaxed) && first.is_none() {
                    first = Some(r.clone());
                }
                last = Some(r);
            }
            let last = last.with_context(|| {
                format!(
                    "no status report from the daemon: {}",
                    error.unwrap_or_default()
                )
            })?;
            Ok((first.unwrap_or_else(|| last.clone()), last))
        })
    };

    let subscriber_sched = if with_sched {
        match panoptes_client::sched::apply(sub_sched) {
            Ok(p) => p.to_string(),
            Err(e) => format!("other ({sub_sched} refused: {e})"),
        }
    } else {
        panoptes_client::sched::apply("other")?;
        "other".to_owned()
    };
    let node = panoptes_client::ipc::node_for("obstacle-sub", Some(&domain))?;
    let mut sub = panoptes_client::subscribe_events(
        &node,
        "panoptes/evk4/events",
        &SubscribeOptions {
            wait_for_service: Some(Duration::from_secs(60)),
            ..SubscribeOptions::default()
        },
    )?;
    // The daemon reports status once every node runs (its stitch and BEV tables built): the
    // warm-up starts then.
    panoptes_client::fetch_status(&node, Duration::from_secs(120)).context("daemon not ready")?;
    while sub.try_recv()?.is_some() {}

    // Latencies in nanoseconds (u32: 4 s at most), preallocated.
    let mut lat: Vec<u32> = Vec::with_capacity((target_events / 20) as usize + 4096);
    let mut late: Vec<(f64, f64, f64)> = Vec::with_capacity(64);
    let mut floor = None;
    let (mut events, mut measured_events, mut packets) = (0u64, 0u64, 0u64);
    let (mut gaps, mut dropped) = (0u64, 0u64);
    let mut last_seq = None;
    let mut first_at = None;
    let mut measure_from = None;
    let deadline = Instant::now()
        + Duration::from_secs(120)
        + Duration::from_secs_f64(target_events as f64 / 1e6);
    while measured_events < target_events {
        anyhow::ensure!(
            Instant::now() < deadline,
            "{mode}: only {measured_events} of {target_events} events arrived in time"
        );
        let Some(p) = sub.recv_timeout(Duration::from_millis(100))? else {
            continue;
        };
        let recv = monotonic_ns();
        let h = *p.header();
        drop(p);
        let now = Instant::now();
        let first = *first_at.get_or_insert(now);
        events += h.count;
        if now.duration_since(first) < WARM_UP {
            last_seq = Some(h.seq);
            continue;
        }
        if measure_from.is_none() {
            measure_from = Some(now);
            measuring.store(true, Ordering::Relaxed);
            floor = Some(floor_thread(Arc::clone(&done)));
        }
        if let Some(l) = last_seq
            && h.seq != l + 1
        {
            gaps += h.seq.saturating_sub(l + 1);
        }
        last_seq = Some(h.seq);
        dropped += h.dropped_before;
        measured_events += h.count;
        packets += 1;
        if h.count > 0 && h.arrival_ns > 0 {
            let ns = recv.saturating_sub(h.arrival_ns);
            lat.push(u32::try_from(ns).unwrap_or(u32::MAX));
            if ns > 250_000 && late.len() < late.capacity() {
                // When the late packets came (seconds into the measurement) and how late:
                // clusters point at their cause (a status report, a frame burst).
                let at = now
                    .duration_since(measure_from.unwrap_or(now))
                    .as_secs_f64();
                late.push((
                    at,
                    ns as f64 / 1e3,
                    h.host_ns.saturating_sub(h.arrival_ns) as f64 / 1e3,
                ));
            }
        }
    }
    let span = measure_from.map_or(0.0, |f: Instant| f.elapsed().as_secs_f64());
    done.store(true, Ordering::Relaxed);
    let floor = floor
        .and_then(|f| f.join().ok().flatten())
        .unwrap_or(serde_json::Value::Null);
    let (a, b) = status
        .join()
        .map_err(|_| anyhow::anyhow!("status thread panicked"))??;
    let _ = std::fs::remove_file(&cfg);
    lat.sort_unstable();
    let evk4 = find_node(&b, "evk4");
    let evk4_before = find_node(&a, "evk4");
    let drops = |n: Option<&NodeStatus>| -> u64 {
        n.map(|n| n.streams.iter().filter_map(|s| s.drops).sum())
            .unwrap_or(0)
    };
    // Over the measured interval (the status reports bracket it).
    let publisher_drops = drops(evk4) - drops(evk4_before);
    let evk4_source_drops = evk4.map_or(0, source_drops) - evk4_before.map_or(0, source_drops);
    let warnings: Vec<String> = b
        .sources
        .iter()
        .chain(&b.plugins)
        .filter_map(|n| n.sched_warning.as_ref().map(|w| format!("{}: {w}", n.name)))
        .collect();
    Ok(serde_json::json!({
        "mode": mode,
        "subscriber_sched": subscriber_sched,
        "simd": b.simd,
        "cpu": b.cpu,
        "events": measured_events,
        "packets": packets,
        "seconds": span,
        "received_mev_s": measured_events as f64 / span.max(1e-9) / 1e6,
        "lost_events": gaps + dropped,
        "seq_gaps": gaps,
        "dropped_before": dropped,
        "publisher_drops": publisher_drops,
        "evk4_source_drops": evk4_source_drops,
        "arrival_to_receive": {
            "n": lat.len(),
            "p50_us": percentile(&lat, 0.5),
            "p99_us": percentile(&lat, 0.99),
            "p999_us": percentile(&lat, 0.999),
            "max_us": percentile(&lat, 1.0),
        },
        "floor_fifo90_timer_late": floor,
        "status_interval_s": (b.host_ns.saturating_sub(a.host_ns)) as f64 / 1e9,
        "pano": frames_between(&a, &b, "pano"),
        "stitch": frames_between(&a, &b, "pano-360"),
        "bev": frames_between(&a, &b, "bev"),
        "front": frames_between(&a, &b, "front"),
        "evk4_clean": frames_between(&a, &b, "evk4-clean"),
        "evk4_ts": frames_between(&a, &b, "evk4-ts"),
        "sched_warnings": warnings,
        "over_250us": lat.iter().filter(|&&l| l > 250_000).count(),
        "over_1ms": lat.iter().filter(|&&l| l > 1_000_000).count(),
        "late_packets_at_s_us_publish_us": late,
        "warm_up_events": events - measured_events,
    }))
}

fn arg<T: std::str::FromStr>(args: &[String], name: &str) -> anyhow::Result<Option<T>>
where
    T::Err: std::fmt::Display,
{
    match args.iter().position(|a| a == name) {
        None => Ok(None),
        Some(i) => {
            let v = args
                .get(i + 1)
                .with_context(|| format!("{name} needs a value"))?;
            v.parse()
                .map(Some)
                .map_err(|e| anyhow::anyhow!("{name} {v}: {e}"))
        }
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let quick = cfg!(debug_assertions) || args.iter().any(|a| a == "--test");
    let target: u64 =
        arg(&args, "--events")?.unwrap_or(if quick { 2_000_000 } else { 100_000_000 });
    let rate: f64 = arg(&args, "--rate")?.unwrap_or(10.0);
    let mode: String = arg(&args, "--mode")?.unwrap_or_else(|| "both".to_owned());
    // The subscriber's policy in `sched` mode: the one the example's comments recommend.
    let sub_sched: String = arg(&args, "--sub-sched")?.unwrap_or_else(|| "fifo:49".to_owned());
    let modes: &[bool] = match mode.as_str() {
        "both" => &[false, true],
        "sched" => &[true],
        "plain" => &[false],
        other => anyhow::bail!("--mode {other}: expected sched, plain or both"),
    };
    panoptes_client::iceoryx2::prelude::set_log_level(
        panoptes_client::iceoryx2::prelude::LogLevel::Error,
    );
    // `--fixture`: the real recording sped up to RATE instead (its time windows then pass
    // faster than real time).
    let recording = if args.iter().any(|a| a == "--fixture") {
        let recording = fixtures().join("events/moving_edges_evt3.raw");
        if !recording.exists() {
            anyhow::ensure!(
                std::env::var_os("CI").is_none(),
                "{} is missing (set PANOPTES_FIXTURES)",
                recording.display()
            );
            println!(
                "skipped: {} is missing (set PANOPTES_FIXTURES)",
                recording.display()
            );
            return Ok(());
        }
        recording
    } else {
        dense_recording(rate, if quick { 1 } else { 4 })?
    };
    let speed = rate * 1e6 / recording_rate(&recording)?;
    if args.iter().any(|a| a == "--print-config") {
        // The configuration a run uses, to run the daemon by hand.
        print!("{}", configuration(&recording, speed, modes != [false])?);
        return Ok(());
    }
    println!(
        "obstacle-avoidance.toml on {} CPUs, EVK4 emulator at {rate} Mev/s (speed {speed:.2}), {target} events per mode",
        std::thread::available_parallelism().map_or(0, std::num::NonZero::get)
    );
    println!(
        "{:<6} {:>9} {:>9} {:>9} {:>9} {:>6} {:>10} {:>10} {:>9} {:>9} {:>9}",
        "mode",
        "p50",
        "p99",
        "p99.9",
        "max",
        "lost",
        "stitch fps",
        "BEV fps",
        "dropped",
        "floor 99.9",
        "floor max"
    );
    let mut rows = Vec::new();
    for &with_sched in modes {
        let r = run(&recording, speed, target, with_sched, &sub_sched)?;
        let l = &r["arrival_to_receive"];
        let lost_frames = |k: &str| {
            r[k]["input_lost"].as_u64().unwrap_or(0) + r[k]["source_drops"].as_u64().unwrap_or(0)
        };
        println!(
            "{:<6} {:>7.1}us {:>7.1}us {:>7.1}us {:>7.1}us {:>6} {:>10.1} {:>10.1} {:>4}/{:<4} {:>7.1}us {:>7.1}us",
            r["mode"].as_str().unwrap_or(""),
            l["p50_us"].as_f64().unwrap_or(f64::NAN),
            l["p99_us"].as_f64().unwrap_or(f64::NAN),
            l["p999_us"].as_f64().unwrap_or(f64::NAN),
            l["max_us"].as_f64().unwrap_or(f64::NAN),
            r["lost_events"].as_u64().unwrap_or(0) + r["publisher_drops"].as_u64().unwrap_or(0),
            r["stitch"]["fps"].as_f64().unwrap_or(f64::NAN),
            r["bev"]["fps"].as_f64().unwrap_or(f64::NAN),
            lost_frames("stitch") + lost_frames("pano"),
            lost_frames("bev"),
            r["floor_fifo90_timer_late"]["p999_us"]
                .as_f64()
                .unwrap_or(f64::NAN),
            r["floor_fifo90_timer_late"]["max_us"]
                .as_f64()
                .unwrap_or(f64::NAN),
        );
        println!("{}", serde_json::to_string(&r)?);
        rows.push(r);
    }
    let path = workspace().join("target/bench-obstacle-latency.json");
    std::fs::write(&path, serde_json::to_string_pretty(&rows)?)?;
    Ok(())
}
