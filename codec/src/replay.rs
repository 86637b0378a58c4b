//! A recording read window by window of file time, for playing it back as a live camera (the
//! daemon's `replay` source): [`ReplayReader::advance`] appends to a [`Window`] everything the
//! file holds before a time, each stream in time order.
//!
//! What a window holds depends on the file, known when it is opened ([`Contents`]):
//! - every file: the decoded CD events;
//! - RAW (`.raw`): the file's sensor words exactly as stored, never split inside a word, so
//!   concatenating the windows' words reproduces the file's data after its header byte for byte;
//!   the RAW file is decoded here in word groups, so the byte offset where each window ends is
//!   known exactly (a group that crosses the window end is bisected on word boundaries). Also the
//!   triggers (EXT_TRIGGER). Times are shifted by the header's `t_offset_us`;
//! - AEDAT4 (`.aedat4`): frames, IMU samples and triggers for the streams the file declares,
//!   interleaved in time with the events;
//! - formats decoded by a crate above this one (MCAP: `panoptes-ros2`), through a
//!   [`ReplayInput`] ([`ReplayReader::from_input`]); `images` is theirs;
//! - DAT, CSV, npy: events only, through their [`EventReader`].
//!
//! Files are decoded in bounded chunks (files larger than RAM stream through).

use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use panoptes_proto::{ImuSample, Trigger, raw_format};

use crate::aedat::{Aedat4Reader, Frame, Packet, StreamKind};
use crate::evt::{EvtFormat, RawDecoder, RawHeader};
use crate::{CodecError, Event, EventReader, Geometry};

/// Events decoded per read (formats read through an [`EventReader`]).
const CHUNK: usize = 1 << 18;
/// Bytes of a RAW file read at once.
const RAW_READ: usize = 256 * 1024;
/// Bytes of RAW words decoded per group (a multiple of every word size).
const RAW_GROUP: usize = 1024;
/// How far (file time) the AEDAT4 reader reads ahead of the window for a lagging events stream.
const AEDAT_LOOKAHEAD_US: i64 = 500_000;

/// What one window of file time holds, file time.
#[derive(Debug, Default)]
pub struct Window {
    /// CD events.
    pub events: Vec<Event>,
    /// RAW files: the window's sensor words as stored.
    pub raw: Vec<u8>,
    /// Bytes at the end of `raw` that are not a whole word: the RAW file ends inside a word and
    /// its last bytes are given as they are (0 otherwise).
    pub raw_partial_word: usize,
    /// AEDAT4 frames.
    pub frames: Vec<Frame>,
    /// AEDAT4 IMU samples.
    pub imu: Vec<ImuSample>,
    /// Triggers (RAW EXT_TRIGGER events, AEDAT4 triggers).
    pub triggers: Vec<Trigger>,
    /// MCAP images.
    pub images: Vec<Image>,
    /// Images of earlier windows, their buffers kept for reuse.
    spare_images: Vec<Image>,
}

/// One image of an MCAP `sensor_msgs/msg/Image` topic, rows without padding.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Image {
    /// Replay time (mapped log time), microseconds.
    pub t_us: i64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes per row (`pixels.len() / height`).
    pub stride: u32,
    /// The [`panoptes_proto::pixel_format`] code.
    pub pixel_format: u32,
    /// The pixels, little-endian where wider than a byte.
    pub pixels: Vec<u8>,
}

impl Window {
    /// Empties the window (keeping its buffers).
    pub fn clear(&mut self) {
        self.events.clear();
        self.raw.clear();
        self.raw_partial_word = 0;
        self.frames.clear();
        self.imu.clear();
        self.triggers.clear();
        self.spare_images.append(&mut self.images);
    }

    /// A new image of the window to fill (reusing the buffer of an earlier window's).
    pub fn push_image(&mut self) -> &mut Image {
        let img = self.spare_images.pop().unwrap_or_default();
        self.images.push(img);
        let last = self.images.len() - 1;
        &mut self.images[last]
    }

