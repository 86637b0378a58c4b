//! `replay`: plays a recording as a live camera. Data keeps the recording's own timestamps
//! (shifted forward by one recording length per loop), is paced by them (`speed`) or sent as
//! fast as possible, and is cut into packets by time (`packet_us`) and size exactly as a live
//! camera's.
//!
//! What is published depends on the file, known when the source is built (streams are declared
//! up front):
//! - every file: `events` (decoded CD events; one packet per window, empty windows included so
//!   consumers see time advance);
//! - RAW (`.raw`): `raw`, the file's sensor words exactly as stored: each window's words, never
//!   split inside a word, so concatenating the payloads reproduces the file's data after its
//!   header byte for byte (with `loop`, the file's words again each loop; their own time restarts
//!   while the headers' `t_first_us`/`t_last_us` keep increasing; with `start_offset_us`, the
//!   stream starts at the first word of the first played window). Also `triggers` (EXT_TRIGGER);
//! - AEDAT4 (`.aedat4`): `frames`, `imu` and `triggers` for the streams the file declares,
//!   interleaved in time with the events and paced the same way;
//! - MCAP (`.mcap`, through `panoptes-ros2`): an `event_camera_msgs/msg/EventPacket` topic's
//!   decoded events, its packets' words as `raw` (concatenated they are the recorded words) and
//!   their `triggers`, and a `sensor_msgs/msg/Image` topic's `frames`: the topics named in
//!   `topics`, or the file's (one of each at most); paced by log time, mapped onto the events'
//!   sensor clock by one constant so the events keep their timestamps.
//!
//! Sparse streams (`raw`, `imu`, `triggers`) publish a packet only for windows that hold data;
//! frames publish one sample per frame.
//!
//! The file is read window by window by [`panoptes_codec::replay::ReplayReader`], in bounded
//! chunks (files larger than RAM stream through; RAW files in word groups, so the byte offset
//! where each window ends is known exactly). Each packet is then one copy into its loaned
//! sample, because packet boundaries (sensor time) do not line up with decode chunks.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use panoptes_codec::aedat::{Frame, FrameFormat};
use panoptes_codec::replay::{Contents, Image, ReplayReader, Window, frame_time};
use panoptes_codec::{CodecError, Geometry};
use panoptes_config::ReplayConfig;
use panoptes_proto::{EventPacketHeader, Stream, pixel_format};

use super::{BuildSource, Outputs, ParamsError, Source, SourceContext, SourceError};
use crate::publish::{
    FramePublisher, Pod, PublishError, RawPublisher, StreamPublisher, StreamSpec,
};

/// Largest `raw` payload; a longer window is split (on word boundaries).
const RAW_MAX_PACKET: usize = 1 << 20;
/// File time skipped per step towards the start offset.
const SKIP_STEP_US: i64 = 10_000;

fn device_error(path: &Path, source: CodecError) -> SourceError {
    SourceError::File {
        path: path.to_path_buf(),
        source,
    }
}

/// Opens the recording at `path` (errors name the file); `topics` picks an MCAP file's.
fn open(path: &Path, topics: &[String]) -> Result<ReplayReader, SourceError> {
    let is_mcap = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    if is_mcap {
        panoptes_ros2::read::open_replay(path, topics)
    } else {
        ReplayReader::open(path)
    }
    .map_err(|e| device_error(path, e))
}

/// The replay source.
pub struct Replay {
    path: PathBuf,
    topics: Vec<String>,
    repeat: bool,
    start_offset_us: i64,
    packet_us: i64,
    max_packet_events: usize,
    wait_subscribers: u64,
    wait_streams: Vec<Stream>,
    geometry: Geometry,
    contents: Contents,
    input: ReplayReader,
    window: Window,
    /// The file is exhausted (until a loop reopens it).
    ended: bool,
    /// Where playback starts (file time): the first item plus the start offset.
    t0: Option<i64>,
    /// End of the current packet window, file time.
    window_end: i64,
    /// Added to file timestamps: one recording length per completed loop.
    shift_us: i64,
    /// Last file timestamp seen (to compute a loop's length).
    t_last: i64,
    /// Sensor time (file time + `shift_us`) to wall time, at the configured speed.
    pacer: super::Pacer,
    finished_logged: bool,
    skipped_frames_logged: bool,
}

