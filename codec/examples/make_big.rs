//! Writes large event files for the peer benchmarks (`tests/peers/run_benchmarks.sh`): the
//! fixture `moving_edges.npy` repeated, each copy shifted in time by the duration of the copies
//! before it, until there are at least `min_events` events, written as `big.raw` (EVT 3.0) and
//! `big.aedat4` in `out_dir` with our own writers.
//!
//! `cargo run --release -p panoptes-codec --example make_big [out_dir] [min_events] [input.npy]`
//! (defaults: `target`, 20000000, `$PANOPTES_FIXTURES/events/moving_edges.npy`).

use std::path::{Path, PathBuf};

use panoptes_codec::{Event, Geometry, OutputFormat, create, open};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out_dir = PathBuf::from(args.next().unwrap_or_else(|| "target".to_owned()));
    let min_events: usize = match args.next() {
        Some(s) => s.parse()?,
        None => 20_000_000,
    };
    let input = args.next().map_or_else(
        || {
            let dir = std::env::var("PANOPTES_FIXTURES").unwrap_or_else(|_| {
                concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/fixtures").to_owned()
            });
            PathBuf::from(format!("{dir}/events/moving_edges.npy"))
        },
        PathBuf::from,
    );

    let mut opened = open(&input)?;
    let mut events = Vec::new();
    while opened.reader.read(&mut events, 1 << 20)? > 0 {}
    let (Some(first), Some(last)) = (events.first(), events.last()) else {
        return Err(format!("{}: no events", input.display()).into());
    };
    // One copy lasts from its first event to one microsecond after its last.
    let span = last.t - first.t + 1;
    let geometry = opened.reader.geometry().unwrap_or(Geometry {
        width: 1280,
        height: 720,
    });
    let copies = min_events.div_ceil(events.len()).max(1);
    std::fs::create_dir_all(&out_dir)?;
    for name in ["big.raw", "big.aedat4"] {
        let path = out_dir.join(name);
        write_copies(&path, &events, copies, span, geometry)?;
        println!(
            "{}: {} events ({} copies of {}), {} bytes",
            path.display(),
            copies * events.len(),
            copies,
            input.display(),
            std::fs::metadata(&path)?.len()
        );
    }
    Ok(())
}

fn write_copies(
    path: &Path,
    events: &[Event],
    copies: usize,
    span: i64,
    geometry: Geometry,
) -> Result<(), Box<dyn std::error::Error>> {
    let mut writer = create(path, OutputFormat::Evt3, geometry)?;
    let mut shifted = Vec::with_capacity(1 << 16);
    for copy in 0..copies {
        let dt = span * i64::try_from(copy)?;
        for chunk in events.chunks(1 << 16) {
            shifted.clear();
            shifted.extend(chunk.iter().map(|e| Event { t: e.t + dt, ..*e }));
            writer.write(&shifted)?;
        }
    }
    writer.finish()?;
    Ok(())
}
