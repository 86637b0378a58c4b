//! Fixture access for the codec tests: `$PANOPTES_FIXTURES`, default `../shared/fixtures` from
//! the project root. Missing fixtures fail the test under `CI=true` and skip it otherwise.

#![allow(dead_code, reason = "each test file uses a different subset")]

use std::path::PathBuf;

/// The fixtures directory, or `None` (after printing that the test skipped) when it is missing
/// outside CI.
pub fn fixtures() -> Option<PathBuf> {
    let dir = std::env::var_os("PANOPTES_FIXTURES").map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/fixtures"),
        PathBuf::from,
    );
    if dir.join("events/expected.json").exists() {
        return Some(dir);
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "fixtures not found at {} (set PANOPTES_FIXTURES)",
        dir.display()
    );
    println!("skipped: fixtures not found at {}", dir.display());
    None
}

/// A fixture file under `events/`.
pub fn event_fixture(name: &str) -> Option<PathBuf> {
    fixtures().map(|d| d.join("events").join(name))
}

/// The `expected.json` entry of an events fixture.
pub fn expected(name: &str) -> Option<serde_json::Value> {
    let dir = fixtures()?;
    let text =
        std::fs::read_to_string(dir.join("events/expected.json")).expect("read expected.json");
    let all: serde_json::Value = serde_json::from_str(&text).expect("parse expected.json");
    Some(all[name].clone())
}
