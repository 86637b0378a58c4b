//! `panoptes-probe`: a Rust subscriber for the integration tests. Receives N samples of one
//! service through the client library and prints one JSON summary line: how many arrived, how
//! many sequence gaps, how many payloads failed the deterministic pattern, how many restarts
//! of the publisher it rode through, and how long the first sample took.

use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use clap::Parser;
use panoptes_client::{
    Imu, SubscribeOptions, Triggers, subscribe, subscribe_events, subscribe_frames, subscribe_raw,
};
use panoptes_proto::{Stream, flags, parse_service_name, pattern};

/// Subscribe to a panoptes service and check what arrives.
#[derive(Debug, Parser)]
struct Args {
    /// Full service name, e.g. panoptes/pano/frames.
    service: String,
    /// Samples to receive.
    #[arg(long, default_value_t = 10)]
    count: u64,
    /// Give up after this many seconds without completing.
    #[arg(long, default_value_t = 20.0)]
    timeout_s: f64,
    /// Check payloads against the deterministic test pattern.
    #[arg(long)]
    verify_pattern: bool,
    /// Event packet period of the test pattern, microseconds.
    #[arg(long, default_value_t = 1000)]
    period_us: u64,
    /// Print a line `{"progress":n}` after each sample (for tests that act mid-stream).
    #[arg(long)]
    progress: bool,
    /// For events: keep receiving until this many events arrived (instead of --count packets).
    #[arg(long)]
    until_events: Option<u64>,
    /// For events, imu and triggers: keep receiving until this many elements arrived.
    #[arg(long)]
    until_elements: Option<u64>,
    /// For raw: keep receiving until this many payload bytes arrived.
    #[arg(long)]
    until_bytes: Option<u64>,
    /// For raw: write the concatenated payloads to this file. For frames: write the last
    /// frame's payload (its `t_us` is `last_t_us` in the summary).
    #[arg(long)]
    dump: Option<std::path::PathBuf>,
    /// For frames: print one JSON line per frame with its header and, for `u16` / `f32`
    /// frames (event representations), the sum, minimum, maximum and non-zero count of its
    /// values.
    #[arg(long)]
    frames_json: bool,
    /// For frames: keep the last N received frames borrowed; once N are held, print
    /// `{"holding":N}` and keep holding them until killed (fault tests).
    #[arg(long)]
    hold: Option<usize>,
    /// Sleep this long after each sample (a slow subscriber).
    #[arg(long, default_value_t = 0)]
    sleep_ms: u64,
    /// Receive until this much time has passed instead of a sample count (`--count` is then
    /// ignored, and success means at least one sample arrived).
    #[arg(long)]
    duration_s: Option<f64>,
    /// The subscriber's buffer size (default: the service's maximum).
    #[arg(long)]
    buffer: Option<usize>,
}

/// Sum, min, max and non-zero count of a `u16` or `f32` payload.
fn value_stats(format: u32, data: &[u8]) -> Option<(f64, f64, f64, u64)> {
    let values: Box<dyn Iterator<Item = f64>> = match format {
        panoptes_proto::pixel_format::U16 => Box::new(
            data.chunks_exact(2)
                .map(|b| f64::from(u16::from_le_bytes([b[0], b[1]]))),
        ),
        panoptes_proto::pixel_format::F32 => Box::new(
            data.chunks_exact(4)
                .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
        ),
        _ => return None,
    };
    let mut s = (0.0, f64::INFINITY, f64::NEG_INFINITY, 0u64);
    for v in values {
        s.0 += v;
        s.1 = s.1.min(v);
        s.2 = s.2.max(v);
        s.3 += u64::from(v != 0.0);
    }
    Some(s)
}

#[derive(Debug, Default)]
struct Tally {
    received: u64,
    gaps: u64,
    lost: u64,
    restarts: u64,
    mismatches: u64,
    last_seq: Option<u64>,
    first_seq: Option<u64>,
    first_after_ms: Option<f64>,
    elements: u64,
    summary: panoptes_codec::Summary,
    geometry: Option<(u32, u32)>,
    bytes: u64,
    pixel_format: Option<u32>,
    raw_format: Option<u32>,
    /// Element timestamps that went backwards (imu, triggers).
    unordered: u64,
    last_t: Option<i64>,
    /// Largest event column and row seen.
    max_xy: Option<(u16, u16)>,
    /// `t_us` of the last frame.
    last_frame_t_us: Option<i64>,
    /// Sum of the events packets' `dropped_before` (losses the source reported).
    dropped_before: u64,
}

impl Tally {
    fn seq(&mut self, seq: u64) {
        match self.last_seq {
            Some(last) if seq == last + 1 => {}
            Some(last) if seq <= last => self.restarts += 1,
            Some(last) => {
                self.gaps += 1;
                self.lost += seq - last - 1;
            }
            None => self.first_seq = Some(seq),
        }
        self.last_seq = Some(seq);
    }

    fn times(&mut self, times: impl Iterator<Item = i64>) {
        for t in times {
            if self.last_t.is_some_and(|last| t < last) {
                self.unordered += 1;
            }
            self.last_t = Some(t);
        }
    }

