//! `panoptes record SERVICE [SERVICE...] OUT.aedat4`: the events, frames, IMU samples and
//! triggers of several services in one AEDAT4 file, as DV writes a camera's (or a stereo
//! rig's) streams: one stream per service, in the order given, each named after its stream
//! (`originalOutputName` = `events`, `frames`, `imu`, `triggers`) with the node it comes from
//! as its camera (`info/source`) and, for events and frames, its sensor size.
//!
//! The file's header names every stream's size, so nothing is written until every events and
//! frames service has sent its first sample (within the timeout); what arrives meanwhile is
//! kept and written first. Then each wake-up drains every subscriber into the writer (one
//! packet per events packet of 16384 events at most, one per frame, IMU and trigger packet).

use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use panoptes_client::iceoryx2::node::Node;
use panoptes_client::{
    EventSubscriber, FrameRef, FrameSubscriber, ImuSubscriber, MuxSource, RecvError,
    SubscribeOptions, TriggerSubscriber, ipc, subscribe,
};
use panoptes_codec::aedat::{
    Aedat4Writer, Compression, Frame, FrameFormat, OutputStream, StreamKind,
};
use panoptes_codec::{Event, EventWriter as _, Geometry};
use panoptes_proto::{ImuSample, Stream, Trigger, pixel_format};
use serde_json::json;

/// One service's subscriber.
enum Sub {
    Events(EventSubscriber),
    Frames(FrameSubscriber),
    Imu(ImuSubscriber),
    Triggers(TriggerSubscriber),
}

impl Sub {
    fn source(&mut self) -> &mut dyn MuxSource {
        match self {
            Sub::Events(s) => s,
            Sub::Frames(s) => s,
            Sub::Imu(s) => s,
            Sub::Triggers(s) => s,
        }
    }

    fn lost(&self) -> u64 {
        match self {
            Sub::Events(s) => s.lost(),
            Sub::Frames(s) => s.lost(),
            Sub::Imu(s) => s.lost(),
            Sub::Triggers(s) => s.lost(),
        }
    }
}

/// A received sample, copied while the file cannot be created yet.
enum Held {
    Events(Vec<Event>),
    Frame(Frame),
    Imu(Vec<ImuSample>),
    Triggers(Vec<Trigger>),
}

/// One service being recorded.
struct Recorded {
    service: String,
    node: String,
    kind: StreamKind,
    sub: Sub,
    /// The sensor size (events, frames), known from the first sample.
    geometry: Option<Geometry>,
    /// Samples (packets, frames) and elements (events, IMU samples, triggers) written.
    samples: u64,
    elements: u64,
    /// Events, IMU samples or triggers the source dropped (`dropped_before`).
    source_dropped: u64,
}

/// The AEDAT frame of a received frame, into `dst` (its pixel buffer reused).
///
/// # Errors
/// A pixel format AEDAT4 has no frame format for, or a payload shorter than the header says.
fn to_frame(service: &str, f: &FrameRef, dst: &mut Frame) -> anyhow::Result<()> {
    let h = f.header();
    let (format, swap_rb) = match h.pixel_format {
        pixel_format::GRAY8 => (FrameFormat::Gray8, false),
        pixel_format::GRAY16 => (FrameFormat::Gray16, false),
        pixel_format::BGR8 => (FrameFormat::Bgr8, false),
        pixel_format::RGB8 => (FrameFormat::Bgr8, true),
        pixel_format::RGBA8 => (FrameFormat::Bgra8, true),
        other => anyhow::bail!(
            "{service}: frames of pixel format {} have no AEDAT4 frame format (gray8, gray16, \
             rgb8, bgr8 and rgba8 do; record them to .mcap instead)",
            pixel_format::name(other)
        ),
    };
    let bpp = format.bytes_per_pixel();
    let row = h.width as usize * bpp;
    let stride = (h.stride as usize).max(row);
    let data = f.data();
    let rows = h.height as usize;
    if rows > 0 && data.len() < (rows - 1) * stride + row {
        anyhow::bail!(
            "{service}: a {}x{} frame of {} bytes (stride {stride}) is short",
            h.width,
            h.height,
            data.len()
        );
    }
    dst.pixels.clear();
    for r in 0..rows {
        dst.pixels
            .extend_from_slice(&data[r * stride..r * stride + row]);
    }
    if swap_rb {
        for px in dst.pixels.chunks_exact_mut(bpp) {
            px.swap(0, 2);
        }
    }
    let t_end = if h.t_end_us > h.t_us {
        h.t_end_us
    } else {
        h.t_us + i64::from(h.exposure_us)
    };
    dst.t = h.t_us;
    dst.t_begin = h.t_us;
    dst.t_end = t_end;
    dst.exposure_begin = h.t_us;
    dst.exposure_end = t_end;
    dst.width = h.width;
    dst.height = h.height;
    dst.offset_x = 0;
    dst.offset_y = 0;
    dst.format = format;
    Ok(())
}

