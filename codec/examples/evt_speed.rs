//! Prints decode speed (million events per second, one core) of the RAW fixtures.
//!
//! `cargo run --release -p panoptes-codec --example evt_speed [fixtures dir | file.raw]`
//! (an argument naming a file decodes that file alone instead of the two fixtures).
//!
//! The file is read into memory first. Figures, each the best of 20 passes over the whole file:
//! - `decode`: one call decoding the whole file into one preallocated buffer (event count
//!   known); `count`: the counting pass alone; `count+decode`: both, as a two-pass reader;
//! - `stream-replay`: the daemon's `replay` source way: words decoded in groups of
//!   [`REPLAY_GROUP`] bytes, each with `decode_to_vec` (grow by the stateless bound of the
//!   count, decode, truncate) into one reused `Vec` cleared before each group;
//! - `stream-loan`: chunks of [`LOAN_CHUNK`] bytes, each counted then decoded into the front of
//!   one reused buffer sized for the worst case of a chunk (as into a loaned sample);
//! - `stream-loan-decode`: the same chunks with their counts known beforehand: the decode kernel
//!   alone with its output in cache;
//! - `store-only baseline`: only writing that many events into the whole-file buffer (the
//!   memory-bandwidth bound of this machine for a 16-byte event layout).
//!
//! The EVT 3.0 figures are printed once per SIMD level of its kernels, from the one
//! `PANOPTES_SIMD` selects (default `native`: the best this CPU has) down to `scalar`, each
//! line prefixed by the level (`avx512 `, `avx2 `, `neon `, `scalar `); the levels are switched
//! with `panoptes_simd::set_cap`. EVT 2.0 has no SIMD kernels: its lines have no prefix. Then
//! the loan-chunk figures of every level in alternating passes.

use std::time::Instant;

use panoptes_codec::Event;
use panoptes_codec::evt::{EvtFormat, RawDecoder, RawHeader, evt3_level};
use panoptes_simd::{Cap, Level};

/// Bytes per group of the daemon's replay source (`RAW_GROUP` in daemon/src/source/replay.rs).
const REPLAY_GROUP: usize = 1024;
/// Bytes per chunk of the loan-style streaming measurement (~20 k events of EVT 3.0 vectors).
const LOAN_CHUNK: usize = 8 * 1024;
const ROUNDS: usize = 20;

fn best_of(mut f: impl FnMut()) -> f64 {
    let mut best = f64::MAX;
    for _ in 0..ROUNDS {
        let start = Instant::now();
        f();
        best = best.min(start.elapsed().as_secs_f64());
    }
    best
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args().nth(1).unwrap_or_else(|| {
        std::env::var("PANOPTES_FIXTURES").unwrap_or_else(|_| {
            concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/fixtures").into()
        })
    });
    let paths: Vec<(String, String)> = if std::path::Path::new(&dir).is_file() {
        vec![(dir.clone(), dir.clone())]
    } else {
        ["moving_edges_evt3.raw", "moving_edges_evt2.raw"]
            .into_iter()
            .map(|name| (name.to_owned(), format!("{dir}/events/{name}")))
            .collect()
    };
    for (name, path) in paths {
        let bytes = std::fs::read(&path)?;
        let (header, n) = RawHeader::parse(&bytes)?;
        let words = &bytes[n..];
        let format = header.format()?;
        let geometry = header.geometry();
        if let Ok(what) = std::env::var("EVT_SPEED_ONLY") {
            only(&what, words, format, geometry);
            continue;
        }
        if format != EvtFormat::Evt3 {
            measure(&name, words, format, geometry, "");
            continue;
        }
        let levels = evt3_levels();
        for &level in &levels {
            panoptes_simd::set_cap(Cap::At(level));
            assert_eq!(evt3_level(), level);
            measure(&name, words, format, geometry, &format!("{level} "));
        }
        if levels.len() > 1 {
            alternate(words, format, geometry, &levels);
        }
        panoptes_simd::set_cap(Cap::At(levels[0]));
    }
    Ok(())
}

