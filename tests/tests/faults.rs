//! Fault tests (issue 10): killed subscribers, a killed daemon, slow subscribers, too many
//! subscribers. The real `panoptesd`, the real `panoptes` CLI and `panoptes-probe` subscribers,
//! each in its own process, each test in its own `PANOPTES_DOMAIN`.

use std::io::{BufRead as _, BufReader};
use std::process::Child;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use panoptes_tests::{Daemon, bin, finish, fixture, json_lines};

/// A small frame source (test pattern) and an event source (test pattern).
fn config(extra: &str) -> String {
    format!(
        r#"
[daemon]
status_interval_ms = 100
stall_timeout_ms = 1000

[[source]]
name = "pano"
kind = "sim-panoramic"
width = 256
height = 128
fps = 100.0
pattern = "test"
{extra}

[[source]]
name = "dvs"
kind = "sim-events"
width = 346
height = 260
rate_mev_s = 0.5
packet_us = 1000
pattern = "test"
"#
    )
}

/// The status line of node `node` and its stream `stream`.
fn stream_status(d: &Daemon, node: &str, stream: &str) -> serde_json::Value {
    let out = d.cli(&["status", "--json", "--timeout-s", "5"]);
    assert!(
        out.status.success(),
        "status failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let nodes = json_lines(&String::from_utf8_lossy(&out.stdout));
    let n = nodes
        .iter()
        .find(|n| n["name"] == node)
        .unwrap_or_else(|| panic!("no node {node} in {nodes:?}"));
    n["streams"]
        .as_array()
        .and_then(|s| s.iter().find(|s| s["stream"] == stream))
        .cloned()
        .unwrap_or_else(|| panic!("no stream {stream} in {n}"))
}

/// Reads `child`'s stdout lines on a thread: (arrival time, line).
fn lines_of(child: &mut Child) -> mpsc::Receiver<(Instant, String)> {
    let stdout = child.stdout.take().expect("stdout piped");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send((Instant::now(), line)).is_err() {
                break;
            }
        }
    });
    rx
}

/// Waits for a line containing `what`, failing after `timeout`.
fn wait_line(rx: &mpsc::Receiver<(Instant, String)>, what: &str, timeout: Duration) -> Instant {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok((t, line)) if line.contains(what) => return t,
            Ok(_) => {}
            Err(_) => panic!("no line with {what:?} within {timeout:?}"),
        }
    }
}

/// The last JSON summary line (`"received"`) of a finished probe.
fn summary(out: &str, err: &str) -> serde_json::Value {
    json_lines(out)
        .into_iter()
        .rev()
        .find(|v| v.get("received").is_some())
        .unwrap_or_else(|| panic!("no probe summary in {out:?}; stderr {err}"))
}

/// Asks a probe to stop (SIGTERM: it prints its summary) and returns what `finish` does.
fn stop_probe(child: Child) -> (bool, String, String) {
    let ok = std::process::Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status()
        .expect("run kill")
        .success();
    assert!(ok);
    finish(child, Duration::from_secs(20))
}

fn kill9(child: &mut Child) {
    let ok = std::process::Command::new("kill")
        .arg("-KILL")
        .arg(child.id().to_string())
        .status()
        .expect("run kill")
        .success();
    assert!(ok);
    let _ = child.wait();
}

/// Files of `domain` in /dev/shm (iceoryx2's segments of that domain).
fn shm_files(domain: &str) -> Vec<String> {
    let prefix = format!("iox2.{domain}.");
    let mut v: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&prefix))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn subscribers_killed_while_holding_samples_never_starve_the_publisher() {
    // Four subscribers at most: without cleanup of the dead ones, the fifth kill would already
    // leave no room.
    let d = Daemon::start(&config(
        "[source.qos.frames]\nmax_subscribers = 4\nbuffer = 2\n",
    ));
    let steady = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/pano/frames",
            "--duration-s",
            "40",
            "--verify-pattern",
            "--buffer",
            "2",
        ],
    );
    let start = Instant::now();
    for round in 0..50 {
        let mut holder = d.spawn_in_domain(
            &bin("panoptes-probe"),
            &["panoptes/pano/frames", "--hold", "2", "--timeout-s", "10"],
        );
        let rx = lines_of(&mut holder);
        wait_line(&rx, "\"holding\":2", Duration::from_secs(10));
        kill9(&mut holder);
        if round % 10 == 9 {
            let s = stream_status(&d, "pano", "frames");
            assert_eq!(s["loan_failures"], 0, "round {round}: {s}");
        }
    }
    eprintln!("50 kills in {:?}", start.elapsed());
    // A new subscriber still gets a place and frames.
    let late = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &["panoptes/pano/frames", "--count", "20", "--verify-pattern"],
    );
    let (ok, out, err) = finish(late, Duration::from_secs(30));
    let s = summary(&out, &err);
    assert!(ok, "a subscriber after 50 kills failed: {s} {err}");
    assert_eq!(s["mismatches"], 0, "{s}");
    let s = stream_status(&d, "pano", "frames");
    assert_eq!(
        s["loan_failures"], 0,
        "the publisher ran out of samples: {s}"
    );
    // The steady subscriber saw every frame, in order, intact.
    let stop = stop_probe(steady);
    let st = summary(&stop.1, &stop.2);
    assert!(st["received"].as_u64() > Some(100), "{st}");
    assert_eq!(st["gaps"], 0, "the steady subscriber lost frames: {st}");
    assert_eq!(st["restarts"], 0, "{st}");
    assert_eq!(st["mismatches"], 0, "{st}");
}

