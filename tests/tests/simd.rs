//! `PANOPTES_SIMD` end to end: `panoptes simd --json` reports the CPU, its levels, the selected
//! level and every dispatched kernel at a level no higher than the selection; the daemon logs
//! the level at start-up and reports it in `panoptes status`; a value that names no level is a
//! clear error (exit 78 for the daemon, 2 for the CLI), never a silent default.

use std::process::{Command, Stdio};

use panoptes_simd::{Cap, Level};
use panoptes_tests::{Daemon, bin, json_lines, unique_domain};

fn simd_json(level: Option<&str>) -> serde_json::Value {
    let mut cmd = Command::new(bin("panoptes"));
    cmd.args(["simd", "--json"]).stdin(Stdio::null());
    match level {
        Some(l) => cmd.env("PANOPTES_SIMD", l),
        None => cmd.env_remove("PANOPTES_SIMD"),
    };
    let out = cmd.output().expect("run panoptes simd");
    assert!(
        out.status.success(),
        "panoptes simd: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

fn level(name: &str) -> Level {
    match Cap::parse(name).expect("a level name") {
        Cap::At(l) => l,
        Cap::Native => panic!("{name} is not a level"),
    }
}

#[test]
fn every_cap_selects_the_best_level_below_it_for_every_kernel() {
    let native = simd_json(None);
    assert!(
        native["cpu"].as_str().is_some_and(|c| !c.is_empty()),
        "{native}"
    );
    let available: Vec<Level> = native["available"]
        .as_array()
        .expect("available")
        .iter()
        .map(|v| level(v.as_str().expect("a name")))
        .collect();
    assert_eq!(available.last(), Some(&Level::Scalar), "{native}");
    assert_eq!(native["selected"], available[0].name(), "{native}");
    assert_eq!(native["requested"], "native");
    let kernels = native["kernels"].as_object().expect("kernels");
    for name in [
        "evt3.count",
        "evt3.decode",
        "repr.accumulator",
        "repr.voxel",
        "repr.timesurface",
        "remap.rgb8",
        "remap.seam_nv12",
    ] {
        assert!(kernels.contains_key(name), "{name} missing: {native}");
    }
    for cap in ["avx512", "avx2", "neon", "scalar"] {
        let v = simd_json(Some(cap));
        let want = Cap::At(level(cap)).select();
        assert_eq!(v["selected"], want.name(), "PANOPTES_SIMD={cap}: {v}");
        assert_eq!(v["requested"], cap);
        for (name, l) in v["kernels"].as_object().expect("kernels") {
            let l = level(l.as_str().expect("a level"));
            assert!(l <= want, "PANOPTES_SIMD={cap}: {name} runs at {l}: {v}");
            assert!(l.on_cpu(), "{name} at {l}, which this CPU lacks");
        }
    }
    // Scalar means scalar everywhere.
    let scalar = simd_json(Some("scalar"));
    for (name, l) in scalar["kernels"].as_object().expect("kernels") {
        assert_eq!(l, "scalar", "{name}");
    }
    // The best level runs somewhere when the CPU has one.
    if available[0] != Level::Scalar {
        assert!(
            kernels.values().any(|l| l == available[0].name()),
            "no kernel uses {}: {native}",
            available[0]
        );
    }
}

#[test]
fn an_unknown_level_is_an_error() {
    let out = Command::new(bin("panoptes"))
        .args(["simd", "--json"])
        .env("PANOPTES_SIMD", "avx3")
        .stdin(Stdio::null())
        .output()
        .expect("run panoptes simd");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("PANOPTES_SIMD=\"avx3\"") && err.contains("avx512"),
        "{err}"
    );

    let out = Command::new(bin("panoptesd"))
        .env("PANOPTES_SIMD", "avx3")
        .env("PANOPTES_DOMAIN", unique_domain("simd"))
        .stdin(Stdio::null())
        .output()
        .expect("run panoptesd");
    assert_eq!(out.status.code(), Some(78));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("PANOPTES_SIMD=\"avx3\""), "{err}");
}

#[test]
fn the_daemon_reports_its_level() {
    let d = Daemon::start_with_env(
        r#"
[[source]]
name = "pattern"
kind = "test-frames"
width = 64
height = 32
fps = 30.0
"#,
        &[("PANOPTES_SIMD", "scalar")],
    );
    let out = d.cli(&["status", "--json"]);
    assert!(out.status.success());
    let nodes = json_lines(&String::from_utf8_lossy(&out.stdout));
    assert!(!nodes.is_empty());
    for n in &nodes {
        assert_eq!(n["simd"], "scalar", "{n}");
    }
    let text = d.cli(&["status"]);
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(
        text.lines()
            .next()
            .is_some_and(|l| l.contains("simd scalar")),
        "{text}"
    );
    assert!(d.log().contains("simd=scalar"), "start-up log: {}", d.log());
}
