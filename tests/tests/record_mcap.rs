//! `panoptes record SERVICE... OUT.mcap` against the real daemon, the files read by independent
//! readers in the Python of `$PANOPTES_PEERS_PYTHON` (`tests/peers/check_mcap.py`: the `mcap`
//! reader with `mcap-ros2-support`'s CDR decoder, `rosbags`, faery for the events, PyAV for
//! H.264). Without that Python the reader checks print "skipped", except under `CI=true`, where
//! they fail; the recorder's own report is checked either way.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use panoptes_tests::{Daemon, bin, expected, finish, fixture, json_lines};
use serde_json::Value;

/// The peers' Python, or `None` (skip) outside CI.
fn peers_python() -> Option<PathBuf> {
    match std::env::var_os("PANOPTES_PEERS_PYTHON") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "PANOPTES_PEERS_PYTHON is not set (.ci/run sets it to the peers' virtualenv)"
            );
            println!(
                "skipped: PANOPTES_PEERS_PYTHON not set (a Python with mcap, mcap-ros2-support, rosbags, av, faery)"
            );
            None
        }
    }
}

/// Runs `check_mcap.py ARGS` and returns its JSON lines.
fn check_mcap(python: &Path, args: &[&str]) -> Vec<Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("peers/check_mcap.py");
    let out = Command::new(python)
        .arg(script)
        .args(args)
        .output()
        .expect("run check_mcap.py with $PANOPTES_PEERS_PYTHON");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "check_mcap.py {args:?} failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    json_lines(&stdout)
}

/// Records `args` (services and options; the output is appended last) and returns the
/// report: one line per topic, then the summary line.
fn record(d: &Daemon, args: &[&str], out: &Path) -> (Vec<Value>, Value) {
    let out_s = out.to_string_lossy().to_string();
    let mut all = vec!["record", "--json"];
    all.extend_from_slice(args);
    all.push(&out_s);
    let child = d.spawn_in_domain(&bin("panoptes"), &all);
    let (ok, stdout, err) = finish(child, Duration::from_secs(120));
    assert!(ok, "record failed: {stdout} {err}");
    let mut lines = json_lines(&stdout);
    let summary = lines.pop().expect("summary line");
    (lines, summary)
}

fn topic<'a>(lines: &'a [Value], name: &str) -> &'a Value {
    lines
        .iter()
        .find(|l| l["topic"] == name)
        .unwrap_or_else(|| panic!("no {name} in {lines:?}"))
}

#[test]
fn the_default_configuration_recorded_reads_in_mcap_and_rosbags() {
    let d = Daemon::start_default();
    let out = d.scratch_path("default.mcap");
    let (report, summary) = record(&d, &["--all", "--duration-s", "4"], &out);
    // Every data service of the default pipeline became a topic, without losses.
    for name in [
        "/panoptes/pano/frames",
        "/panoptes/pano-preview/frames",
        "/panoptes/dvs/events",
        "/panoptes/dvs-clean/events",
        "/panoptes/dvs-frame/frames",
        "/panoptes/dvs-ts/frames",
        "/panoptes/dvs-activity/frames",
    ] {
        let t = topic(&report, name);
        assert_eq!(t["errors"], 0, "{t}");
        assert!(t["skipped"].is_null(), "{t}");
    }
    // Whether the recorder keeps up with 3840x1920 RGB at 30 frames/s depends on the machine's
    // idle cores (BENCHMARKS.md); what is lost is reported per topic, and what was written
    // must read back whole.
    let pano = topic(&report, "/panoptes/pano/frames");
    assert_eq!(pano["schema"], "sensor_msgs/msg/Image");
    assert!(pano["messages"].as_u64().expect("n") >= 3, "{pano}");
    assert!(
        pano["lost"].is_u64() && pano["source_dropped"].is_u64(),
        "{pano}"
    );
    let dvs = topic(&report, "/panoptes/dvs/events");
    assert_eq!(dvs["schema"], "event_camera_msgs/msg/EventPacket");
    assert!(dvs["messages"].as_u64().expect("n") >= 3, "{dvs}");
    assert!(summary["chunks"].as_u64().expect("chunks") > 1, "{summary}");

    let Some(python) = peers_python() else { return };
    let lines = check_mcap(&python, &["topics", out.to_str().expect("utf-8")]);
    let file = lines.last().expect("file line");
    assert_eq!(file["message_count"], summary["messages"], "{file}");
    for r in report.iter().filter(|r| r["messages"].as_u64() > Some(0)) {
        let name = r["topic"].as_str().expect("topic");
        let got = topic(&lines, name);
        assert_eq!(got["schema"], r["schema"], "{got}");
        assert!(got["rosbags_error"].is_null(), "{got}");
        for reader in ["mcap", "rosbags"] {
            assert_eq!(got[reader]["count"], r["messages"], "{reader}: {got}");
        }
    }
    let pano = topic(&lines, "/panoptes/pano/frames");
    for reader in ["mcap", "rosbags"] {
        let n = pano[reader]["count"].as_u64().expect("count");
        assert_eq!(pano[reader]["sizes"]["3840x1920"], n, "{reader}: {pano}");
        assert_eq!(
            pano[reader]["encodings"],
            serde_json::json!(["rgb8"]),
            "{pano}"
        );
        assert!(pano[reader]["bad_length"].is_null(), "{reader}: {pano}");
    }
    let dvs = topic(&lines, "/panoptes/dvs/events");
    for reader in ["mcap", "rosbags"] {
        assert_eq!(
            dvs[reader]["encodings"],
            serde_json::json!(["evt3"]),
            "{dvs}"
        );
        assert_eq!(
            dvs[reader]["sizes"]["346x260"], dvs[reader]["count"],
            "{dvs}"
        );
        assert!(dvs[reader]["seq_not_increasing"].is_null(), "{dvs}");
    }
    let ts = topic(&lines, "/panoptes/dvs-ts/frames");
    assert_eq!(
        ts["mcap"]["encodings"],
        serde_json::json!(["32FC1"]),
        "{ts}"
    );
    // Two stacked planes ([OFF, ON]) of 346x260.
    assert_eq!(ts["mcap"]["sizes"]["346x520"], ts["mcap"]["count"], "{ts}");
}