#[test]
fn a_daemon_killed_with_sigkill_is_restarted_clean_and_clients_reconnect() {
    let mut d = Daemon::start(&config(""));
    let mut frames = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/pano/frames",
            "--duration-s",
            "60",
            "--verify-pattern",
            "--progress",
        ],
    );
    let mut events = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/dvs/events",
            "--duration-s",
            "60",
            "--verify-pattern",
            "--progress",
        ],
    );
    let frx = lines_of(&mut frames);
    let erx = lines_of(&mut events);
    wait_line(&frx, "\"progress\":50", Duration::from_secs(20));
    wait_line(&erx, "\"progress\":50", Duration::from_secs(20));
    let mut files_before = shm_files(&d.domain);
    for round in 0..3 {
        let status = d.signal_and_wait("KILL");
        assert!(
            !status.success(),
            "round {round}: SIGKILL is not a clean exit"
        );
        std::thread::sleep(Duration::from_millis(300));
        // Drain what arrived before the kill.
        while frx.try_recv().is_ok() {}
        while erx.try_recv().is_ok() {}
        // Measured from the new daemon's start: its own start-up counts against the 2 s.
        let up = Instant::now();
        d.restart();
        let tf = wait_line(&frx, "\"progress\"", Duration::from_secs(10));
        let te = wait_line(&erx, "\"progress\"", Duration::from_secs(10));
        let (df, de) = (
            tf.saturating_duration_since(up),
            te.saturating_duration_since(up),
        );
        eprintln!("round {round}: frames back after {df:?}, events after {de:?}");
        assert!(
            df < Duration::from_secs(2) && de < Duration::from_secs(2),
            "round {round}: clients took {df:?} / {de:?} to reconnect"
        );
        // The dead daemon's resources were taken over or removed: nothing accumulates (once
        // the status queries of `restart` are gone).
        std::thread::sleep(Duration::from_millis(1000));
        let files = shm_files(&d.domain);
        let stale: Vec<&String> = files_before
            .iter()
            .filter(|f| f.ends_with(".data") && files.contains(f))
            .collect();
        assert!(
            stale.is_empty(),
            "round {round}: the killed daemon's sample segments are still there: {stale:?}"
        );
        let new: Vec<&String> = files.iter().filter(|f| !files_before.contains(f)).collect();
        let gone: Vec<&String> = files_before.iter().filter(|f| !files.contains(f)).collect();
        assert!(
            files.len() <= files_before.len(),
            "round {round}: stale segments left: {} files before, {} now\nnew {new:?}\ngone {gone:?}",
            files_before.len(),
            files.len()
        );
        files_before = files;
    }
    for (child, rx) in [(frames, frx), (events, erx)] {
        let _ = stop_probe(child);
        let mut s = None;
        while let Ok((_, line)) = rx.recv_timeout(Duration::from_secs(10)) {
            if line.contains("\"received\"") {
                s = serde_json::from_str::<serde_json::Value>(&line).ok();
            }
        }
        let s = s.expect("no probe summary");
        assert!(s["restarts"].as_u64() >= Some(3), "{s}");
        assert_eq!(s["mismatches"], 0, "{s}");
    }
}