    fn first(&mut self, start: Instant) {
        if self.first_after_ms.is_none() {
            self.first_after_ms = Some(start.elapsed().as_secs_f64() * 1e3);
        }
    }
}

/// Receives packets of timestamped elements (IMU samples, triggers) until `done` or the
/// deadline, counting them and the timestamps that go backwards.
fn tally_timed<K: panoptes_client::StreamKind>(
    sub: &mut panoptes_client::Subscriber<K>,
    t: &mut Tally,
    start: Instant,
    deadline: Instant,
    done: &dyn Fn(&Tally) -> bool,
    time_of: impl Fn(&K::Element) -> i64,
) -> anyhow::Result<()> {
    while !done(t) && Instant::now() < deadline {
        let Some(p) = sub.recv_timeout(Duration::from_millis(200))? else {
            continue;
        };
        t.seq(K::seq(p.header()));
        t.first(start);
        let items = p.payload();
        t.times(items.iter().map(&time_of));
        t.elements += items.len() as u64;
        t.received += 1;
    }
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let (_, stream) =
        parse_service_name(&args.service).context("service must be panoptes/<node>/<stream>")?;
    let node = panoptes_client::ipc::node("panoptes-probe").context("creating node")?;
    let start = Instant::now();
    let options = SubscribeOptions {
        wait_for_service: Some(Duration::from_secs_f64(args.timeout_s)),
        buffer_size: args.buffer,
        ..SubscribeOptions::default()
    };
    let deadline = start + Duration::from_secs_f64(args.duration_s.unwrap_or(args.timeout_s));
    let count = if args.duration_s.is_some() {
        u64::MAX
    } else {
        args.count
    };
    let pause = Duration::from_millis(args.sleep_ms);
    let mut t = Tally::default();
    let until_elements = args.until_elements.or(args.until_events);
    // SIGTERM/SIGINT: stop receiving and print the summary of what arrived.
    let stopping = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stopping))
            .context("installing the signal handler")?;
    }
    let done = |t: &Tally| {
        stopping.load(std::sync::atomic::Ordering::Relaxed)
            || match (until_elements, args.until_bytes) {
                (Some(n), _) => t.elements >= n,
                (None, Some(n)) => t.bytes >= n,
                (None, None) => t.received >= count,
            }
    };
    match stream {
        Stream::Frames => {
            let mut sub = subscribe_frames(&node, &args.service, &options)?;
            let mut held = std::collections::VecDeque::new();
            while !done(&t) && Instant::now() < deadline {
                let f = match sub.recv_timeout(Duration::from_millis(200)) {
                    Ok(Some(f)) => f,
                    Ok(None) => continue,
                    // SIGTERM/SIGINT: stop and print the summary.
                    Err(panoptes_client::RecvError::Interrupted) => break,
                    Err(e) => return Err(e.into()),
                };
                let h = *f.header();
                t.seq(h.seq);
                if t.first_after_ms.is_none() {
                    t.first_after_ms = Some(start.elapsed().as_secs_f64() * 1e3);
                }
                if args.verify_pattern
                    && (h.flags & flags::TEST_PATTERN == 0
                        || pattern::check_frame(h.seq, f.data()).is_some())
                {
                    t.mismatches += 1;
                }
                if args.frames_json {
                    let stats = value_stats(h.pixel_format, f.data());
                    println!(
                        "{}",
                        serde_json::json!({
                            "seq": h.seq, "t_us": h.t_us, "t_end_us": h.t_end_us,
                            "planes": h.planes, "pixel_format": h.pixel_format,
                            "width": h.width, "height": h.height,
                            "payload_len": h.payload_len, "flags": h.flags,
                            "dropped_before": h.dropped_before,
                            "sum": stats.map(|s| s.0), "min": stats.map(|s| s.1),
                            "max": stats.map(|s| s.2), "nonzero": stats.map(|s| s.3),
                        })
                    );
                }
                if let Some(path) = &args.dump {
                    let len = (h.payload_len as usize).min(f.data().len());
                    std::fs::write(path, &f.data()[..len])
                        .with_context(|| format!("{}", path.display()))?;
                }
                t.last_frame_t_us = Some(h.t_us);
                t.elements += 1;
                t.bytes += f.data().len() as u64;
                t.geometry = Some((h.width, h.height));
                t.pixel_format = Some(h.pixel_format);
                t.received += 1;
                if args.progress {
                    println!("{{\"progress\":{}}}", t.received);
                }
                if let Some(n) = args.hold {
                    held.push_back(f);
                    if held.len() >= n {
                        println!("{{\"holding\":{}}}", held.len());
                        loop {
                            std::thread::sleep(Duration::from_secs(1));
                        }
                    }
                } else {
                    drop(f);
                }
                if !pause.is_zero() {
                    std::thread::sleep(pause);
                }
            }
        }
        Stream::Events => {
            let mut sub = subscribe_events(&node, &args.service, &options)?;
            while !done(&t) && Instant::now() < deadline {
                let p = match sub.recv_timeout(Duration::from_millis(200)) {
                    Ok(Some(p)) => p,
                    Ok(None) => continue,
                    // SIGTERM/SIGINT: stop and print the summary.
                    Err(panoptes_client::RecvError::Interrupted) => break,
                    Err(e) => return Err(e.into()),
                };
                let h = *p.header();
                t.seq(h.seq);
                if t.first_after_ms.is_none() {
                    t.first_after_ms = Some(start.elapsed().as_secs_f64() * 1e3);
                }
                let ev = p.events();
                if args.verify_pattern
                    && (h.flags & flags::TEST_PATTERN == 0
                        || ev.len() as u64 != h.count
                        || pattern::check_events(
                            h.seq,
                            ev,
                            args.period_us,
                            h.width as u16,
                            h.height as u16,
                        )
                        .is_some())
                {
                    t.mismatches += 1;
                }
                t.elements += ev.len() as u64;
                t.summary.add(ev);
                t.dropped_before += h.dropped_before;
                for e in ev {
                    let m = t.max_xy.get_or_insert((0, 0));
                    *m = (m.0.max(e.x), m.1.max(e.y));
                }
                t.geometry = Some((h.width, h.height));
                t.received += 1;
                if args.progress {
                    println!("{{\"progress\":{}}}", t.received);
                }
                if !pause.is_zero() {
                    std::thread::sleep(pause);
                }
            }
        }
        Stream::Raw => {
            let mut sub = subscribe_raw(&node, &args.service, &options)?;
            let mut dump = match &args.dump {
                Some(path) => Some(std::io::BufWriter::new(
                    std::fs::File::create(path).with_context(|| format!("{}", path.display()))?,
                )),
                None => None,
            };
            while !done(&t) && Instant::now() < deadline {
                let p = match sub.recv_timeout(Duration::from_millis(200)) {
                    Ok(Some(p)) => p,
                    Ok(None) => continue,
                    // SIGTERM/SIGINT: stop and print the summary.
                    Err(panoptes_client::RecvError::Interrupted) => break,
                    Err(e) => return Err(e.into()),
                };
                let h = *p.header();
                t.seq(h.seq);
                t.first(start);
                let data = p.data();
                if let Some(w) = dump.as_mut() {
                    std::io::Write::write_all(w, data)?;
                }
                t.bytes += data.len() as u64;
                t.geometry = Some((h.width, h.height));
                t.raw_format = Some(h.format);
                t.received += 1;
            }
            if let Some(mut w) = dump {
                std::io::Write::flush(&mut w)?;
            }
        }
        // IMU samples and triggers: counted, with their timestamps checked for order.
        Stream::Imu => {
            let mut sub = subscribe::<Imu>(&node, &args.service, &options)?;
            tally_timed(&mut sub, &mut t, start, deadline, &done, |s| s.t_us)?;
        }
        Stream::Triggers => {
            let mut sub = subscribe::<Triggers>(&node, &args.service, &options)?;
            tally_timed(&mut sub, &mut t, start, deadline, &done, |x| x.t_us)?;
        }
    }
    println!(
        "{}",
        serde_json::json!({
            "service": args.service,
            "received": t.received,
            "gaps": t.gaps,
            "lost": t.lost,
            "restarts": t.restarts,
            "mismatches": t.mismatches,
            "first_seq": t.first_seq,
            "last_seq": t.last_seq,
            "first_after_ms": t.first_after_ms,
            "elements": t.elements,
            "count": t.summary.count,
            "t_first": t.summary.t_first,
            "t_last": t.summary.t_last,
            "sum_dt": t.summary.sum_dt,
            "sum_x": t.summary.sum_x,
            "sum_y": t.summary.sum_y,
            "on_count": t.summary.on_count,
            "width": t.geometry.map(|g| g.0),
            "height": t.geometry.map(|g| g.1),
            "bytes": t.bytes,
            "pixel_format": t.pixel_format.map(panoptes_proto::pixel_format::name),
            "raw_format": t.raw_format.map(panoptes_proto::raw_format::name),
            "unordered": t.unordered,
            "max_x": t.max_xy.map(|m| m.0),
            "max_y": t.max_xy.map(|m| m.1),
            "last_t_us": t.last_frame_t_us,
            "dropped_before": t.dropped_before,
        })
    );
    if let Some(n) = until_elements {
        if t.elements < n {
            bail!(
                "received {} of {n} elements within {} s",
                t.elements,
                args.timeout_s
            );
        }
        return Ok(());
    }
    if let Some(n) = args.until_bytes {
        if t.bytes < n {
            bail!(
                "received {} of {n} bytes within {} s",
                t.bytes,
                args.timeout_s
            );
        }
        return Ok(());
    }
    if args.duration_s.is_some() {
        if t.received == 0 {
            bail!(
                "received nothing within {} s",
                args.duration_s.unwrap_or(0.0)
            );
        }
        return Ok(());
    }
    if t.received < args.count {
        bail!(
            "received {} of {} samples within {} s",
            t.received,
            args.count,
            args.timeout_s
        );
    }
    Ok(())
}