impl core::fmt::Debug for Replay {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Replay")
            .field("path", &self.path)
            .field("speed", &self.pacer.speed())
            .field("contents", &self.contents)
            .finish_non_exhaustive()
    }
}

impl Replay {
    /// Opens the recording. `base` is the directory relative paths are taken from (the
    /// configuration file's).
    pub fn new(c: &ReplayConfig, base: Option<&Path>) -> Result<Self, SourceError> {
        let path = match base {
            Some(dir) if Path::new(&c.path).is_relative() => dir.join(&c.path),
            _ => PathBuf::from(&c.path),
        };
        let input = open(&path, &c.topics)?;
        let (file_geometry, contents) = (input.geometry(), input.contents());
        let geometry = match (c.width, c.height, file_geometry) {
            (w, h, _) if w > 0 && h > 0 => Geometry {
                width: w,
                height: h,
            },
            (_, _, Some(g)) => g,
            _ => {
                return Err(ParamsError::NoSensorSize {
                    path: path.to_path_buf(),
                }
                .into());
            }
        };
        let mut wait_streams = Vec::new();
        for name in &c.wait_streams {
            let stream = Stream::parse(name).ok_or_else(|| {
                SourceError::from(ParamsError::UnknownStream { name: name.clone() })
            })?;
            let has = match stream {
                Stream::Events => true,
                Stream::Raw => contents.raw_format.is_some(),
                Stream::Frames => contents.frames.is_some(),
                Stream::Imu => contents.imu,
                Stream::Triggers => contents.triggers,
            };
            if !has {
                return Err(ParamsError::NoStream {
                    path: path.to_path_buf(),
                    stream,
                }
                .into());
            }
            wait_streams.push(stream);
        }
        Ok(Replay {
            path,
            topics: c.topics.clone(),
            repeat: c.repeat,
            start_offset_us: c.start_offset_us as i64,
            packet_us: i64::from(c.packet_us),
            max_packet_events: c.max_packet_events as usize,
            wait_subscribers: u64::from(c.wait_subscribers),
            wait_streams,
            geometry,
            contents,
            input,
            window: Window::default(),
            ended: false,
            t0: None,
            window_end: 0,
            shift_us: 0,
            t_last: i64::MIN,
            pacer: super::Pacer::new(c.speed),
            finished_logged: false,
            skipped_frames_logged: false,
        })
    }

    fn codec(&self, e: CodecError) -> SourceError {
        device_error(&self.path, e)
    }

    /// Whether the subscribers playback waits for are connected: `wait_subscribers` on the
    /// events stream, and at least one on each of `wait_streams`.
    fn subscribers_ready(&self, out: &Outputs) -> bool {
        out.stats().iter().all(|(_, stream, stats)| {
            let mut need = if *stream == Stream::Events {
                self.wait_subscribers
            } else {
                0
            };
            if self.wait_streams.contains(stream) {
                need = need.max(1);
            }
            stats.subscribers.load(Ordering::Relaxed) >= need
        })
    }

    /// Appends to the window everything before `until` (file time). True when the file is
    /// exhausted.
    fn advance(&mut self, until: i64) -> Result<bool, SourceError> {
        let ended = self
            .input
            .advance(until, &mut self.window)
            .map_err(|e| self.codec(e))?;
        if self.window.raw_partial_word > 0 {
            tracing::warn!(
                bytes = self.window.raw_partial_word,
                "replay: the RAW file ends inside a word; its last bytes are sent as is"
            );
        }
        Ok(ended)
    }

