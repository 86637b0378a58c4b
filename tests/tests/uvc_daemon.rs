//! The `uvc` source end to end: the real daemon runs the user-space UVC driver over the UVC
//! device emulator of a RICOH THETA Z1 (`emulate = true`: descriptors, probe/commit, bulk
//! payloads with headers; H.264 made at commit time from the simulated scene), decodes the
//! stream into loaned samples, and this test process subscribes to `frames` and `raw` and
//! compares every frame with the picture the emulator encoded.

use std::time::{Duration, Instant};

use panoptes_client::subscriber::{SubscribeOptions, subscribe_frames, subscribe_raw};
use panoptes_proto::{flags, pixel_format, raw_format};
use panoptes_tests::{Daemon, json_lines};
use panoptes_uvc::codec::{i420_to_nv12, psnr_db, rgb_to_i420};
use panoptes_uvc::emulator::SimScene;

const SEED: u64 = 11;
/// The THETA's 29.97 fps frame time (333667 x 100 ns), as the emulator times its pictures.
const FRAME_US: f64 = 33_366.7;
const PICTURE_US: i64 = 33_366;

fn config(width: u32, height: u32, extra: &str) -> String {
    format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"theta\"\nkind = \"uvc\"\n\
         model = \"theta-z1\"\nwidth = {width}\nheight = {height}\nemulate = true\n\
         emulate_seed = {SEED}\nemulate_loop_frames = 4\n{extra}\n"
    )
}

fn truth_nv12(scene: &mut SimScene, t_us: i64, w: usize, h: usize) -> Vec<u8> {
    let mut rgb = vec![0u8; w * h * 3];
    scene.picture(t_us, w as u32, h as u32, &mut rgb);
    let mut i420 = vec![0u8; w * h * 3 / 2];
    rgb_to_i420(&rgb, w, h, &mut i420);
    let mut nv12 = vec![0u8; w * h * 3 / 2];
    i420_to_nv12(&i420, w, h, &mut nv12);
    nv12
}

/// Receives `n` frames and checks each against the emulator's source picture; returns the
/// sum of `dropped_before` and how many frames carried `FIRST_AFTER_OVERFLOW`.
fn check_frames(d: &Daemon, w: usize, h: usize, n: usize) -> (u64, u64) {
    let node = panoptes_client::ipc::node_for("uvc-test", Some(&d.domain)).expect("node");
    let options = SubscribeOptions {
        wait_for_service: Some(Duration::from_secs(30)),
        ..SubscribeOptions::default()
    };
    let mut sub = subscribe_frames(&node, "panoptes/theta/frames", &options).expect("subscribe");
    let mut scene = SimScene::equirect(SEED);
    let truths: Vec<Vec<u8>> = (0..4)
        .map(|k| truth_nv12(&mut scene, k * PICTURE_US, w, h))
        .collect();
    let (mut got, mut dropped, mut flagged) = (0, 0, 0);
    let deadline = Instant::now() + Duration::from_secs(60);
    while got < n {
        assert!(
            Instant::now() < deadline,
            "{got} of {n} frames\n{}",
            d.log()
        );
        let Some(f) = sub.recv_timeout(Duration::from_secs(1)).expect("recv") else {
            continue;
        };
        let hdr = *f.header();
        assert_eq!((hdr.width as usize, hdr.height as usize), (w, h));
        assert_eq!(hdr.pixel_format, pixel_format::NV12);
        assert_eq!(hdr.stride as usize, w);
        assert_eq!(f.payload().len(), w * h * 3 / 2);
        let k = (hdr.t_us as f64 / FRAME_US).round() as usize;
        let p = psnr_db(&truths[k % 4], f.payload());
        assert!(p >= 35.0, "frame seq {} (picture {k}): {p:.1} dB", hdr.seq);
        dropped += hdr.dropped_before;
        flagged += u64::from(hdr.flags & flags::FIRST_AFTER_OVERFLOW != 0);
        got += 1;
    }
    (dropped, flagged)
}

#[test]
fn an_emulated_theta_z1_publishes_4k_frames_matching_the_encoded_source() {
    let d = Daemon::start(&config(3840, 1920, ""));
    let (dropped, _) = check_frames(&d, 3840, 1920, 4);
    assert_eq!(dropped, 0);

    let node = panoptes_client::ipc::node_for("uvc-raw", Some(&d.domain)).expect("node");
    let options = SubscribeOptions {
        wait_for_service: Some(Duration::from_secs(10)),
        ..SubscribeOptions::default()
    };
    let mut raw = subscribe_raw(&node, "panoptes/theta/raw", &options).expect("subscribe raw");
    let r = raw
        .recv_timeout(Duration::from_secs(5))
        .expect("recv raw")
        .unwrap_or_else(|| panic!("no raw sample\n{}", d.log()));
    assert_eq!(r.header().format, raw_format::H264);
    assert_eq!((r.header().width, r.header().height), (3840, 1920));
    let au = r.data();
    assert!(
        au.len() > 1000 && au.len() < 3840 * 1920,
        "{} bytes",
        au.len()
    );
    assert!(
        au.starts_with(&[0, 0, 0, 1]) || au.starts_with(&[0, 0, 1]),
        "Annex B start code"
    );
}

#[test]
fn corrupt_payloads_are_counted_drops_and_never_published() {
    // Every 5th frame carries a payload with the UVC ERR bit; IDR every 2 frames.
    let d = Daemon::start(&config(
        1920,
        960,
        "emulate_error_every = 5\nemulate_idr_period = 2\n",
    ));
    let (dropped, flagged) = check_frames(&d, 1920, 960, 24);
    assert!(dropped >= 2, "{dropped} drops reported");
    assert!(flagged >= 1);
    // The status reports the source's drops.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let out = d.cli(&["status", "--json"]);
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        let drops = json_lines(&text)
            .into_iter()
            .filter(|v| v["name"] == "theta")
            .find_map(|v| {
                v["streams"]
                    .as_array()?
                    .iter()
                    .find(|s| s["stream"] == "frames")?["source_drops"]
                    .as_u64()
            });
        if drops.is_some_and(|n| n >= dropped) {
            break;
        }
        assert!(Instant::now() < deadline, "status: {text}\n{}", d.log());
        std::thread::sleep(Duration::from_millis(200));
    }
}
