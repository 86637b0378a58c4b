//! The `davis346` source end to end: the real daemon runs the DAVIS346 driver over its device
//! emulator (`emulate = true`: the same driver code as on USB, below it the emulator instead of
//! libusb), and subscribers in other processes receive its events, IMU samples and APS frames.

use std::time::Duration;

use panoptes_tests::{Daemon, bin, finish, json_lines};

const CONFIG: &str = "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"davis\"\n\
    kind = \"davis346\"\nemulate = true\nemulate_rate_mev_s = 1.0\npacket_us = 1000\n\n\
    [source.qos.events]\nbuffer = 1024\n\n[source.qos.imu]\nbuffer = 1024\n";

fn probe(d: &Daemon, args: &[&str]) -> serde_json::Value {
    let child = d.spawn_in_domain(&bin("panoptes-probe"), args);
    let (ok, out, err) = finish(child, Duration::from_secs(60));
    let s = json_lines(&out)
        .into_iter()
        .rev()
        .find(|v| v.get("received").is_some())
        .unwrap_or_else(|| panic!("no summary from the probe: {out} {err}\n{}", d.log()));
    assert!(ok, "probe failed: {s} {err}\n{}", d.log());
    s
}

#[test]
fn an_emulated_davis346_publishes_events_imu_and_frames() {
    let d = Daemon::start(CONFIG);

    let ev = probe(
        &d,
        &[
            "panoptes/davis/events",
            "--until-events",
            "200000",
            "--timeout-s",
            "40",
        ],
    );
    assert_eq!(
        (ev["width"].as_u64(), ev["height"].as_u64()),
        (Some(346), Some(260)),
        "{ev}"
    );
    assert!(ev["max_x"].as_u64().expect("max_x") < 346, "{ev}");
    assert!(ev["max_y"].as_u64().expect("max_y") < 260, "{ev}");
    assert!(ev["t_last"].as_i64() > ev["t_first"].as_i64(), "{ev}");
    // About 1000 packets per second of 1 ms windows.
    assert!(ev["received"].as_u64().expect("received") >= 100, "{ev}");

    let imu = probe(
        &d,
        &[
            "panoptes/davis/imu",
            "--until-elements",
            "200",
            "--timeout-s",
            "30",
        ],
    );
    assert!(
        imu["elements"].as_u64().expect("imu elements") >= 200,
        "{imu}"
    );
    assert_eq!(imu["unordered"], 0, "{imu}");

    let frames = probe(
        &d,
        &[
            "panoptes/davis/frames",
            "--count",
            "5",
            "--frames-json",
            "--timeout-s",
            "30",
        ],
    );
    assert_eq!(frames["pixel_format"], "gray16", "{frames}");
    assert_eq!(
        (frames["width"].as_u64(), frames["height"].as_u64()),
        (Some(346), Some(260))
    );

    let trig = probe(
        &d,
        &[
            "panoptes/davis/triggers",
            "--until-elements",
            "5",
            "--timeout-s",
            "30",
        ],
    );
    assert_eq!(trig["unordered"], 0, "{trig}");

    // Event order, checked on every event: record two seconds and read the file back.
    let path = d.scratch_path("davis.npy");
    let path_s = path.to_string_lossy().to_string();
    let child = d.spawn_in_domain(
        &bin("panoptes"),
        &[
            "record",
            "panoptes/davis/events",
            &path_s,
            "--duration-s",
            "2",
            "--json",
        ],
    );
    let (ok, out, err) = finish(child, Duration::from_secs(30));
    assert!(ok, "record failed: {out} {err}\n{}", d.log());
    let report = json_lines(&out).into_iter().next().expect("record report");
    let mut opened = panoptes_codec::open(&path).expect("open recording");
    let mut events = Vec::new();
    while opened
        .reader
        .read(&mut events, 1 << 20)
        .expect("read recording")
        > 0
    {}
    assert!(events.len() > 500_000, "{} events, {report}", events.len());
    if report["lost_packets"] == 0 && report["source_dropped_events"] == 0 {
        assert!(
            events.windows(2).all(|w| w[0].t <= w[1].t),
            "events out of time order"
        );
    }
    assert!(events.iter().all(|e| e.x < 346 && e.y < 260 && e.p <= 1));
}
