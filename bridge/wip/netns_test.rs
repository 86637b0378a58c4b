//! `panoptes-bridge` between two hosts: two network namespaces the test creates itself
//! (`ip netns`, a veth pair, addresses only inside them), a daemon and an exporting bridge in
//! one, an importing bridge and the subscribers in the other, each side in its own
//! `PANOPTES_DOMAIN` (the namespaces share `/dev/shm`; the domains keep their services apart).
//!
//! - every event packet of a replayed recording arrives with its sequence numbers (`panoptes
//!   echo`), every event with the recording's exact sums (`panoptes-probe`), frames arrive and
//!   match their test pattern;
//! - a bridge killed with SIGKILL and started again, on either side, is reconnected to by the
//!   other by itself;
//! - a slow link (`tc netem` delay and loss where the kernel has netem, else a `tbf` rate
//!   limit with a short queue, which delays and drops packets too) leaves the daemon's rates
//!   and drop counts unchanged while the exporting bridge counts its drops.
//!
//! Needs root and `ip` / `tc` (iproute2; `.ci/run` installs it): without them the tests fail
//! under `CI=true` and say they skipped otherwise.

use std::io::BufRead as _;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use panoptes_tests::{Daemon, Scratch, bin, expected, finish, fixture, json_lines, unique_domain};

const A_ADDR: &str = "10.231.0.1";
const B_ADDR: &str = "10.231.0.2";
const PORT: u16 = 7447;

/// Two namespaces joined by a veth pair, deleted on drop.
struct Netns {
    a: String,
    b: String,
    veth_a: String,
}

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

impl Netns {
    /// `None` (after failing under CI) when namespaces cannot be made here.
    fn create(tag: &str) -> Option<Netns> {
        let id = format!("pnb{}{tag}", std::process::id() % 100_000);
        let n = Netns {
            a: format!("{id}a"),
            b: format!("{id}b"),
            veth_a: format!("{id}va"),
        };
        let veth_b = format!("{id}vb");
        let ok = ip(&["netns", "add", &n.a])
            && ip(&["netns", "add", &n.b])
            && ip(&[
                "link", "add", &n.veth_a, "type", "veth", "peer", "name", &veth_b,
            ])
            && ip(&["link", "set", &n.veth_a, "netns", &n.a])
            && ip(&["link", "set", &veth_b, "netns", &n.b])
            && ip(&[
                "-n",
                &n.a,
                "addr",
                "add",
                &format!("{A_ADDR}/30"),
                "dev",
                &n.veth_a,
            ])
            && ip(&[
                "-n",
                &n.b,
                "addr",
                "add",
                &format!("{B_ADDR}/30"),
                "dev",
                &veth_b,
            ])
            && ip(&["-n", &n.a, "link", "set", &n.veth_a, "up"])
            && ip(&["-n", &n.b, "link", "set", &veth_b, "up"])
            && ip(&["-n", &n.a, "link", "set", "lo", "up"])
            && ip(&["-n", &n.b, "link", "set", "lo", "up"]);
        if ok {
            return Some(n);
        }
        drop(n);
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "cannot create network namespaces (needs root and iproute2's ip; .ci/run installs it)"
        );
        println!("skipped: cannot create network namespaces (needs root and iproute2)");
        None
    }

    /// `ip netns exec NS` + the program, in a domain.
    fn command(ns: &str, domain: &str, program: &Path) -> Command {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", ns])
            .arg(program)
            .env("PANOPTES_DOMAIN", domain)
            .stdin(Stdio::null());
        cmd
    }

    /// Slows A's side of the link: netem delay and loss where the kernel has it, else tbf.
    fn slow_link(&self) -> &'static str {
        let tc = |args: &[&str]| {
            Command::new("ip")
                .args(["netns", "exec", &self.a, "tc"])
                .args(args)
                .status()
                .is_ok_and(|s| s.success())
        };
        let dev = self.veth_a.as_str();
        if tc(&[
            "qdisc", "add", "dev", dev, "root", "netem", "delay", "50ms", "10ms", "loss", "5%",
            "rate", "8mbit",
        ]) {
            return "netem delay 50ms 10ms loss 5% rate 8mbit";
        }
        assert!(
            tc(&[
                "qdisc", "add", "dev", dev, "root", "tbf", "rate", "8mbit", "burst", "16kb",
                "latency", "20ms"
            ]),
            "neither netem nor tbf can be set on the veth"
        );
        "tbf rate 8mbit burst 16kb latency 20ms (this kernel has no netem)"
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth pair with it.
        ip(&["netns", "del", &self.a]);
        ip(&["netns", "del", &self.b]);
    }
}

