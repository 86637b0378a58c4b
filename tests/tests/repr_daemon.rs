//! The representation and filter plugins inside the daemon, received by subscribers in other
//! processes: on a replayed recording (window by window, the histogram's counts equal the
//! file's events; the filter keeps exactly what `panoptes events filter` keeps) and on the
//! built-in simulated event camera.

use std::time::{Duration, Instant};

use panoptes_codec::Event;
use panoptes_tests::{Daemon, bin, finish, fixture, json_lines};

const PERIOD_US: i64 = 100_000;

/// Every event of a file (small fixtures only).
fn read_all(path: &std::path::Path) -> Vec<Event> {
    let mut opened = panoptes_codec::open(path).expect("open fixture");
    let mut all = Vec::new();
    while opened.reader.read(&mut all, 1 << 16).expect("read fixture") > 0 {}
    all
}

fn frames(d: &Daemon, service: &str, count: usize) -> Vec<serde_json::Value> {
    let probe = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            service,
            "--count",
            &count.to_string(),
            "--frames-json",
            "--timeout-s",
            "30",
        ],
    );
    let (ok, stdout, stderr) = finish(probe, Duration::from_secs(40));
    assert!(ok, "probe of {service} failed: {stderr}");
    let lines = json_lines(&stdout);
    let frames: Vec<_> = lines
        .into_iter()
        .filter(|l| l.get("planes").is_some())
        .collect();
    assert_eq!(frames.len(), count, "{service}: {stdout}");
    frames
}

