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