    /// Latest timestamp in the window.
    #[must_use]
    pub fn t_max(&self) -> Option<i64> {
        [
            self.events.iter().map(|e| e.t).max(),
            self.frames.iter().map(frame_time).max(),
            self.imu.iter().map(|s| s.t_us).max(),
            self.triggers.iter().map(|t| t.t_us).max(),
            self.images.iter().map(|i| i.t_us).max(),
        ]
        .into_iter()
        .flatten()
        .max()
    }
}

/// The sensor time of a frame: its start of exposure ([`panoptes_proto::FrameHeader::t_us`]),
/// or the AEDAT frame timestamp when the exposure is not recorded.
#[must_use]
pub fn frame_time(f: &Frame) -> i64 {
    if f.exposure_begin > 0 {
        f.exposure_begin
    } else {
        f.t
    }
}

/// What the file holds, learnt when it is opened.
#[derive(Debug, Clone, Copy, Default)]
pub struct Contents {
    /// The RAW word format ([`raw_format`] code), for RAW files.
    pub raw_format: Option<u32>,
    /// AEDAT4 files with a frames stream: its size (the events' when the stream declares none).
    pub frames: Option<Geometry>,
    /// AEDAT4 files with an IMU stream.
    pub imu: bool,
    /// RAW files, and AEDAT4 files with a triggers stream.
    pub triggers: bool,
}

/// The pixel format code and bytes per pixel of a `sensor_msgs/msg/Image` encoding.
#[must_use]
pub fn image_format(encoding: &str) -> Option<(u32, u32)> {
    use panoptes_proto::pixel_format as pf;
    Some(match encoding {
        "rgb8" => (pf::RGB8, 3),
        "bgr8" => (pf::BGR8, 3),
        "rgba8" => (pf::RGBA8, 4),
        "mono8" | "8UC1" => (pf::GRAY8, 1),
        "mono16" => (pf::GRAY16, 2),
        "16UC1" => (pf::U16, 2),
        "32FC1" => (pf::F32, 4),
        "yuv422_yuy2" => (pf::YUYV, 2),
        "nv12" => (pf::NV12, 1),
        _ => return None,
    })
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
                    // The file ends inside a word: its last bytes are given as they are.
                    w.raw.extend_from_slice(&self.buf[self.start..self.end]);
                    w.raw_partial_word += avail;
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

/// The [`raw_format`] code of a word format.
#[must_use]
pub fn raw_code(format: EvtFormat) -> u32 {
    match format {
        EvtFormat::Evt3 => raw_format::EVT3,
        EvtFormat::Evt2 => raw_format::EVT2,
        EvtFormat::Evt21 => raw_format::EVT21,
        EvtFormat::Evt21Legacy => raw_format::EVT21_LEGACY,
    }
}

/// A recording format read by a crate above this one (MCAP through `panoptes-ros2`): the
/// two calls [`ReplayReader`] makes.
pub trait ReplayInput: Send {
    /// The time of the earliest item not yet given, `None` when none is left.
    ///
    /// # Errors
    /// Reading or decoding the file failed.
    fn first_time(&mut self) -> Result<Option<i64>, CodecError>;

    /// Appends to `w` everything before `until` (file time). True when the file is exhausted.
    ///
    /// # Errors
    /// Reading or decoding the file failed.
    fn advance(&mut self, until: i64, w: &mut Window) -> Result<bool, CodecError>;
}

/// Where the data comes from.
enum Input {
    Events(EventsInput),
    Aedat(Box<AedatInput>),
    Raw(Box<RawInput>),
    Other(Box<dyn ReplayInput>),
}

/// A recording opened for playback, read window by window (see the module documentation).
pub struct ReplayReader {
    input: Input,
    geometry: Option<Geometry>,
    contents: Contents,
}

impl core::fmt::Debug for ReplayReader {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let kind = match self.input {
            Input::Events(_) => "events",
            Input::Aedat(_) => "aedat4",
            Input::Raw(_) => "raw",
            Input::Other(_) => "other",
        };
        f.debug_struct("ReplayReader")
            .field("input", &kind)
            .field("geometry", &self.geometry)
            .field("contents", &self.contents)
            .finish_non_exhaustive()
    }
}

