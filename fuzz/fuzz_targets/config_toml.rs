//! Arbitrary text as a daemon configuration: `Config::from_str` never panics, is deterministic,
//! agrees with `from_str_all`, and reports 1-based positions.
#![no_main]

use libfuzzer_sys::fuzz_target;
use panoptes_config::Config;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let first = Config::from_str(text, "fuzz.toml");
    let all = Config::from_str_all(text, "fuzz.toml");
    match (&first, &all) {
        (Ok(a), Ok(b)) => assert_eq!(a, b),
        (Err(e), Err(es)) => {
            assert!(!es.is_empty(), "from_str_all failed with no error");
            assert_eq!(e.to_string(), es[0].to_string());
            for e in es {
                assert!(e.line >= 1 && e.column >= 1, "position not 1-based: {e}");
                assert_eq!(e.file, "fuzz.toml");
            }
        }
        _ => panic!("from_str: {first:?}, from_str_all: {all:?}"),
    }
    assert_eq!(
        Config::from_str(text, "fuzz.toml").ok(),
        first.ok(),
        "not deterministic"
    );
});
