//! `Aedat4Reader::read_events_parallel` gives exactly the events and the error of the
//! sequential `EventReader::read`, on the fixture recordings, on files of our writer (LZ4,
//! zstd, uncompressed) and on truncated and corrupted copies of both.

#![allow(clippy::unwrap_used, reason = "tests panic on unexpected errors")]

mod common;

use panoptes_codec::aedat::{Aedat4Reader, Aedat4Writer, Compression, StreamKind};
use panoptes_codec::{Event, EventReader, EventWriter, Geometry};

/// Events of `read` until the end or the first error (as its message).
fn sequential(bytes: &[u8]) -> (Vec<Event>, Option<String>) {
    let mut out = Vec::new();
    let Ok(mut r) = Aedat4Reader::new(bytes) else {
        return (out, Some("header".into()));
    };
    loop {
        match r.read(&mut out, 1 << 16) {
            Ok(0) => return (out, None),
            Ok(_) => {}
            Err(e) => return (out, Some(e.to_string())),
        }
    }
}

/// Events of `read_events_parallel(threads)` (after `first` events read with `read`).
fn parallel(bytes: &[u8], threads: usize, first: usize) -> (Vec<Event>, Option<String>) {
    let mut out = Vec::new();
    let Ok(mut r) = Aedat4Reader::new(bytes) else {
        return (out, Some("header".into()));
    };
    if first > 0
        && let Err(e) = r.read(&mut out, first)
    {
        return (out, Some(e.to_string()));
    }
    let mut calls = 0u64;
    let result = r.read_events_parallel(threads, |events| {
        assert!(!events.is_empty());
        calls += 1;
        out.extend_from_slice(events);
    });
    match result {
        Ok(n) => {
            assert_eq!(n as usize, out.len() - first.min(out.len()));
            (out, None)
        }
        Err(e) => (out, Some(e.to_string())),
    }
}

fn check_same(what: &str, bytes: &[u8]) {
    let expected = sequential(bytes);
    for threads in [0, 1, 2, 3] {
        for first in [0, 5000] {
            let got = parallel(bytes, threads, first);
            assert_eq!(
                got.1, expected.1,
                "{what}: error with {threads} threads after {first} events"
            );
            assert!(
                got.0 == expected.0,
                "{what}: events with {threads} threads after {first} events: {} against {}",
                got.0.len(),
                expected.0.len()
            );
        }
    }
}

/// A file of our writer: `n` moving-edge events (several packets), plus triggers and IMU
/// packets between them.
fn written(compression: Compression, n: usize) -> Vec<u8> {
    let geometry = Geometry {
        width: 640,
        height: 480,
    };
    let events: Vec<Event> = (0..n)
        .map(|i| {
            Event::new(
                i as i64 * 3,
                (i * 7 % 640) as u16,
                (i / 640 % 480) as u16,
                (i % 3 == 0) as u8,
            )
        })
        .collect();
    let mut file = std::io::Cursor::new(Vec::new());
    let mut w = Aedat4Writer::with_compression(
        &mut file,
        geometry,
        &[StreamKind::Events, StreamKind::Triggers],
        compression,
    )
    .unwrap();
    for (k, chunk) in events.chunks(20_000).enumerate() {
        w.write_events(chunk).unwrap();
        w.write_triggers(&[panoptes_proto::Trigger {
            t_us: chunk[0].t,
            channel: 1,
            value: (k % 2) as u32,
        }])
        .unwrap();
    }
    w.finish().unwrap();
    file.into_inner()
}

#[test]
fn fixtures_give_the_sequential_events() {
    for name in [
        "moving_edges_dv.aedat4",
        "davis346.aedat4",
        "test_data_gray16.aedat4",
    ] {
        let Some(path) = common::event_fixture(name) else {
            return;
        };
        let bytes = std::fs::read(path).unwrap();
        let (events, err) = sequential(&bytes);
        assert_eq!(err, None, "{name}");
        check_same(name, &bytes);
        // Truncated anywhere: the same events, then the same error.
        let step = bytes.len() / 23 + 1;
        for len in (0..bytes.len()).step_by(step) {
            check_same(&format!("{name} cut at {len}"), &bytes[..len]);
        }
        println!("{name}: {} events", events.len());
    }
}

#[test]
fn written_files_give_the_sequential_events() {
    for compression in [Compression::Lz4, Compression::Zstd, Compression::None] {
        let bytes = written(compression, 100_000);
        assert_eq!(sequential(&bytes).0.len(), 100_000);
        check_same(&format!("{compression:?}"), &bytes);
    }
}

#[test]
fn corrupt_files_give_the_sequential_error() {
    for compression in [Compression::Lz4, Compression::Zstd] {
        let bytes = written(compression, 60_000);
        let mut errors = 0;
        for len in (0..bytes.len()).step_by(997) {
            check_same(&format!("{compression:?} cut at {len}"), &bytes[..len]);
        }
        // Flipped bytes in packet headers, compressed data and the data table.
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..100 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let mut copy = bytes.clone();
            let at = (seed as usize) % copy.len();
            copy[at] ^= 1 << (seed >> 61);
            if sequential(&copy).1.is_some() {
                errors += 1;
            }
            check_same(&format!("{compression:?} flipped at {at}"), &copy);
        }
        assert!(errors > 0, "no corruption was detected");
    }
}