    /// Skips the file to `t0` (the start offset), discarding what comes before, in steps of
    /// [`SKIP_STEP_US`] so memory stays bounded.
    fn skip_to(&mut self, t0: i64) -> Result<(), SourceError> {
        loop {
            let next = self.input.first_time().map_err(|e| self.codec(e))?;
            let Some(first) = next.filter(|&t| t < t0) else {
                self.ended = next.is_none();
                return Ok(());
            };
            self.window.clear();
            let until = first.saturating_add(SKIP_STEP_US).min(t0);
            let ended = self.advance(until)?;
            self.window.clear();
            if ended {
                self.ended = true;
                return Ok(());
            }
        }
    }

    /// At the end of the file: start over (loop) or report that the recording is done.
    fn rewind(&mut self) -> Result<bool, SourceError> {
        if !self.repeat {
            if !self.finished_logged {
                tracing::info!(path = %self.path.display(), "replay finished");
                self.finished_logged = true;
            }
            return Ok(false);
        }
        self.input = open(&self.path, &self.topics)?;
        self.ended = false;
        if let Some(t0) = self.t0 {
            // Sensor time keeps increasing across loops: the next loop starts one packet after
            // the last item; the window end moves back by the same length in file time.
            let len = self.t_last.max(t0) - t0 + self.packet_us;
            self.shift_us += len;
            self.window_end -= len;
            if self.start_offset_us > 0 {
                self.skip_to(t0)?;
            }
        }
        Ok(true)
    }

    /// Publishes the current window (file time, shifted by `shift_us`). A failed sample is
    /// counted by the publisher; the other streams still get theirs.
    fn publish(&mut self, out: &mut Outputs) -> Result<(), PublishError> {
        let shift = self.shift_us;
        let end = self.window_end + shift;
        let (width, height) = (self.geometry.width, self.geometry.height);
        let max = self.max_packet_events.max(1);
        let w = &self.window;
        let mut result = Ok(());
        let mut keep = |r: Result<(), PublishError>| {
            if result.is_ok() {
                result = r;
            }
        };
        let geometry = (width, height);

        // Events: every window (empty ones tell consumers that time advanced) but the last.
        if w.events.is_empty() {
            if !self.ended {
                keep(send_elements(
                    out.events(),
                    &[],
                    shift,
                    |e| &mut e.t,
                    end,
                    geometry,
                ));
            }
        } else {
            let publisher = out.events();
            for src in w.events.chunks(max) {
                keep(send_elements(
                    publisher,
                    src,
                    shift,
                    |e| &mut e.t,
                    end,
                    geometry,
                ));
            }
        }

        // Raw: the window's words as stored.
        if let (Some(format), false) = (self.contents.raw_format, w.raw.is_empty()) {
            let (t_first, t_last) = match (w.events.first(), w.events.last()) {
                (Some(a), Some(b)) => (a.t + shift, b.t + shift),
                _ => (-1, -1),
            };
            let publisher = out.raw();
            for src in w.raw.chunks(RAW_MAX_PACKET) {
                keep(send_raw(publisher, src, format, t_first, t_last, geometry));
            }
        }

        if !w.imu.is_empty() {
            let publisher = out.imu();
            for src in w.imu.chunks(max) {
                keep(send_elements(
                    publisher,
                    src,
                    shift,
                    |s| &mut s.t_us,
                    end,
                    geometry,
                ));
            }
        }

        if !w.triggers.is_empty() {
            let publisher = out.triggers();
            for src in w.triggers.chunks(max) {
                keep(send_elements(
                    publisher,
                    src,
                    shift,
                    |t| &mut t.t_us,
                    end,
                    geometry,
                ));
            }
        }

        if !w.frames.is_empty() {
            let publisher = out.frames();
            for f in &w.frames {
                if matches!(f.format, FrameFormat::Bgr16 | FrameFormat::Bgra16) {
                    // No wire code for 16-bit colour: counted as lost.
                    publisher.note_dropped(1);
                    if !self.skipped_frames_logged {
                        tracing::warn!(
                            format = ?f.format,
                            "replay: frames of this pixel format are not published"
                        );
                        self.skipped_frames_logged = true;
                    }
                    continue;
                }
                keep(send_frame(publisher, f, shift));
            }
        }

        if !w.images.is_empty() {
            let publisher = out.frames();
            for img in &w.images {
                keep(send_image(publisher, img, shift));
            }
        }
        result
    }
}