/// A bridge process whose `--json` stats lines are collected.
struct Bridge {
    child: Option<Child>,
    lines: Arc<Mutex<Vec<serde_json::Value>>>,
    stderr: std::path::PathBuf,
    ns: String,
    domain: String,
    config: std::path::PathBuf,
}

impl Bridge {
    fn start(
        ns: &str,
        domain: &str,
        config: std::path::PathBuf,
        stderr: std::path::PathBuf,
    ) -> Bridge {
        let mut b = Bridge {
            child: None,
            lines: Arc::new(Mutex::new(Vec::new())),
            stderr,
            ns: ns.to_owned(),
            domain: domain.to_owned(),
            config,
        };
        b.spawn();
        b
    }

    fn spawn(&mut self) {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.stderr)
            .expect("bridge log");
        let mut child = Netns::command(&self.ns, &self.domain, &bin("panoptes-bridge"))
            .arg("--config")
            .arg(&self.config)
            .arg("--json")
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .expect("spawn panoptes-bridge");
        let out = child.stdout.take().expect("stdout");
        let lines = Arc::clone(&self.lines);
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
                if let Ok(v) = serde_json::from_str(&line) {
                    lines.lock().expect("lines").push(v);
                }
            }
        });
        self.child = Some(child);
    }

    fn kill9(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// The latest stats line.
    fn last(&self) -> Option<serde_json::Value> {
        self.lines.lock().expect("lines").last().cloned()
    }

    /// Waits until `pred` holds for a stats line (the latest one).
    fn wait_for(
        &self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&serde_json::Value) -> bool,
    ) -> serde_json::Value {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(v) = self.last()
                && pred(&v)
            {
                return v;
            }
            assert!(
                Instant::now() < deadline,
                "bridge: {what} not within {timeout:?}; last stats {:?}; log:\n{}",
                self.last(),
                self.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(c.id().to_string())
                .status();
            let deadline = Instant::now() + Duration::from_secs(10);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = c.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn exporter_toml(services: &[&str]) -> String {
    let mut t = format!(
        "[bridge]\nstats_interval_s = 0.2\n[zenoh]\nmode = \"peer\"\nlisten = []\nconnect = [\"tcp/{B_ADDR}:{PORT}\"]\n"
    );
    for s in services {
        t += &format!("[[export]]\nservice = \"{s}\"\n");
    }
    t
}

fn importer_toml(services: &[&str]) -> String {
    // Listening on a non-loopback address: deliberate, and warned about.
    let mut t = format!(
        "[bridge]\nstats_interval_s = 0.2\n[zenoh]\nmode = \"peer\"\nlisten = [\"tcp/{B_ADDR}:{PORT}\"]\n"
    );
    for s in services {
        t += &format!("[[import]]\nservice = \"{s}\"\n");
    }
    t
}

/// The probe in namespace `ns`: `count` frames of `service` checked against the test pattern.
fn probe_frames(ns: &str, domain: &str, service: &str, count: u32) -> serde_json::Value {
    let probe = Netns::command(ns, domain, &bin("panoptes-probe"))
        .args([
            service,
            "--count",
            &count.to_string(),
            "--verify-pattern",
            "--timeout-s",
            "30",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("probe");
    let (ok, out, err) = finish(probe, Duration::from_secs(60));
    assert!(ok, "probe of {service} failed: {err}\n{out}");
    let summary = json_lines(&out).pop().expect("summary");
    assert_eq!(summary["received"], count, "{summary}");
    assert_eq!(summary["mismatches"], 0, "{summary}");
    summary
}

fn stream_status(daemon: &Daemon, service: &str) -> serde_json::Value {
    let out = daemon.cli(&["status", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for node in json_lines(&String::from_utf8_lossy(&out.stdout)) {
        if let Some(streams) = node["streams"].as_array() {
            for s in streams {
                if s["service"] == service {
                    return s.clone();
                }
            }
        }
    }
    panic!("{service} not in the status");
}

#[test]
fn events_and_frames_cross_namespaces_and_bridges_reconnect() {
    let Some(path) = fixture("events/davis346.aedat4") else {
        return;
    };
    let want = expected("davis346.aedat4").expect("expected.json entry");
    let Some(net) = Netns::create("r") else {
        return;
    };
    let dir = Scratch::new("bridge");
    let (events, frames) = ("panoptes/dvs/events", "panoptes/cam/frames");
    let domain_b = unique_domain("bb");

    // Host B: the importing bridge first (it creates the services), then the subscribers.
    let mut importer = Bridge::start(
        &net.b,
        &domain_b,
        dir.write("importer.toml", &importer_toml(&[events, frames])),
        dir.path("importer.log"),
    );
    importer.wait_for("first stats", Duration::from_secs(20), |_| true);
    assert!(
        importer
            .log()
            .contains("accepts connections from other hosts"),
        "no warning about the non-loopback listen address:\n{}",
        importer.log()
    );
    let echo = Netns::command(&net.b, &domain_b, &bin("panoptes"))
        .args([
            "--json",
            "--timeout-s",
            "10",
            "echo",
            events,
            "--count",
            "1000000",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("echo");
    let probe = Netns::command(&net.b, &domain_b, &bin("panoptes-probe"))
        .args([
            events,
            "--until-events",
            &want["count"].to_string(),
            "--timeout-s",
            "90",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("probe");

    // Host A: the daemon (the replay waits for its one subscriber, the bridge), then the
    // exporting bridge, which subscribes once B's subscriber matches.
    let toml = format!(
        "[[source]]\nname = \"dvs\"\nkind = \"replay\"\npath = \"{}\"\nwait_subscribers = 1\n\
         [[source]]\nname = \"cam\"\nkind = \"test-frames\"\nwidth = 320\nheight = 240\nfps = 30\n",
        path.display()
    );
    let daemon = Daemon::start_wrapped(&toml, &["ip", "netns", "exec", &net.a]);
    let mut exporter = Bridge::start(
        &net.a,
        &daemon.domain,
        dir.write("exporter.toml", &exporter_toml(&[events, frames])),
        dir.path("exporter.log"),
    );

    let (_, out, err) = finish(probe, Duration::from_secs(120));
    let summary = json_lines(&out)
        .pop()
        .unwrap_or_else(|| panic!("probe: {err}"));
    for key in [
        "count", "t_first", "t_last", "sum_dt", "sum_x", "sum_y", "on_count",
    ] {
        assert_eq!(summary[key], want[key], "{key}: {summary}");
    }
    assert_eq!(summary["lost"], 0, "{summary}");
    // echo stops 10 s after the recording's last packet ("no data"): every packet it printed.
    let (_, out, err) = finish(echo, Duration::from_secs(120));
    assert!(err.contains("no data on"), "echo: {err}");
    let packets = json_lines(&out);
    let published = stream_status(&daemon, events)["published"]
        .as_u64()
        .expect("published");
    assert_eq!(
        packets.len() as u64,
        published,
        "every packet the daemon published arrived"
    );
    for (i, p) in packets.iter().enumerate() {
        assert_eq!(p["seq"], i as u64, "packet {i}: {p}");
        assert_eq!(p["dropped_before"], 0, "{p}");
    }
    let total: u64 = packets
        .iter()
        .map(|p| p["count"].as_u64().unwrap_or(0))
        .sum();
    assert_eq!(total, want["count"].as_u64().expect("count"));

    // Frames arrive, pattern intact.
    probe_frames(&net.b, &domain_b, frames, 30);
    let stats = exporter.last().expect("exporter stats");
    assert_eq!(stats["exports"][0]["queue_drops"], 0, "{stats}");

    // The exporting bridge killed and started again: it reconnects to B by itself.
    exporter.kill9();
    exporter.spawn();
    exporter.wait_for("exporting again", Duration::from_secs(30), |v| {
        v["exports"][1]["sent"].as_u64() > Some(10)
    });
    probe_frames(&net.b, &domain_b, frames, 10);

    // The importing bridge killed and started again: the exporter reconnects to it (zenoh
    // retries the connect endpoint), and the import re-creates the service over the dead
    // publisher.
    importer.kill9();
    importer.spawn();
    importer.wait_for("importing again", Duration::from_secs(30), |v| {
        v["imports"][1]["published"].as_u64() > Some(10)
    });
    probe_frames(&net.b, &domain_b, frames, 10);
}

#[test]
fn a_slow_link_drops_in_the_bridge_not_in_the_daemon() {
    let Some(net) = Netns::create("s") else {
        return;
    };
    let dir = Scratch::new("bridge-slow");
    let (events, frames) = ("panoptes/dvs/events", "panoptes/cam/frames");
    let domain_b = unique_domain("bs");
    let _importer = Bridge::start(
        &net.b,
        &domain_b,
        dir.write("importer.toml", &importer_toml(&[events, frames])),
        dir.path("importer.log"),
    );
    // 640x480 RGB8 at 30 fps: 27.6 MB/s, far beyond the slowed link's 1 MB/s.
    let toml = "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nrate_mev_s = 0.5\n\
                [[source]]\nname = \"cam\"\nkind = \"test-frames\"\nwidth = 640\nheight = 480\nfps = 30\nformat = \"rgb8\"\n";
    let daemon = Daemon::start_wrapped(toml, &["ip", "netns", "exec", &net.a]);
    let exporter = Bridge::start(
        &net.a,
        &daemon.domain,
        dir.write("exporter.toml", &exporter_toml(&[events, frames])),
        dir.path("exporter.log"),
    );
    exporter.wait_for("both exports flowing", Duration::from_secs(30), |v| {
        v["exports"][0]["sent"].as_u64() > Some(100) && v["exports"][1]["sent"].as_u64() > Some(20)
    });
    let rate = |secs: u64| {
        let (f0, e0) = (
            stream_status(&daemon, frames),
            stream_status(&daemon, events),
        );
        let t0 = Instant::now();
        std::thread::sleep(Duration::from_secs(secs));
        let (f1, e1) = (
            stream_status(&daemon, frames),
            stream_status(&daemon, events),
        );
        let dt = t0.elapsed().as_secs_f64();
        let d = |a: &serde_json::Value, b: &serde_json::Value, k: &str| {
            b[k].as_u64().unwrap_or(0) as f64 - a[k].as_u64().unwrap_or(0) as f64
        };
        (
            d(&f0, &f1, "published") / dt,
            d(&e0, &e1, "published") / dt,
            d(&e0, &e1, "drops") + d(&f0, &f1, "source_drops") + d(&e0, &e1, "source_drops"),
        )
    };
    let (fast_fps, fast_pps, fast_drops) = rate(3);
    let before = exporter.last().expect("stats");
    let how = net.slow_link();
    println!("slowed the link: {how}");
    std::thread::sleep(Duration::from_secs(1));
    let (slow_fps, slow_pps, slow_drops) = rate(4);
    let after = exporter.last().expect("stats");
    println!(
        "daemon frames {fast_fps:.1} -> {slow_fps:.1} /s, event packets {fast_pps:.1} -> {slow_pps:.1} /s; \
         bridge {before} -> {after}"
    );
    assert!(
        (slow_fps - fast_fps).abs() <= 0.1 * fast_fps,
        "frame rate changed"
    );
    assert!(
        (slow_pps - fast_pps).abs() <= 0.1 * fast_pps,
        "event packet rate changed"
    );
    assert_eq!((fast_drops, slow_drops), (0.0, 0.0), "the daemon dropped");
    let drops = |v: &serde_json::Value| {
        v["exports"][1]["queue_drops"].as_u64().unwrap_or(0)
            + v["exports"][0]["queue_drops"].as_u64().unwrap_or(0)
    };
    assert!(
        drops(&after) > drops(&before) + 10,
        "the bridge counted no drops: {after}"
    );
    // The bridge kept up with the daemon: it missed nothing locally.
    assert_eq!(after["exports"][0]["upstream_lost"], 0, "{after}");
}
