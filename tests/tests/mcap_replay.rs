//! MCAP files in, RAW out: an MCAP of ROS 2 `EventPacket`s (the words of
//! `moving_edges_evt3.raw`, 1 ms per packet, logged at their sensor time, plus a small
//! `sensor_msgs/Image` topic) replayed by the daemon, recorded to RAW by `panoptes record`,
//! summarised by `panoptes events info`: equal to the fixture's `expected.json`; the MCAP read
//! directly by `events info` / `convert` too; and the errors for files and topics that do not
//! fit.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use panoptes_codec::replay::{ReplayReader, Window};
use panoptes_ros2::msg::{EventPacket, Header, Image, Message, Time};
use panoptes_ros2::schema;
use panoptes_tests::{Daemon, Scratch, bin, expected, finish, fixture, json_lines};

const KEYS: [&str; 9] = [
    "count", "t_first", "t_last", "sum_dt", "sum_x", "sum_y", "on_count", "width", "height",
];
/// Log time of sensor time 0 (the MCAP's clock is not the sensor's).
const LOG_BASE_NS: u64 = 1_700_000_000_000_000_000;

/// Writes `mcap` from the RAW file `raw`: one EventPacket of the words of each 1 ms window on
/// `/panoptes/dvs/events`, logged at the window's end; with `images`, a 64x48 mono8 image every
/// 100 ms on `/panoptes/cam/frames`; with `extra`, also a second EventPacket topic.
fn write_mcap(raw: &Path, mcap: &Path, images: bool, extra: bool) -> u64 {
    let file = std::fs::File::create(mcap).expect("create mcap");
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .create(std::io::BufWriter::new(file))
        .expect("mcap writer");
    let s = schema::EVENT_PACKET;
    let sid = w
        .add_schema(s.name, s.encoding, s.definition.as_bytes())
        .expect("schema");
    let events = w
        .add_channel(sid, "/panoptes/dvs/events", "cdr", &BTreeMap::new())
        .expect("channel");
    let second = extra.then(|| {
        w.add_channel(sid, "/panoptes/other/events", "cdr", &BTreeMap::new())
            .expect("channel")
    });
    let frames = images.then(|| {
        let i = schema::IMAGE;
        let iid = w
            .add_schema(i.name, i.encoding, i.definition.as_bytes())
            .expect("schema");
        w.add_channel(iid, "/panoptes/cam/frames", "cdr", &BTreeMap::new())
            .expect("channel")
    });
    let mut reader = ReplayReader::open(raw).expect("open raw");
    let t0 = reader.first_time().expect("first").expect("events");
    let mut window = Window::default();
    let (mut buf, mut seq, mut until) = (Vec::new(), 0u32, t0 + 1000);
    let pixels = vec![128u8; 64 * 48];
    let mut next_image = t0;
    loop {
        window.clear();
        let ended = reader.advance(until, &mut window).expect("advance");
        let log_time = LOG_BASE_NS + until as u64 * 1000;
        let stamp = Header {
            stamp: Time::from_ns(log_time),
            frame_id: "dvs",
        };
        if !window.raw.is_empty() {
            EventPacket {
                header: stamp,
                height: 720,
                width: 1280,
                seq: u64::from(seq),
                time_base: 0,
                encoding: "evt3",
                is_bigendian: false,
                events: &window.raw,
            }
            .encode(&mut buf);
            for ch in std::iter::once(events).chain(second) {
                let header = mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: seq,
                    log_time,
                    publish_time: log_time,
                };
                w.write_to_known_channel(&header, &buf).expect("write");
            }
            seq += 1;
        }
        if let Some(ch) = frames
            && until > next_image
        {
            Image {
                header: stamp,
                height: 48,
                width: 64,
                encoding: "mono8",
                is_bigendian: 0,
                step: 64,
                data: &pixels,
            }
            .encode(&mut buf);
            let header = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: seq,
                log_time,
                publish_time: log_time,
            };
            w.write_to_known_channel(&header, &buf).expect("write");
            next_image += 100_000;
        }
        if ended {
            break;
        }
        until += 1000;
    }
    w.finish().expect("finish mcap");
    u64::from(seq)
}

fn info(path: &Path, extra: &[&str]) -> (bool, serde_json::Value, String) {
    let out = std::process::Command::new(bin("panoptes"))
        .args(["events", "info", "--json"])
        .arg(path)
        .args(extra)
        .output()
        .expect("events info");
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    let v = json_lines(&String::from_utf8_lossy(&out.stdout))
        .into_iter()
        .next()
        .unwrap_or_default();
    (out.status.success(), v, err)
}

fn assert_summary(got: &serde_json::Value, want: &serde_json::Value, what: &str) {
    for key in KEYS {
        assert_eq!(got[key], want[key], "{what}: {key}: got {got}, want {want}");
    }
}

