//! The `evk4` source end to end: the real daemon runs the EVK4 driver over its device emulator
//! (`emulate = "<recording.raw>"`: the same driver code as on USB, below it the emulator serving
//! the recording instead of libusb), and subscribers in other processes receive its events.

use std::time::{Duration, Instant};

use panoptes_tests::{Daemon, bin, expected, finish, fixture, json_lines};

const RECORDING: &str = "moving_edges_evt3.raw";

fn probe(d: &Daemon, args: &[&str]) -> serde_json::Value {
    let child = d.spawn_in_domain(&bin("panoptes-probe"), args);
    let (ok, out, err) = finish(child, Duration::from_secs(90));
    let s = json_lines(&out)
        .into_iter()
        .rev()
        .find(|v| v.get("received").is_some())
        .unwrap_or_else(|| panic!("no summary from the probe: {out} {err}\n{}", d.log()));
    assert!(ok, "probe failed: {s} {err}\n{}", d.log());
    s
}

/// The `evk4` source's line in `panoptes status --json` (one line per node).
fn status(d: &Daemon) -> serde_json::Value {
    let out = d.cli(&["status", "--json", "--timeout-s", "5"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    json_lines(&text)
        .into_iter()
        .find(|n| n["name"] == "cam")
        .unwrap_or_else(|| panic!("no node cam in {text}"))
}

fn events_stream(source: &serde_json::Value) -> serde_json::Value {
    source["streams"]
        .as_array()
        .and_then(|s| s.iter().find(|s| s["stream"] == "events").cloned())
        .unwrap_or_else(|| panic!("no events stream in {source}"))
}

#[test]
fn an_emulated_evk4_delivers_every_event_of_a_raw_recording() {
    let (Some(path), Some(want)) = (fixture(&format!("events/{RECORDING}")), expected(RECORDING))
    else {
        return;
    };
    let toml = format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"cam\"\nkind = \"evk4\"\n\
         emulate = {path:?}\nspeed = 8.0\nwait_subscribers = 1\n\n\
         [source.qos.events]\nbuffer = 1024\n"
    );
    let d = Daemon::start(&toml);
    let count = want["count"].as_u64().expect("count").to_string();
    let s = probe(
        &d,
        &[
            "panoptes/cam/events",
            "--until-events",
            &count,
            "--timeout-s",
            "60",
        ],
    );
    for key in [
        "count", "t_first", "t_last", "sum_dt", "sum_x", "sum_y", "on_count", "width", "height",
    ] {
        assert_eq!(s[key], want[key], "{key} differs: got {s}, want {want}");
    }
    assert_eq!(s["gaps"], 0, "{s}");
    assert_eq!(s["dropped_before"], 0, "{s}");
    let st = status(&d);
    assert_eq!(events_stream(&st)["source_drops"], 0, "{st}");
    assert_eq!(st["restarts"], 0, "{st}");
}

#[test]
fn an_unpaced_evk4_overflows_its_usb_ring_and_reports_the_loss() {
    let Some(path) = fixture(&format!("events/{RECORDING}")) else {
        return;
    };
    // The emulator serves as fast as memory copies; a ring of two 4 KiB transfers cannot hold
    // what arrives while the source decodes and publishes.
    let toml = format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"cam\"\nkind = \"evk4\"\n\
         emulate = {path:?}\nspeed = 0.0\nloop = true\ntransfers = 2\ntransfer_kib = 4\n\n\
         [source.qos.events]\nbuffer = 1024\n"
    );
    let d = Daemon::start(&toml);
    let s = probe(
        &d,
        &[
            "panoptes/cam/events",
            "--count",
            "2000",
            "--timeout-s",
            "30",
        ],
    );
    assert!(
        s["dropped_before"].as_u64().expect("dropped_before") > 0,
        "no loss reported in the headers: {s}"
    );
    let st = status(&d);
    let drops = events_stream(&st)["source_drops"]
        .as_u64()
        .expect("source_drops");
    assert!(drops > 0, "no loss in panoptes status: {st}");
}

#[test]
fn unplugged_fifty_times_the_emulated_evk4_recovers_without_a_restart() {
    let Some(path) = fixture(&format!("events/{RECORDING}")) else {
        return;
    };
    let toml = format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"cam\"\nkind = \"evk4\"\n\
         emulate = {path:?}\nspeed = 4.0\nloop = true\nemulate_unplug_every_ms = 50\n\
         emulate_unplugged_ms = 10\n\n[source.qos.events]\nbuffer = 1024\n"
    );
    let d = Daemon::start(&toml);
    let deadline = Instant::now() + Duration::from_secs(30);
    let reconnects = |log: &str| log.matches("evk4 reconnected").count();
    while reconnects(&d.log()) < 50 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = d.log();
    assert!(
        reconnects(&log) >= 50,
        "{} recoveries in 30 s:\n{log}",
        reconnects(&log)
    );
    // Still streaming, never restarted by the supervisor.
    let s = probe(
        &d,
        &[
            "panoptes/cam/events",
            "--until-events",
            "100000",
            "--timeout-s",
            "20",
        ],
    );
    assert!(s["count"].as_u64() >= Some(100_000), "{s}");
    let st = status(&d);
    assert_eq!(st["restarts"], 0, "{st}");
    assert_eq!(st["state"], "running", "{st}");
}

