//! End-to-end tests: the real `panoptesd`, the real `panoptes` CLI and the `panoptes-probe`
//! subscriber, each in its own process, each test in its own `PANOPTES_DOMAIN`.

use std::io::{BufRead as _, BufReader};
use std::process::Command;
use std::time::{Duration, Instant};

use panoptes_tests::{Daemon, Scratch, bin, finish, json_lines, unique_domain};

/// Small, deterministic pipeline: both simulated sensors in test-pattern mode and one plugin
/// on each.
fn test_config(pano_fps: f64) -> String {
    format!(
        r#"
[daemon]
status_interval_ms = 100

[[source]]
name = "pano"
kind = "sim-panoramic"
width = 512
height = 256
fps = {pano_fps:.3}
pattern = "test"

[[source]]
name = "dvs"
kind = "sim-events"
width = 346
height = 260
rate_mev_s = 1.0
packet_us = 1000
pattern = "test"

[[plugin]]
name = "pano-small"
kind = "downscale"
input = "pano"
factor = 4

[[plugin]]
name = "dvs-frame"
kind = "event-frame"
input = "dvs"
period_us = 33333
"#
    )
}

fn probe(d: &Daemon, args: &[&str], timeout: Duration) -> serde_json::Value {
    let child = d.spawn_in_domain(&bin("panoptes-probe"), args);
    let (ok, out, err) = finish(child, timeout);
    let lines = json_lines(&out);
    let summary = lines
        .iter()
        .rev()
        .find(|v| v.get("received").is_some())
        .cloned()
        .unwrap_or_else(|| panic!("probe printed no summary; stdout {out}; stderr {err}"));
    assert!(
        ok,
        "probe failed: {summary}; stderr {err}; daemon log:\n{}",
        d.log()
    );
    summary
}