/// Where received samples go: held until the file exists, then the writer.
enum Sink {
    Holding(Vec<(usize, Held)>),
    Writing(Box<Aedat4Writer<std::io::BufWriter<std::fs::File>>>),
}

/// Takes every sample queued on service `i` into `sink`.
fn drain(rec: &mut Recorded, i: usize, sink: &mut Sink, frame: &mut Frame) -> anyhow::Result<()> {
    let context = |rec: &Recorded| format!("writing {}", rec.service);
    loop {
        match &mut rec.sub {
            Sub::Events(s) => {
                let Some(p) = s.try_recv()? else { break };
                rec.geometry.get_or_insert(Geometry {
                    width: p.header().width,
                    height: p.header().height,
                });
                rec.samples += 1;
                rec.elements += p.events().len() as u64;
                rec.source_dropped += p.header().dropped_before;
                match sink {
                    Sink::Holding(v) => v.push((i, Held::Events(p.events().to_vec()))),
                    Sink::Writing(w) => w
                        .write_events_to(i, p.events())
                        .with_context(|| context(rec))?,
                }
            }
            Sub::Frames(s) => {
                let Some(f) = s.try_recv()? else { break };
                rec.geometry.get_or_insert(Geometry {
                    width: f.header().width,
                    height: f.header().height,
                });
                rec.samples += 1;
                rec.elements += 1;
                rec.source_dropped += f.header().dropped_before;
                match sink {
                    Sink::Holding(v) => {
                        let mut held = Frame {
                            t: 0,
                            t_begin: 0,
                            t_end: 0,
                            exposure_begin: 0,
                            exposure_end: 0,
                            width: 0,
                            height: 0,
                            offset_x: 0,
                            offset_y: 0,
                            format: FrameFormat::Gray8,
                            pixels: Vec::new(),
                        };
                        to_frame(&rec.service, &f, &mut held)?;
                        v.push((i, Held::Frame(held)));
                    }
                    Sink::Writing(w) => {
                        to_frame(&rec.service, &f, frame)?;
                        w.write_frame_to(i, frame).with_context(|| context(rec))?;
                    }
                }
            }
            Sub::Imu(s) => {
                let Some(p) = s.try_recv()? else { break };
                rec.samples += 1;
                rec.elements += p.samples().len() as u64;
                rec.source_dropped += p.header().dropped_before;
                match sink {
                    Sink::Holding(v) => v.push((i, Held::Imu(p.samples().to_vec()))),
                    Sink::Writing(w) => w
                        .write_imu_to(i, p.samples())
                        .with_context(|| context(rec))?,
                }
            }
            Sub::Triggers(s) => {
                let Some(p) = s.try_recv()? else { break };
                rec.samples += 1;
                rec.elements += p.triggers().len() as u64;
                rec.source_dropped += p.header().dropped_before;
                match sink {
                    Sink::Holding(v) => v.push((i, Held::Triggers(p.triggers().to_vec()))),
                    Sink::Writing(w) => w
                        .write_triggers_to(i, p.triggers())
                        .with_context(|| context(rec))?,
                }
            }
        }
    }
    Ok(())
}