/// Sends `src` (time-shifted by `shift`) as one packet of an element stream; an empty packet
/// carries `empty_t` as its time.
fn send_elements<T: Pod>(
    publisher: &mut StreamPublisher<T, EventPacketHeader>,
    src: &[T],
    shift: i64,
    time: impl Fn(&mut T) -> &mut i64,
    empty_t: i64,
    (width, height): (u32, u32),
) -> Result<(), PublishError> {
    let mut loan = publisher.loan(src.len())?;
    let dst = loan.payload_mut();
    dst.copy_from_slice(src);
    if shift != 0 {
        for x in dst.iter_mut() {
            *time(x) += shift;
        }
    }
    let (t_first, t_last) = match dst {
        [] => (empty_t, empty_t),
        [only] => (*time(only), *time(only)),
        [first, .., last] => (*time(first), *time(last)),
    };
    let hdr = loan.header_mut();
    hdr.t_first_us = t_first;
    hdr.t_last_us = t_last;
    hdr.width = width;
    hdr.height = height;
    loan.send().map(drop)
}

/// Sends sensor words as one `raw` packet.
fn send_raw(
    publisher: &mut RawPublisher,
    src: &[u8],
    format: u32,
    t_first: i64,
    t_last: i64,
    (width, height): (u32, u32),
) -> Result<(), PublishError> {
    let mut loan = publisher.loan(src.len())?;
    loan.payload_mut().copy_from_slice(src);
    let hdr = loan.header_mut();
    hdr.format = format;
    hdr.width = width;
    hdr.height = height;
    hdr.t_first_us = t_first;
    hdr.t_last_us = t_last;
    loan.send().map(drop)
}

/// Sends one AEDAT frame (BGRA8 becomes RGBA8, the wire's 4-channel format).
fn send_frame(publisher: &mut FramePublisher, f: &Frame, shift: i64) -> Result<(), PublishError> {
    let code = match f.format {
        FrameFormat::Bgra8 => pixel_format::RGBA8,
        other => other.pixel_format(),
    };
    let mut loan = publisher.loan(f.pixels.len())?;
    let dst = loan.payload_mut();
    dst.copy_from_slice(&f.pixels);
    if f.format == FrameFormat::Bgra8 {
        for px in dst.chunks_exact_mut(4) {
            px.swap(0, 2);
        }
    }
    let hdr = loan.header_mut();
    hdr.t_us = frame_time(f) + shift;
    hdr.width = f.width;
    hdr.height = f.height;
    hdr.stride = f.width * f.format.bytes_per_pixel() as u32;
    hdr.pixel_format = code;
    hdr.exposure_us = u32::try_from((f.exposure_end - f.exposure_begin).max(0)).unwrap_or(u32::MAX);
    hdr.t_end_us = hdr.t_us + i64::from(hdr.exposure_us);
    loan.send().map(drop)
}

/// Sends one MCAP image.
fn send_image(publisher: &mut FramePublisher, img: &Image, shift: i64) -> Result<(), PublishError> {
    let mut loan = publisher.loan(img.pixels.len())?;
    loan.payload_mut().copy_from_slice(&img.pixels);
    let hdr = loan.header_mut();
    hdr.t_us = img.t_us + shift;
    hdr.t_end_us = hdr.t_us;
    hdr.width = img.width;
    hdr.height = img.height;
    hdr.stride = img.stride;
    hdr.pixel_format = img.pixel_format;
    loan.send().map(drop)
}