#[test]
fn services_are_listed_and_domains_isolate() {
    let d = Daemon::start(&test_config(30.0));
    let out = d.cli(&["list", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows = json_lines(&String::from_utf8_lossy(&out.stdout));
    let names: Vec<&str> = rows.iter().filter_map(|r| r["service"].as_str()).collect();
    for want in [
        "panoptes/pano/frames",
        "panoptes/dvs/events",
        "panoptes/pano-small/frames",
        "panoptes/dvs-frame/frames",
    ] {
        assert!(names.contains(&want), "{want} missing from {names:?}");
    }
    let pano = rows
        .iter()
        .find(|r| r["service"] == "panoptes/pano/frames")
        .expect("pano row");
    assert_eq!(pano["stream"], "frames");
    assert_eq!(
        rows.iter()
            .find(|r| r["service"] == "panoptes/dvs/events")
            .map(|r| r["stream"].clone()),
        Some("events".into())
    );

    // Another domain sees none of it.
    let other = Command::new(bin("panoptes"))
        .args(["list", "--json"])
        .env("PANOPTES_DOMAIN", unique_domain("other"))
        .output()
        .expect("run panoptes");
    assert!(other.status.success());
    assert!(
        !String::from_utf8_lossy(&other.stdout).contains("panoptes/pano"),
        "domain leak: {}",
        String::from_utf8_lossy(&other.stdout)
    );
}

#[test]
fn frames_arrive_byte_exact_without_gaps() {
    let d = Daemon::start(&test_config(30.0));
    let s = probe(
        &d,
        &["panoptes/pano/frames", "--count", "45", "--verify-pattern"],
        Duration::from_secs(30),
    );
    assert_eq!(s["received"], 45);
    assert_eq!(s["mismatches"], 0, "{s}");
    assert_eq!(s["gaps"], 0, "{s}");
    assert_eq!(s["restarts"], 0, "{s}");
}

#[test]
fn event_packets_arrive_byte_exact_without_gaps() {
    let d = Daemon::start(&test_config(30.0));
    let s = probe(
        &d,
        &[
            "panoptes/dvs/events",
            "--count",
            "1500",
            "--verify-pattern",
            "--period-us",
            "1000",
        ],
        Duration::from_secs(30),
    );
    assert_eq!(s["received"], 1500);
    assert_eq!(s["mismatches"], 0, "{s}");
    assert_eq!(s["gaps"], 0, "{s}");
    // 1 Mev/s in 1 ms packets: about 1000 events each.
    let per_packet = s["elements"].as_u64().expect("elements") / 1500;
    assert!(
        (700..=1300).contains(&per_packet),
        "{per_packet} events per packet"
    );
}

#[test]
fn plugins_publish_their_streams() {
    let d = Daemon::start(&test_config(30.0));
    let small = probe(
        &d,
        &["panoptes/pano-small/frames", "--count", "5"],
        Duration::from_secs(20),
    );
    assert_eq!(small["gaps"], 0, "{small}");
    let frame = probe(
        &d,
        &["panoptes/dvs-frame/frames", "--count", "5"],
        Duration::from_secs(20),
    );
    assert_eq!(frame["gaps"], 0, "{frame}");
    let echo = d.cli(&[
        "echo",
        "panoptes/pano-small/frames",
        "--count",
        "1",
        "--json",
    ]);
    assert!(
        echo.status.success(),
        "{}",
        String::from_utf8_lossy(&echo.stderr)
    );
    let h = &json_lines(&String::from_utf8_lossy(&echo.stdout))[0];
    assert_eq!(
        (h["width"].as_u64(), h["height"].as_u64()),
        (Some(128), Some(64))
    );
}

#[test]
fn late_subscriber_gets_the_latest_frame_at_once() {
    // One frame every 5 s: a late joiner must not wait for the next one.
    let d = Daemon::start(&test_config(0.2));
    std::thread::sleep(Duration::from_millis(300));
    let s = probe(
        &d,
        &[
            "panoptes/pano/frames",
            "--count",
            "1",
            "--verify-pattern",
            "--timeout-s",
            "3",
        ],
        Duration::from_secs(10),
    );
    assert_eq!(s["received"], 1);
    assert_eq!(s["mismatches"], 0, "{s}");
    assert_eq!(s["first_seq"], 0, "{s}");
    let ms = s["first_after_ms"].as_f64().expect("first_after_ms");
    assert!(
        ms < 2500.0,
        "late joiner waited {ms} ms for a frame it should have had at once"
    );
}

#[test]
fn a_restarted_daemon_is_picked_up_by_a_running_subscriber() {
    let mut d = Daemon::start(&test_config(30.0));
    let mut child = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/pano/frames",
            "--count",
            "60",
            "--verify-pattern",
            "--progress",
            "--timeout-s",
            "40",
        ],
    );
    let stdout = child.stdout.take().expect("probe stdout");
    let mut lines = BufReader::new(stdout).lines();
    // Let it receive a while, then restart the daemon under it.
    for line in lines.by_ref() {
        if line.expect("probe line").contains("\"progress\":15") {
            break;
        }
    }
    let status = d.signal_and_wait("TERM");
    assert!(
        status.success(),
        "SIGTERM must stop the daemon cleanly: {status}"
    );
    std::thread::sleep(Duration::from_millis(500));
    d.restart();
    let mut summary = None;
    for line in lines {
        let line = line.expect("probe line");
        if line.contains("\"received\"") {
            summary = serde_json::from_str::<serde_json::Value>(&line).ok();
        }
    }
    let (ok, _, err) = finish(child, Duration::from_secs(40));
    let s = summary.unwrap_or_else(|| panic!("no probe summary; stderr {err}; log:\n{}", d.log()));
    assert!(ok, "probe failed: {s} {err}");
    assert_eq!(s["received"], 60, "{s}");
    assert!(
        s["restarts"].as_u64() >= Some(1),
        "the probe did not see the restart: {s}"
    );
    assert_eq!(s["mismatches"], 0, "{s}");
}

