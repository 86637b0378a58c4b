//! `panoptes optics export` through the real CLI, its files read back by the parsers the SLAM
//! systems use: ORB-SLAM3 settings with OpenCV's `cv2.FileStorage`, stella_vslam configurations
//! with PyYAML, masks with `cv2.imread` against `panoptes optics map`'s NaN pixels.
//!
//! Calibrations: the OpenCV fisheye fixtures of `$PANOPTES_FIXTURES/optics` (`kb4_640x480`,
//! `kb4_1280x800`) written as one-camera Kalibr camchains (`pinhole` + `equidistant`), and a
//! two-camera Kalibr chain built from the 640x480 fixture (cam1 turned 20 degrees, 12 cm away)
//! for the stereo file and a two-camera panorama mask. Every number the files hold is compared
//! with the calibration's (within float32 rounding for the `dt: f` matrices).
//!
//! The checks run in `$PANOPTES_PEERS_PYTHON` (`.ci/run`'s peers virtualenv has
//! opencv-python-headless and PyYAML) through `tests/peers/check_slam.py`. Without it (or
//! without cv2 / yaml in it) the test prints "skipped" after running the exports, except under
//! `CI=true`, where it fails.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use panoptes_tests::{Scratch, bin, fixture, json_lines};
use serde_json::{Value, json};

fn panoptes(args: &[&str]) -> Output {
    Command::new(bin("panoptes"))
        .args(args)
        .output()
        .expect("run panoptes")
}

