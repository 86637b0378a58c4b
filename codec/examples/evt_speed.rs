//! Prints decode speed (million events per second, one core) of the RAW fixtures.
//!
//! `cargo run --release -p panoptes-codec --example evt_speed [fixtures dir | file.raw]`
//! (an argument naming a file decodes that file alone instead of the two fixtures).

use std::time::Instant;

use panoptes_codec::Event;
use panoptes_codec::evt::{RawDecoder, RawHeader};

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
        let count = RawDecoder::new(format, header.geometry()).count(words);
        let mut out = vec![Event::default(); count];
        let mut best_decode = f64::MAX;
        let mut best_count = f64::MAX;
        for _ in 0..20 {
            let start = Instant::now();
            let d = RawDecoder::new(format, header.geometry());
            std::hint::black_box(d.count(std::hint::black_box(words)));
            best_count = best_count.min(start.elapsed().as_secs_f64());
            let start = Instant::now();
            let mut d = RawDecoder::new(format, header.geometry());
            let got = d.decode(std::hint::black_box(words), &mut out)?;
            best_decode = best_decode.min(start.elapsed().as_secs_f64());
            assert_eq!(got, count);
        }
        // Baseline: only storing `count` events (the memory-bandwidth bound of this machine).
        let mut best_store = f64::MAX;
        for r in 0..20 {
            let start = Instant::now();
            for (i, e) in out.iter_mut().enumerate() {
                *e = Event::new(i as i64 + r, i as u16, 3, 1);
            }
            std::hint::black_box(&mut out);
            best_store = best_store.min(start.elapsed().as_secs_f64());
        }
        let mev = count as f64 / 1e6;
        println!("  store-only baseline {:.0} Mev/s", mev / best_store);
        println!(
            "{name}: {count} events, decode {:.0} Mev/s, count {:.0} Mev/s, count+decode {:.0} Mev/s",
            mev / best_decode,
            mev / best_count,
            mev / (best_decode + best_count)
        );
    }
    Ok(())
}