#[test]
fn a_slow_subscriber_never_blocks_the_publisher_and_its_drops_are_counted_exactly() {
    let Some(raw) = fixture("events/moving_edges_evt3.raw") else {
        return;
    };
    let expected = panoptes_tests::expected("moving_edges_evt3.raw").expect("expected.json");
    let d = Daemon::start(&format!(
        r#"
[daemon]
status_interval_ms = 100

[[source]]
name = "rec"
kind = "replay"
path = "{}"
speed = 1.0
wait_subscribers = 2
"#,
        raw.display()
    ));
    let fast = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/rec/events",
            "--until-events",
            &expected["count"].to_string(),
            "--timeout-s",
            "60",
        ],
    );
    let slow = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/rec/events",
            "--sleep-ms",
            "5",
            "--buffer",
            "8",
            "--duration-s",
            "12",
        ],
    );
    let (ok, out, err) = finish(fast, Duration::from_secs(90));
    let f = summary(&out, &err);
    assert!(ok, "the fast subscriber missed events: {f} {err}");
    assert_eq!(f["gaps"], 0, "{f}");
    for key in ["count", "sum_dt", "sum_x", "sum_y", "on_count"] {
        assert_eq!(f[key], expected[key], "{key}: {f}");
    }
    let (ok, out, err) = finish(slow, Duration::from_secs(60));
    let s = summary(&out, &err);
    assert!(ok, "{s} {err}");
    let lost = s["lost"].as_u64().expect("lost");
    assert!(lost > 100, "the slow subscriber was not slow: {s}");
    // Both subscribers were there from the first packet, the file is over and the slow one
    // drained its queue: every packet it did not receive was discarded by the publisher, so
    // the publisher's count is exactly published - received. (The gaps it saw are those
    // drops minus the ones after its last packet, which it cannot see.)
    let st = stream_status(&d, "rec", "events");
    let published = st["published"].as_u64().expect("published");
    let received = s["received"].as_u64().expect("received");
    let drops = st["drops"]
        .as_u64()
        .expect("drop-newest streams count drops");
    assert_eq!(
        drops,
        published - received,
        "status drops {st} vs the slow subscriber's {s}"
    );
    let unseen_tail = published - 1 - s["last_seq"].as_u64().expect("last_seq");
    assert_eq!(drops, lost + unseen_tail, "{st} {s}");
    assert_eq!(st["loan_failures"], 0, "{st}");
    let text = String::from_utf8_lossy(&d.cli(&["status"]).stdout).into_owned();
    assert!(
        text.contains(&drops.to_string()),
        "`panoptes status` does not show the {drops} drops:\n{text}"
    );
}

#[test]
fn a_subscriber_over_the_limit_gets_a_clear_error_and_the_others_are_unaffected() {
    let d = Daemon::start(&config("[source.qos.frames]\nmax_subscribers = 2\n"));
    let a = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &["panoptes/pano/frames", "--count", "300", "--verify-pattern"],
    );
    let b = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &["panoptes/pano/frames", "--count", "300", "--verify-pattern"],
    );
    // Both are connected once the stream reports two subscribers.
    let deadline = Instant::now() + Duration::from_secs(20);
    while stream_status(&d, "pano", "frames")["subscribers"] != 2 {
        assert!(Instant::now() < deadline, "two subscribers never connected");
        std::thread::sleep(Duration::from_millis(50));
    }
    for tool in ["probe", "cli"] {
        let third = if tool == "probe" {
            d.spawn_in_domain(
                &bin("panoptes-probe"),
                &["panoptes/pano/frames", "--count", "1"],
            )
        } else {
            d.spawn_in_domain(
                &bin("panoptes"),
                &["echo", "panoptes/pano/frames", "--count", "1", "--json"],
            )
        };
        let started = Instant::now();
        let (ok, _, err) = finish(third, Duration::from_secs(20));
        assert!(!ok, "{tool}: a third subscriber was accepted");
        assert!(
            err.contains("panoptes/pano/frames") && err.contains("maximum of 2 subscribers"),
            "{tool}: unclear error: {err}"
        );
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "{tool}: the refusal took {:?}",
            started.elapsed()
        );
    }
    for child in [a, b] {
        let (ok, out, err) = finish(child, Duration::from_secs(30));
        let s = summary(&out, &err);
        assert!(ok, "{s} {err}");
        assert_eq!(s["gaps"], 0, "{s}");
        assert_eq!(s["mismatches"], 0, "{s}");
    }
}

#[test]
fn streams_larger_than_the_shared_memory_are_refused_at_start() {
    // 64 subscribers x (64 + 4) queued and borrowed 8192x8192 RGB frames (835 GB): far beyond any
    // machine's /dev/shm. tmpfs would accept the sparse segment and the daemon would die of
    // SIGBUS when the pool filled; it must refuse at once instead.
    let dir = panoptes_tests::Scratch::new("shm");
    let path = dir.write(
        "big.toml",
        r#"
[[source]]
name = "big"
kind = "test-frames"
width = 8192
height = 8192
format = "rgb8"
fps = 1.0

[source.qos.frames]
max_subscribers = 64
buffer = 64
"#,
    );
    let out = std::process::Command::new(bin("panoptesd"))
        .arg("--config")
        .arg(&path)
        .env("PANOPTES_DOMAIN", panoptes_tests::unique_domain("shm"))
        .stdin(std::process::Stdio::null())
        .output()
        .expect("run panoptesd");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the daemon accepted it: {err}");
    assert_eq!(out.status.code(), Some(1), "not a clean error exit: {err}");
    assert!(
        err.contains("panoptes/big/frames needs") && err.contains("/dev/shm has only"),
        "unclear error: {err}"
    );
}