fn run_ok(args: &[&str]) -> Value {
    let mut all = vec!["--json"];
    all.extend_from_slice(args);
    let out = panoptes(&all);
    assert!(
        out.status.success(),
        "panoptes {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    json_lines(&String::from_utf8_lossy(&out.stdout))
        .into_iter()
        .next()
        .expect("one JSON line")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn num(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

/// A camera of a Kalibr camchain: intrinsics, KB4 coefficients, size.
struct Cam {
    k: [f64; 4],
    d: [f64; 4],
    width: u32,
    height: u32,
}

impl Cam {
    fn from_fixture(d: &Value) -> Cam {
        let k = &d["K"];
        assert!(num(&k[0][1]) == 0.0, "the fixture has a skew");
        let dist: Vec<f64> = d["D"].as_array().expect("D").iter().map(num).collect();
        Cam {
            k: [num(&k[0][0]), num(&k[1][1]), num(&k[0][2]), num(&k[1][2])],
            d: [dist[0], dist[1], dist[2], dist[3]],
            width: u32::try_from(d["width"].as_u64().expect("width")).expect("width"),
            height: u32::try_from(d["height"].as_u64().expect("height")).expect("height"),
        }
    }

    fn kalibr(&self, name: &str, t_cn_cnm1: Option<&[[f64; 4]; 4]>) -> String {
        let mut y = format!("{name}:\n");
        if let Some(t) = t_cn_cnm1 {
            y.push_str("  T_cn_cnm1:\n");
            for row in t {
                y.push_str(&format!(
                    "  - [{:?}, {:?}, {:?}, {:?}]\n",
                    row[0], row[1], row[2], row[3]
                ));
            }
        }
        y.push_str(&format!(
            "  camera_model: pinhole\n  distortion_model: equidistant\n  \
             distortion_coeffs: [{:?}, {:?}, {:?}, {:?}]\n  \
             intrinsics: [{:?}, {:?}, {:?}, {:?}]\n  resolution: [{}, {}]\n",
            self.d[0],
            self.d[1],
            self.d[2],
            self.d[3],
            self.k[0],
            self.k[1],
            self.k[2],
            self.k[3],
            self.width,
            self.height
        ));
        y
    }

    /// ORB-SLAM3 keys of camera `n` (1 or 2).
    fn orb_expected(&self, n: u32, out: &mut serde_json::Map<String, Value>) {
        for (key, v) in ["fx", "fy", "cx", "cy"].iter().zip(self.k) {
            out.insert(format!("Camera{n}.{key}"), json!(v));
        }
        for (key, v) in ["k1", "k2", "k3", "k4"].iter().zip(self.d) {
            out.insert(format!("Camera{n}.{key}"), json!(v));
        }
    }
}

/// The ORB-SLAM3 keys every file has (image info, ORB extractor, viewer).
fn orb_common(cam: &Cam, fps: i64, rgb: i64, features: i64) -> serde_json::Map<String, Value> {
    let mut m = serde_json::Map::new();
    m.insert("File.version".into(), json!("1.0"));
    m.insert("Camera.width".into(), json!({"int": cam.width}));
    m.insert("Camera.height".into(), json!({"int": cam.height}));
    m.insert("Camera.fps".into(), json!({"int": fps}));
    m.insert("Camera.RGB".into(), json!({"int": rgb}));
    m.insert("ORBextractor.nFeatures".into(), json!({"int": features}));
    m.insert("ORBextractor.scaleFactor".into(), json!(1.2));
    for key in ["nLevels", "iniThFAST", "minThFAST"] {
        let v = match key {
            "nLevels" => 8,
            "iniThFAST" => 20,
            _ => 7,
        };
        m.insert(format!("ORBextractor.{key}"), json!({"int": v}));
    }
    for (key, v) in [
        ("KeyFrameSize", 0.05),
        ("KeyFrameLineWidth", 1.0),
        ("GraphLineWidth", 0.9),
        ("PointSize", 2.0),
        ("CameraSize", 0.08),
        ("CameraLineWidth", 3.0),
        ("ViewpointX", 0.0),
        ("ViewpointY", -0.7),
        ("ViewpointZ", -1.8),
        ("ViewpointF", 500.0),
    ] {
        m.insert(format!("Viewer.{key}"), json!(v));
    }
    m
}

/// 4x4 inverse of a rigid transform.
fn inverse(t: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut inv = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            inv[i][j] = t[j][i];
        }
        inv[i][3] = -(0..3).map(|j| t[j][i] * t[j][3]).sum::<f64>();
    }
    inv[3][3] = 1.0;
    inv
}

/// cam1 of the chain: turned 20 degrees about y, 12 cm along -x of cam0 (`p_cam1 = T p_cam0`).
fn t_cam1_cam0() -> [[f64; 4]; 4] {
    let (sn, cs) = 20f64.to_radians().sin_cos();
    [
        [cs, 0.0, -sn, -0.12],
        [0.0, 1.0, 0.0, 0.003],
        [sn, 0.0, cs, 0.01],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

#[test]
fn exported_settings_read_back_in_opencv_and_pyyaml() {
    let python = std::env::var_os("PANOPTES_PEERS_PYTHON");
    if python.is_none() {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "PANOPTES_PEERS_PYTHON is not set (.ci/run sets it to the peers' virtualenv)"
        );
    }
    let dir = Scratch::new("slamexport");
    let mut manifest = Vec::new();
    let mut last = None;
    for name in ["kb4_640x480", "kb4_1280x800"] {
        let Some(json_path) = fixture(&format!("optics/{name}.json")) else {
            return;
        };
        let d: Value = serde_json::from_str(&std::fs::read_to_string(json_path).expect("read"))
            .expect("fixture JSON");
        let cam = Cam::from_fixture(&d);
        let calib = dir.write(&format!("{name}.yaml"), &cam.kalibr("cam0", None));

        // ORB-SLAM3, monocular, raw fisheye frames, BGR at 15 fps.
        let orb = dir.path(&format!("{name}_orbslam3.yaml"));
        let v = run_ok(&[
            "optics",
            "export",
            "--calib",
            s(&calib),
            "--format",
            "orbslam3",
            "--out",
            s(&orb),
            "--fps",
            "15",
            "--bgr",
        ]);
        assert_eq!(v["cameras"], json!(["cam0"]), "{v}");
        let text = std::fs::read_to_string(&orb).expect("read export");
        assert!(text.starts_with("%YAML:1.0\n"), "{text}");
        let mut want = orb_common(&cam, 15, 0, 1000);
        want.insert("Camera.type".into(), json!("KannalaBrandt8"));
        cam.orb_expected(1, &mut want);
        manifest.push(
            json!({"kind": "orbslam3", "path": s(&orb), "expected": want,
            "absent": ["Camera2.fx", "Stereo.T_c1_c2", "IMU.T_b_c1"]}),
        );

        // stella_vslam, fisheye model.
        let st = dir.path(&format!("{name}_stella.yaml"));
        run_ok(&[
            "optics",
            "export",
            "--calib",
            s(&calib),
            "--format",
            "stella",
            "--out",
            s(&st),
        ]);
        let mut want = serde_json::Map::new();
        want.insert("Camera.setup".into(), json!("monocular"));
        want.insert("Camera.model".into(), json!("fisheye"));
        want.insert("Camera.color_order".into(), json!("RGB"));
        want.insert("Camera.cols".into(), json!({"int": cam.width}));
        want.insert("Camera.rows".into(), json!({"int": cam.height}));
        want.insert("Camera.fps".into(), json!(30.0));
        for (key, v) in ["fx", "fy", "cx", "cy"].iter().zip(cam.k) {
            want.insert(format!("Camera.{key}"), json!(v));
        }
        for (key, v) in ["k1", "k2", "k3", "k4"].iter().zip(cam.d) {
            want.insert(format!("Camera.{key}"), json!(v));
        }
        want.insert("Feature.scale_factor".into(), json!(1.2));
        want.insert("Feature.num_levels".into(), json!({"int": 8}));
        want.insert("Preprocessing.min_size".into(), json!({"int": 800}));
        manifest.push(json!({"kind": "stella", "path": s(&st), "expected": want}));

        // A dewarp plugin's pinhole view: ORB-SLAM3 PinHole, stella perspective, no distortion.
        let pv = &d["pinhole_view"];
        let (vk, vw, vh) = (&pv["K"], &pv["width"], &pv["height"]);
        let view = format!(
            "pinhole:fx={:?},fy={:?},cx={:?},cy={:?},width={vw},height={vh}",
            num(&vk[0][0]),
            num(&vk[1][1]),
            num(&vk[0][2]),
            num(&vk[1][2])
        );
        let orb_view = dir.path(&format!("{name}_orbslam3_view.yaml"));
        run_ok(&[
            "optics",
            "export",
            "--calib",
            s(&calib),
            "--format",
            "orbslam3",
            "--view",
            &view,
            "--out",
            s(&orb_view),
        ]);
        let mut want = serde_json::Map::new();
        want.insert("Camera.type".into(), json!("PinHole"));
        want.insert("Camera1.fx".into(), vk[0][0].clone());
        want.insert("Camera1.fy".into(), vk[1][1].clone());
        want.insert("Camera1.cx".into(), vk[0][2].clone());
        want.insert("Camera1.cy".into(), vk[1][2].clone());
        want.insert("Camera.width".into(), json!({"int": vw}));
        want.insert("Camera.height".into(), json!({"int": vh}));
        want.insert("Camera.RGB".into(), json!({"int": 1}));
        manifest.push(
            json!({"kind": "orbslam3", "path": s(&orb_view), "expected": want,
            "absent": ["Camera1.k1", "Camera1.p1"]}),
        );
        let st_view = dir.path(&format!("{name}_stella_view.yaml"));
        let mask_view = dir.path(&format!("{name}_view_mask.png"));
        run_ok(&[
            "optics",
            "export",
            "--calib",
            s(&calib),
            "--format",
            "stella",
            "--view",
            &view,
            "--out",
            s(&st_view),
            "--mask",
            s(&mask_view),
        ]);
        let mut want = serde_json::Map::new();
        want.insert("Camera.model".into(), json!("perspective"));
        want.insert("Camera.fx".into(), vk[0][0].clone());
        want.insert("Camera.cy".into(), vk[1][2].clone());
        for key in ["k1", "k2", "p1", "p2", "k3"] {
            want.insert(format!("Camera.{key}"), json!(0.0));
        }
        want.insert("Camera.cols".into(), json!({"int": vw}));
        manifest.push(json!({"kind": "stella", "path": s(&st_view), "expected": want}));
        let map_view = dir.path(&format!("{name}_view_map.npy"));
        run_ok(&[
            "optics",
            "map",
            "--calib",
            s(&calib),
            "--view",
            &view,
            "--out",
            s(&map_view),
        ]);
        manifest.push(
            json!({"kind": "mask", "path": s(&mask_view), "maps": [s(&map_view)],
            "width": vw, "height": vh}),
        );

        // An equirectangular panorama of the fisheye for stella, with the blind region masked.
        let eq = "equirect:width=512,height=256";
        let st_eq = dir.path(&format!("{name}_stella_equirect.yaml"));
        let mask_eq = dir.path(&format!("{name}_equirect_mask.png"));
        let v = run_ok(&[
            "optics",
            "export",
            "--calib",
            s(&calib),
            "--format",
            "stella",
            "--view",
            eq,
            "--out",
            s(&st_eq),
            "--mask",
            s(&mask_eq),
        ]);
        assert_eq!(v["mask"]["width"], 512, "{v}");
        let mut want = serde_json::Map::new();
        want.insert("Camera.model".into(), json!("equirectangular"));
        want.insert("Camera.cols".into(), json!({"int": 512}));
        want.insert("Camera.rows".into(), json!({"int": 256}));
        want.insert("Camera.fps".into(), json!(30.0));
        manifest.push(
            json!({"kind": "stella", "path": s(&st_eq), "expected": want,
            "absent": ["Camera.fx", "Camera.k1"]}),
        );
        let map_eq = dir.path(&format!("{name}_equirect_map.npy"));
        run_ok(&[
            "optics",
            "map",
            "--calib",
            s(&calib),
            "--view",
            eq,
            "--out",
            s(&map_eq),
        ]);
        manifest.push(
            json!({"kind": "mask", "path": s(&mask_eq), "maps": [s(&map_eq)],
            "width": 512, "height": 256, "blind_region": true}),
        );
        if name == "kb4_640x480" {
            last = Some(cam);
        }
    }

    // A two-camera Kalibr chain: ORB-SLAM3 stereo, and a two-camera panorama mask.
    let cam0 = last.expect("640x480 fixture");
    let cam1 = Cam {
        k: [211.5, 212.25, 320.5, 240.25],
        ..cam0
    };
    let t = t_cam1_cam0();
    let chain = dir.write(
        "chain.yaml",
        &format!(
            "{}{}",
            cam0.kalibr("cam0", None),
            cam1.kalibr("cam1", Some(&t))
        ),
    );
    let orb = dir.path("chain_orbslam3.yaml");
    run_ok(&[
        "optics",
        "export",
        "--calib",
        s(&chain),
        "--camera",
        "cam0",
        "--camera",
        "cam1",
        "--format",
        "orbslam3",
        "--out",
        s(&orb),
    ]);
    let mut want = orb_common(&cam0, 30, 1, 1200);
    want.insert("Camera.type".into(), json!("KannalaBrandt8"));
    cam0.orb_expected(1, &mut want);
    cam1.orb_expected(2, &mut want);
    // Camera1 = cam0, Camera2 = cam1: p_c1 = T_c1_c2 p_c2 = (T_cam1_cam0)^-1 p_c2.
    want.insert("Stereo.T_c1_c2".into(), json!({"matrix": inverse(&t)}));
    want.insert("Stereo.ThDepth".into(), json!(40.0));
    // The overlapping column ranges: inside the image, begin before end, INT nodes for cv2.
    let text = std::fs::read_to_string(&orb).expect("read stereo export");
    let mut cols = Vec::new();
    for key in [
        "Camera1.overlappingBegin",
        "Camera1.overlappingEnd",
        "Camera2.overlappingBegin",
        "Camera2.overlappingEnd",
    ] {
        let v: u32 = text
            .lines()
            .find_map(|l| l.strip_prefix(key).and_then(|r| r.strip_prefix(": ")))
            .unwrap_or_else(|| panic!("{key} missing:\n{text}"))
            .parse()
            .expect("integer column");
        assert!(v < cam0.width, "{key} = {v}");
        want.insert(key.into(), json!({"int": v}));
        cols.push(v);
    }
    assert!(cols[0] < cols[1] && cols[2] < cols[3], "{cols:?}");
    manifest.push(json!({"kind": "orbslam3", "path": s(&orb), "expected": want}));

    let eq = "equirect:width=512,height=256";
    let st = dir.path("chain_stella.yaml");
    let mask = dir.path("chain_mask.png");
    run_ok(&[
        "optics",
        "export",
        "--calib",
        s(&chain),
        "--camera",
        "cam0",
        "--camera",
        "cam1",
        "--format",
        "stella",
        "--view",
        eq,
        "--out",
        s(&st),
        "--mask",
        s(&mask),
    ]);
    let mut want = serde_json::Map::new();
    want.insert("Camera.model".into(), json!("equirectangular"));
    want.insert("Camera.cols".into(), json!({"int": 512}));
    manifest.push(json!({"kind": "stella", "path": s(&st), "expected": want}));
    let mut maps: Vec<PathBuf> = Vec::new();
    for c in ["cam0", "cam1"] {
        let m = dir.path(&format!("chain_{c}_map.npy"));
        run_ok(&[
            "optics",
            "map",
            "--calib",
            s(&chain),
            "--camera",
            c,
            "--view",
            eq,
            "--out",
            s(&m),
        ]);
        maps.push(m);
    }
    manifest.push(json!({"kind": "mask", "path": s(&mask),
        "maps": maps.iter().map(|m| s(m)).collect::<Vec<_>>(), "width": 512, "height": 256,
        "blind_region": true}));

    // Refusals name the way out.
    let out = panoptes(&[
        "optics",
        "export",
        "--calib",
        s(&chain),
        "--format",
        "orbslam3",
        "--view",
        eq,
        "--out",
        s(&dir.path("no.yaml")),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no equirectangular model"), "{err}");
    assert!(!dir.path("no.yaml").exists());

    let Some(python) = python else {
        println!("skipped: PANOPTES_PEERS_PYTHON not set (a Python with opencv and PyYAML)");
        return;
    };
    let probe = Command::new(&python)
        .args(["-c", "import cv2, yaml, numpy"])
        .output()
        .expect("run $PANOPTES_PEERS_PYTHON");
    if !probe.status.success() {
        let why = String::from_utf8_lossy(&probe.stderr);
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "$PANOPTES_PEERS_PYTHON lacks opencv-python-headless / PyYAML (.ci/run installs \
             them): {why}"
        );
        println!("skipped: $PANOPTES_PEERS_PYTHON has no cv2 / yaml: {why}");
        return;
    }
    let manifest_path = dir.path("manifest.json");
    std::fs::write(
        &manifest_path,
        serde_json::to_string_pretty(&manifest).expect("manifest JSON"),
    )
    .expect("write manifest");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("peers/check_slam.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(&manifest_path)
        .output()
        .expect("run check_slam.py with $PANOPTES_PEERS_PYTHON");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    print!("{stdout}");
    let lines = json_lines(&stdout);
    for entry in &manifest {
        let line = lines
            .iter()
            .find(|l| l["path"] == entry["path"])
            .unwrap_or_else(|| panic!("no result for {}; stderr:\n{stderr}", entry["path"]));
        assert_eq!(line["status"], "ok", "{line}");
    }
    assert!(
        out.status.success(),
        "check_slam.py failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
}
