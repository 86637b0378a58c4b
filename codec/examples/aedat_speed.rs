//! Read speed of the AEDAT 4.0 reader: `cargo run --release -p panoptes-codec --example
//! aedat_speed [file.aedat4]` (default: the fixture moving_edges_dv.aedat4). The file is read
//! into memory first so the figure is decoding speed (decompression + flatbuffer + conversion).

use std::time::Instant;

use panoptes_codec::EventReader;
use panoptes_codec::aedat::Aedat4Reader;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).unwrap_or_else(|| {
        let dir = std::env::var("PANOPTES_FIXTURES").unwrap_or_else(|_| {
            concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/fixtures").to_owned()
        });
        format!("{dir}/events/moving_edges_dv.aedat4")
    });
    let bytes = std::fs::read(&path)?;
    let mut best = f64::INFINITY;
    let mut count = 0usize;
    let mut buf = Vec::with_capacity(1 << 16);
    for _ in 0..5 {
        let start = Instant::now();
        let mut reader = Aedat4Reader::new(bytes.as_slice())?;
        count = 0;
        loop {
            buf.clear();
            let n = reader.read(&mut buf, 1 << 16)?;
            if n == 0 {
                break;
            }
            count += n;
        }
        best = best.min(start.elapsed().as_secs_f64());
    }
    println!(
        "{path}: {count} events in {:.1} ms, {:.1} Mev/s (best of 5, one thread)",
        best * 1e3,
        count as f64 / best / 1e6
    );
    Ok(())
}