fn is_ext(path: &Path, ext: &str) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

impl ReplayReader {
    /// Opens `path` as the format its extension names (`.raw`, `.aedat4`, or any other that
    /// [`crate::open`] reads). A RAW file is opened once and read sequentially: a FIFO or a
    /// character device (a capture tool writing into a pipe) works as well as a file.
    ///
    /// # Errors
    /// The file cannot be opened, its extension is unknown, or its header is invalid (a RAW
    /// header's `t_offset_us` that is not an integer included).
    pub fn open(path: &Path) -> Result<ReplayReader, CodecError> {
        Self::open_file(path)
    }

    /// A recording read through an input of another crate (`panoptes-ros2`'s MCAP input).
    #[must_use]
    pub fn from_input(
        input: Box<dyn ReplayInput>,
        geometry: Option<Geometry>,
        contents: Contents,
    ) -> ReplayReader {
        ReplayReader {
            input: Input::Other(input),
            geometry,
            contents,
        }
    }

    fn open_file(path: &Path) -> Result<ReplayReader, CodecError> {
        if is_ext(path, "raw") {
            return Self::open_raw(path);
        }
        if is_ext(path, "aedat4") {
            return Self::open_aedat4(path);
        }
        let opened = crate::open(path)?;
        let geometry = opened.reader.geometry();
        let input = EventsInput {
            reader: opened.reader,
            staging: Vec::with_capacity(CHUNK),
            pos: 0,
            eof: false,
        };
        Ok(ReplayReader {
            input: Input::Events(input),
            geometry,
            contents: Contents::default(),
        })
    }

    fn open_raw(path: &Path) -> Result<ReplayReader, CodecError> {
        let mut file = File::open(path)?;
        let (header, leftover) = RawHeader::read_from(&mut file)?;
        let format = header.format()?;
        let geometry = header.geometry();
        let t_offset_us = crate::evt::t_offset_of(&header)?;
        let code = raw_code(format);
        let word = match format {
            EvtFormat::Evt3 => 2,
            EvtFormat::Evt2 => 4,
            EvtFormat::Evt21 | EvtFormat::Evt21Legacy => 8,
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
        Ok(ReplayReader {
            input: Input::Raw(Box::new(input)),
            geometry,
            contents: Contents {
                raw_format: Some(code),
                triggers: true,
                ..Contents::default()
            },
        })
    }

    fn open_aedat4(path: &Path) -> Result<ReplayReader, CodecError> {
        let reader = Aedat4Reader::new(BufReader::new(File::open(path)?))?;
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
        Ok(ReplayReader {
            input: Input::Aedat(Box::new(input)),
            geometry,
            contents,
        })
    }

    /// The sensor size, when the file declares it.
    #[must_use]
    pub fn geometry(&self) -> Option<Geometry> {
        self.geometry
    }

    /// What the file holds.
    #[must_use]
    pub fn contents(&self) -> Contents {
        self.contents
    }

    /// The time of the earliest item not yet given, `None` when none is left.
    ///
    /// # Errors
    /// Reading or decoding the file failed.
    pub fn first_time(&mut self) -> Result<Option<i64>, CodecError> {
        match &mut self.input {
            Input::Events(i) => i.first_time(),
            Input::Aedat(i) => i.first_time(),
            Input::Raw(i) => i.first_time(),
            Input::Other(i) => i.first_time(),
        }
    }

    /// Appends to `w` everything before `until` (file time). True when the file is exhausted.
    ///
    /// # Errors
    /// Reading or decoding the file failed.
    pub fn advance(&mut self, until: i64, w: &mut Window) -> Result<bool, CodecError> {
        match &mut self.input {
            Input::Events(i) => i.advance(until, w),
            Input::Aedat(i) => i.advance(until, w),
            Input::Raw(i) => i.advance(until, w),
            Input::Other(i) => i.advance(until, w),
        }
    }
}
