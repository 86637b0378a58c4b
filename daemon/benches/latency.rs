//! Publish-to-receive latency through the daemon against a bare iceoryx2 pair, measured in the
//! same run, for 64 B, 1 MiB and 24 MiB payloads; and the daemon's CPU use with its default
//! configuration.
//!
//! Through the daemon: `panoptesd` runs a `test-frames` source of that payload size in its own
//! process; this process subscribes with `panoptes-client` (WaitSet wake-up, zero-copy view)
//! and measures from the header's `host_ns` (stamped right before send) to receipt.
//! Bare iceoryx2: this benchmark re-executes itself as a publisher process that loans, stamps
//! and sends the same header and payload size with a notifier, and a plain iceoryx2
//! subscriber + listener + WaitSet receives it. Same rate, same QoS, same clock.
//!
//! Run: `cargo bench -p panoptes-daemon --bench latency` (results also in
//! `target/bench-latency.json`). Debug builds run a few samples only, as a smoke test.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use panoptes_client::iceoryx2;
use panoptes_client::iceoryx2::prelude::*;
use panoptes_client::{SubscribeOptions, monotonic_ns, subscribe_frames};
use panoptes_proto::FrameHeader;

const BARE_SERVICE: &str = "bench/bare/frames";

struct Case {
    label: &'static str,
    width: u32,
    height: u32,
    rate_hz: f64,
    samples: usize,
}

fn cases(quick: bool) -> Vec<Case> {
    let n = |full: usize| if quick { 10 } else { full };
    vec![
        Case {
            label: "64 B",
            width: 8,
            height: 8,
            rate_hz: 200.0,
            samples: n(2000),
        },
        Case {
            label: "1 MiB",
            width: 1024,
            height: 1024,
            rate_hz: 100.0,
            samples: n(1000),
        },
        Case {
            label: "24 MiB",
            width: 4096,
            height: 6144,
            rate_hz: 20.0,
            samples: n(300),
        },
    ]
}

#[derive(Debug, Clone, Copy)]
struct Stats {
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
    n: usize,
}

fn stats(mut v: Vec<f64>) -> Stats {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Stats {
        p50_us: q(0.5),
        p99_us: q(0.99),
        max_us: v[v.len() - 1],
        n: v.len(),
    }
}

fn daemon_bin() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_BIN_EXE_panoptesd"))
}

