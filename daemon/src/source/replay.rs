//! `replay`: plays an event recording as a live camera. Events keep the recording's own
//! timestamps (shifted forward by one recording length per loop), are paced by them (`speed`)
//! or sent as fast as possible, and are cut into packets by time and size exactly as a live
//! camera's.
//!
//! The file is decoded in bounded chunks into a staging buffer (files larger than RAM stream
//! through); each packet is then one copy into its loaned sample, because packet boundaries
//! (sensor time) do not line up with decode chunks.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use panoptes_codec::{Event, EventReader, Geometry};
use panoptes_config::ReplayConfig;
use panoptes_proto::Stream;

use super::{Outputs, Source, SourceContext, SourceError};
use crate::publish::StreamSpec;

/// Events decoded per read.
const CHUNK: usize = 1 << 18;

/// The replay source.
pub struct Replay {
    path: PathBuf,
    speed: f64,
    repeat: bool,
    start_offset_us: i64,
    packet_us: i64,
    max_packet_events: usize,
    wait_subscribers: u64,
    geometry: Geometry,
    reader: Box<dyn EventReader + Send>,
    eof: bool,
    /// Decoded, not yet published events: `staging[pos..]`.
    staging: Vec<Event>,
    pos: usize,
    /// Time of the first event played (file time), set at the first event.
    t0: Option<i64>,
    /// End of the current packet window, file time.
    window_end: i64,
    /// Added to file timestamps: one recording length per completed loop.
    shift_us: i64,
    /// Last file timestamp seen (to compute a loop's length).
    t_last: i64,
    start: Option<Instant>,
    finished_logged: bool,
}

impl core::fmt::Debug for Replay {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Replay")
            .field("path", &self.path)
            .field("speed", &self.speed)
            .finish_non_exhaustive()
    }
}

fn open(path: &Path) -> Result<(Box<dyn EventReader + Send>, Option<Geometry>), SourceError> {
    let opened = panoptes_codec::open(path)
        .map_err(|e| SourceError::Device(format!("{}: {e}", path.display())))?;
    let g = opened.reader.geometry();
    Ok((opened.reader, g))
}

impl Replay {
    /// Opens the recording. `base` is the directory relative paths are taken from (the
    /// configuration file's).
    pub fn new(c: &ReplayConfig, base: Option<&Path>) -> Result<Self, SourceError> {
        let path = match base {
            Some(dir) if Path::new(&c.path).is_relative() => dir.join(&c.path),
            _ => PathBuf::from(&c.path),
        };
        let (reader, file_geometry) = open(&path)?;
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
        Ok(Replay {
            path,
            speed: c.speed,
            repeat: c.repeat,
            start_offset_us: c.start_offset_us as i64,
            packet_us: i64::from(c.packet_us),
            max_packet_events: c.max_packet_events as usize,
            wait_subscribers: u64::from(c.wait_subscribers),
            geometry,
            reader,
            eof: false,
            staging: Vec::with_capacity(2 * CHUNK),
            pos: 0,
            t0: None,
            window_end: 0,
            shift_us: 0,
            t_last: 0,
            start: None,
            finished_logged: false,
        })
    }