impl Replay {
    /// `panoptes set NAME speed X`: the pace changes from the next packet on, without a jump:
    /// the playback clock is re-anchored so that the next window is due now.
    fn set_speed(&mut self, value: &str) -> Result<String, crate::control::SetError> {
        use crate::control::{self, SetError};
        let v: f64 = control::parse("speed", value)?;
        if !(0.001..=1000.0).contains(&v) {
            return Err(SetError::bad(
                "speed",
                format!("{v} is outside 0.001..=1000"),
            ));
        }
        if self.pacer.speed() <= 0.0 {
            return Err(SetError::bad(
                "speed",
                "this replay plays as fast as possible (speed = 0 in its configuration); \
                 only a paced replay changes pace at run time",
            ));
        }
        let old = self.pacer.speed();
        self.pacer.set_speed(self.window_end + self.shift_us, v);
        Ok(format!("playing at {v}x from the next packet (was {old}x)"))
    }
}

impl BuildSource for ReplayConfig {
    fn build(&self, base: Option<&Path>) -> Result<Box<dyn Source>, SourceError> {
        Ok(Box::new(Replay::new(self, base)?))
    }
}

impl Source for Replay {
    fn set(&mut self, key: &str, value: &str) -> Result<String, crate::control::SetError> {
        match key {
            "speed" => self.set_speed(value),
            _ => Err(crate::control::SetError::unknown(key, &["speed"])),
        }
    }

    fn streams(&self) -> Vec<StreamSpec> {
        let spec = |stream, max_len, width, height, pixel_format| StreamSpec {
            stream,
            max_len,
            width,
            height,
            pixel_format,
        };
        let (w, h) = (self.geometry.width, self.geometry.height);
        // Payloads grow by powers of two if a denser packet needs more.
        let mut v = vec![spec(
            Stream::Events,
            65_536.min(self.max_packet_events as u64),
            w,
            h,
            0,
        )];
        if self.contents.raw_format.is_some() {
            v.push(spec(Stream::Raw, 65_536, w, h, 0));
        }
        if let Some(g) = self.contents.frames {
            // Sized for the widest pixel format published (RGBA8, 4 bytes).
            let max = u64::from(g.width) * u64::from(g.height) * 4;
            v.push(spec(
                Stream::Frames,
                max.max(1),
                g.width,
                g.height,
                pixel_format::GRAY8,
            ));
        }
        if self.contents.imu {
            v.push(spec(Stream::Imu, 1024, w, h, 0));
        }
        if self.contents.triggers {
            v.push(spec(Stream::Triggers, 1024, w, h, 0));
        }
        v
    }

    fn step(&mut self, ctx: &SourceContext, out: &mut Outputs) -> Result<(), SourceError> {
        if !self.pacer.started() {
            // Optionally hold playback until enough subscribers are connected.
            while !self.subscribers_ready(out) {
                if !out.sleep_until(ctx, Instant::now() + Duration::from_millis(20)) {
                    return Ok(());
                }
            }
            let Some(first) = self.input.first_time().map_err(|e| self.codec(e))? else {
                self.ended = true;
                self.t0 = Some(0);
                self.pacer.start_at(out, 0);
                return idle(ctx, out);
            };
            let t0 = first + self.start_offset_us;
            if self.start_offset_us > 0 {
                self.skip_to(t0)?;
            }
            self.t0 = Some(t0);
            self.window_end = t0 + self.packet_us;
            // Paced: sensor time t is due at `now + (t - t0) / speed`, exactly.
            self.pacer.start_at(out, t0);
        }
        if self.ended {
            return if self.rewind()? {
                Ok(())
            } else {
                idle(ctx, out)
            };
        }
        if !self
            .pacer
            .wait_for(ctx, out, self.window_end + self.shift_us)
        {
            return Ok(());
        }
        self.window.clear();
        self.ended = self.advance(self.window_end)?;
        if let Some(t) = self.window.t_max() {
            self.t_last = self.t_last.max(t);
        }
        let published = self.publish(out);
        self.window_end += self.packet_us;
        ctx.beat();
        published.map_err(SourceError::from)
    }
}

/// Nothing more to play: keep connections fresh and stay alive.
fn idle(ctx: &SourceContext, out: &Outputs) -> Result<(), SourceError> {
    out.sleep_until(ctx, Instant::now() + Duration::from_millis(100));
    Ok(())
}
