//! `panoptes events render` and `panoptes events filter` against the peers' definitions on the
//! fixtures: tonic 1.7 `ToFrame` (histogram, exact) and `ToVoxelGrid` (voxel with
//! `--norm tonic`, 1e-4), rpg_e2vid's voxel grid (transcribed in numpy, 1e-4), the
//! per-polarity time surface definition (numpy, 1e-6), dv-processing 2.0's `Accumulator` (its
//! potential surface within 1/255 and its 8-bit frame within 1 LSB) and
//! `BackgroundActivityNoiseFilter` (exactly the same events kept).
//!
//! The peers run in `$PANOPTES_PEERS_PYTHON` through `tests/peers/check_repr.py`; without it the
//! test prints "skipped", except under `CI=true`, where it fails.

use std::path::{Path, PathBuf};
use std::process::Command;

use panoptes_tests::{Scratch, bin, fixture, json_lines};

fn panoptes(args: &[&str]) {
    let out = Command::new(bin("panoptes"))
        .args(args)
        .output()
        .expect("run panoptes");
    assert!(
        out.status.success(),
        "panoptes {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

#[test]
fn representations_and_filter_match_tonic_and_dv_processing() {
    let Some(python) = std::env::var_os("PANOPTES_PEERS_PYTHON") else {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "PANOPTES_PEERS_PYTHON is not set (.ci/run sets it to the peers' virtualenv)"
        );
        println!("skipped: PANOPTES_PEERS_PYTHON not set (a Python with tonic and dv-processing)");
        return;
    };
    let dir = Scratch::new("repr-peers");
    let mut cases = Vec::new();
    // (AEDAT4 recording, the same events as npy, width, height, window)
    for (aedat, npy, width, height, start, end) in [
        (
            "davis346.aedat4",
            "davis346_events.npy",
            346u32,
            260u32,
            1_589_163_147_500_000i64,
            1_589_163_148_500_000i64,
        ),
        (
            "moving_edges_dv.aedat4",
            "moving_edges.npy",
            1280,
            720,
            2_000_000,
            2_250_000,
        ),
    ] {
        let (Some(src), Some(events)) = (
            fixture(&format!("events/{aedat}")),
            fixture(&format!("events/{npy}")),
        ) else {
            return;
        };
        let stem = aedat.split('.').next().unwrap_or(aedat);
        let (start_s, end_s) = (start.to_string(), end.to_string());
        let base = serde_json::json!({
            "width": width, "height": height, "events": s(&events), "aedat4": s(&src),
            "start_us": start, "end_us": end,
        });
        let mut case = |name: &str, check: &str, ours: PathBuf, extra: serde_json::Value| {
            let mut c = base.clone();
            c["name"] = format!("{stem}:{name}").into();
            c["check"] = check.into();
            c["ours"] = s(&ours).into();
            for (k, v) in extra.as_object().into_iter().flatten() {
                c[k] = v.clone();
            }
            cases.push(c);
        };
        let window = ["--start-us", start_s.as_str(), "--end-us", end_s.as_str()];
        let src_s = s(&src);

        let out = dir.path(&format!("{stem}.hist.npy"));
        panoptes(
            &[
                &[
                    "events",
                    "render",
                    &src_s,
                    "--repr",
                    "histogram",
                    "--out",
                    &s(&out),
                ][..],
                &window,
            ]
            .concat(),
        );
        case("histogram", "histogram", out, serde_json::json!({}));

        for (norm, bins) in [("tonic", 5u32), ("e2vid", 5), ("e2vid", 1), ("e2vid", 16)] {
            let out = dir.path(&format!("{stem}.voxel-{norm}-{bins}.npy"));
            let b = bins.to_string();
            panoptes(
                &[
                    &[
                        "events", "render", &src_s, "--repr", "voxel", "--norm", norm, "--bins", &b,
                    ][..],
                    &["--out", &s(&out)],
                    &window,
                ]
                .concat(),
            );
            case(
                &format!("voxel-{norm}-{bins}"),
                "voxel",
                out,
                serde_json::json!({"norm": norm, "bins": bins}),
            );
        }

        let out = dir.path(&format!("{stem}.ts.npy"));
        panoptes(
            &[
                &[
                    "events",
                    "render",
                    &src_s,
                    "--repr",
                    "timesurface",
                    "--tau-us",
                    "20000",
                    "--out",
                    &s(&out),
                ][..],
                &window,
            ]
            .concat(),
        );
        case(
            "timesurface",
            "timesurface",
            out,
            serde_json::json!({"tau_us": 20000}),
        );

        // The accumulator and the filter run over the whole recording, as the peers do.
        let out = dir.path(&format!("{stem}.acc.npy"));
        panoptes(&[
            "events",
            "render",
            &src_s,
            "--repr",
            "accumulator",
            "--out",
            &s(&out),
        ]);
        case("accumulator", "accumulator", out, serde_json::json!({}));

        for d in [2000i64, 500] {
            let out = dir.path(&format!("{stem}.baf{d}.npy"));
            panoptes(&[
                "events",
                "filter",
                &src_s,
                &s(&out),
                "--baf-us",
                &d.to_string(),
            ]);
            case(
                &format!("baf-{d}"),
                "baf",
                out,
                serde_json::json!({"duration_us": d}),
            );
        }
    }
    let manifest = dir.path("cases.json");
    std::fs::write(
        &manifest,
        serde_json::to_string_pretty(&cases).expect("JSON"),
    )
    .expect("write");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("peers/check_repr.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(&manifest)
        .output()
        .expect("run check_repr.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    print!("{stdout}");
    let lines = json_lines(&stdout);
    for c in &cases {
        let line = lines
            .iter()
            .find(|l| l["check"] == c["name"])
            .unwrap_or_else(|| {
                panic!(
                    "no result for {}; stderr:\n{}",
                    c["name"],
                    String::from_utf8_lossy(&out.stderr)
                )
            });
        assert_eq!(line["status"], "ok", "{line}");
        assert!(
            line["nonzero"].as_u64().unwrap_or(0) > 0,
            "a trivial comparison: {line}"
        );
    }
    assert!(
        out.status.success(),
        "check_repr.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}
