//! CLI tests: argument parsing, conversions, and end-to-end runs of the `panoptes` binary
//! against publishers in this test process (each in its own PANOPTES_DOMAIN).

#![allow(clippy::unwrap_used, reason = "tests fail loudly on any error")]

use std::process::{Command, Output};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use clap::Parser;
use panoptes_cli::image::{Image, encode_png, frame_to_image, render_events, yuv_to_rgb};
use panoptes_cli::{Cli, Command as Cmd};
use panoptes_client::testing::{TestPublisher, unique_domain};
use panoptes_client::{Events, Frames};
use panoptes_proto::{Event, FrameHeader, pixel_format};

#[test]
fn parses_global_options_anywhere() {
    let cli = Cli::try_parse_from(["panoptes", "list", "--json", "--timeout-s", "0.5"]).unwrap();
    assert!(cli.json);
    assert_eq!(cli.timeout_s, 0.5);
    assert!(matches!(cli.command, Cmd::List));
    let cli = Cli::try_parse_from(["panoptes", "status"]).unwrap();
    assert!(!cli.json);
    assert_eq!(cli.timeout_s, 5.0);
    let cli = Cli::try_parse_from([
        "panoptes",
        "echo",
        "pano/events",
        "--count",
        "7",
        "--verify-pattern",
        "--period-us",
        "500",
    ])
    .unwrap();
    match cli.command {
        Cmd::Echo {
            service,
            count,
            verify_pattern,
            period_us,
            sched,
        } => {
            assert_eq!(
                (service.as_str(), count, verify_pattern, period_us),
                ("pano/events", 7, true, 500)
            );
            assert_eq!((sched.sched, sched.cpus), (None, None));
        }
        other => panic!("{other:?}"),
    }
    let cli = Cli::try_parse_from([
        "panoptes",
        "latency",
        "dvs/events",
        "--sched",
        "fifo:50",
        "--cpus",
        "0-1,3",
    ])
    .unwrap();
    match cli.command {
        Cmd::Latency { sched, .. } => {
            assert_eq!(
                sched.sched,
                Some(panoptes_client::sched::SchedPolicy::Fifo(50))
            );
            assert_eq!(sched.cpus, Some(panoptes_cli::CpuList(vec![0, 1, 3])));
        }
        other => panic!("{other:?}"),
    }
    let err = Cli::try_parse_from(["panoptes", "latency", "x", "--sched", "rr:0"]).unwrap_err();
    assert!(
        err.to_string()
            .contains("the priority of `rr` must be between 1 and 99 (got 0)"),
        "{err}"
    );
    let cli = Cli::try_parse_from(["panoptes", "snapshot", "a/frames", "--out", "x.png"]).unwrap();
    assert!(matches!(
        cli.command,
        Cmd::Snapshot {
            window_us: 33_333,
            ..
        }
    ));
    assert!(Cli::try_parse_from(["panoptes", "snapshot", "a/frames"]).is_err());
    assert!(Cli::try_parse_from(["panoptes", "latency"]).is_err());
}

fn header(format: u32, width: u32, height: u32, stride: u32) -> FrameHeader {
    FrameHeader {
        width,
        height,
        stride,
        pixel_format: format,
        ..FrameHeader::default()
    }
}

#[test]
fn converts_packed_formats_with_stride() {
    // 2x2 RGB8 with one padding byte... per row (stride 7).
    let data = [1, 2, 3, 4, 5, 6, 0, 7, 8, 9, 10, 11, 12, 0];
    let img = frame_to_image(&header(pixel_format::RGB8, 2, 2, 7), &data).unwrap();
    assert_eq!(
        img,
        Image::Rgb8 {
            width: 2,
            height: 2,
            data: vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]
        }
    );
    let img = frame_to_image(&header(pixel_format::BGR8, 2, 2, 7), &data).unwrap();
    assert_eq!(
        img,
        Image::Rgb8 {
            width: 2,
            height: 2,
            data: vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]
        }
    );
    let img = frame_to_image(&header(pixel_format::GRAY8, 3, 1, 3), &[0, 1, 2]).unwrap();
    assert_eq!(
        img,
        Image::Gray8 {
            width: 3,
            height: 1,
            data: vec![0, 1, 2]
        }
    );
    let img = frame_to_image(&header(pixel_format::GRAY16, 2, 1, 4), &[1, 2, 3, 4]).unwrap();
    assert_eq!(
        img,
        Image::Gray16 {
            width: 2,
            height: 1,
            data: vec![0x0201, 0x0403]
        }
    );
    let img = frame_to_image(&header(pixel_format::RGBA8, 1, 1, 4), &[1, 2, 3, 4]).unwrap();
    assert_eq!(
        img,
        Image::Rgba8 {
            width: 1,
            height: 1,
            data: vec![1, 2, 3, 4]
        }
    );
    assert!(frame_to_image(&header(pixel_format::RGB8, 2, 2, 7), &data[..10]).is_err());
    assert!(frame_to_image(&header(pixel_format::MJPEG, 2, 2, 0), &data).is_err());
}

