//! Events per second of each representation and of the filter, one thread, over a whole event
//! file held in memory (default: the fixture `moving_edges.npy`, 2.34 M events, 1280x720).
//! Prints one JSON line per measurement; `tests/peers/run_repr_benchmarks.sh` runs it next to
//! the peers.
//!
//! `cargo run --release -p panoptes-repr --example repr_speed [FILE] [--width W --height H]`

use std::time::Instant;

use panoptes_repr::{
    Accumulator, AccumulatorParams, BackgroundActivityFilter, Event, Histogram, Sensor,
    TimeSurface, VoxelGrid, VoxelNorm,
};

fn best_of(runs: usize, mut f: impl FnMut()) -> f64 {
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::MAX, f64::min)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = args.next().unwrap_or_else(|| {
        let dir = std::env::var("PANOPTES_FIXTURES").unwrap_or_else(|_| {
            concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/fixtures").into()
        });
        format!("{dir}/events/moving_edges.npy")
    });
    let mut opened = panoptes_codec::open(std::path::Path::new(&path))?;
    let mut events: Vec<Event> = Vec::new();
    while opened.reader.read(&mut events, 1 << 20)? > 0 {}
    let g = opened
        .reader
        .geometry()
        .unwrap_or(panoptes_codec::Geometry {
            width: 1280,
            height: 720,
        });
    let sensor = Sensor::new(g.width, g.height)?;
    let n = events.len() as f64;
    let file = path.rsplit('/').next().unwrap_or(&path).to_owned();
    let report = |name: &str, secs: f64| {
        println!(
            "{{\"impl\":\"panoptes\",\"file\":\"{file}\",\"what\":\"{name}\",\"events\":{n},\"seconds\":{secs:.6},\"mev_s\":{:.1}}}",
            n / secs / 1e6
        );
    };
    let runs = 10;

    let hist = Histogram::new(sensor);
    let mut counts = vec![0u16; hist.len()];
    report(
        "histogram",
        best_of(runs, || {
            counts.fill(0);
            hist.add(&events, &mut counts).expect("histogram");
        }),
    );
    let mut voxel = VoxelGrid::new(sensor, 5, VoxelNorm::E2vid)?;
    let mut grid = vec![0f32; voxel.len()];
    // `render` (straight into the output) and the same window fed in parts (scratch grid,
    // transposed at the end, as windows too large for memory are), in alternating passes.
    let (t0, t1) = (
        events.first().map_or(0, |e| e.t),
        events.last().map_or(0, |e| e.t),
    );
    let (mut direct, mut parts) = (f64::MAX, f64::MAX);
    for _ in 0..runs {
        direct = direct.min(best_of(1, || {
            voxel.render(&events, &mut grid).expect("voxel")
        }));
        parts = parts.min(best_of(1, || {
            voxel.begin();
            voxel.add(&events, t0, t1);
            voxel.finish(&mut grid).expect("voxel");
        }));
    }
    report("voxel_5_bins", direct);
    report("voxel_5_bins_in_parts", parts);
    let mut ts = TimeSurface::new(sensor);
    report("timesurface_update", best_of(runs, || ts.update(&events)));
    // The same with the SIMD kernels off (where the CPU has them): the scalar code.
    panoptes_repr::set_simd(false);
    report(
        "timesurface_update_scalar",
        best_of(runs, || ts.update(&events)),
    );
    panoptes_repr::set_simd(true);
    let mut surface = vec![0f32; ts.len()];
    let t_end = events.last().map_or(0, |e| e.t);
    let render = best_of(runs, || {
        ts.render(t_end, 50_000.0, &mut surface).expect("render");
    });
    println!(
        "{{\"impl\":\"panoptes\",\"file\":\"{file}\",\"what\":\"timesurface_render\",\"cells\":{},\"seconds\":{render:.6}}}",
        surface.len()
    );
    let mut acc = Accumulator::new(sensor, AccumulatorParams::default())?;
    report(
        "accumulator",
        best_of(runs, || {
            acc.reset();
            acc.accumulate(&events);
        }),
    );
    panoptes_repr::set_simd(false);
    report(
        "accumulator_scalar",
        best_of(runs, || {
            acc.reset();
            acc.accumulate(&events);
        }),
    );
    panoptes_repr::set_simd(true);
    // With the surface written out after the accumulation, as dv-processing's
    // `generateFrame` (which scales it to 8 bits) for a like-for-like with one frame per call.
    let mut frame = vec![0f32; acc.len()];
    report(
        "accumulator_with_frame",
        best_of(runs, || {
            acc.reset();
            acc.accumulate(&events);
            acc.render(&mut frame).expect("render");
        }),
    );
    let mut baf = BackgroundActivityFilter::new(sensor, 2000)?;
    let mut keep = vec![false; events.len()];
    report(
        "baf",
        best_of(runs, || {
            baf.reset();
            std::hint::black_box(baf.decide(&events, &mut keep));
        }),
    );
    Ok(())
}