/// The status line of node `node`.
fn node_status(d: &Daemon, node: &str) -> serde_json::Value {
    let out = d.cli(&["status", "--json", "--timeout-s", "5"]);
    json_lines(&String::from_utf8_lossy(&out.stdout))
        .into_iter()
        .find(|n| n["name"] == node)
        .unwrap_or_else(|| panic!("no node {node}"))
}

#[test]
fn a_panicking_or_stalling_plugin_is_restarted_and_the_rest_keeps_running() {
    // (A 160 ms input queue for the healthy stream's probe: a 2-core machine running other
    // tests may not schedule it for longer than the default 20 ms.)
    let d = Daemon::start(&config(
        r#"
[source.qos.frames]
buffer = 16

[[plugin]]
name = "panicky"
kind = "fault-inject"
input = "pano"
panic_after = 50

[[plugin]]
name = "stally"
kind = "fault-inject"
input = "pano"
stall_after = 30
stall_ms = 2500

[[plugin]]
name = "after-stally"
kind = "downscale"
input = "stally"
factor = 2
"#,
    ));
    // The healthy streams, from before the first fault to well after several: untouched.
    let pano = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/pano/frames",
            "--duration-s",
            "8",
            "--verify-pattern",
        ],
    );
    let dvs = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/dvs/events",
            "--duration-s",
            "8",
            "--verify-pattern",
        ],
    );
    // The faulty plugins' own streams keep coming back (a restart each time).
    let panicky = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/panicky/frames",
            "--count",
            "150",
            "--timeout-s",
            "30",
        ],
    );
    let downstream = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/after-stally/frames",
            "--count",
            "60",
            "--timeout-s",
            "30",
        ],
    );
    for (name, child) in [("pano", pano), ("dvs", dvs)] {
        let (ok, out, err) = finish(child, Duration::from_secs(40));
        let s = summary(&out, &err);
        assert!(ok, "{name}: {s} {err}");
        assert_eq!(s["gaps"], 0, "{name}: {s}");
        assert_eq!(s["restarts"], 0, "{name}: {s}");
        assert_eq!(s["mismatches"], 0, "{name}: {s}");
    }
    let (ok, out, err) = finish(panicky, Duration::from_secs(40));
    let s = summary(&out, &err);
    assert!(
        ok,
        "the panicking plugin's stream stopped: {s} {err}\n{}",
        d.log()
    );
    let (ok, out, err) = finish(downstream, Duration::from_secs(40));
    let s = summary(&out, &err);
    assert!(
        ok,
        "the plugin downstream of the stalled one got nothing: {s} {err}\n{}",
        d.log()
    );
    let p = node_status(&d, "panicky");
    assert!(p["restarts"].as_u64() >= Some(2), "{p}");
    // It panics again after every 50 frames: running, or waiting out its back-off.
    assert!(p["state"] == "running" || p["state"] == "restarting", "{p}");
    let st = node_status(&d, "stally");
    assert!(st["stalls"].as_u64() >= Some(2), "{st}");
    assert!(st["restarts"].as_u64() >= st["stalls"].as_u64(), "{st}");
    assert_eq!(st["state"], "running", "{st}");
    let log = d.log();
    assert!(log.contains("panicking on input frame 50"), "{log}");
    assert!(log.contains("stalled: inside one call"), "{log}");
}

#[test]
fn a_plugin_that_falls_behind_counts_the_input_it_missed() {
    // A 600 ms pause (under the 1 s stall timeout) at 100 frames/s: the plugin's input queue
    // overflows and it misses frames, which the daemon counts, logs and shows.
    let d = Daemon::start(&config(
        r#"
[[plugin]]
name = "laggy"
kind = "fault-inject"
input = "pano"
stall_after = 20
stall_ms = 600
"#,
    ));
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    let st = loop {
        let st = node_status(&d, "laggy");
        if st["input_lost"].as_u64() > Some(0) || std::time::Instant::now() > deadline {
            break st;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let lost = st["input_lost"].as_u64().expect("input_lost");
    // 60 frames arrive during the pause; the input queue holds a few of them.
    assert!((20..=70).contains(&lost), "{st}");
    assert_eq!(st["stalls"], 0, "{st}");
    assert_eq!(st["state"], "running", "{st}");
    let log = d.log();
    assert!(log.contains("fell behind its input"), "{log}");
    let text = String::from_utf8_lossy(&d.cli(&["status", "--timeout-s", "5"]).stdout).into_owned();
    assert!(
        text.contains(&format!(
            "laggy            fell behind its input pano: {lost} input"
        )),
        "{text}"
    );
}
