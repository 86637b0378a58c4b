//! The short soak that fits CI (issue 10, item 10): `panoptes-soak` for 30 s after a 10 s
//! warm-up at a reduced load (debug build, shared 2-core machine). The full soak (20 Mev/s
//! and 3840x1920 at 30 fps for minutes, release build) is the documented command in
//! BENCHMARKS.md.

use std::process::Command;

use panoptes_tests::{bin, json_lines, unique_domain};

#[test]
fn a_short_soak_loses_nothing_and_does_not_grow() {
    let out = Command::new(bin("panoptes-soak"))
        .args([
            "--minutes",
            "0.5",
            "--warmup-s",
            "10",
            "--rate-mev-s",
            "2",
            "--width",
            "1920",
            "--height",
            "960",
            "--fps",
            "15",
            "--progress-s",
            "10",
        ])
        .env("PANOPTES_DOMAIN", unique_domain("soak"))
        .output()
        .expect("run panoptes-soak");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let s = json_lines(&stdout)
        .into_iter()
        .next()
        .unwrap_or_else(|| panic!("no summary: {stderr}"));
    eprintln!("{s}");
    assert!(out.status.success(), "soak failed: {s}\n{stderr}");
    assert_eq!(s["ok"], true, "{s}");
    assert!(s["events_received"].as_u64() > Some(1_000_000), "{s}");
    assert!(s["frames_received"].as_u64() > Some(100), "{s}");
    assert!(s["rss_samples"].as_u64() >= Some(25), "{s}");
}
