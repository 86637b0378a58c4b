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
//!   interleaved in time with the events and paced the same way.
//!
//! Sparse streams (`raw`, `imu`, `triggers`) publish a packet only for windows that hold data;
//! frames publish one sample per frame.
//!
//! Files are decoded in bounded chunks (files larger than RAM stream through): RAW files are
//! decoded by this module in word groups, so the byte offset where each window ends is known
//! exactly (a group that crosses the window end is bisected on word boundaries); other formats go
//! through their readers into bounded staging queues. Each packet is then one copy into its
//! loaned sample, because packet boundaries (sensor time) do not line up with decode chunks.

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use panoptes_codec::aedat::{Aedat4Reader, Frame, FrameFormat, Packet, StreamKind};
use panoptes_codec::evt::{EvtFormat, RawDecoder, RawHeader};
use panoptes_codec::{CodecError, Event, EventReader, Geometry};
use panoptes_config::ReplayConfig;
use panoptes_proto::{EventPacketHeader, ImuSample, Stream, Trigger, pixel_format, raw_format};

use super::{BuildSource, Outputs, Source, SourceContext, SourceError};
use crate::publish::{
    FramePublisher, Pod, PublishError, RawPublisher, StreamPublisher, StreamSpec,
};

/// Events decoded per read (formats read through an [`EventReader`]).
const CHUNK: usize = 1 << 18;
/// Bytes of a RAW file read at once.
const RAW_READ: usize = 256 * 1024;
/// Bytes of RAW words decoded per group (a multiple of every word size).
const RAW_GROUP: usize = 1024;
/// Largest `raw` payload; a longer window is split (on word boundaries).
const RAW_MAX_PACKET: usize = 1 << 20;
/// Header key of RAW files whose times were written relative to an offset.
const RAW_T_OFFSET_KEY: &str = panoptes_codec::evt::T_OFFSET_KEY;
/// File time skipped per step towards the start offset.
const SKIP_STEP_US: i64 = 10_000;

/// What one window (`packet_us` of file time) holds, file time.
#[derive(Debug, Default)]
struct Window {
    events: Vec<Event>,
    raw: Vec<u8>,
    frames: Vec<Frame>,
    imu: Vec<ImuSample>,
    triggers: Vec<Trigger>,
}

impl Window {
    fn clear(&mut self) {
        self.events.clear();
        self.raw.clear();
        self.frames.clear();
        self.imu.clear();
        self.triggers.clear();
    }

    /// Latest timestamp in the window.
    fn t_max(&self) -> Option<i64> {
        [
            self.events.iter().map(|e| e.t).max(),
            self.frames.iter().map(frame_time).max(),
            self.imu.iter().map(|s| s.t_us).max(),
            self.triggers.iter().map(|t| t.t_us).max(),
        ]
        .into_iter()
        .flatten()
        .max()
    }
}

/// The sensor time of a frame: its start of exposure ([`panoptes_proto::FrameHeader::t_us`]),
/// or the AEDAT frame timestamp when the exposure is not recorded.
fn frame_time(f: &Frame) -> i64 {
    if f.exposure_begin > 0 {
        f.exposure_begin
    } else {
        f.t
    }
}

/// Moves the leading items of `queue` with a time before `until` to `out`.
fn take_before<T>(queue: &mut VecDeque<T>, until: i64, time: impl Fn(&T) -> i64, out: &mut Vec<T>) {
    let n = queue
        .iter()
        .position(|x| time(x) >= until)
        .unwrap_or(queue.len());
    out.extend(queue.drain(..n));
}

/// Any file with an [`EventReader`] (DAT, CSV, npy): events only.
struct EventsInput {
    reader: Box<dyn EventReader + Send>,
    /// Decoded, not yet played events: `staging[pos..]`.
    staging: Vec<Event>,
    pos: usize,
    eof: bool,
}

impl EventsInput {
    fn refill(&mut self) -> Result<(), CodecError> {
        self.staging.clear();
        self.pos = 0;
        if !self.eof && self.reader.read(&mut self.staging, CHUNK)? == 0 {
            self.eof = true;
        }
        Ok(())
    }

    fn first_time(&mut self) -> Result<Option<i64>, CodecError> {
        if self.pos == self.staging.len() {
            self.refill()?;
        }
        Ok(self.staging.get(self.pos).map(|e| e.t))
    }