/// A replay of `moving_edges_evt3.raw` recorded from its `events` (decoded, then encoded by our
/// EVT 3.0 writer) and `raw` (the file's words) streams: each topic's payloads concatenated,
/// decoded by faery, are exactly the fixture's events.
#[test]
fn an_evt3_replay_recorded_decodes_with_faery_to_the_fixture() {
    let name = "moving_edges_evt3.raw";
    let (Some(path), Some(want)) = (fixture(&format!("events/{name}")), expected(name)) else {
        return;
    };
    let toml = format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"rec\"\nkind = \"replay\"\n\
         path = {path:?}\nspeed = 4.0\nwait_subscribers = 1\nwait_streams = [\"raw\"]\n\n\
         [source.qos.events]\nbuffer = 1024\n\n[source.qos.raw]\nbuffer = 1024\n"
    );
    let d = Daemon::start(&toml);
    let out = d.scratch_path("replay.mcap");
    // 8 s of recording at speed 4.
    let (report, _) = record(&d, &["rec/events", "rec/raw", "--duration-s", "5"], &out);
    for t in ["/panoptes/rec/events", "/panoptes/rec/raw"] {
        let r = topic(&report, t);
        assert_eq!(r["lost"], 0, "{r}");
        assert_eq!(r["errors"], 0, "{r}");
        assert_eq!(r["schema"], "event_camera_msgs/msg/EventPacket", "{r}");
    }
    let Some(python) = peers_python() else { return };
    for t in ["/panoptes/rec/events", "/panoptes/rec/raw"] {
        let lines = check_mcap(
            &python,
            &["events", out.to_str().expect("utf-8"), t, "1280", "720"],
        );
        let got = &lines[0];
        assert_eq!(got["status"], "ok", "{got}");
        for key in [
            "count", "t_first", "t_last", "sum_dt", "sum_x", "sum_y", "on_count",
        ] {
            assert_eq!(got["summary"][key], want[key], "{t}: {key}: {got}");
        }
    }
}

