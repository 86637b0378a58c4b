//! `panoptes-bridge --check-config FILE`: exit 0 on a valid file (warnings on stderr), exit
//! 78 and `FILE:LINE:COLUMN: key: reason` on stderr otherwise, as `panoptesd --check-config`;
//! `--config` of a bad file exits 78 too.

use std::path::PathBuf;
use std::process::Command;

fn bridge() -> Command {
    Command::new(env!("CARGO_BIN_EXE_panoptes-bridge"))
}

fn write(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("panoptes-bridge-check-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write");
    p
}

fn check(name: &str, text: &str) -> (i32, String) {
    let path = write(name, text);
    let out = bridge()
        .arg("--check-config")
        .arg(&path)
        .output()
        .expect("run");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).trim().to_owned(),
    )
}

#[test]
fn valid_files_exit_0_and_warn_about_open_listen_addresses() {
    let (code, err) = check(
        "ok.toml",
        "[zenoh]\nlisten = [\"tcp/127.0.0.1:7447\"]\n[[export]]\nservice = \"panoptes/pano/frames\"\nmax_hz = 10\ndownscale = 4\n",
    );
    assert_eq!((code, err.as_str()), (0, ""));
    let (code, err) = check("open.toml", "[zenoh]\nlisten = [\"tcp/0.0.0.0:7447\"]\n");
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("zenoh.listen[0]: tcp/0.0.0.0:7447 accepts connections from other hosts"),
        "{err}"
    );
    // The shipped example is valid.
    let example = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/bridge.toml");
    let out = bridge()
        .arg("--check-config")
        .arg(&example)
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn bad_files_exit_78_with_file_line_column_key_and_reason() {
    let cases: &[(&str, &str, &str)] = &[
        ("syntax.toml", "[zenoh\n", ":1:7: <toml>:"),
        (
            "unknown.toml",
            "[zenoh]\nmode = \"peer\"\n[[export]]\nservice = \"panoptes/pano/frames\"\nmaxhz = 3\n",
            ":5:1: export[0].maxhz: unknown key; expected one of service, prefix, ros2, max_hz, downscale, queue, wait_remote",
        ),
        (
            "mode.toml",
            "[zenoh]\nmode = \"mesh\"\n",
            ":2:8: zenoh.mode: unknown mode \"mesh\"; expected one of peer, client, router",
        ),
        (
            "service.toml",
            "[[import]]\nservice = \"panoptes/dvs/colour\"\n",
            ":2:11: import[0].service: \"panoptes/dvs/colour\" is not a panoptes data service",
        ),
        (
            "downscale.toml",
            "[[export]]\nservice = \"panoptes/dvs/events\"\ndownscale = 4\n",
            ":3:13: export[0].downscale: only frames can be downscaled; panoptes/dvs/events carries events",
        ),
        (
            "hz.toml",
            "[[export]]\nservice = \"panoptes/pano/frames\"\nmax_hz = 0\n",
            ":3:10: export[0].max_hz: must be > 0 and <= 100000",
        ),
        (
            "twice.toml",
            "[[import]]\nservice = \"panoptes/a/frames\"\n[[import]]\nservice = \"panoptes/a/frames\"\n",
            ":4:11: import[1].service: panoptes/a/frames is imported twice",
        ),
        (
            "zenoh.toml",
            "[zenoh.transport.link.tx]\nbatch_size = \"large\"\n",
            ":2:14: zenoh.transport.link.tx.batch_size: zenoh refuses it:",
        ),
        (
            "prefix.toml",
            "[[export]]\nservice = \"panoptes/a/frames\"\nprefix = \"robot/*\"\n",
            ":3:10: export[0].prefix: must be one or more non-empty key chunks",
        ),
        (
            "type.toml",
            "[zenoh]\nconnect = \"tcp/192.0.2.1:7447\"\n",
            ":2:11: zenoh.connect: expected an array of strings, found string",
        ),
    ];
    for (name, text, want) in cases {
        let (code, err) = check(name, text);
        assert_eq!(code, 78, "{name}: {err}");
        let path = write(name, text);
        let prefix = format!("{}{want}", path.display());
        assert!(
            err.starts_with(&prefix),
            "{name}:\n  got  {err}\n  want {prefix}..."
        );
        assert_eq!(err.lines().count(), 1, "{name}: one line: {err}");
    }
    // Running a bad file is the same exit code.
    let path = write("run.toml", "[zenoh]\nmode = 3\n");
    let out = bridge().arg("--config").arg(&path).output().expect("run");
    assert_eq!(out.status.code(), Some(78));
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("run.toml:2:8: zenoh.mode: expected a string")
    );
    // And a file that does not exist.
    let out = bridge()
        .arg("--check-config")
        .arg("/nonexistent/bridge.toml")
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(78));
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .starts_with("/nonexistent/bridge.toml:1:1: <file>: cannot read the file")
    );
}