    fn advance(&mut self, until: i64, w: &mut Window) -> Result<bool, CodecError> {
        loop {
            let rest = &self.staging[self.pos..];
            let n = rest.iter().position(|e| e.t >= until).unwrap_or(rest.len());
            w.events.extend_from_slice(&rest[..n]);
            self.pos += n;
            if self.pos < self.staging.len() {
                return Ok(false);
            }
            self.refill()?;
            if self.staging.is_empty() {
                return Ok(true);
            }
        }
    }
}

/// How far (file time) the AEDAT4 reader reads ahead of the window for a lagging events stream.
const AEDAT_LOOKAHEAD_US: i64 = 500_000;

/// An AEDAT4 file: events, frames, IMU samples and triggers, each stream in its own queue.
struct AedatInput {
    reader: Aedat4Reader<BufReader<File>>,
    events: VecDeque<Event>,
    frames: VecDeque<Frame>,
    imu: VecDeque<ImuSample>,
    triggers: VecDeque<Trigger>,
    /// Latest timestamp read from the file (packets of the streams interleave in time).
    cursor: i64,
    /// Latest event timestamp read (the events stream may lag the others in the file).
    events_cursor: i64,
    done: bool,
}

impl AedatInput {
    fn read_packet(&mut self) -> Result<(), CodecError> {
        let Some(packet) = self.reader.next_packet()? else {
            self.done = true;
            return Ok(());
        };
        let t = match packet {
            Packet::Events { events, .. } => {
                let t = events.iter().map(|e| e.t).max();
                self.events.extend(events);
                if let Some(t) = t {
                    self.events_cursor = self.events_cursor.max(t);
                }
                t
            }
            Packet::Frame { frame, .. } => {
                let t = frame_time(&frame);
                self.frames.push_back(frame);
                Some(t)
            }
            Packet::Imu { samples, .. } => {
                let t = samples.iter().map(|s| s.t_us).max();
                self.imu.extend(samples);
                t
            }
            Packet::Triggers { triggers, .. } => {
                let t = triggers.iter().map(|x| x.t_us).max();
                self.triggers.extend(triggers);
                t
            }
            Packet::Other { .. } => None,
        };
        if let Some(t) = t {
            self.cursor = self.cursor.max(t);
        }
        Ok(())
    }

    fn queued(&self) -> bool {
        !(self.events.is_empty()
            && self.frames.is_empty()
            && self.imu.is_empty()
            && self.triggers.is_empty())
    }

    fn first_time(&mut self) -> Result<Option<i64>, CodecError> {
        while !self.done && !self.queued() {
            self.read_packet()?;
        }
        Ok([
            self.events.front().map(|e| e.t),
            self.frames.front().map(frame_time),
            self.imu.front().map(|s| s.t_us),
            self.triggers.front().map(|t| t.t_us),
        ]
        .into_iter()
        .flatten()
        .min())
    }

    fn advance(&mut self, until: i64, w: &mut Window) -> Result<bool, CodecError> {
        // Read until every stream reached the window end; the events stream, which writers
        // often flush later than frames and IMU samples, gets up to AEDAT_LOOKAHEAD_US of
        // read-ahead, so that its packets still land in their own windows (and an empty events
        // packet never claims a time whose events are still to come).
        while !self.done
            && (self.cursor < until
                || (self.events_cursor < until && self.cursor < until + AEDAT_LOOKAHEAD_US))
        {
            self.read_packet()?;
        }
        // An item a stream wrote later in the file than the window end it belongs to plays in
        // the next window: late, never lost.
        take_before(&mut self.events, until, |e| e.t, &mut w.events);
        take_before(&mut self.frames, until, frame_time, &mut w.frames);
        take_before(&mut self.imu, until, |s| s.t_us, &mut w.imu);
        take_before(&mut self.triggers, until, |t| t.t_us, &mut w.triggers);
        Ok(self.done && !self.queued())
    }
}

/// A RAW file, decoded here word group by word group so that each window's words are known.
struct RawInput {
    file: File,
    word: usize,
    decoder: RawDecoder,
    /// Added to the decoded times (the `t_offset_us` header key).
    t_offset_us: i64,
    /// Read, not yet played bytes: `buf[start..end]`.
    buf: Box<[u8]>,
    start: usize,
    end: usize,
    eof: bool,
    scratch: Vec<Event>,
    scratch_triggers: Vec<Trigger>,
}

