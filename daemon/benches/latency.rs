//! Publish-to-receive latency through the daemon against a bare iceoryx2 pair, measured in the
//! same run, for 64 B, 1 MiB and 24 MiB payloads; and the daemon's CPU use with its default
//! configuration.
//!
//! Through the daemon: `panoptesd` runs a `test-frames` source of that payload size in its own
//! process; this process subscribes with `panoptes-client` (WaitSet wake-up, zero-copy view)
//! and measures from the header's `host_ns` (stamped right before send) to receipt.
//! Bare iceoryx2: this benchmark re-executes itself as a publisher process that loans, fills,
//! stamps and sends the same header and payload size with a notifier, and a plain iceoryx2
//! subscriber blocks on its listener and receives it, as the client library does. Same rate,
//! same QoS, same clock.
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

/// The subscriber (this process) runs on CPU 0, every publisher process on CPU 1, so that both
/// paths see the same scheduling instead of whatever the kernel picks each run.
const SUBSCRIBER_CPU: &str = "0";
const PUBLISHER_CPU: &str = "1";

fn have_taskset() -> bool {
    Command::new("taskset")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// A command for `program`, pinned to `cpu` with taskset when it is available.
fn pinned(cpu: &str, program: &std::path::Path) -> Command {
    if have_taskset() {
        let mut c = Command::new("taskset");
        c.args(["-c", cpu]).arg(program);
        c
    } else {
        Command::new(program)
    }
}

fn pin_self(cpu: &str) -> bool {
    have_taskset()
        && Command::new("taskset")
            .args(["-a", "-p", "-c", cpu, &std::process::id().to_string()])
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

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
        pinned(PUBLISHER_CPU, &daemon_bin())
            .arg("--config")
            .arg(&cfg)
            .env("PANOPTES_DOMAIN", &dom)
            .env("RUST_LOG", "warn,iceoryx2_bb_loggers=error")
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
        pinned(PUBLISHER_CPU, &exe)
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
    // The same wake-up the client library uses: block on the listener, then drain.
    let mut lat = Vec::with_capacity(case.samples);
    let mut skipped = 0;
    let deadline = Instant::now() + Duration::from_secs(120);
    while lat.len() < case.samples && Instant::now() < deadline {
        listener.timed_wait(|_| {}, Duration::from_secs(1))?;
        while let Some(sample) = subscriber.receive()? {
            let now = monotonic_ns();
            if skipped < 5 {
                skipped += 1;
                continue;
            }
            lat.push(now.saturating_sub(sample.user_header().host_ns) as f64 / 1e3);
        }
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

/// CPU of `panoptesd` with its default configuration: total and per thread, in percent of
/// one core, over `measure` after a warm-up.
fn cpu_of_default_daemon(measure: Duration) -> anyhow::Result<(f64, Vec<(String, f64)>)> {
    let dom = domain("cpu");
    let child = Killed(
        Command::new(daemon_bin())
            .env("PANOPTES_DOMAIN", &dom)
            .env("RUST_LOG", "warn,iceoryx2_bb_loggers=error")
            .stdin(Stdio::null())
            .spawn()?,
    );
    let pid = child.0.id();
    // utime + stime (fields 14 and 15 of /proc/.../stat) per thread, in clock ticks.
    let ticks = || -> anyhow::Result<Vec<(String, f64)>> {
        let mut v = Vec::new();
        for entry in std::fs::read_dir(format!("/proc/{pid}/task"))? {
            let dir = entry?.path();
            let name = std::fs::read_to_string(dir.join("comm"))?.trim().to_owned();
            let stat = std::fs::read_to_string(dir.join("stat"))?;
            let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
            let f: Vec<&str> = rest.split_whitespace().collect();
            v.push((name, f[11].parse::<f64>()? + f[12].parse::<f64>()?));
        }
        Ok(v)
    };
    std::thread::sleep(Duration::from_secs(4));
    let (t0, c0) = (Instant::now(), ticks()?);
    std::thread::sleep(measure);
    let (t1, c1) = (Instant::now(), ticks()?);
    let hz = 100.0; // USER_HZ on Linux
    let secs = (t1 - t0).as_secs_f64();
    let mut threads: Vec<(String, f64)> = c1
        .iter()
        .map(|(name, t)| {
            let before = c0.iter().find(|(n, _)| n == name).map_or(0.0, |(_, t)| *t);
            (name.clone(), (t - before) / hz / secs * 100.0)
        })
        .collect();
    threads.sort_by(|a, b| b.1.total_cmp(&a.1));
    Ok((threads.iter().map(|(_, p)| p).sum(), threads))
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
    let pinned_cpus = pin_self(SUBSCRIBER_CPU);
    println!(
        "subscriber on CPU {SUBSCRIBER_CPU}, publishers on CPU {PUBLISHER_CPU}: {}",
        if pinned_cpus {
            "pinned"
        } else {
            "not pinned (no taskset)"
        }
    );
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
    let rounds = if quick { 1 } else { 3 };
    for case in cases(quick) {
        // Alternate the two paths so that slow drifts of the machine hit both alike; report
        // the median of the rounds.
        let (mut d_runs, mut b_runs) = (Vec::new(), Vec::new());
        for _ in 0..rounds {
            d_runs.push(through_daemon(&case)?);
            b_runs.push(bare(&case)?);
        }
        let pick = |runs: &[Stats], f: fn(&Stats) -> f64| median(runs.iter().map(f).collect());
        let d = Stats {
            p50_us: pick(&d_runs, |s| s.p50_us),
            p99_us: pick(&d_runs, |s| s.p99_us),
            max_us: pick(&d_runs, |s| s.max_us),
            n: d_runs.iter().map(|s| s.n).sum(),
        };
        let b = Stats {
            p50_us: pick(&b_runs, |s| s.p50_us),
            p99_us: pick(&b_runs, |s| s.p99_us),
            max_us: pick(&b_runs, |s| s.max_us),
            n: b_runs.iter().map(|s| s.n).sum(),
        };
        let ratio = d.p50_us / b.p50_us;
        println!(
            "{:<8} {:>10.1}us {:>10.1}us {:>10.1}us {:>10.1}us {:>10.1}us {:>10.1}us {:>8.2}",
            case.label, d.p50_us, d.p99_us, d.max_us, b.p50_us, b.p99_us, b.max_us, ratio
        );
        let rounds_json = |runs: &[Stats]| -> Vec<f64> { runs.iter().map(|s| s.p50_us).collect() };
        rows.push(serde_json::json!({
            "payload": case.label, "rate_hz": case.rate_hz, "rounds": rounds,
            "daemon": {"n": d.n, "p50_us": d.p50_us, "p99_us": d.p99_us, "max_us": d.max_us,
                       "p50_us_per_round": rounds_json(&d_runs)},
            "bare_iceoryx2": {"n": b.n, "p50_us": b.p50_us, "p99_us": b.p99_us, "max_us": b.max_us,
                              "p50_us_per_round": rounds_json(&b_runs)},
            "p50_ratio": ratio,
        }));
    }
    // The CPU figure is measured unpinned, as the daemon runs in production.
    let _ = Command::new("taskset")
        .args(["-a", "-p", "-c", "0,1", &std::process::id().to_string()])
        .stdout(Stdio::null())
        .status();
    let (cpu, threads) = cpu_of_default_daemon(if quick {
        Duration::from_secs(2)
    } else {
        Duration::from_secs(20)
    })?;
    println!("panoptesd default configuration CPU: {cpu:.1} % of one core");
    for (name, p) in &threads {
        println!("  {name:<16} {p:>6.1} %");
    }
    let by_thread: Vec<_> = threads
        .iter()
        .map(|(n, p)| serde_json::json!({"thread": n, "percent": p}))
        .collect();
    let out = serde_json::json!({
        "latency": rows,
        "default_config_cpu_percent": cpu,
        "default_config_cpu_by_thread": by_thread,
    });
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/bench-latency.json");
    std::fs::write(&path, serde_json::to_string_pretty(&out)?)?;
    Ok(())
}