/// `EVT_SPEED_ONLY=count|decode|count+decode|loan-decode|loan-count+decode` (with `EVT_SPEED_PASSES`, default 20): only
/// that many whole-file passes of that work at the level `PANOPTES_SIMD` selects, nothing
/// printed but the level, for counting cycles with `perf stat -e cycles:u` (two runs, with 0
/// passes and with N, give the cycles of N passes whatever else the machine runs).
fn only(what: &str, words: &[u8], format: EvtFormat, geometry: Option<panoptes_codec::Geometry>) {
    let passes: usize = std::env::var("EVT_SPEED_PASSES")
        .ok()
        .and_then(|p| p.parse().ok())
        .unwrap_or(ROUNDS);
    let count = RawDecoder::new(format, geometry).count(words);
    if let Some(what) = what.strip_prefix("loan-") {
        // Loan chunks: count (or not) then decode each chunk into one reused buffer.
        let mut loan = vec![Event::default(); LOAN_CHUNK / 2 * 12];
        let counts: Vec<usize> = {
            let mut d = RawDecoder::new(format, geometry);
            words
                .chunks(LOAN_CHUNK)
                .map(|chunk| {
                    let n = d.count(chunk);
                    d.decode(chunk, &mut loan[..n]).expect("decode")
                })
                .collect()
        };
        for _ in 0..passes {
            let mut d = RawDecoder::new(format, geometry);
            for (chunk, &known) in words.chunks(LOAN_CHUNK).zip(&counts) {
                let n = if what.contains("count") {
                    d.count(chunk)
                } else {
                    known
                };
                d.decode(chunk, &mut loan[..n]).expect("decode");
                std::hint::black_box(&loan);
            }
        }
        println!(
            "loan-{what}: {passes} passes of {count} events at {}",
            evt3_level()
        );
        return;
    }
    let mut out = vec![Event::default(); count];
    // Touch the output once so page faults stay out of the passes.
    out.fill(Event::default());
    for _ in 0..passes {
        let mut d = RawDecoder::new(format, geometry);
        let n = if what.contains("count") {
            d.count(std::hint::black_box(words))
        } else {
            count
        };
        if what.contains("decode") {
            d.decode(std::hint::black_box(words), &mut out[..n])
                .expect("decode");
        }
        std::hint::black_box(&out);
    }
    println!(
        "{what}: {passes} passes of {count} events at {}",
        evt3_level()
    );
}

/// The distinct levels the EVT 3.0 kernels run at under caps from the selected level down.
fn evt3_levels() -> Vec<Level> {
    let top = panoptes_simd::selected();
    let mut levels = Vec::new();
    for cap in Level::ALL.into_iter().rev().filter(|l| *l <= top) {
        panoptes_simd::set_cap(Cap::At(cap));
        let l = evt3_level();
        if !levels.contains(&l) {
            levels.push(l);
        }
    }
    levels
}