#[test]
fn colour_maps_planes() {
    // Non-negative f32: sequential map from 0 (dark) to the maximum (pale yellow); NaN black.
    let vals = [0.0f32, 5.0, 10.0, f32::NAN];
    let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let img = frame_to_image(&header(pixel_format::F32, 4, 1, 16), &bytes).unwrap();
    let Image::Rgb8 {
        width: 4,
        height: 1,
        data,
    } = img
    else {
        panic!("{img:?}")
    };
    assert_eq!(&data[0..3], [0, 0, 4]);
    assert_eq!(&data[6..9], [252, 255, 164]);
    assert_eq!(&data[9..12], [0, 0, 0]);
    // Two u16 planes side by side.
    let mut h = header(pixel_format::U16, 2, 1, 4);
    h.planes = 2;
    let bytes: Vec<u8> = [0u16, 1, 2, 4]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let img = frame_to_image(&h, &bytes).unwrap();
    let Image::Rgb8 {
        width: 4,
        height: 1,
        data,
    } = img
    else {
        panic!("{img:?}")
    };
    assert_eq!(
        &data[9..12],
        [252, 255, 164],
        "the maximum is the last cell of plane 1"
    );
    // Signed data: diverging map, 0 is white.
    let vals = [-1.0f32, 0.0, 1.0];
    let bytes: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let img = frame_to_image(&header(pixel_format::F32, 3, 1, 12), &bytes).unwrap();
    let Image::Rgb8 { data, .. } = img else {
        panic!()
    };
    assert_eq!(&data[3..6], [247, 247, 247]);
    assert_eq!(&data[0..3], [33, 102, 172]);
    // Too short for the planes it declares.
    assert!(frame_to_image(&h, &bytes[..6]).is_err());
}

#[test]
fn converts_yuv() {
    assert_eq!(yuv_to_rgb(16, 128, 128), [0, 0, 0]);
    assert_eq!(yuv_to_rgb(235, 128, 128), [255, 255, 255]);
    let red = yuv_to_rgb(81, 90, 240);
    assert!(red[0] > 240 && red[1] < 15 && red[2] < 15, "{red:?}");
    // YUYV 2x1: Y0 U Y1 V.
    let img = frame_to_image(&header(pixel_format::YUYV, 2, 1, 4), &[235, 128, 16, 128]).unwrap();
    assert_eq!(
        img,
        Image::Rgb8 {
            width: 2,
            height: 1,
            data: vec![255, 255, 255, 0, 0, 0]
        }
    );
    // NV12 2x2: Y plane then one UV pair.
    let img = frame_to_image(
        &header(pixel_format::NV12, 2, 2, 2),
        &[235, 235, 16, 16, 128, 128],
    )
    .unwrap();
    assert_eq!(
        img,
        Image::Rgb8 {
            width: 2,
            height: 2,
            data: vec![255, 255, 255, 255, 255, 255, 0, 0, 0, 0, 0, 0]
        }
    );
}

