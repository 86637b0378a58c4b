//! `panoptes events info` and `panoptes events convert` on the fixtures, through the real CLI.

use std::process::Command;

use panoptes_tests::{Scratch, bin, expected, fixture, json_lines};

fn info(path: &std::path::Path) -> serde_json::Value {
    let out = Command::new(bin("panoptes"))
        .args(["events", "info", "--json"])
        .arg(path)
        .output()
        .expect("run panoptes events info");
    assert!(
        out.status.success(),
        "events info {} failed: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    json_lines(&String::from_utf8_lossy(&out.stdout))
        .into_iter()
        .next()
        .expect("one JSON line")
}

fn assert_summary(name: &str, got: &serde_json::Value, want: &serde_json::Value) {
    for key in [
        "count", "t_first", "t_last", "sum_dt", "sum_x", "sum_y", "on_count",
    ] {
        assert_eq!(got[key], want[key], "{name}: {key}: got {got}, want {want}");
    }
    for key in ["width", "height", "format"] {
        if let Some(w) = want.get(key) {
            assert_eq!(&got[key], w, "{name}: {key}: got {got}");
        }
    }
}

#[test]
fn info_matches_the_peers_summary_for_every_fixture() {
    for name in [
        "moving_edges.npy",
        "moving_edges_evt3.raw",
        "moving_edges_evt2.raw",
        "moving_edges_dv.aedat4",
        "davis346.aedat4",
    ] {
        let (Some(path), Some(want)) = (fixture(&format!("events/{name}")), expected(name)) else {
            return;
        };
        assert_summary(name, &info(&path), &want);
    }
}

#[test]
fn convert_round_trips_through_every_format() {
    let (Some(src), Some(want)) = (
        fixture("events/moving_edges_evt3.raw"),
        expected("moving_edges_evt3.raw"),
    ) else {
        return;
    };
    let dir = Scratch::new("convert");
    let mut previous = src;
    for (file, args) in [
        ("a.aedat4", vec![]),
        ("b.npy", vec![]),
        ("c.csv", vec!["--width", "1280", "--height", "720"]),
        ("d.dat", vec!["--width", "1280", "--height", "720"]),
        (
            "e.raw",
            vec!["--format", "evt2", "--width", "1280", "--height", "720"],
        ),
        (
            "f.raw",
            vec!["--format", "evt21", "--width", "1280", "--height", "720"],
        ),
        (
            "g.raw",
            vec!["--format", "evt3", "--width", "1280", "--height", "720"],
        ),
    ] {
        let out_path = dir.path(file);
        let out = Command::new(bin("panoptes"))
            .args(["events", "convert"])
            .arg(&previous)
            .arg(&out_path)
            .args(&args)
            .output()
            .expect("run panoptes events convert");
        assert!(
            out.status.success(),
            "convert {} -> {file} failed: {}",
            previous.display(),
            String::from_utf8_lossy(&out.stderr)
        );
        let got = info(&out_path);
        for key in [
            "count", "t_first", "t_last", "sum_dt", "sum_x", "sum_y", "on_count",
        ] {
            assert_eq!(got[key], want[key], "after {file}: {key}: got {got}");
        }
        previous = out_path;
    }
}