#[test]
fn plugins_on_a_replayed_recording() {
    let Some(path) = fixture("events/davis346.aedat4") else {
        return;
    };
    let events = read_all(&path);
    // Windows aligned to multiples of the period; the last one never closes (no later event).
    let window_of = |t: i64| t - t.rem_euclid(PERIOD_US);
    let last_window = window_of(events.last().expect("events").t);
    let mut expected: Vec<(i64, u64)> = Vec::new();
    for e in events.iter().filter(|e| window_of(e.t) < last_window) {
        match expected.last_mut() {
            Some((w, n)) if *w == window_of(e.t) => *n += 1,
            _ => expected.push((window_of(e.t), 1)),
        }
    }
    let toml = format!(
        "[[source]]\nname = \"rec\"\nkind = \"replay\"\npath = {path:?}\nspeed = 1.0\n\
         wait_subscribers = 5\n[source.qos.events]\nbuffer = 1024\n\
         [[plugin]]\nname = \"hist\"\nkind = \"histogram\"\ninput = \"rec\"\nperiod_us = {PERIOD_US}\n\
         [plugin.qos.frames]\nbuffer = 64\nhistory = 64\n\
         [[plugin]]\nname = \"vox\"\nkind = \"voxel\"\ninput = \"rec\"\nbins = 4\nevery_events = 5000\n\
         [plugin.qos.frames]\nbuffer = 16\nhistory = 16\n\
         [[plugin]]\nname = \"ts\"\nkind = \"timesurface\"\ninput = \"rec\"\nper_packet = true\n\
         [plugin.qos.frames]\nbuffer = 16\nhistory = 16\n\
         [[plugin]]\nname = \"acc\"\nkind = \"accumulator\"\ninput = \"rec\"\n\
         [plugin.qos.frames]\nbuffer = 16\nhistory = 16\n\
         [[plugin]]\nname = \"clean\"\nkind = \"baf\"\ninput = \"rec\"\nduration_us = 2000\n\
         [plugin.qos.events]\nbuffer = 1024\n\
         [[plugin]]\nname = \"clean-ts\"\nkind = \"timesurface\"\ninput = \"clean\"\nperiod_us = 10000\n\
         [plugin.qos.frames]\nbuffer = 16\nhistory = 16\n"
    );
    let d = Daemon::start(&toml);

    // Histogram: one frame per closed window, counts equal the file's, window in the header.
    // A plugin that falls a whole input buffer behind (a 2-core machine running other tests)
    // misses packets: it must say so, in the frame's flags and in its status.
    let hist = frames(&d, "panoptes/hist/frames", expected.len());
    let status = || {
        json_lines(&String::from_utf8_lossy(
            &d.cli(&["status", "--json"]).stdout,
        ))
    };
    let input_lost = |name: &str| {
        status()
            .iter()
            .find(|n| n["name"] == name)
            .and_then(|n| n["input_lost"].as_u64())
            .expect("input_lost in the status")
    };
    let mut flagged = 0;
    for (f, (start, n)) in hist.iter().zip(&expected) {
        assert_eq!(f["t_us"], *start, "{f}");
        assert_eq!(f["t_end_us"], start + PERIOD_US, "{f}");
        assert_eq!(
            (f["planes"].as_u64(), f["pixel_format"].as_u64()),
            (Some(2), Some(9)),
            "{f}"
        );
        assert_eq!(f["payload_len"], 2 * 2 * 346 * 260, "{f}");
        let sum = f["sum"].as_f64().expect("sum");
        if f["flags"].as_u64().expect("flags") & u64::from(panoptes_proto::flags::INPUT_LOST) != 0 {
            flagged += 1;
            assert!(sum < *n as f64, "a flagged window lacks events: {f}");
        } else {
            assert_eq!(
                sum,
                *n as f64,
                "window {start}: {f}\nstatus: {:?}\nlog:\n{}",
                status(),
                d.log()
            );
        }
    }
    if flagged > 0 {
        let lost = input_lost("hist");
        eprintln!(
            "the histogram plugin fell behind: {lost} input packets lost, {flagged} windows flagged"
        );
        assert!(lost > 0, "flagged windows without input_lost in the status");
        assert!(
            flagged * 4 <= expected.len(),
            "{flagged} of {} windows lost input",
            expected.len()
        );
    }

    // Voxel grids per 5000 events: each bin of polarity-signed weights sums to +-5000 in
    // magnitude at most, and the window spans the 5000 events' times.
    let vox = frames(&d, "panoptes/vox/frames", 5);
    for f in &vox {
        assert_eq!(
            (f["planes"].as_u64(), f["pixel_format"].as_u64()),
            (Some(4), Some(8)),
            "{f}"
        );
        assert!(
            f["sum"].as_f64().expect("sum").abs() <= 5000.0 + 1e-3,
            "{f}"
        );
        assert!(f["nonzero"].as_u64().expect("nonzero") > 1000, "{f}");
        assert!(f["t_end_us"].as_i64() > f["t_us"].as_i64(), "{f}");
    }

    // Time surfaces: values in [0, 1], the newest cells at exactly 1.
    for service in [
        "panoptes/ts/frames",
        "panoptes/clean-ts/frames",
        "panoptes/acc/frames",
    ] {
        for f in frames(&d, service, 3) {
            let (min, max) = (
                f["min"].as_f64().expect("min"),
                f["max"].as_f64().expect("max"),
            );
            assert!(min >= 0.0 && max <= 1.0 && max > 0.0, "{service}: {f}");
        }
    }

    // The filter inside the daemon keeps exactly what the offline filter keeps.
    let scratch = panoptes_tests::Scratch::new("repr-daemon");
    let filtered = scratch.path("clean.npy");
    let out = std::process::Command::new(bin("panoptes"))
        .args(["events", "filter"])
        .arg(&path)
        .arg(&filtered)
        .args(["--baf-us", "2000", "--json"])
        .output()
        .expect("run panoptes events filter");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let kept = json_lines(&String::from_utf8_lossy(&out.stdout))[0]["kept"]
        .as_u64()
        .expect("kept");
    let deadline = Instant::now() + Duration::from_secs(30);
    let published = loop {
        let status = json_lines(&String::from_utf8_lossy(
            &d.cli(&["status", "--json"]).stdout,
        ));
        let clean = status.iter().find(|n| n["name"] == "clean").cloned();
        let bytes = clean
            .as_ref()
            .and_then(|n| n["streams"][0]["bytes"].as_u64())
            .unwrap_or(0);
        if bytes / 16 >= kept || Instant::now() > deadline {
            break bytes / 16;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    // Exactly what the offline filter keeps, unless the plugin reports that it missed input.
    if input_lost("clean") == 0 {
        assert_eq!(published, kept, "events the daemon's filter published");
    } else {
        assert!(published < kept, "{published} of {kept}");
    }
}

#[test]
fn default_pipeline_publishes_filtered_events_time_surfaces_and_activity() {
    let d = Daemon::start_default();
    let ts = frames(&d, "panoptes/dvs-ts/frames", 3);
    for f in &ts {
        assert_eq!(
            (f["planes"].as_u64(), f["width"].as_u64()),
            (Some(2), Some(346)),
            "{f}"
        );
        assert_eq!(
            f["t_end_us"].as_i64().expect("end") - f["t_us"].as_i64().expect("start"),
            10_000
        );
        assert!(
            f["max"].as_f64().expect("max") <= 1.0 && f["nonzero"].as_u64() > Some(100),
            "{f}"
        );
    }
    // Activity statistics appear in the status report once the first interval (1 s) closes.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let status = json_lines(&String::from_utf8_lossy(
            &d.cli(&["status", "--json"]).stdout,
        ));
        let activity = status
            .iter()
            .find(|n| n["name"] == "dvs-activity")
            .map(|n| n["activity"].clone())
            .unwrap_or_default();
        if let Some(rate) = activity["rate_ev_s"].as_f64() {
            // Rate = events / span of sensor time, over a busy sensor.
            let events = activity["events"].as_f64().expect("events");
            let span_s = activity["span_us"].as_f64().expect("span") * 1e-6;
            assert!(
                rate > 1e4 && (rate - events / span_s).abs() < 1.0,
                "{activity}"
            );
            assert!(
                activity["active_pixels"].as_u64() > Some(1000),
                "{activity}"
            );
            break;
        }
        assert!(
            Instant::now() < deadline,
            "no activity statistics: {status:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}