#[test]
fn renders_events() {
    let ev = [
        Event::new(0, 0, 0, 1),
        Event::new(1, 1, 0, 0),
        Event::new(2, 9, 9, 1),
    ];
    let img = render_events(&ev, 3, 1);
    assert_eq!(
        img,
        Image::Gray8 {
            width: 3,
            height: 1,
            data: vec![255, 0, 128]
        }
    );
    let png = encode_png(&img).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

/// Publishes test-pattern frames and events in `domain` from a thread until stopped.
struct Publishing {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Publishing {
    fn start(domain: &str) -> Publishing {
        let stop = Arc::new(AtomicBool::new(false));
        let (s, d) = (stop.clone(), domain.to_owned());
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("test-publisher".into())
            .spawn(move || {
                let frames =
                    TestPublisher::<Frames>::create(Some(&d), "panoptes/cam/frames", 1, 4096)
                        .unwrap();
                let events =
                    TestPublisher::<Events>::create(Some(&d), "panoptes/dvs/events", 1, 1024)
                        .unwrap();
                ready_tx.send(()).unwrap();
                let mut seq = 0;
                while !s.load(Ordering::Relaxed) && seq < 3000 {
                    frames.send_pattern_frame(seq, 640).unwrap();
                    events.send_pattern_events(seq, 200, 1000, 64, 48).unwrap();
                    seq += 1;
                    std::thread::sleep(Duration::from_millis(5));
                }
            })
            .unwrap();
        ready_rx.recv_timeout(Duration::from_secs(10)).unwrap();
        Publishing {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Publishing {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn panoptes(domain: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_panoptes"))
        .args(args)
        .env("PANOPTES_DOMAIN", domain)
        .output()
        .unwrap()
}

fn json_lines(out: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}")))
        .collect()
}

#[test]
fn end_to_end_against_test_publishers() {
    let d = unique_domain("cli");
    let _p = Publishing::start(&d);

    let out = panoptes(&d, &["list", "--json"]);
    assert!(out.status.success(), "{out:?}");
    let list = json_lines(&out);
    assert_eq!(list.len(), 2, "{list:?}");
    assert_eq!(list[0]["service"], "panoptes/cam/frames");
    assert_eq!(list[0]["stream"], "frames");
    assert_eq!(list[0]["node"], "cam");
    assert_eq!(list[0]["publishers"], 1);
    assert_eq!(list[1]["stream"], "events");

    let out = panoptes(
        &d,
        &[
            "echo",
            "panoptes/cam/frames",
            "--count",
            "5",
            "--json",
            "--verify-pattern",
        ],
    );
    assert!(out.status.success(), "{out:?}");
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 5);
    for l in &lines {
        assert_eq!(l["pattern_ok"], true, "{l}");
        assert_eq!(l["width"], 640);
        for key in [
            "seq",
            "t_us",
            "host_ns",
            "height",
            "stride",
            "pixel_format",
            "payload_len",
            "dropped_before",
            "flags",
        ] {
            assert!(l.get(key).is_some(), "{key} missing in {l}");
        }
    }

    let out = panoptes(
        &d,
        &[
            "echo",
            "dvs/events",
            "--count",
            "3",
            "--json",
            "--verify-pattern",
            "--period-us",
            "1000",
        ],
    );
    assert!(out.status.success(), "{out:?}");
    for l in json_lines(&out) {
        assert_eq!(l["pattern_ok"], true, "{l}");
        for key in [
            "seq",
            "count",
            "t_first_us",
            "t_last_us",
            "width",
            "height",
            "dropped_before",
        ] {
            assert!(l.get(key).is_some(), "{key} missing in {l}");
        }
    }
    // A wrong period makes the event pattern fail: exit 1.
    let out = panoptes(
        &d,
        &[
            "echo",
            "dvs/events",
            "--count",
            "2",
            "--verify-pattern",
            "--period-us",
            "7",
        ],
    );
    assert_eq!(out.status.code(), Some(1), "{out:?}");

    let out = panoptes(&d, &["latency", "cam/frames", "--count", "20", "--json"]);
    assert!(out.status.success(), "{out:?}");
    let lat = &json_lines(&out)[0];
    assert_eq!(lat["n"], 20);
    let (p50, p99, max) = (
        lat["p50_us"].as_f64().unwrap(),
        lat["p99_us"].as_f64().unwrap(),
        lat["max_us"].as_f64().unwrap(),
    );
    assert!(p50 > 0.0 && p50 <= p99 && p99 <= max, "{lat}");

    let dir = std::env::temp_dir().join(format!("panoptes-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("frame.png");
    let out = panoptes(
        &d,
        &["snapshot", "cam/frames", "--out", png.to_str().unwrap()],
    );
    assert!(out.status.success(), "{out:?}");
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let png = dir.join("events.png");
    let out = panoptes(
        &d,
        &[
            "snapshot",
            "dvs/events",
            "--out",
            png.to_str().unwrap(),
            "--window-us",
            "3000",
            "--json",
        ],
    );
    assert!(out.status.success(), "{out:?}");
    let v = &json_lines(&out)[0];
    assert_eq!(
        (v["width"].as_u64(), v["height"].as_u64()),
        (Some(64), Some(48))
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_service_fails_with_a_clear_message() {
    let d = unique_domain("clinf");
    let out = panoptes(
        &d,
        &[
            "echo",
            "panoptes/x/frames",
            "--count",
            "1",
            "--timeout-s",
            "0.3",
        ],
    );
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "service panoptes/x/frames not found in domain '{d}' (is panoptesd running?)"
        )),
        "{err}"
    );
    let out = panoptes(&d, &["status", "--timeout-s", "0.2"]);
    assert_eq!(out.status.code(), Some(1));
    let out = panoptes("bad domain!", &["list"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("invalid panoptes domain"));
    // An empty domain lists (read only) the default domain without failing.
    let out = panoptes(&d, &["list", "--json"]);
    assert!(out.status.success() && out.stdout.is_empty(), "{out:?}");
}