    /// Makes sure the staging buffer holds every event before `until` (file time), or the
    /// rest of the file.
    fn fill(&mut self, until: Option<i64>) -> Result<(), SourceError> {
        loop {
            let have_enough = match (until, self.staging.last()) {
                (Some(t), Some(last)) => last.t >= t,
                _ => false,
            };
            if self.eof || (have_enough && self.pos < self.staging.len()) {
                return Ok(());
            }
            if self.pos > 0 {
                self.staging.drain(..self.pos);
                self.pos = 0;
            }
            let n = self
                .reader
                .read(&mut self.staging, CHUNK)
                .map_err(|e| SourceError::Device(format!("{}: {e}", self.path.display())))?;
            if n == 0 {
                self.eof = true;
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
        let (reader, _) = open(&self.path)?;
        self.reader = reader;
        self.eof = false;
        if let Some(t0) = self.t0 {
            // Sensor time keeps increasing across loops.
            self.shift_us += self.t_last - t0 + self.packet_us;
        }
        Ok(true)
    }
}

impl Source for Replay {
    fn streams(&self) -> Vec<StreamSpec> {
        vec![StreamSpec {
            stream: Stream::Events,
            // Grows by powers of two if a denser packet needs more.
            max_len: 65_536.min(self.max_packet_events as u64),
            width: self.geometry.width,
            height: self.geometry.height,
            pixel_format: 0,
        }]
    }

    fn step(&mut self, ctx: &SourceContext, out: &mut Outputs) -> Result<(), SourceError> {
        let start = match self.start {
            Some(s) => s,
            None => {
                // Optionally hold playback until enough subscribers are connected.
                let subscribers = out.stats().first().map(|s| Arc::clone(&s.2));
                while self.wait_subscribers > 0
                    && subscribers.as_ref().is_some_and(|s| {
                        s.subscribers.load(Ordering::Relaxed) < self.wait_subscribers
                    })
                {
                    if !out.sleep_until(ctx, Instant::now() + Duration::from_millis(20)) {
                        return Ok(());
                    }
                }
                self.fill(None)?;
                // Skip to the start offset.
                let Some(first) = self.staging.get(self.pos).map(|e| e.t) else {
                    self.eof = true;
                    return idle(ctx, out);
                };
                let from = first + self.start_offset_us;
                while let Some(e) = self.staging.get(self.pos) {
                    if e.t >= from {
                        break;
                    }
                    self.pos += 1;
                    if self.pos == self.staging.len() {
                        self.fill(None)?;
                        if self.eof {
                            break;
                        }
                    }
                }
                let t0 = self.staging.get(self.pos).map_or(from, |e| e.t);
                self.t0 = Some(t0);
                self.window_end = t0 + self.packet_us;
                *self.start.insert(Instant::now())
            }
        };
        let t0 = self.t0.unwrap_or(0);
        if self.speed > 0.0 {
            let due = start
                + Duration::from_secs_f64(
                    (self.window_end + self.shift_us - t0) as f64 / 1e6 / self.speed,
                );
            if !out.sleep_until(ctx, due) {
                return Ok(());
            }
        }
        self.fill(Some(self.window_end))?;
        let end = self.window_end;
        let n_window = self.staging[self.pos..].partition_point(|e| e.t < end);
        if n_window == 0 && self.eof {
            return if self.rewind()? {
                Ok(())
            } else {
                idle(ctx, out)
            };
        }
        let publisher = out.events();
        let mut done = 0;
        loop {
            let n = (n_window - done).min(self.max_packet_events);
            let mut loan = publisher.loan(n)?;
            let src = &self.staging[self.pos + done..self.pos + done + n];
            let dst = loan.payload_mut();
            dst.copy_from_slice(src);
            if self.shift_us != 0 {
                for e in dst.iter_mut() {
                    e.t += self.shift_us;
                }
            }
            let (t_first, t_last) = match dst {
                [] => (end + self.shift_us, end + self.shift_us),
                [only] => (only.t, only.t),
                [first, .., last] => (first.t, last.t),
            };
            let hdr = loan.header_mut();
            hdr.t_first_us = t_first;
            hdr.t_last_us = t_last;
            hdr.width = self.geometry.width;
            hdr.height = self.geometry.height;
            loan.send()?;
            done += n;
            if done >= n_window {
                break;
            }
        }
        if let Some(last) = self.staging[..self.pos + n_window].last() {
            self.t_last = self.t_last.max(last.t);
        }
        self.pos += n_window;
        self.window_end += self.packet_us;
        ctx.beat();
        Ok(())
    }
}

/// Nothing more to play: keep connections fresh and stay alive.
fn idle(ctx: &SourceContext, out: &Outputs) -> Result<(), SourceError> {
    out.sleep_until(ctx, Instant::now() + Duration::from_millis(100));
    Ok(())
}