#[test]
fn headers_carry_host_times_of_the_sensor_times_from_the_clock_fit() {
    let Some(path) = fixture(&format!("events/{RECORDING}")) else {
        return;
    };
    // Speed 4: the 8 s recording loops every 2 s (its sensor time jumps, the fit restarts),
    // and sensor time runs 4 times faster than the host's: a drift of -750000 ppm.
    let toml = format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"cam\"\nkind = \"evk4\"\n\
         emulate = {path:?}\nspeed = 4.0\nloop = true\nwait_subscribers = 1\n\n\
         [source.qos.events]\nbuffer = 1024\n"
    );
    let d = Daemon::start(&toml);
    let node = panoptes_client::ipc::node_for("evk4-clock", Some(&d.domain)).expect("node");
    let options = panoptes_client::SubscribeOptions {
        wait_for_service: Some(Duration::from_secs(30)),
        ..panoptes_client::SubscribeOptions::default()
    };
    let mut sub = panoptes_client::subscribe_events(&node, "panoptes/cam/events", &options)
        .expect("subscribe");
    let (mut packets, mut last_host, mut worst_lag_ns) = (0u64, 0u64, 0u64);
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(5) {
        let Some(p) = sub.recv_timeout(Duration::from_secs(1)).expect("recv") else {
            continue;
        };
        let recv_ns = panoptes_client::monotonic_ns();
        let h = *p.header();
        if h.count == 0 {
            continue;
        }
        packets += 1;
        assert!(h.t_host_ns > 0, "no host time: {h:?}");
        assert!(
            h.arrival_ns > 0 && h.arrival_ns <= h.host_ns && h.host_ns <= recv_ns,
            "arrival, publish and receive out of order: {h:?}, received at {recv_ns}"
        );
        // The first event happened before its buffer arrived, and not long before: the host
        // time estimate lies between (1 ms of slack for the fit's line).
        assert!(
            h.t_host_ns <= h.arrival_ns + 1_000_000,
            "host time of the first event after the buffer's arrival: {h:?}"
        );
        let lag = recv_ns - h.t_host_ns.min(recv_ns);
        assert!(
            lag < 500_000_000,
            "host time {} ms before receipt: {h:?}",
            lag / 1_000_000
        );
        worst_lag_ns = worst_lag_ns.max(lag);
        assert!(h.t_host_ns >= last_host, "host time went back: {h:?}");
        last_host = h.t_host_ns;
    }
    assert!(packets > 100, "{packets} packets");
    println!(
        "{packets} packets, worst receive - t_host: {:.1} ms",
        worst_lag_ns as f64 / 1e6
    );
    // The fit in panoptes status: the drift of a 4x replay, restarted by the loops.
    let st = status(&d);
    let clock = &events_stream(&st)["clock"];
    let drift = clock["drift_ppm"].as_f64().expect("drift_ppm");
    assert!((-800_000.0..-700_000.0).contains(&drift), "{clock}");
    assert!(clock["restarts"].as_u64() >= Some(1), "{clock}");
    assert!(clock["residual_us"].as_f64().is_some(), "{clock}");
}

/// The `raw` stream carries the recording's words byte for byte. The USB transfers land in
/// loaned `raw` samples (the emulator writes straight into shared memory) or, when none is
/// free, in the ring's own buffers that are then copied: either way the concatenated payloads
/// a subscriber in another process receives are exactly the file's data words.
#[test]
fn the_raw_samples_are_the_recordings_words_byte_for_byte() {
    let Some(path) = fixture(&format!("events/{RECORDING}")) else {
        return;
    };
    let file = std::fs::read(&path).expect("recording");
    let (_, header_len) = panoptes_codec::evt::RawHeader::parse(&file).expect("RAW header");
    let words = &file[header_len..file.len() - (file.len() - header_len) % 2];
    let toml = format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"cam\"\nkind = \"evk4\"\n\
         emulate = {path:?}\nspeed = 8.0\nwait_subscribers = 1\n\n\
         [source.qos.events]\nbuffer = 1024\n\n[source.qos.raw]\nbuffer = 1024\nmax_loaned = 16\n"
    );
    let d = Daemon::start(&toml);
    let node = panoptes_client::ipc::node_for("evk4-raw", Some(&d.domain)).expect("node");
    let options = panoptes_client::SubscribeOptions {
        wait_for_service: Some(Duration::from_secs(30)),
        ..panoptes_client::SubscribeOptions::default()
    };
    // Raw first: the source starts streaming once the events subscriber below is there.
    let mut raw =
        panoptes_client::subscribe_raw(&node, "panoptes/cam/raw", &options).expect("subscribe raw");
    let mut events = panoptes_client::subscribe_events(&node, "panoptes/cam/events", &options)
        .expect("subscribe events");
    let mut got = Vec::with_capacity(words.len());
    let mut next_seq = None;
    let deadline = Instant::now() + Duration::from_secs(60);
    while got.len() < words.len() && Instant::now() < deadline {
        while events
            .recv_timeout(Duration::ZERO)
            .expect("events")
            .is_some()
        {}
        let Some(p) = raw.recv_timeout(Duration::from_millis(100)).expect("raw") else {
            continue;
        };
        let h = *p.header();
        assert_eq!(h.format, panoptes_proto::raw_format::EVT3, "{h:?}");
        assert_eq!((h.width, h.height), (1280, 720), "{h:?}");
        assert_eq!(
            h.flags & panoptes_proto::flags::FIRST_AFTER_OVERFLOW,
            0,
            "loss: {h:?}"
        );
        assert_eq!(h.len as usize, p.data().len(), "{h:?}");
        if let Some(n) = next_seq {
            assert_eq!(h.seq, n, "a raw packet is missing");
        }
        next_seq = Some(h.seq + 1);
        got.extend_from_slice(p.data());
    }
    assert_eq!(got.len(), words.len(), "raw bytes received\n{}", d.log());
    let first_difference = got.iter().zip(words).position(|(a, b)| a != b);
    assert_eq!(
        first_difference, None,
        "raw payloads differ from the file's words"
    );
}
