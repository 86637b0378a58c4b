//! Files written by `panoptes events convert` open in the peers: faery (RAW EVT 3.0 / 2.0,
//! AEDAT4, DAT, CSV), dv-processing (AEDAT4) and numpy (npy), and each peer's summary equals the
//! fixture's `expected.json` entry.
//!
//! The peers run in the Python of `$PANOPTES_PEERS_PYTHON` (`.ci/run` makes a virtualenv with
//! faery and dv-processing and sets it) through `tests/peers/check_files.py`. Without it the
//! test prints "skipped", except under `CI=true`, where it fails.
//!
//! EVT 2.1 is not checked: no installed peer reads it (faery 0.7.1 parses the header, then its
//! decoder panics with "not yet implemented: implement EVT2.1"; dv-processing has no RAW
//! reader). Our EVT 2.1 round trip is covered by `events_cli.rs`.
//!
//! `davis346.aedat4` has Unix-epoch microsecond timestamps. Our RAW writer stores such times
//! relative to an offset it records in the header key `t_offset_us` (EVT words cannot hold
//! them); peers ignore that key, so for RAW files the test reads the key back and the checker
//! adds it to the times the peer reports before comparing. The DAT format holds `u32` times, so
//! that fixture is not converted to DAT.

use std::path::{Path, PathBuf};
use std::process::Command;

use panoptes_tests::{Scratch, bin, expected, fixture, json_lines};

/// Target file name, `convert` arguments, manifest kind, peers expected to read it.
type Target = (
    &'static str,
    &'static [&'static str],
    &'static str,
    &'static [&'static str],
);

const RAW_EVT3: &[&str] = &["--format", "evt3"];
const RAW_EVT2: &[&str] = &["--format", "evt2"];

const TARGETS: &[Target] = &[
    ("evt3.raw", RAW_EVT3, "evt3", &["faery"]),
    ("evt2.raw", RAW_EVT2, "evt2", &["faery"]),
    ("events.aedat4", &[], "aedat4", &["faery", "dv-processing"]),
    ("events.dat", &[], "dat", &["faery"]),
    ("events.csv", &[], "csv", &["faery"]),
    ("events.npy", &[], "npy", &["numpy"]),
];

const KEYS: [&str; 7] = [
    "count", "t_first", "t_last", "sum_dt", "sum_x", "sum_y", "on_count",
];

/// The `t_offset_us` key of a RAW file's header (0 when absent).
fn raw_t_offset(path: &Path) -> i64 {
    let bytes = std::fs::read(path).expect("read RAW file");
    let mut offset = 0;
    for line in bytes.split(|b| *b == b'\n') {
        let Some(rest) = line.strip_prefix(b"% ") else {
            break;
        };
        let text = String::from_utf8_lossy(rest);
        if text == "end" {
            break;
        }
        if let Some(("t_offset_us", v)) = text.split_once(' ') {
            offset = v.trim().parse().expect("t_offset_us is an integer");
        }
    }
    offset
}

fn convert(src: &Path, dst: &Path, args: &[&str], width: u32, height: u32) {
    let out = Command::new(bin("panoptes"))
        .args(["events", "convert"])
        .arg(src)
        .arg(dst)
        .args(args)
        .args([
            "--width",
            &width.to_string(),
            "--height",
            &height.to_string(),
        ])
        .output()
        .expect("run panoptes events convert");
    assert!(
        out.status.success(),
        "convert {} -> {} failed: {}",
        src.display(),
        dst.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn converted_files_open_in_faery_dv_processing_and_numpy() {
    let Some(python) = std::env::var_os("PANOPTES_PEERS_PYTHON") else {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "PANOPTES_PEERS_PYTHON is not set (.ci/run sets it to the peers' virtualenv)"
        );
        println!("skipped: PANOPTES_PEERS_PYTHON not set (a Python with faery and dv-processing)");
        return;
    };
    let dir = Scratch::new("peers");
    let mut manifest = Vec::new();
    // (fixture, width, height, whether DAT can hold its times)
    for (name, width, height, dat) in [
        ("moving_edges_evt3.raw", 1280u32, 720u32, true),
        ("davis346.aedat4", 346, 260, false),
    ] {
        let (Some(src), Some(want)) = (fixture(&format!("events/{name}")), expected(name)) else {
            return;
        };
        let stem = name.split('.').next().unwrap_or(name);
        for (file, args, kind, peers) in TARGETS {
            if *kind == "dat" && !dat {
                continue;
            }
            let dst: PathBuf = dir.path(&format!("{stem}.{file}"));
            convert(&src, &dst, args, width, height);
            let t_offset_us = if file.ends_with(".raw") {
                raw_t_offset(&dst)
            } else {
                0
            };
            manifest.push(serde_json::json!({
                "path": dst.to_string_lossy(),
                "kind": kind,
                "expected": want,
                "width": width,
                "height": height,
                "t_offset_us": t_offset_us,
                "peers": peers,
            }));
        }
    }
    let manifest_path = dir.path("manifest.json");
    std::fs::write(
        &manifest_path,
        serde_json::to_string_pretty(&manifest).expect("manifest JSON"),
    )
    .expect("write manifest");

    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("peers/check_files.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(&manifest_path)
        .output()
        .expect("run check_files.py with $PANOPTES_PEERS_PYTHON");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    print!("{stdout}");
    let lines = json_lines(&stdout);
    for entry in &manifest {
        let path = &entry["path"];
        for peer in entry["peers"].as_array().expect("peers") {
            let line = lines
                .iter()
                .find(|l| &l["path"] == path && &l["peer"] == peer)
                .unwrap_or_else(|| panic!("no result of {peer} for {path}; stderr:\n{stderr}"));
            assert_eq!(line["status"], "ok", "{peer} on {path}: {line}");
            for key in KEYS {
                assert_eq!(
                    line["summary"][key], entry["expected"][key],
                    "{peer} on {path}: {key}: {line}"
                );
            }
        }
    }
    assert!(
        out.status.success(),
        "check_files.py failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
}
