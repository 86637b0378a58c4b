//! Frames under overload stay honest (issue 20): a frame plugin slower than its input drops
//! the frames it cannot keep up with, counts them in `panoptes status`, reports them in the
//! next output frame's `dropped_before`, and neither the source nor an event stream beside it
//! slows down or loses anything. The real `panoptesd`, CLI and `panoptes-probe` subscribers,
//! each in its own process, in the test's own `PANOPTES_DOMAIN`.

use std::time::Duration;

use panoptes_tests::{Daemon, bin, finish, json_lines};

/// 100 fps test-pattern frames into a pass-through that takes 25 ms per frame (at most 40
/// fps), and an event source beside them.
const CONFIG: &str = r#"
[daemon]
status_interval_ms = 200

[[source]]
name = "cam"
kind = "sim-panoramic"
width = 256
height = 128
fps = 100.0
pattern = "test"

[[plugin]]
name = "slow"
kind = "fault-inject"
input = "cam"
delay_ms = 25

[[source]]
name = "dvs"
kind = "sim-events"
width = 346
height = 260
rate_mev_s = 0.5
packet_us = 1000
pattern = "test"
"#;

/// The source's frame period, microseconds (`t_us` is frame index x period).
const PERIOD_US: i64 = 10_000;

fn summary(out: &str, err: &str) -> serde_json::Value {
    json_lines(out)
        .into_iter()
        .rev()
        .find(|v| v.get("received").is_some())
        .unwrap_or_else(|| panic!("no probe summary in {out:?}; stderr {err}"))
}

fn node_status(d: &Daemon, node: &str) -> serde_json::Value {
    let out = d.cli(&["status", "--json", "--timeout-s", "5"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    json_lines(&String::from_utf8_lossy(&out.stdout))
        .into_iter()
        .find(|n| n["name"] == node)
        .unwrap_or_else(|| panic!("no node {node}"))
}

#[test]
fn a_slow_frame_plugin_drops_and_counts_frames_and_nothing_else_slows() {
    let mut d = Daemon::start(CONFIG);
    d.wait_running(Duration::from_secs(20));
    let probe = |service: &str, extra: &[&str]| {
        let mut args = vec![service, "--duration-s", "4", "--timeout-s", "20"];
        args.extend_from_slice(extra);
        d.spawn_in_domain(&bin("panoptes-probe"), &args)
    };
    let slow = probe("panoptes/slow/frames", &["--frames-json"]);
    let cam = probe("panoptes/cam/frames", &["--verify-pattern"]);
    let dvs = probe("panoptes/dvs/events", &["--verify-pattern"]);
    let (ok_slow, out_slow, err_slow) = finish(slow, Duration::from_secs(30));
    let (ok_cam, out_cam, err_cam) = finish(cam, Duration::from_secs(30));
    let (ok_dvs, out_dvs, err_dvs) = finish(dvs, Duration::from_secs(30));
    assert!(
        ok_slow && ok_cam && ok_dvs,
        "{err_slow} {err_cam} {err_dvs}"
    );

    // The source keeps its rate: the plugin's slowness does not reach it.
    let cam = summary(&out_cam, &err_cam);
    let cam_frames = cam["received"].as_u64().expect("received");
    assert!(cam_frames >= 300, "the source slowed down: {cam}");
    assert_eq!(cam["gaps"], 0, "{cam}");
    assert_eq!(cam["mismatches"], 0, "{cam}");

    // The event stream beside it loses nothing.
    let dvs = summary(&out_dvs, &err_dvs);
    assert!(dvs["received"].as_u64() >= Some(3000), "{dvs}");
    assert_eq!(dvs["gaps"], 0, "{dvs}");
    assert_eq!(dvs["lost"], 0, "{dvs}");
    assert_eq!(dvs["mismatches"], 0, "{dvs}");

    // The plugin publishes what it can (at most 40 fps), and each output frame says how many
    // source frames are missing before it: exactly the slots between the two frames' times.
    let frames: Vec<serde_json::Value> = json_lines(&out_slow)
        .into_iter()
        .filter(|v| v.get("t_us").is_some())
        .collect();
    assert!(
        (60..=180).contains(&frames.len()),
        "{} output frames in 4 s",
        frames.len()
    );
    let mut reported = 0;
    for pair in frames.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        let skipped_slots =
            (b["t_us"].as_i64().expect("t_us") - a["t_us"].as_i64().expect("t_us")) / PERIOD_US - 1;
        let dropped = b["dropped_before"].as_i64().expect("dropped_before");
        assert_eq!(
            dropped, skipped_slots,
            "frame {b} reports {dropped} dropped, {skipped_slots} source frames are missing since {a}"
        );
        if dropped > 0 {
            assert_ne!(
                b["flags"].as_u64().expect("flags")
                    & u64::from(panoptes_proto::flags::FIRST_AFTER_OVERFLOW),
                0,
                "{b}"
            );
        }
        reported += dropped;
    }
    assert!(reported >= 100, "only {reported} drops reported in 4 s");

    // The status report counts them: the plugin's input losses and its stream's own drops.
    let s = node_status(&d, "slow");
    assert!(
        s["input_lost"].as_u64().expect("input_lost") >= reported as u64,
        "{s}"
    );
    let stream = &s["streams"][0];
    assert!(
        stream["source_drops"].as_u64().expect("source_drops") >= reported as u64,
        "{s}"
    );
    assert_eq!(s["restarts"], 0, "{s}");
    assert_eq!(s["state"], "running", "{s}");
    let cam = node_status(&d, "cam");
    assert_eq!(
        cam["streams"][0]["source_drops"], 0,
        "the source skipped frames: {cam}"
    );
}