/// An emulated THETA Z1's H.264 `raw` stream recorded as `foxglove_msgs/msg/CompressedVideo`:
/// from the first keyframe on, every message decodes with FFmpeg (PyAV) to 3840x1920.
#[test]
fn theta_h264_recorded_as_compressed_video_decodes_with_pyav() {
    let toml = "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"theta\"\nkind = \"uvc\"\n\
                model = \"theta-z1\"\ncodec = \"h264\"\nwidth = 3840\nheight = 1920\nfps = 29.97\n\
                output = \"nv12\"\nraw = true\nemulate = true\nemulate_loop_frames = 8\n\
                emulate_idr_period = 4\n\n[source.qos.raw]\nbuffer = 64\n";
    let d = Daemon::start(toml);
    let out = d.scratch_path("theta.mcap");
    let (report, _) = record(&d, &["theta/raw", "--duration-s", "5"], &out);
    let r = topic(&report, "/panoptes/theta/raw");
    assert_eq!(r["schema"], "foxglove_msgs/msg/CompressedVideo", "{r}");
    assert_eq!(r["lost"], 0, "{r}");
    let n = r["messages"].as_u64().expect("messages");
    // 30 frames/s on an idle machine; the emulator's pace on a loaded one is far lower.
    assert!(n >= 8, "{r}");
    let Some(python) = peers_python() else { return };
    let lines = check_mcap(
        &python,
        &["h264", out.to_str().expect("utf-8"), "/panoptes/theta/raw"],
    );
    let got = &lines[0];
    assert_eq!(got["messages"], n, "{got}");
    let from_key = n - got["skipped_before_keyframe"].as_u64().expect("skipped");
    assert!(got["skipped_before_keyframe"].as_u64() < Some(4), "{got}");
    assert!(got["keyframes"].as_u64() >= Some(n / 4), "{got}");
    // FFmpeg's decoder may hold a frame back (output delay): all come out by the flush.
    assert!(
        got["per_message_ok"].as_u64() >= Some(from_key - 2),
        "{got}"
    );
    assert_eq!(got["decoded"], from_key, "{got}");
    assert_eq!(got["sizes"]["3840x1920"], from_key, "{got}");
}

/// Records until a signal; returns the file.
fn record_until(d: &Daemon, name: &str, signal: &str) -> (PathBuf, String) {
    let out = d.scratch_path(name);
    let out_s = out.to_string_lossy().to_string();
    let child = d.spawn_in_domain(
        &bin("panoptes"),
        &[
            "record",
            "--json",
            "pano-preview/frames",
            "dvs/events",
            "dvs-ts/frames",
            &out_s,
        ],
    );
    std::thread::sleep(Duration::from_millis(3500));
    let ok = Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .expect("kill")
        .success();
    assert!(ok);
    let (_, stdout, _) = finish(child, Duration::from_secs(30));
    (out, stdout)
}

#[test]
fn sigterm_finishes_the_file_and_sigkill_leaves_every_complete_chunk_readable() {
    let d = Daemon::start_default();
    // SIGTERM (and SIGINT, the same path): a complete file with its summary.
    let (term, stdout) = record_until(&d, "term.mcap", "TERM");
    let mut lines = json_lines(&stdout);
    let summary = lines.pop().expect("summary line");
    assert!(summary["messages"].as_u64() > Some(100), "{stdout}");
    let events = topic(&lines, "/panoptes/dvs/events");
    assert_eq!(events["lost"], 0, "{events}");
    // SIGKILL: no summary, the open chunk cut.
    let (killed, stdout) = record_until(&d, "killed.mcap", "KILL");
    assert!(
        stdout.is_empty(),
        "a killed recorder reports nothing: {stdout}"
    );
    let len = std::fs::metadata(&killed).expect("killed file").len();
    assert!(len > 1000, "{len} bytes");
    let Some(python) = peers_python() else { return };
    let got = &check_mcap(&python, &["topics", term.to_str().expect("utf-8")]);
    assert_eq!(
        got.last().expect("file line")["message_count"],
        summary["messages"]
    );
    let cut = &check_mcap(&python, &["stream", killed.to_str().expect("utf-8")])[0];
    // Chunks close at least once a second: 3.5 s of recording leave complete chunks with
    // messages of every topic; the read ends at the open chunk (its placeholder length).
    for t in [
        "/panoptes/pano-preview/frames",
        "/panoptes/dvs/events",
        "/panoptes/dvs-ts/frames",
    ] {
        assert!(cut["by_topic"][t].as_u64() > Some(0), "{t}: {cut}");
    }
    assert!(
        cut["end"].as_str().is_some_and(|e| e.contains("CHUNK")),
        "{cut}"
    );
}

#[test]
fn record_arguments_keep_the_output_last() {
    let d = Daemon::start_default();
    let out = d.scratch_path("x.raw");
    let o = d.cli(&[
        "record",
        "dvs/events",
        "dvs-clean/events",
        out.to_str().expect("utf-8"),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(".mcap"), "{err}");
    let o = d.cli(&["record", "--all", "dvs/events", "x.mcap"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--all"));
}
