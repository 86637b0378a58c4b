//! Every invalid configuration in `tests/configs/invalid/` makes `panoptesd --check-config`
//! and `panoptesd --config` exit 78 with the message `expected.tsv` gives for it, after the
//! file's path (`FILE:LINE:COLUMN: key: reason`).

use std::path::Path;
use std::process::{Command, Stdio};

use panoptes_tests::{bin, unique_domain};

#[test]
fn each_invalid_configuration_exits_78_with_its_message() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/invalid");
    let table = std::fs::read_to_string(dir.join("expected.tsv")).expect("expected.tsv");
    let mut checked = 0;
    for line in table
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
    {
        let (name, message) = line.split_once('\t').expect("name<TAB>message");
        let path = dir.join(name);
        assert!(path.exists(), "{name} is listed but missing");
        let want = format!("{}{message}", path.display());
        for mode in ["--check-config", "--config"] {
            let out = Command::new(bin("panoptesd"))
                .arg(mode)
                .arg(&path)
                .env("PANOPTES_DOMAIN", unique_domain("inv"))
                .stdin(Stdio::null())
                .output()
                .expect("run panoptesd");
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(78), "{name} {mode}: {err}");
            assert_eq!(
                err.lines().next().unwrap_or(""),
                want,
                "{name} {mode}: the message differs"
            );
        }
        checked += 1;
    }
    // Every file in the directory is listed.
    let files = std::fs::read_dir(&dir)
        .expect("dir")
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "toml"))
        .count();
    assert_eq!(
        files,
        checked,
        "a .toml file in {} is not in expected.tsv",
        dir.display()
    );
    assert!(checked >= 30, "only {checked} invalid configurations");
}