/// Records `services` into the AEDAT4 file `path` until Ctrl-C / SIGTERM or `duration_s`.
///
/// # Errors
/// A service that does not exist within `timeout`, of a stream AEDAT4 has no place for (raw),
/// named twice, an events or frames service without a first sample within `timeout`, frames
/// of a pixel format AEDAT4 cannot hold, an unwritable file.
pub fn record(
    node: &Node<ipc::Service>,
    services: &[String],
    path: &Path,
    duration_s: Option<f64>,
    json: bool,
    timeout: Duration,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the signal handler")?;
    }
    let stopping = || stop.load(Ordering::Relaxed);
    let options = SubscribeOptions {
        wait_for_service: Some(timeout),
        ..SubscribeOptions::default()
    };
    let mut recs: Vec<Recorded> = Vec::with_capacity(services.len());
    for name in services {
        let (full, stream) = panoptes_client::resolve_service_name(name)?;
        if recs.iter().any(|r| r.service == full) {
            anyhow::bail!("{full} is named twice");
        }
        let node_name = panoptes_proto::parse_service_name(&full)
            .map(|(n, _)| n.to_owned())
            .unwrap_or_default();
        let (kind, sub) = match stream {
            Stream::Events => (
                StreamKind::Events,
                Sub::Events(subscribe(node, &full, &options)?),
            ),
            Stream::Frames => (
                StreamKind::Frames,
                Sub::Frames(subscribe(node, &full, &options)?),
            ),
            Stream::Imu => (StreamKind::Imu, Sub::Imu(subscribe(node, &full, &options)?)),
            Stream::Triggers => (
                StreamKind::Triggers,
                Sub::Triggers(subscribe(node, &full, &options)?),
            ),
            Stream::Raw => anyhow::bail!(
                "{full}: a raw stream has no place in AEDAT4 (events, frames, imu and triggers \
                 do; record raw words to .raw or .mcap)"
            ),
        };
        recs.push(Recorded {
            service: full,
            node: node_name,
            kind,
            sub,
            geometry: None,
            samples: 0,
            elements: 0,
            source_dropped: 0,
        });
    }
    let mut mux = panoptes_client::Mux::new()?;
    let mut frame = Frame {
        t: 0,
        t_begin: 0,
        t_end: 0,
        exposure_begin: 0,
        exposure_end: 0,
        width: 0,
        height: 0,
        offset_x: 0,
        offset_y: 0,
        format: FrameFormat::Gray8,
        pixels: Vec::new(),
    };
    let mut sink = Sink::Holding(Vec::new());
    let started = Instant::now();
    let first_deadline = started + timeout;
    let deadline = duration_s.map(|s| started + Duration::from_secs_f64(s.max(0.0)));
    let needs_size = |r: &Recorded| matches!(r.kind, StreamKind::Events | StreamKind::Frames);
    loop {
        if stopping() || deadline.is_some_and(|d| Instant::now() >= d) {
            break;
        }
        let wait = Duration::from_millis(200);
        let ready = {
            let mut sources: Vec<&mut dyn MuxSource> =
                recs.iter_mut().map(|r| r.sub.source()).collect();
            match mux.wait(&mut sources, wait) {
                Ok(r) => r,
                Err(RecvError::Interrupted) => break,
                Err(e) => return Err(e.into()),
            }
        };
        for i in ready.iter() {
            drain(&mut recs[i], i, &mut sink, &mut frame)?;
        }
        if let Sink::Holding(held) = &mut sink {
            if recs.iter().all(|r| !needs_size(r) || r.geometry.is_some()) {
                let streams: Vec<OutputStream> = recs
                    .iter()
                    .map(|r| {
                        OutputStream::new(r.kind.clone(), &r.node, r.geometry.unwrap_or_default())
                    })
                    .collect();
                let file = std::fs::File::create(path)
                    .with_context(|| format!("creating {}", path.display()))?;
                let mut w = Aedat4Writer::with_streams(
                    std::io::BufWriter::with_capacity(1 << 20, file),
                    &streams,
                    Compression::Lz4,
                )
                .with_context(|| format!("creating {}", path.display()))?;
                for (i, h) in held.drain(..) {
                    match h {
                        Held::Events(e) => w.write_events_to(i, &e),
                        Held::Frame(f) => w.write_frame_to(i, &f),
                        Held::Imu(s) => w.write_imu_to(i, &s),
                        Held::Triggers(t) => w.write_triggers_to(i, &t),
                    }
                    .with_context(|| format!("writing {}", path.display()))?;
                }
                sink = Sink::Writing(Box::new(w));
            } else if Instant::now() >= first_deadline {
                let missing: Vec<&str> = recs
                    .iter()
                    .filter(|r| needs_size(r) && r.geometry.is_none())
                    .map(|r| r.service.as_str())
                    .collect();
                anyhow::bail!(
                    "no first sample within {timeout:?} from {} (an AEDAT4 header names every \
                     stream's size)",
                    missing.join(", ")
                );
            }
        }
    }
    let Sink::Writing(mut w) = sink else {
        // Stopped before every stream's size was known: nothing was written.
        return Ok(130);
    };
    w.finish()
        .with_context(|| format!("finishing {}", path.display()))?;
    let secs = started.elapsed().as_secs_f64();
    let streams: Vec<serde_json::Value> = recs
        .iter()
        .enumerate()
        .map(|(i, r)| {
            json!({"id": i, "service": r.service, "type": r.kind.identifier(),
                "source": r.node, "samples": r.samples, "elements": r.elements,
                "lost_samples": r.sub.lost(), "source_dropped": r.source_dropped,
                "width": r.geometry.map(|g| g.width), "height": r.geometry.map(|g| g.height)})
        })
        .collect();
    if json {
        writeln!(
            out,
            "{}",
            json!({"out": path, "seconds": secs, "streams": streams})
        )?;
    } else {
        writeln!(out, "wrote {} in {secs:.1} s:", path.display())?;
        for (i, r) in recs.iter().enumerate() {
            writeln!(
                out,
                "  stream {i} {} {}: {} samples, {} elements, {} samples lost, {} dropped at the source",
                r.kind.identifier(),
                r.service,
                r.samples,
                r.elements,
                r.sub.lost(),
                r.source_dropped
            )?;
        }
    }
    Ok(0)
}