#[test]
fn replay_of_an_mcap_recorded_to_raw_equals_the_original() {
    let name = "moving_edges_evt3.raw";
    let (Some(raw), Some(want)) = (fixture(&format!("events/{name}")), expected(name)) else {
        return;
    };
    let scratch = Scratch::new("mcap-replay");
    let mcap = scratch.path("moving_edges.mcap");
    let packets = write_mcap(&raw, &mcap, true, false);
    assert!(packets > 7000, "{packets} packets");

    // The MCAP read directly.
    let (ok, got, err) = info(&mcap, &[]);
    assert!(ok, "events info on the MCAP: {err}");
    assert_eq!(got["format"], "mcap", "{got}");
    assert_summary(&got, &want, "events info of the MCAP");

    // Replayed (8 s in 2 s) and recorded to RAW.
    let toml = format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"rec\"\nkind = \"replay\"\n\
         path = {mcap:?}\nspeed = 4.0\nwait_subscribers = 1\nwait_streams = [\"frames\"]\n\n\
         [source.qos.events]\nbuffer = 1024\n"
    );
    let d = Daemon::start(&toml);
    let out = d.scratch_path("replayed.raw");
    let out_s = out.to_string_lossy().to_string();
    let recorder = d.spawn_in_domain(
        &bin("panoptes"),
        &[
            "record",
            "panoptes/rec/events",
            &out_s,
            "--json",
            "--duration-s",
            "4",
        ],
    );
    // The frames stream: 64x48 gray8 images at the images' log times.
    let (bytes, header) = d.last_frame("panoptes/rec/frames", 3);
    assert_eq!(bytes.len(), 64 * 48, "{header}");
    assert_eq!(
        (header["width"].as_u64(), header["height"].as_u64()),
        (Some(64), Some(48)),
        "{header}"
    );
    assert!(bytes.iter().all(|&b| b == 128));
    let (ok, stdout, err) = finish(recorder, Duration::from_secs(30));
    assert!(ok, "record failed: {stdout} {err}\n{}", d.log());
    let report = json_lines(&stdout)
        .into_iter()
        .next()
        .expect("record report");
    assert_eq!(report["events"], want["count"], "{report}");
    assert_eq!(report["lost_packets"], 0, "{report}");
    let (ok, got, err) = info(&out, &[]);
    assert!(ok, "events info on the recording: {err}");
    assert_summary(&got, &want, "replay(MCAP) -> record(RAW)");

    // events convert reads the MCAP too.
    let converted = scratch.path("converted.raw");
    let conv = std::process::Command::new(bin("panoptes"))
        .args(["events", "convert"])
        .arg(&mcap)
        .arg(&converted)
        .output()
        .expect("convert");
    assert!(
        conv.status.success(),
        "{}",
        String::from_utf8_lossy(&conv.stderr)
    );
    let (ok, got, err) = info(&converted, &[]);
    assert!(ok, "{err}");
    assert_summary(&got, &want, "events convert of the MCAP");
}

#[test]
fn mcap_errors_name_the_topics_the_encoding_and_the_byte() {
    let Some(raw) = fixture("events/moving_edges_evt3.raw") else {
        return;
    };
    let scratch = Scratch::new("mcap-errors");
    // Several EventPacket topics: a choice is needed.
    let two = scratch.path("two.mcap");
    write_mcap(&raw, &two, false, true);
    let (ok, _, err) = info(&two, &[]);
    assert!(!ok);
    assert!(
        err.contains(
            "the file has several event_camera_msgs/msg/EventPacket topics \
             (/panoptes/dvs/events, /panoptes/other/events); pick one"
        ),
        "{err}"
    );
    let (ok, got, err) = info(&two, &["--topic", "/panoptes/other/events"]);
    assert!(ok, "{err}");
    assert_eq!(got["count"], 2_340_757, "{got}");
    let (ok, _, err) = info(&two, &["--topic", "/nope"]);
    assert!(!ok);
    assert!(
        err.contains("no topic `/nope` in the file (its topics: "),
        "{err}"
    );
    let (ok, _, err) = info(&raw, &["--topic", "/x"]);
    assert!(!ok);
    assert!(
        err.contains("is not an MCAP file (only .mcap files have topics)"),
        "{err}"
    );

    // A damaged chunk (the magic number of its zstd frame, in the middle of the file): the
    // error names a byte.
    let mut bytes = std::fs::read(&two).expect("read");
    let frames: Vec<usize> = bytes
        .windows(4)
        .enumerate()
        .filter(|(_, w)| *w == [0x28, 0xB5, 0x2F, 0xFD])
        .map(|(i, _)| i)
        .collect();
    assert!(frames.len() > 2, "{} zstd chunks", frames.len());
    bytes[frames[frames.len() / 2]] ^= 0xFF;
    let bad = scratch.write_bytes("bad.mcap", &bytes);
    let (ok, _, err) = info(&bad, &["--topic", "/panoptes/dvs/events"]);
    assert!(!ok);
    assert!(
        err.contains("bad.mcap") && err.contains("at byte "),
        "{err}"
    );

    // The daemon: a topic the file lacks, and several topics without `topics`: the source
    // does not start, and panoptesd exits with the message, naming the file.
    for (topics, want) in [
        ("topics = [\"/nope\"]\n", "no topic `/nope` in the file"),
        ("", "several event_camera_msgs/msg/EventPacket topics"),
        (
            "topics = [\"/panoptes/dvs/events\", \"/panoptes/other/events\"]\n",
            "several event_camera_msgs/msg/EventPacket topics",
        ),
    ] {
        let config = scratch.write(
            "bad.toml",
            &format!("[[source]]\nname = \"rec\"\nkind = \"replay\"\npath = {two:?}\n{topics}"),
        );
        let mut child = std::process::Command::new(bin("panoptesd"))
            .arg("--config")
            .arg(&config)
            .env("PANOPTES_DOMAIN", panoptes_tests::unique_domain("mcap-bad"))
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn panoptesd");
        let deadline = Instant::now() + Duration::from_secs(30);
        let status = loop {
            if let Some(status) = child.try_wait().expect("wait") {
                break status;
            }
            if Instant::now() > deadline {
                let _ = child.kill();
                panic!("panoptesd did not stop on {topics:?}");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut err = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().expect("stderr"), &mut err)
            .expect("read stderr");
        assert!(!status.success(), "{topics:?}: {err}");
        assert!(
            err.contains(want) && err.contains("two.mcap"),
            "{topics:?}: {err}"
        );
    }
}
