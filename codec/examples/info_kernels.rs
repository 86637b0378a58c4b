//! The kernels under `panoptes events info`, file in memory, one thread, at the level
//! `PANOPTES_SIMD` selects (tests/peers/run_command_benchmarks.sh compares the whole command
//! against these):
//!
//! - `evt3.decode`: EVT 3.0 words decoded in slices whose events fit a reused buffer of
//!   `BATCH_EVENTS` (the decode kernel alone);
//! - `evt3.reader`: `RawReader::next_batch` over the bytes (decode + the reader's frame);
//! - `evt3.reader+summary`: the same with `Summary::add` on every batch (what the command
//!   computes, minus file reading and process start);
//! - `aedat4.reader` and `aedat4.reader+summary`: `Aedat4Reader::next_batch` (LZ4 + flatbuffer
//!   + normalisation), without and with the summary.
//!
//! `cargo run --release -p panoptes-codec --example info_kernels BIG.raw BIG.aedat4 [passes]`.
//! Prints one JSON line per kernel: best wall time and best CPU time of `passes` (default 7).

use std::time::Instant;

use panoptes_codec::aedat::Aedat4Reader;
use panoptes_codec::evt::{RawDecoder, RawHeader, RawReader};
use panoptes_codec::{Event, EventReader, Summary};

/// This thread's time on a CPU so far, seconds (Linux: `/proc/thread-self/schedstat`, in
/// nanoseconds; `None` elsewhere). On a loaded machine it is what the work costs; the wall time
/// also counts the time other processes held the CPU.
fn cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns / 1e9)
}

/// Best wall time and best CPU time of `passes` runs of `pass` (which returns the event
/// count), and the count.
fn best(passes: usize, mut pass: impl FnMut() -> u64) -> (f64, Option<f64>, u64) {
    let (mut wall, mut cpu) = (f64::INFINITY, None::<f64>);
    let mut n = 0;
    for _ in 0..passes {
        let (start, c0) = (Instant::now(), cpu_seconds());
        n = pass();
        wall = wall.min(start.elapsed().as_secs_f64());
        if let (Some(c0), Some(c1)) = (c0, cpu_seconds()) {
            cpu = Some(cpu.map_or(c1 - c0, |c: f64| c.min(c1 - c0)));
        }
    }
    (wall, cpu, n)
}

fn report(kernel: &str, file: &str, (secs, cpu, events): (f64, Option<f64>, u64)) {
    let cpu = cpu.map_or_else(
        || "null,\"cpu_mev_s\":null".to_owned(),
        |c| format!("{c:.5},\"cpu_mev_s\":{:.1}", events as f64 / c / 1e6),
    );
    println!(
        "{{\"kernel\":\"{kernel}\",\"file\":\"{file}\",\"simd\":\"{}\",\"events\":{events},\"seconds\":{secs:.5},\"mev_s\":{:.1},\"cpu_seconds\":{cpu}}}",
        panoptes_simd::selected(),
        events as f64 / secs / 1e6
    );
}

fn drain(reader: &mut dyn EventReader, summary: Option<&mut Summary>) -> u64 {
    let mut scratch = Vec::new();
    let mut n = 0u64;
    let mut s = summary;
    loop {
        let batch = reader.next_batch(&mut scratch).expect("read");
        if batch.is_empty() {
            return n;
        }
        n += batch.len() as u64;
        match s.as_deref_mut() {
            Some(s) => s.add(batch),
            None => {
                std::hint::black_box(batch.last());
            }
        }
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let raw = args
        .next()
        .ok_or("usage: info_kernels BIG.raw BIG.aedat4 [passes]")?;
    let aedat = args
        .next()
        .ok_or("usage: info_kernels BIG.raw BIG.aedat4 [passes]")?;
    let passes: usize = args.next().map_or(Ok(7), |s| s.parse())?;

    let bytes = std::fs::read(&raw)?;
    let (header, hlen) = RawHeader::parse(&bytes)?;
    let (format, geometry) = (header.format()?, header.geometry());
    let words = &bytes[hlen..];
    // The reader's slice size: its events fit the buffer whatever the words.
    let step = (panoptes_codec::BATCH_EVENTS / 12 - 1) * 2;
    let mut out = vec![Event::default(); panoptes_codec::BATCH_EVENTS];
    report(
        "evt3.decode",
        &raw,
        best(passes, || {
            let mut d = RawDecoder::new(format, geometry);
            let mut n = 0u64;
            for slice in words.chunks(step) {
                n += d.decode(slice, &mut out).expect("decode") as u64;
                std::hint::black_box(&out);
            }
            n
        }),
    );
    report(
        "evt3.reader",
        &raw,
        best(passes, || {
            let mut r = RawReader::new(bytes.as_slice()).expect("header");
            drain(&mut r, None)
        }),
    );
    report(
        "evt3.reader+summary",
        &raw,
        best(passes, || {
            let mut r = RawReader::new(bytes.as_slice()).expect("header");
            let mut s = Summary::default();
            let n = drain(&mut r, Some(&mut s));
            std::hint::black_box(s);
            n
        }),
    );

    // The summary alone over a decoded batch, in cache: a batch of `b` events, 21 M in all.
    for b in [2048usize, 8192, panoptes_codec::BATCH_EVENTS] {
        let ev: Vec<Event> = (0..b)
            .map(|i| {
                Event::new(
                    i as i64 * 7,
                    (i % 1280) as u16,
                    (i % 720) as u16,
                    (i & 1) as u8,
                )
            })
            .collect();
        let reps = 21_000_000 / b;
        report(
            &format!("summary (batch {b})"),
            "memory",
            best(passes, || {
                let mut s = Summary::default();
                for _ in 0..reps {
                    s.add(std::hint::black_box(&ev));
                }
                std::hint::black_box(s);
                (reps * b) as u64
            }),
        );
    }

    let bytes = std::fs::read(&aedat)?;
    report(
        "aedat4.reader",
        &aedat,
        best(passes, || {
            let mut r = Aedat4Reader::new(bytes.as_slice()).expect("header");
            drain(&mut r, None)
        }),
    );
    report(
        "aedat4.reader+summary",
        &aedat,
        best(passes, || {
            let mut r = Aedat4Reader::new(bytes.as_slice()).expect("header");
            let mut s = Summary::default();
            let n = drain(&mut r, Some(&mut s));
            std::hint::black_box(s);
            n
        }),
    );
    Ok(())
}
