//! `panoptes record SERVICE... OUT.aedat4`: a DAVIS346 replay's events, frames, IMU samples
//! and triggers and a second camera's events (a replay of an EVK4 recording) in one AEDAT4
//! file, one stream per service as DV writes a camera's streams; read back by our reader and,
//! stream by stream, by dv-processing (each camera by its name).

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use panoptes_codec::aedat::{Aedat4Reader, StreamKind};
use panoptes_tests::{Daemon, bin, expected, finish, fixture, json_lines};

#[test]
fn several_services_into_one_aedat4_file_that_dv_processing_reads() {
    let (Some(davis), Some(dvs), Some(want_davis), Some(want_dvs)) = (
        fixture("events/davis346.aedat4"),
        fixture("events/moving_edges_evt3.raw"),
        expected("davis346.aedat4"),
        expected("moving_edges_evt3.raw"),
    ) else {
        return;
    };
    let qos = "[source.qos.events]\nbuffer = 1024\n\n[source.qos.frames]\nbuffer = 64\n\n\
               [source.qos.imu]\nbuffer = 1024\n\n[source.qos.triggers]\nbuffer = 1024\n";
    let toml = format!(
        "[daemon]\nstatus_interval_ms = 100\n\n\
         [[source]]\nname = \"davis\"\nkind = \"replay\"\npath = {davis:?}\nspeed = 1.0\n\
         wait_subscribers = 1\nwait_streams = [\"frames\", \"imu\", \"triggers\"]\n\n{qos}\n\
         [[source]]\nname = \"dvs\"\nkind = \"replay\"\npath = {dvs:?}\nspeed = 4.0\n\
         wait_subscribers = 1\n\n[source.qos.events]\nbuffer = 1024\n"
    );
    let d = Daemon::start(&toml);
    let out = d.scratch_path("two-cameras.aedat4");
    let out_s = out.to_string_lossy().to_string();
    let child = d.spawn_in_domain(
        &bin("panoptes"),
        &[
            "record",
            "panoptes/davis/events",
            "panoptes/davis/frames",
            "panoptes/davis/imu",
            "panoptes/davis/triggers",
            "dvs/events",
            &out_s,
            "--duration-s",
            "5",
            "--json",
        ],
    );
    let (ok, stdout, err) = finish(child, Duration::from_secs(60));
    assert!(ok, "record failed: {stdout} {err}\n{}", d.log());
    let report = json_lines(&stdout).into_iter().next().expect("report");
    let streams = report["streams"].as_array().expect("streams").clone();
    assert_eq!(streams.len(), 5, "{report}");
    let kinds: Vec<&str> = streams
        .iter()
        .map(|s| s["type"].as_str().unwrap_or(""))
        .collect();
    assert_eq!(kinds, ["EVTS", "FRME", "IMUS", "TRIG", "EVTS"], "{report}");
    let lost: u64 = streams
        .iter()
        .map(|s| s["lost_samples"].as_u64().unwrap_or(1))
        .sum();
    // Everything of both recordings, when nothing was lost on the way.
    if lost == 0 {
        assert_eq!(streams[0]["elements"], want_davis["count"], "{report}");
        assert_eq!(streams[1]["elements"], want_davis["frames"], "{report}");
        assert_eq!(
            streams[2]["elements"], want_davis["imu_samples"],
            "{report}"
        );
        assert_eq!(streams[3]["elements"], want_davis["triggers"], "{report}");
        assert_eq!(streams[4]["elements"], want_dvs["count"], "{report}");
    }

    // Our reader: the streams, their sizes, and each stream's elements as reported.
    let mut reader = Aedat4Reader::new(std::io::BufReader::new(
        std::fs::File::open(&out).expect("open recording"),
    ))
    .expect("AEDAT4 header");
    let info: Vec<(i32, StreamKind, u32, u32)> = reader
        .streams()
        .iter()
        .map(|s| (s.id, s.kind.clone(), s.width, s.height))
        .collect();
    assert_eq!(
        info,
        [
            (0, StreamKind::Events, 346, 260),
            (1, StreamKind::Frames, 346, 260),
            (2, StreamKind::Imu, 0, 0),
            (3, StreamKind::Triggers, 0, 0),
            (4, StreamKind::Events, 1280, 720),
        ]
    );
    let mut counts = [0u64; 5];
    while let Some(p) = reader.next_packet().expect("packet") {
        use panoptes_codec::aedat::Packet;
        let (stream, n) = match p {
            Packet::Events { stream, events } => (stream, events.len()),
            Packet::Frame { stream, .. } => (stream, 1),
            Packet::Imu { stream, samples } => (stream, samples.len()),
            Packet::Triggers { stream, triggers } => (stream, triggers.len()),
            Packet::Other { stream } => panic!("unexpected packet of stream {stream}"),
        };
        counts[usize::try_from(stream).expect("stream id")] += n as u64;
    }
    for (i, s) in streams.iter().enumerate() {
        assert_eq!(
            Some(counts[i]),
            s["elements"].as_u64(),
            "stream {i}: {report}"
        );
    }

    // dv-processing reads every stream, each camera by its name.
    let Some(python) = std::env::var_os("PANOPTES_PEERS_PYTHON") else {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "PANOPTES_PEERS_PYTHON is not set (.ci/run sets it to the peers' virtualenv)"
        );
        println!("skipped: PANOPTES_PEERS_PYTHON not set (a Python with dv-processing)");
        return;
    };
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("peers/check_aedat4_streams.py");
    let peer = Command::new(&python)
        .arg(&script)
        .arg(&out)
        .args(["davis", "dvs"])
        .output()
        .expect("run check_aedat4_streams.py");
    let text = String::from_utf8_lossy(&peer.stdout);
    assert!(
        peer.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&peer.stderr)
    );
    let cams = json_lines(&text);
    assert_eq!(cams.len(), 2, "{text}");
    let (a, b) = (&cams[0], &cams[1]);
    assert_eq!(a["camera"], "davis", "{a}");
    assert_eq!(a["events"], streams[0]["elements"], "{a}");
    assert_eq!(a["frames"], streams[1]["elements"], "{a}");
    assert_eq!(a["imu"], streams[2]["elements"], "{a}");
    assert_eq!(a["triggers"], streams[3]["elements"], "{a}");
    assert_eq!(a["frame_sizes"], serde_json::json!([[346, 260]]), "{a}");
    assert_eq!(
        (a["width"].as_u64(), a["height"].as_u64()),
        (Some(346), Some(260)),
        "{a}"
    );
    assert_eq!(b["camera"], "dvs", "{b}");
    assert_eq!(b["events"], streams[4]["elements"], "{b}");
    assert_eq!(
        (b["width"].as_u64(), b["height"].as_u64()),
        (Some(1280), Some(720)),
        "{b}"
    );
    // The second camera has no frames, IMU or triggers stream of its own.
    assert!(
        b["frames"].is_null() && b["imu"].is_null() && b["triggers"].is_null(),
        "{b}"
    );
    if lost == 0 {
        for key in ["t_first", "t_last", "sum_x", "sum_y", "on_count"] {
            assert_eq!(a[key], want_davis[key], "davis {key}: {a}");
            assert_eq!(b[key], want_dvs[key], "dvs {key}: {b}");
        }
    }
}

#[test]
fn aedat4_recording_refuses_raw_and_several_services_for_other_formats() {
    let Some(dvs) = fixture("events/moving_edges_evt3.raw") else {
        return;
    };
    let toml = format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"dvs\"\nkind = \"replay\"\n\
         path = {dvs:?}\nspeed = 1.0\nloop = true\n"
    );
    let d = Daemon::start(&toml);
    let out = d.scratch_path("x.aedat4");
    let out_s = out.to_string_lossy().to_string();
    let o = d.cli(&[
        "record",
        "dvs/events",
        "dvs/raw",
        &out_s,
        "--duration-s",
        "1",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("panoptes/dvs/raw: a raw stream has no place in AEDAT4"),
        "{err}"
    );
    let raw = d.scratch_path("x.raw");
    let raw_s = raw.to_string_lossy().to_string();
    let o = d.cli(&[
        "record",
        "dvs/events",
        "dvs/triggers",
        &raw_s,
        "--duration-s",
        "1",
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(
            "takes one events service; record several services (or --all) into a .mcap file"
        ),
        "{err}"
    );
    assert!(!out.exists() && !raw.exists());
}