fn domain(tag: &str) -> String {
    format!("bench{}{tag}", std::process::id())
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

fn through_daemon(case: &Case) -> anyhow::Result<Stats> {
    let dom = domain(&format!("d{}", case.width));
    let cfg = std::env::temp_dir().join(format!("{dom}.toml"));
    std::fs::write(
        &cfg,
        format!(
            "[daemon]\nstats_log_interval_s = 0\n\n[[source]]\nname = \"bench\"\nkind = \"test-frames\"\n\
             width = {}\nheight = {}\nfps = {}\nformat = \"gray8\"\n",
            case.width, case.height, case.rate_hz
        ),
    )?;
    let _daemon = Killed(
        Command::new(daemon_bin())
            .arg("--config")
            .arg(&cfg)
            .env("PANOPTES_DOMAIN", &dom)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .spawn()?,
    );
    let node = panoptes_client::ipc::node_for("bench-sub", Some(&dom))?;
    let mut sub = subscribe_frames(
        &node,
        "panoptes/bench/frames",
        &SubscribeOptions {
            wait_for_service: Some(Duration::from_secs(30)),
            ..Default::default()
        },
    )?;
    let mut lat = Vec::with_capacity(case.samples);
    let mut skipped = 0;
    let deadline = Instant::now() + Duration::from_secs(120);
    while lat.len() < case.samples && Instant::now() < deadline {
        if let Some(f) = sub.recv_timeout(Duration::from_secs(1))? {
            let now = monotonic_ns();
            // Skip the history sample and the warm-up.
            if skipped < 5 {
                skipped += 1;
                continue;
            }
            lat.push((now.saturating_sub(f.header().host_ns)) as f64 / 1e3);
        }
    }
    let _ = std::fs::remove_file(&cfg);
    anyhow::ensure!(!lat.is_empty(), "no frames through the daemon");
    Ok(stats(lat))
}

fn bare(case: &Case) -> anyhow::Result<Stats> {
    let dom = domain(&format!("b{}", case.width));
    let exe = std::env::current_exe()?;
    let _publisher = Killed(
        Command::new(exe)
            .args([
                "--bare-publisher",
                &dom,
                &(case.width * case.height).to_string(),
                &case.rate_hz.to_string(),
            ])
            .stdin(Stdio::null())
            .spawn()?,
    );
    let config = panoptes_client::ipc::iceoryx_config_for(Some(&dom))?;
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()?;
    let name: ServiceName = BARE_SERVICE.try_into()?;
    let deadline = Instant::now() + Duration::from_secs(30);
    let (service, event) = loop {
        let s = node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>()
            .open();
        let e = node.service_builder(&name).event().open();
        if let (Ok(s), Ok(e)) = (s, e) {
            break (s, e);
        }
        anyhow::ensure!(Instant::now() < deadline, "bare publisher did not come up");
        std::thread::sleep(Duration::from_millis(50));
    };
    let subscriber = service.subscriber_builder().create()?;
    let listener = event.listener_builder().create()?;
    let waitset = WaitSetBuilder::new().create::<ipc::Service>()?;
    let _guard = waitset.attach_notification(&listener)?;
    let mut lat = Vec::with_capacity(case.samples);
    let mut skipped = 0;
    let deadline = Instant::now() + Duration::from_secs(120);
    while lat.len() < case.samples && Instant::now() < deadline {
        waitset.wait_and_process_once_with_timeout(
            |_| {
                let _ = listener.try_wait(|_| {});
                while let Ok(Some(sample)) = subscriber.receive() {
                    let now = monotonic_ns();
                    if skipped < 5 {
                        skipped += 1;
                        continue;
                    }
                    lat.push(now.saturating_sub(sample.user_header().host_ns) as f64 / 1e3);
                }
                CallbackProgression::Continue
            },
            Duration::from_secs(1),
        )?;
    }
    anyhow::ensure!(!lat.is_empty(), "no samples from the bare publisher");
    Ok(stats(lat))
}

/// The bare publisher process: same header, payload size, QoS and rate as the daemon's
/// `test-frames` stream.
fn bare_publisher(args: &[String]) -> anyhow::Result<()> {
    let [dom, len, rate] = args else {
        anyhow::bail!("usage: --bare-publisher DOMAIN LEN RATE")
    };
    let len: usize = len.parse()?;
    let period = Duration::from_secs_f64(1.0 / rate.parse::<f64>()?);
    let config = panoptes_client::ipc::iceoryx_config_for(Some(dom))?;
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()?;
    let name: ServiceName = BARE_SERVICE.try_into()?;
    let service = node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .max_publishers(1)
        .max_subscribers(8)
        .subscriber_max_buffer_size(2)
        .history_size(1)
        .open_or_create()?;
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(len)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()?;
    let notifier = node
        .service_builder(&name)
        .event()
        .open_or_create()?
        .notifier_builder()
        .create()?;
    let start = Instant::now();
    for k in 1.. {
        let due = start + period.mul_f64(k as f64);
        if let Some(d) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        // Fill first, stamp last: the daemon path also writes its payload before `send` stamps
        // `host_ns`, so both measure stamp -> send -> wake-up -> receive.
        let sample = publisher.loan_slice_uninit(len)?;
        let mut sample = sample.write_from_fn(|i| (i as u8) ^ (k as u8));
        let h = sample.user_header_mut();
        h.seq = k;
        h.payload_len = len as u64;
        h.host_ns = monotonic_ns();
        sample.send()?;
        let _ = notifier.notify();
    }
    Ok(())
}

fn cpu_of_default_daemon(measure: Duration) -> anyhow::Result<f64> {
    let dom = domain("cpu");
    let child = Killed(
        Command::new(daemon_bin())
            .env("PANOPTES_DOMAIN", &dom)
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .spawn()?,
    );
    let ticks = |pid: u32| -> anyhow::Result<f64> {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
        let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
        let f: Vec<&str> = rest.split_whitespace().collect();
        // utime and stime are fields 14 and 15 of /proc/pid/stat (11 and 12 after the name).
        Ok(f[11].parse::<f64>()? + f[12].parse::<f64>()?)
    };
    std::thread::sleep(Duration::from_secs(3));
    let (t0, c0) = (Instant::now(), ticks(child.0.id())?);
    std::thread::sleep(measure);
    let (t1, c1) = (Instant::now(), ticks(child.0.id())?);
    let hz = 100.0; // USER_HZ on Linux
    Ok((c1 - c0) / hz / (t1 - t0).as_secs_f64() * 100.0)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--bare-publisher") {
        return bare_publisher(&args[i + 1..]);
    }
    // `cargo test` runs benches with --test in debug: smoke-test sizes only.
    let quick = cfg!(debug_assertions) || args.iter().any(|a| a == "--test");
    iceoryx2::prelude::set_log_level(LogLevel::Error);
    let mut rows = Vec::new();
    println!(
        "{:<8} {:>12} {:>12} {:>12} {:>12} {:>12} {:>12} {:>8}",
        "payload",
        "daemon p50",
        "daemon p99",
        "daemon max",
        "bare p50",
        "bare p99",
        "bare max",
        "ratio"
    );
    for case in cases(quick) {
        let d = through_daemon(&case)?;
        let b = bare(&case)?;
        let ratio = d.p50_us / b.p50_us;
        println!(
            "{:<8} {:>10.1}us {:>10.1}us {:>10.1}us {:>10.1}us {:>10.1}us {:>10.1}us {:>8.2}",
            case.label, d.p50_us, d.p99_us, d.max_us, b.p50_us, b.p99_us, b.max_us, ratio
        );
        rows.push(serde_json::json!({
            "payload": case.label, "rate_hz": case.rate_hz,
            "daemon": {"n": d.n, "p50_us": d.p50_us, "p99_us": d.p99_us, "max_us": d.max_us},
            "bare_iceoryx2": {"n": b.n, "p50_us": b.p50_us, "p99_us": b.p99_us, "max_us": b.max_us},
            "p50_ratio": ratio,
        }));
    }
    let cpu = cpu_of_default_daemon(if quick {
        Duration::from_secs(2)
    } else {
        Duration::from_secs(20)
    })?;
    println!("panoptesd default configuration CPU: {cpu:.1} % of one core");
    let out = serde_json::json!({"latency": rows, "default_config_cpu_percent": cpu});
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/bench-latency.json");
    std::fs::write(&path, serde_json::to_string_pretty(&out)?)?;
    Ok(())
}
