//! Events per second of each representation and of the filter, one thread, over a whole event
//! file held in memory (default: the fixture `moving_edges.npy`, 2.34 M events, 1280x720).
//! Prints one JSON line per measurement; `tests/peers/run_repr_benchmarks.sh` runs it next to
//! the peers.
//!
//! `cargo run --release -p panoptes-repr --example repr_speed [FILE] [--width W --height H]`
//!
//! The kernels run at the level `PANOPTES_SIMD` selects (default: the best this CPU has);
//! the lines without a suffix are at that level. For the measurements with a run-time-selected
//! SIMD kernel (voxel grid, time-surface update, accumulator) the example adds one line per
//! lower level this CPU has, named with the level as a suffix (`accumulator_avx2`,
//! `accumulator_scalar`, ...), the same code capped through `panoptes_simd::set_cap`. A first
//! line `{"simd": ...}` says which level each kernel ran at.

use std::time::Instant;

use panoptes_repr::{
    Accumulator, AccumulatorParams, BackgroundActivityFilter, Event, Histogram, Sensor,
    TimeSurface, VoxelGrid, VoxelNorm,
};
use panoptes_simd::{Cap, Level};

/// Seconds of CPU time this thread has used (`CLOCK_THREAD_CPUTIME_ID`), for comparisons on a
/// loaded machine (REPR_SPEED_CLOCK=cpu); `None` off Linux.
fn thread_cpu_s() -> Option<f64> {
    #[cfg(target_os = "linux")]
    {
        #[repr(C)]
        struct Timespec {
            tv_sec: i64,
            tv_nsec: i64,
        }
        #[allow(unsafe_code)]
        unsafe extern "C" {
            fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
        }
        const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
        let mut ts = Timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec (two 64-bit fields on 64-bit Linux).
        #[allow(unsafe_code)]
        let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
        (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
    }
    #[cfg(not(target_os = "linux"))]
    None
}

/// One pass of `f`: wall seconds, or this thread's CPU seconds with REPR_SPEED_CLOCK=cpu.
fn timed(cpu_clock: bool, f: &mut dyn FnMut()) -> f64 {
    let c0 = if cpu_clock { thread_cpu_s() } else { None };
    let t = Instant::now();
    f();
    let wall = t.elapsed().as_secs_f64();
    match (c0, if cpu_clock { thread_cpu_s() } else { None }) {
        (Some(a), Some(b)) => b - a,
        _ => wall,
    }
}

/// A measurement: its name, the level it is capped at (`None`: the selected one), whether its
/// speed is per event (else it reports cells), one pass, and the best pass so far.
struct Measure<'a> {
    name: String,
    level: Option<Level>,
    per_event: bool,
    pass: Box<dyn FnMut() + 'a>,
    best_s: f64,
}