impl RawInput {
    /// Makes sure `want` bytes are buffered, or the rest of the file.
    fn fill(&mut self, want: usize) -> Result<(), CodecError> {
        while !self.eof && self.end - self.start < want {
            if self.start > 0 {
                self.buf.copy_within(self.start..self.end, 0);
                self.end -= self.start;
                self.start = 0;
            }
            if self.end == self.buf.len() {
                return Ok(());
            }
            match self.file.read(&mut self.buf[self.end..]) {
                Ok(0) => self.eof = true,
                Ok(n) => self.end += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }

    /// Decodes `words` with `decoder` into the scratch buffers; true when an event or trigger
    /// at or after `until` (decoder time) came out.
    fn probe(
        decoder: &mut RawDecoder,
        words: &[u8],
        until: i64,
        events: &mut Vec<Event>,
        triggers: &mut Vec<Trigger>,
    ) -> Result<bool, CodecError> {
        events.clear();
        triggers.clear();
        decoder.decode_to_vec(words, events)?;
        decoder.take_triggers(triggers);
        Ok(events.iter().any(|e| e.t >= until) || triggers.iter().any(|t| t.t_us >= until))
    }

    fn append(&self, words: &[u8], w: &mut Window) {
        w.raw.extend_from_slice(words);
        let off = self.t_offset_us;
        w.events
            .extend(self.scratch.iter().map(|e| Event { t: e.t + off, ..*e }));
        w.triggers
            .extend(self.scratch_triggers.iter().map(|t| Trigger {
                t_us: t.t_us + off,
                ..*t
            }));
    }

    fn first_time(&mut self) -> Result<Option<i64>, CodecError> {
        loop {
            let avail = self.end - self.start;
            let whole = avail - avail % self.word;
            let mut d = self.decoder.clone();
            Self::probe(
                &mut d,
                &self.buf[self.start..self.start + whole],
                i64::MIN,
                &mut self.scratch,
                &mut self.scratch_triggers,
            )?;
            let first = [
                self.scratch.first().map(|e| e.t),
                self.scratch_triggers.first().map(|t| t.t_us),
            ]
            .into_iter()
            .flatten()
            .min();
            if let Some(t) = first {
                return Ok(Some(t + self.t_offset_us));
            }
            if self.eof {
                return Ok(None);
            }
            if avail == self.buf.len() {
                // A buffer full of words without an event: start at the file's time origin.
                return Ok(Some(self.t_offset_us));
            }
            self.fill(avail + 1)?;
        }
    }

    fn advance(&mut self, until: i64, w: &mut Window) -> Result<bool, CodecError> {
        let until = until - self.t_offset_us;
        loop {
            self.fill(RAW_GROUP)?;
            let avail = self.end - self.start;
            let whole = avail.min(RAW_GROUP) / self.word * self.word;
            if whole == 0 {
                if avail > 0 {
                    tracing::warn!(
                        bytes = avail,
                        "replay: the RAW file ends inside a word; its last bytes are sent as is"
                    );
                    w.raw.extend_from_slice(&self.buf[self.start..self.end]);
                    self.start = self.end;
                }
                return Ok(true);
            }
            let group = self.start..self.start + whole;
            let saved = self.decoder.clone();
            if !Self::probe(
                &mut self.decoder,
                &self.buf[group.clone()],
                until,
                &mut self.scratch,
                &mut self.scratch_triggers,
            )? {
                self.append(&self.buf[group], w);
                self.start += whole;
                continue;
            }
            // The window ends inside this group: find the longest prefix of whole words that
            // stays before `until` (a longer prefix only adds data).
            let (mut lo, mut hi) = (0, whole / self.word);
            while hi - lo > 1 {
                let mid = (lo + hi) / 2;
                let mut d = saved.clone();
                let bytes = &self.buf[group.start..group.start + mid * self.word];
                if Self::probe(
                    &mut d,
                    bytes,
                    until,
                    &mut self.scratch,
                    &mut self.scratch_triggers,
                )? {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            self.decoder = saved;
            let cut = group.start + lo * self.word;
            Self::probe(
                &mut self.decoder,
                &self.buf[group.start..cut],
                until,
                &mut self.scratch,
                &mut self.scratch_triggers,
            )?;
            self.append(&self.buf[group.start..cut], w);
            self.start = cut;
            return Ok(false);
        }
    }
}

/// Where the data comes from.
enum Input {
    Events(EventsInput),
    Aedat(Box<AedatInput>),
    Raw(Box<RawInput>),
}

impl Input {
    fn first_time(&mut self) -> Result<Option<i64>, CodecError> {
        match self {
            Input::Events(i) => i.first_time(),
            Input::Aedat(i) => i.first_time(),
            Input::Raw(i) => i.first_time(),
        }
    }

    /// Appends to `w` everything before `until` (file time). True when the file is exhausted.
    fn advance(&mut self, until: i64, w: &mut Window) -> Result<bool, CodecError> {
        match self {
            Input::Events(i) => i.advance(until, w),
            Input::Aedat(i) => i.advance(until, w),
            Input::Raw(i) => i.advance(until, w),
        }
    }
}

/// What the file holds, learnt when it is opened.
#[derive(Debug, Clone, Copy, Default)]
struct Contents {
    /// The RAW word format (`raw_format` code), for RAW files.
    raw_format: Option<u32>,
    frames: Option<Geometry>,
    imu: bool,
    triggers: bool,
}

fn device_error(path: &Path, e: impl core::fmt::Display) -> SourceError {
    SourceError::Device(format!("{}: {e}", path.display()))
}

fn is_ext(path: &Path, ext: &str) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

/// Opens `path` as the input its extension names.
fn open(path: &Path) -> Result<(Input, Option<Geometry>, Contents), SourceError> {
    let err = |e: CodecError| device_error(path, e);
    if is_ext(path, "raw") {
        // One open, read sequentially: a FIFO or a character device (a capture tool writing
        // into a pipe) works as well as a file.
        let mut file = File::open(path).map_err(|e| device_error(path, e))?;
        let (header, leftover) = RawHeader::read_from(&mut file).map_err(err)?;
        let format = header.format().map_err(err)?;
        let geometry = header.geometry();
        let t_offset_us = match header.get(RAW_T_OFFSET_KEY) {
            None => 0,
            Some(v) => v.trim().parse::<i64>().map_err(|_| {
                device_error(
                    path,
                    format!("header key {RAW_T_OFFSET_KEY} is not an integer"),
                )
            })?,
        };
        let (code, word) = match format {
            EvtFormat::Evt3 => (raw_format::EVT3, 2),
            EvtFormat::Evt2 => (raw_format::EVT2, 4),
            EvtFormat::Evt21 => (raw_format::EVT21, 8),
            EvtFormat::Evt21Legacy => (raw_format::EVT21_LEGACY, 8),
        };
        let mut buf = vec![0; (2 * RAW_READ).max(leftover.len())].into_boxed_slice();
        buf[..leftover.len()].copy_from_slice(&leftover);
        let input = RawInput {
            file,
            word,
            decoder: RawDecoder::new(format, geometry),
            t_offset_us,
            buf,
            start: 0,
            end: leftover.len(),
            eof: false,
            scratch: Vec::with_capacity(RAW_GROUP * 12),
            scratch_triggers: Vec::new(),
        };
        let contents = Contents {
            raw_format: Some(code),
            triggers: true,
            ..Contents::default()
        };
        return Ok((Input::Raw(Box::new(input)), geometry, contents));
    }
    if is_ext(path, "aedat4") {
        let file = File::open(path).map_err(|e| device_error(path, e))?;
        let reader = Aedat4Reader::new(BufReader::new(file)).map_err(err)?;
        let geometry = EventReader::geometry(&reader);
        let streams = reader.streams();
        let frames = streams
            .iter()
            .find(|s| s.kind == StreamKind::Frames)
            .map(|s| match (s.width, s.height, geometry) {
                (w, h, _) if w > 0 && h > 0 => Geometry {
                    width: w,
                    height: h,
                },
                (_, _, g) => g.unwrap_or_default(),
            });
        let contents = Contents {
            raw_format: None,
            frames,
            imu: streams.iter().any(|s| s.kind == StreamKind::Imu),
            triggers: streams.iter().any(|s| s.kind == StreamKind::Triggers),
        };
        let input = AedatInput {
            reader,
            events: VecDeque::with_capacity(CHUNK),
            frames: VecDeque::new(),
            imu: VecDeque::new(),
            triggers: VecDeque::new(),
            cursor: i64::MIN,
            events_cursor: i64::MIN,
            done: false,
        };
        return Ok((Input::Aedat(Box::new(input)), geometry, contents));
    }
    let opened = panoptes_codec::open(path).map_err(err)?;
    let g = opened.reader.geometry();
    let input = EventsInput {
        reader: opened.reader,
        staging: Vec::with_capacity(CHUNK),
        pos: 0,
        eof: false,
    };
    Ok((Input::Events(input), g, Contents::default()))
}

/// The replay source.
pub struct Replay {
    path: PathBuf,
    speed: f64,
    repeat: bool,
    start_offset_us: i64,
    packet_us: i64,
    max_packet_events: usize,
    wait_subscribers: u64,
    wait_streams: Vec<Stream>,
    geometry: Geometry,
    contents: Contents,
    input: Input,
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
    start: Option<Instant>,
    /// `panoptes set speed` re-anchored `start`: the published time map follows at the next
    /// step.
    retimed: bool,
    finished_logged: bool,
    skipped_frames_logged: bool,
}

impl core::fmt::Debug for Replay {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Replay")
            .field("path", &self.path)
            .field("speed", &self.speed)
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
        let (input, file_geometry, contents) = open(&path)?;
        let geometry = match (c.width, c.height, file_geometry) {
            (w, h, _) if w > 0 && h > 0 => Geometry {
                width: w,
                height: h,
            },
            (_, _, Some(g)) => g,
            _ => {
                return Err(SourceError::Params(format!(
                    "{} does not declare its sensor size: set width and height",
                    path.display()
                )));
            }
        };
        let mut wait_streams = Vec::new();
        for name in &c.wait_streams {
            let stream = Stream::parse(name).ok_or_else(|| {
                SourceError::Params(format!("wait_streams: unknown stream {name}"))
            })?;
            let has = match stream {
                Stream::Events => true,
                Stream::Raw => contents.raw_format.is_some(),
                Stream::Frames => contents.frames.is_some(),
                Stream::Imu => contents.imu,
                Stream::Triggers => contents.triggers,
            };
            if !has {
                return Err(SourceError::Params(format!(
                    "wait_streams: {} has no {stream} stream",
                    path.display()
                )));
            }
            wait_streams.push(stream);
        }
        Ok(Replay {
            path,
            speed: c.speed,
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
            start: None,
            retimed: false,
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
            let ended = self
                .input
                .advance(until, &mut self.window)
                .map_err(|e| self.codec(e))?;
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
        let (input, _, _) = open(&self.path)?;
        self.input = input;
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
        if self.speed <= 0.0 {
            return Err(SetError::bad(
                "speed",
                "this replay plays as fast as possible (speed = 0 in its configuration); \
                 only a paced replay changes pace at run time",
            ));
        }
        let old = self.speed;
        if let (Some(_), Some(t0)) = (self.start, self.t0) {
            let played_s = (self.window_end + self.shift_us - t0) as f64 / 1e6;
            let now = Instant::now();
            self.start = Some(
                now.checked_sub(Duration::from_secs_f64(played_s / v))
                    .unwrap_or(now),
            );
            self.retimed = true;
        }
        self.speed = v;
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
        let start = match self.start {
            Some(s) => s,
            None => {
                // Optionally hold playback until enough subscribers are connected.
                while !self.subscribers_ready(out) {
                    if !out.sleep_until(ctx, Instant::now() + Duration::from_millis(20)) {
                        return Ok(());
                    }
                }
                let Some(first) = self.input.first_time().map_err(|e| self.codec(e))? else {
                    self.ended = true;
                    self.t0 = Some(0);
                    self.start = Some(Instant::now());
                    return idle(ctx, out);
                };
                let t0 = first + self.start_offset_us;
                if self.start_offset_us > 0 {
                    self.skip_to(t0)?;
                }
                self.t0 = Some(t0);
                self.window_end = t0 + self.packet_us;
                let now = Instant::now();
                if self.speed > 0.0 {
                    // Paced: sensor time t is due at `now + (t - t0) / speed`, exactly.
                    out.set_time_map(crate::clock::TimeMap::starting_at(now, t0, self.speed));
                }
                *self.start.insert(now)
            }
        };
        if self.ended {
            return if self.rewind()? {
                Ok(())
            } else {
                idle(ctx, out)
            };
        }
        let t0 = self.t0.unwrap_or(0);
        if self.retimed {
            self.retimed = false;
            out.set_time_map(crate::clock::TimeMap::starting_at(start, t0, self.speed));
        }
        if self.speed > 0.0 {
            let due = start
                + Duration::from_secs_f64(
                    (self.window_end + self.shift_us - t0) as f64 / 1e6 / self.speed,
                );
            if !out.sleep_until(ctx, due) {
                return Ok(());
            }
        }
        self.window.clear();
        let ended = self
            .input
            .advance(self.window_end, &mut self.window)
            .map_err(|e| self.codec(e))?;
        self.ended = ended;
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