/// The loan-chunk count + decode and decode alone at every level in alternating passes (a fair
/// comparison on a machine whose load changes during the run).
fn alternate(
    words: &[u8],
    format: EvtFormat,
    geometry: Option<panoptes_codec::Geometry>,
    levels: &[Level],
) {
    let mut loan = vec![Event::default(); LOAN_CHUNK / 2 * 12];
    let counts: Vec<usize> = {
        let d = RawDecoder::new(format, geometry);
        let mut d2 = d.clone();
        words
            .chunks(LOAN_CHUNK)
            .map(|chunk| {
                let n = d2.count(chunk);
                d2.decode(chunk, &mut loan[..n]).expect("decode")
            })
            .collect()
    };
    let count: usize = counts.iter().sum();
    // best[mode][level]: mode 0 count + decode, 1 decode alone.
    let mut best = [vec![f64::MAX; levels.len()], vec![f64::MAX; levels.len()]];
    for round in 0..levels.len() * ROUNDS {
        let which = round % levels.len();
        panoptes_simd::set_cap(Cap::At(levels[which]));
        for (mode, slot) in best.iter_mut().enumerate() {
            let start = Instant::now();
            let mut d = RawDecoder::new(format, geometry);
            for (chunk, &known) in words.chunks(LOAN_CHUNK).zip(&counts) {
                let n = if mode == 0 { d.count(chunk) } else { known };
                d.decode(chunk, &mut loan[..n]).expect("decode");
                std::hint::black_box(&loan);
            }
            let secs = start.elapsed().as_secs_f64();
            slot[which] = slot[which].min(secs);
        }
    }
    let mev = count as f64 / 1e6;
    let figures = |mode: usize| {
        levels
            .iter()
            .zip(&best[mode])
            .map(|(l, s)| format!("{:.0} ({l})", mev / s))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    println!(
        "  alternating passes, loan chunks, Mev/s: count+decode {}; decode alone {}",
        figures(0),
        figures(1)
    );
}

fn measure(
    name: &str,
    words: &[u8],
    format: EvtFormat,
    geometry: Option<panoptes_codec::Geometry>,
    label: &str,
) {
    {
        let count = RawDecoder::new(format, geometry).count(words);
        let mut out = vec![Event::default(); count];

        let best_count = best_of(|| {
            let d = RawDecoder::new(format, geometry);
            std::hint::black_box(d.count(std::hint::black_box(words)));
        });
        let best_decode = best_of(|| {
            let mut d = RawDecoder::new(format, geometry);
            let got = d
                .decode(std::hint::black_box(words), &mut out)
                .expect("decode");
            assert_eq!(got, count);
        });

        // The replay source's way: decode_to_vec per 1 KiB group into a reused Vec.
        let mut scratch: Vec<Event> = Vec::new();
        let best_replay = best_of(|| {
            let mut d = RawDecoder::new(format, geometry);
            let mut total = 0;
            for group in words.chunks(REPLAY_GROUP) {
                scratch.clear();
                total += d.decode_to_vec(group, &mut scratch).expect("decode");
                std::hint::black_box(&scratch);
            }
            assert_eq!(total, count);
        });

        // Loan style: count, then decode into the front of a reused worst-case buffer.
        let worst = match format {
            EvtFormat::Evt3 => LOAN_CHUNK / 2 * 12,
            _ => LOAN_CHUNK / 4 * 32,
        };
        let mut loan = vec![Event::default(); worst];
        let best_loan = best_of(|| {
            let mut d = RawDecoder::new(format, geometry);
            let mut total = 0;
            for chunk in words.chunks(LOAN_CHUNK) {
                let n = d.count(chunk);
                total += d.decode(chunk, &mut loan[..n]).expect("decode");
                std::hint::black_box(&loan);
            }
            assert_eq!(total, count);
        });

        // The same chunks with the counts known: the decode kernel alone, output in cache.
        let counts: Vec<usize> = {
            let mut d = RawDecoder::new(format, geometry);
            words
                .chunks(LOAN_CHUNK)
                .map(|chunk| {
                    let n = d.count(chunk);
                    d.decode(chunk, &mut loan[..n]).expect("decode")
                })
                .collect()
        };
        let best_loan_decode = best_of(|| {
            let mut d = RawDecoder::new(format, geometry);
            for (chunk, &n) in words.chunks(LOAN_CHUNK).zip(&counts) {
                d.decode(chunk, &mut loan[..n]).expect("decode");
                std::hint::black_box(&loan);
            }
        });

        let mut r = 0;
        let best_store = best_of(|| {
            for (i, e) in out.iter_mut().enumerate() {
                *e = Event::new(i as i64 + r, i as u16, 3, 1);
            }
            r += 1;
            std::hint::black_box(&mut out);
        });
        let mev = count as f64 / 1e6;
        println!("  {label}store-only baseline {:.0} Mev/s", mev / best_store);
        println!(
            "  {label}stream-replay {:.0} Mev/s ({REPLAY_GROUP} B groups, decode_to_vec into a reused Vec)",
            mev / best_replay
        );
        println!(
            "  {label}stream-loan {:.0} Mev/s ({LOAN_CHUNK} B chunks, count+decode into a reused buffer)",
            mev / best_loan
        );
        println!(
            "  {label}stream-loan-decode {:.0} Mev/s (the same chunks, decode alone: counts known)",
            mev / best_loan_decode
        );
        println!(
            "{label}{name}: {count} events, decode {:.0} Mev/s, count {:.0} Mev/s, count+decode {:.0} Mev/s",
            mev / best_decode,
            mev / best_count,
            mev / (best_decode + best_count)
        );
    }
}