fn add<'a>(
    all: &mut Vec<Measure<'a>>,
    name: &str,
    level: Option<Level>,
    per_event: bool,
    pass: Box<dyn FnMut() + 'a>,
) {
    let name = match level {
        Some(l) => format!("{name}_{l}"),
        None => name.to_string(),
    };
    all.push(Measure {
        name,
        level,
        per_event,
        pass,
        best_s: f64::MAX,
    });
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
    // REPR_SPEED_ONLY=baf,voxel: only the measurements whose names start with one of these.
    let only = std::env::var("REPR_SPEED_ONLY").unwrap_or_default();
    let want = |name: &str| only.is_empty() || only.split(',').any(|w| name.starts_with(w));
    let report = |name: &str, secs: f64| {
        println!(
            "{{\"impl\":\"panoptes\",\"file\":\"{file}\",\"what\":\"{name}\",\"events\":{n},\"seconds\":{secs:.6},\"mev_s\":{:.1}}}",
            n / secs / 1e6
        );
    };
    // Bursts per measurement and passes per burst (the best pass counts); REPR_SPEED_RUNS and
    // REPR_SPEED_BURST override.
    let env_or = |name: &str, default: usize| -> usize {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let (runs, burst) = (env_or("REPR_SPEED_RUNS", 20), env_or("REPR_SPEED_BURST", 3));

    let cpu_clock = std::env::var("REPR_SPEED_CLOCK").is_ok_and(|v| v == "cpu");
    let t_first = events.first().map_or(0, |e| e.t);
    let t_last = events.last().map_or(0, |e| e.t);
    let ev = &events[..];
    // The selected level first, then each lower level this CPU has (for the kernels that
    // have SIMD paths).
    let selected = panoptes_simd::selected();
    let lower: Vec<Option<Level>> = std::iter::once(None)
        .chain(
            panoptes_simd::available()
                .into_iter()
                .filter(|l| *l < selected)
                .map(Some),
        )
        .collect();
    let kernels: Vec<String> = panoptes_repr::simd_kernels()
        .iter()
        .map(|(k, l)| format!("\"{k}\":\"{l}\""))
        .collect();
    println!(
        "{{\"simd\":\"{selected}\",\"cap\":\"{}\",\"file\":\"{file}\",\"kernels\":{{{}}}}}",
        panoptes_simd::cap().name(),
        kernels.join(",")
    );
    let mut all: Vec<Measure> = Vec::new();
    if want("histogram") {
        let hist = Histogram::new(sensor);
        let mut counts = vec![0u16; hist.len()];
        let pass = move || {
            counts.fill(0);
            hist.add(ev, &mut counts).expect("histogram");
        };
        add(&mut all, "histogram", None, true, Box::new(pass));
    }
    if want("voxel") {
        // `render` (straight into the output) and the same window fed in parts (scratch grid,
        // transposed at the end, as windows too large for memory are).
        for &level in &lower {
            let mut voxel = VoxelGrid::new(sensor, 5, VoxelNorm::E2vid)?;
            let mut grid = vec![0f32; voxel.len()];
            let pass = move || voxel.render(ev, &mut grid).expect("voxel");
            add(&mut all, "voxel_5_bins", level, true, Box::new(pass));
        }
        let mut voxel = VoxelGrid::new(sensor, 5, VoxelNorm::E2vid)?;
        let mut grid = vec![0f32; voxel.len()];
        let pass = move || {
            voxel.begin();
            voxel.add(ev, t_first, t_last);
            voxel.finish(&mut grid).expect("voxel");
        };
        add(
            &mut all,
            "voxel_5_bins_in_parts",
            None,
            true,
            Box::new(pass),
        );
    }
    if want("timesurface") {
        for &level in &lower {
            let mut ts = TimeSurface::new(sensor);
            add(
                &mut all,
                "timesurface_update",
                level,
                true,
                Box::new(move || ts.update(ev)),
            );
        }
        let mut ts = TimeSurface::new(sensor);
        ts.update(ev);
        let mut surface = vec![0f32; ts.len()];
        let pass = move || {
            ts.render(t_last, 50_000.0, &mut surface).expect("render");
        };
        add(&mut all, "timesurface_render", None, false, Box::new(pass));
    }
    if want("accumulator") {
        for &level in &lower {
            let mut acc = Accumulator::new(sensor, AccumulatorParams::default())?;
            let pass = move || {
                acc.reset();
                acc.accumulate(ev);
            };
            add(&mut all, "accumulator", level, true, Box::new(pass));
        }
        // With the surface written out after the accumulation, as dv-processing's
        // `generateFrame` (which scales it to 8 bits) for a like-for-like with one frame per
        // call.
        let mut acc = Accumulator::new(sensor, AccumulatorParams::default())?;
        let mut frame = vec![0f32; acc.len()];
        let pass = move || {
            acc.reset();
            acc.accumulate(ev);
            acc.render(&mut frame).expect("render");
        };
        add(
            &mut all,
            "accumulator_with_frame",
            None,
            true,
            Box::new(pass),
        );
    }
    if want("baf") {
        let mut baf = BackgroundActivityFilter::new(sensor, 2000)?;
        let mut keep = vec![false; ev.len()];
        // dv-processing's filter hands back the kept events (`generateEvents`), so ours writes
        // them too, into a buffer made outside the timed region, as the daemon's plugin writes
        // them into its loan.
        let mut kept = Vec::with_capacity(ev.len());
        let pass = move || {
            baf.reset();
            let n = baf.decide(ev, &mut keep);
            kept.clear();
            kept.extend(ev.iter().zip(&keep).filter(|(_, k)| **k).map(|(e, _)| *e));
            debug_assert_eq!(kept.len(), n);
            std::hint::black_box(&kept);
        };
        add(&mut all, "baf", None, true, Box::new(pass));
    }
    // Round-robin over short bursts: burst k of every measurement (BURST passes in a row,
    // so that its state is warm in the caches as in steady use), then burst k + 1, so that
    // each measurement's passes are spread over the whole run and a stretch of interference
    // from other work on the machine cannot spoil all of them (tests/peers/bench_repr.py
    // measures the peers the same way). The best pass counts.
    let cap = panoptes_simd::cap();
    for _ in 0..runs {
        for m in &mut all {
            if let Some(l) = m.level {
                panoptes_simd::set_cap(Cap::At(l));
            }
            for _ in 0..burst {
                m.best_s = m.best_s.min(timed(cpu_clock, &mut *m.pass));
            }
            panoptes_simd::set_cap(cap);
        }
    }
    for m in &all {
        if m.per_event {
            report(&m.name, m.best_s);
        } else {
            let (name, secs) = (&m.name, m.best_s);
            println!(
                "{{\"impl\":\"panoptes\",\"file\":\"{file}\",\"what\":\"{name}\",\"cells\":{},\"seconds\":{secs:.6}}}",
                2 * sensor.pixels()
            );
        }
    }
    Ok(())
}
