//! Read speed of the AEDAT 4.0 reader: `cargo run --release -p panoptes-codec --example
//! aedat_speed [file.aedat4] [threads]` (default: the fixture moving_edges_dv.aedat4, 2 threads).
//! The file is read into memory first so the figures are decoding speed (decompression +
//! flatbuffer + conversion): first `EventReader::read` on the calling thread, then
//! `Aedat4Reader::read_events_parallel` with 1 and with `threads` worker threads.

use std::time::Instant;

use panoptes_codec::EventReader;
use panoptes_codec::aedat::Aedat4Reader;

const PASSES: usize = 5;

/// CPU time of the process so far (all its threads, finished ones included), seconds, from
/// `/proc/self/stat` (Linux; `None` elsewhere). Resolution: one clock tick (10 ms).
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which is in parentheses): state is field 3, utime 14.
    let rest = &stat[stat.rfind(')')? + 2..];
    let mut fields = rest.split(' ').skip(11);
    let utime: f64 = fields.next()?.parse().ok()?;
    let stime: f64 = fields.next()?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Best time of `PASSES` runs of `pass` (which returns the event count), the count, and the
/// CPU seconds per pass (mean over the passes, all threads).
fn best(
    mut pass: impl FnMut() -> Result<u64, panoptes_codec::CodecError>,
) -> (f64, u64, Option<f64>) {
    let mut best = f64::INFINITY;
    let mut count = 0;
    let cpu_start = cpu_seconds();
    for _ in 0..PASSES {
        let start = Instant::now();
        count = pass().expect("read");
        best = best.min(start.elapsed().as_secs_f64());
    }
    let cpu = cpu_seconds()
        .zip(cpu_start)
        .map(|(end, start)| (end - start) / PASSES as f64);
    (best, count, cpu)
}

/// ", N Mev per CPU-second" when the CPU time is known.
fn per_cpu(count: u64, cpu: Option<f64>) -> String {
    cpu.filter(|c| *c > 0.0)
        .map(|c| format!(", {:.1} Mev per CPU-second", count as f64 / c / 1e6))
        .unwrap_or_default()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).unwrap_or_else(|| {
        let dir = std::env::var("PANOPTES_FIXTURES").unwrap_or_else(|_| {
            concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/fixtures").to_owned()
        });
        format!("{dir}/events/moving_edges_dv.aedat4")
    });
    let threads: usize = match std::env::args().nth(2) {
        Some(t) => t.parse()?,
        None => 2,
    };
    let bytes = std::fs::read(&path)?;
    let mut buf = Vec::with_capacity(1 << 16);
    let (t, count, cpu) = best(|| {
        let mut reader = Aedat4Reader::new(bytes.as_slice())?;
        let mut count = 0u64;
        loop {
            buf.clear();
            let n = reader.read(&mut buf, 1 << 16)?;
            if n == 0 {
                return Ok(count);
            }
            count += n as u64;
        }
    });
    println!(
        "{path}: {count} events in {:.1} ms, {:.1} Mev/s (best of {PASSES}, one thread, read){}",
        t * 1e3,
        count as f64 / t / 1e6,
        per_cpu(count, cpu)
    );
    for n in [1, threads] {
        let (t, count, cpu) = best(|| {
            let mut reader = Aedat4Reader::new(bytes.as_slice())?;
            let mut sum = 0i64;
            let count = reader.read_events_parallel(n, |events| {
                sum = sum.wrapping_add(events[events.len() - 1].t);
            })?;
            std::hint::black_box(sum);
            Ok(count)
        });
        println!(
            "read_events_parallel({n}): {count} events in {:.1} ms, {:.1} Mev/s (best of {PASSES}, {n} worker thread{}){}",
            t * 1e3,
            count as f64 / t / 1e6,
            if n == 1 { "" } else { "s" },
            per_cpu(count, cpu)
        );
    }
    Ok(())
}