#[test]
fn bad_configs_exit_78_with_their_position() {
    let dir = Scratch::new("badcfg");
    let path = dir.write(
        "bad.toml",
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nfps = 1000.0\n",
    );
    let p = path.to_string_lossy().to_string();
    for args in [
        vec!["--check-config", p.as_str()],
        vec!["--config", p.as_str()],
    ] {
        let out = Command::new(bin("panoptesd"))
            .args(&args)
            .output()
            .expect("run panoptesd");
        assert_eq!(out.status.code(), Some(78), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        let want = format!("{p}:4:7: source[0].fps: ");
        assert!(
            err.starts_with(&want),
            "{args:?}: expected {want:?}..., got {err:?}"
        );
    }
    let unknown = dir.write(
        "unknown.toml",
        "[daemon]\nstatus_interval_ms = 100\nbogus = 1\n",
    );
    let out = Command::new(bin("panoptesd"))
        .arg("--check-config")
        .arg(&unknown)
        .output()
        .expect("run panoptesd");
    assert_eq!(out.status.code(), Some(78));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(":3:1: daemon.bogus: "), "{err}");

    let good = dir.write("good.toml", &test_config(30.0));
    let out = Command::new(bin("panoptesd"))
        .arg("--check-config")
        .arg(&good)
        .output()
        .expect("run");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The printed default is itself a valid config.
    let out = Command::new(bin("panoptesd"))
        .arg("--print-config")
        .output()
        .expect("run");
    assert!(out.status.success());
    let printed = dir.write("printed.toml", &String::from_utf8_lossy(&out.stdout));
    let out = Command::new(bin("panoptesd"))
        .arg("--check-config")
        .arg(&printed)
        .output()
        .expect("run");
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn cli_echo_latency_status_and_snapshot() {
    let d = Daemon::start(&test_config(30.0));
    let echo = d.cli(&["echo", "panoptes/dvs/events", "--count", "20", "--json"]);
    assert!(
        echo.status.success(),
        "{}",
        String::from_utf8_lossy(&echo.stderr)
    );
    let rows = json_lines(&String::from_utf8_lossy(&echo.stdout));
    assert_eq!(rows.len(), 20);
    for w in rows.windows(2) {
        assert_eq!(
            w[1]["seq"].as_u64(),
            w[0]["seq"].as_u64().map(|s| s + 1),
            "{w:?}"
        );
    }
    for key in [
        "seq",
        "count",
        "t_first_us",
        "t_last_us",
        "width",
        "height",
        "dropped_before",
    ] {
        assert!(rows[0].get(key).is_some(), "echo lacks {key}: {}", rows[0]);
    }
    assert_eq!(rows[0]["width"], 346);

    let lat = d.cli(&["latency", "panoptes/dvs/events", "--count", "200", "--json"]);
    assert!(
        lat.status.success(),
        "{}",
        String::from_utf8_lossy(&lat.stderr)
    );
    let l = &json_lines(&String::from_utf8_lossy(&lat.stdout))[0];
    assert_eq!(l["n"], 200);
    let (p50, p99, max) = (
        l["p50_us"].as_f64().expect("p50"),
        l["p99_us"].as_f64().expect("p99"),
        l["max_us"].as_f64().expect("max"),
    );
    assert!(p50 > 0.0 && p50 <= p99 && p99 <= max, "{l}");

    let status = d.cli(&["status", "--json"]);
    assert!(status.status.success());
    let nodes = json_lines(&String::from_utf8_lossy(&status.stdout));
    let dvs = nodes
        .iter()
        .find(|n| n["name"] == "dvs")
        .expect("dvs in status");
    let st = &dvs["streams"][0];
    assert!(st["rate_hz"].as_f64() > Some(500.0), "{dvs}");
    assert!(st["subscribers"].as_u64().is_some(), "{dvs}");
    assert_eq!(st["drops"], 0, "{dvs}");
    assert_eq!(nodes.len(), 4, "two sources and two plugins: {nodes:?}");

    let dir = Scratch::new("snap");
    let png = dir.path("pano.png");
    let out = d.cli(&[
        "snapshot",
        "panoptes/pano/frames",
        "--out",
        &png.to_string_lossy(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (w, h) = png_size(&png);
    assert_eq!((w, h), (512, 256));
    let ev_png = dir.path("dvs.png");
    let out = d.cli(&[
        "snapshot",
        "panoptes/dvs/events",
        "--out",
        &ev_png.to_string_lossy(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(png_size(&ev_png), (346, 260));
}

fn png_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).expect("read png");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    let w = u32::from_be_bytes(bytes[16..20].try_into().expect("4 bytes"));
    let h = u32::from_be_bytes(bytes[20..24].try_into().expect("4 bytes"));
    (w, h)
}

#[test]
fn the_builtin_default_runs_simulated_sensors() {
    let mut d = Daemon::start_default();
    let frames = probe(
        &d,
        &["panoptes/pano/frames", "--count", "3"],
        Duration::from_secs(30),
    );
    assert_eq!(frames["received"], 3);
    let echo = d.cli(&["echo", "panoptes/pano/frames", "--count", "1", "--json"]);
    let h = &json_lines(&String::from_utf8_lossy(&echo.stdout))[0];
    assert_eq!(
        (h["width"].as_u64(), h["height"].as_u64()),
        (Some(3840), Some(1920))
    );
    let events = probe(
        &d,
        &["panoptes/dvs/events", "--count", "200"],
        Duration::from_secs(30),
    );
    // The default event camera runs at about 1 Mev/s in 1 ms packets.
    let per_packet = events["elements"].as_u64().expect("elements") as f64 / 200.0;
    assert!(
        (500.0..2000.0).contains(&per_packet),
        "{per_packet} events per packet"
    );
    let start = Instant::now();
    let status = d.signal_and_wait("INT");
    assert!(status.success(), "SIGINT must stop cleanly: {status}");
    assert!(
        start.elapsed() < Duration::from_secs(5),
        "shutdown took {:?}",
        start.elapsed()
    );
}

fn small_config(source: &str) -> String {
    format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"{source}\"\nkind = \"test-frames\"\nwidth = 64\nheight = 64\nfps = 50.0\n"
    )
}

fn services(d: &Daemon) -> Vec<String> {
    let out = d.cli(&["list", "--json"]);
    json_lines(&String::from_utf8_lossy(&out.stdout))
        .iter()
        .filter_map(|r| r["service"].as_str().map(str::to_owned))
        .collect()
}

fn wait_for(what: &str, timeout: Duration, mut ok: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !ok() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sighup_applies_a_valid_file_and_keeps_running_on_an_invalid_one() {
    let mut d = Daemon::start(&small_config("first"));
    let path = d.config_path().expect("config path").to_path_buf();
    std::fs::write(&path, small_config("second")).expect("rewrite config");
    d.signal("HUP");
    wait_for("the reloaded source", Duration::from_secs(20), || {
        let s = services(&d);
        s.iter().any(|n| n == "panoptes/second/frames")
    });
    let s = probe(
        &d,
        &["panoptes/second/frames", "--count", "5", "--verify-pattern"],
        Duration::from_secs(20),
    );
    assert_eq!(s["mismatches"], 0, "{s}");

    // An invalid file is rejected; the running pipeline carries on.
    std::fs::write(&path, "[[source]]\nname = \"x\"\nkind = \"nope\"\n").expect("rewrite config");
    d.signal("HUP");
    wait_for("the rejection in the log", Duration::from_secs(10), || {
        d.log().contains("keeping the running configuration")
    });
    let s = probe(
        &d,
        &["panoptes/second/frames", "--count", "5"],
        Duration::from_secs(20),
    );
    assert_eq!(s["received"], 5, "{s}");
    assert!(
        d.log().contains(":3:8: source[0].kind: "),
        "the log names the position: {}",
        d.log()
    );
    assert!(d.signal_and_wait("TERM").success());
}

#[test]
fn a_second_daemon_in_the_same_domain_is_refused() {
    let d = Daemon::start(&small_config("only"));
    let out = Command::new(bin("panoptesd"))
        .arg("--config")
        .arg(d.config_path().expect("config"))
        .env("PANOPTES_DOMAIN", &d.domain)
        .output()
        .expect("run second panoptesd");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("another panoptesd"), "{err}");
    // The first one is untouched.
    let s = probe(
        &d,
        &["panoptes/only/frames", "--count", "3", "--verify-pattern"],
        Duration::from_secs(20),
    );
    assert_eq!(s["mismatches"], 0, "{s}");
}

#[test]
fn systemd_notifications_ready_status_watchdog_stopping() {
    use std::os::unix::net::UnixDatagram;
    let dir = Scratch::new("notify");
    let sock_path = dir.path("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).expect("bind notify socket");
    sock.set_read_timeout(Some(Duration::from_millis(200)))
        .expect("timeout");
    let sock_str = sock_path.to_string_lossy().to_string();
    let mut d = Daemon::start_with_env(
        &small_config("cam"),
        &[
            ("NOTIFY_SOCKET", sock_str.as_str()),
            ("WATCHDOG_USEC", "400000"),
        ],
    );
    let mut seen = String::new();
    let mut buf = [0u8; 4096];
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline
        && !(seen.contains("READY=1") && seen.contains("WATCHDOG=1") && seen.contains("STATUS="))
    {
        if let Ok(n) = sock.recv(&mut buf) {
            seen.push_str(&String::from_utf8_lossy(&buf[..n]));
            seen.push('\n');
        }
    }
    assert!(seen.contains("READY=1"), "{seen}");
    assert!(seen.contains("WATCHDOG=1"), "{seen}");
    assert!(seen.contains("STATUS=cam/frames"), "{seen}");
    assert!(d.signal_and_wait("TERM").success());
    let mut tail = String::new();
    while let Ok(n) = sock.recv(&mut buf) {
        tail.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    assert!(tail.contains("STOPPING=1"), "{tail}");
}
