//! Event-camera file formats, shared by the daemon (replay, recording) and the clients
//! (`panoptes events ...`).
//!
//! Pure byte-stream code: no I/O but `std::io::Read`/`Write`, no iceoryx2, no threads.
//! Decoders are streaming with bounded memory (files larger than RAM stream through) and work
//! in two passes where the format allows it: [`evt`] decoders count the events a buffer holds
//! before decoding, so the daemon can loan a shared-memory slice of exactly that size and decode
//! straight into it. Corrupt input gives a clear error or is resynchronised; it never panics.
//!
//! Module map:
//! - [`evt`]: Prophesee RAW files (header) and the EVT 2.0 / 2.1 / 3.0 word formats;
//! - [`aedat`]: iniVation AEDAT 4.0 (events, frames, IMU, triggers; LZ4 and zstd);
//! - [`dat`]: Prophesee DAT (CD events);
//! - [`mcap`](mod@mcap): MCAP files: channels and schemas, messages in log-time order (what
//!   they hold is decoded by `panoptes-ros2`);
//! - [`text`]: CSV (`t,x,y,p`) and numpy `.npy` structured arrays;
//! - [`file`](mod@file): [`open`] and [`create`] by file name;
//! - [`replay`]: a recording read window by window of file time (the daemon's `replay` source);
//! - [`summary`]: the exact summary (`count`, `t_first`, `t_last`, `sum_dt`, ...) tests and
//!   `panoptes events info` compare against peers.

pub mod aedat;
pub mod dat;
pub mod error;
pub mod evt;
pub mod file;
pub mod lz4;
pub mod mcap;
pub mod npy;
mod pairs;
pub mod replay;
pub mod summary;
pub mod text;

pub use error::{CodecError, InvalidArgument, Unsupported};
pub use file::{Opened, OutputFormat, create, open};
pub use panoptes_proto::Event;
pub use summary::Summary;

/// Sensor geometry as a file declares it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Geometry {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// A source of events read from a file, chunk by chunk, with bounded memory.
pub trait EventReader {
    /// The sensor size, when the file declares it.
    fn geometry(&self) -> Option<Geometry>;

    /// Appends up to `max` events to `out`. Returns how many were appended; 0 means the end of
    /// the events.
    fn read(&mut self, out: &mut Vec<Event>, max: usize) -> Result<usize, CodecError>;

    /// The next events, in any batch size; an empty slice means the end. Readers that decode
    /// into a buffer of their own (RAW, AEDAT4) lend it without a copy, in batches small
    /// enough to stay in cache while the caller consumes them; the others read up to
    /// [`BATCH_EVENTS`] events into `scratch`. Mixes freely with [`Self::read`].
    ///
    /// # Errors
    /// As [`Self::read`].
    fn next_batch<'a>(
        &'a mut self,
        scratch: &'a mut Vec<Event>,
    ) -> Result<&'a [Event], CodecError> {
        scratch.clear();
        self.read(scratch, BATCH_EVENTS)?;
        Ok(scratch)
    }
}

/// Events per batch of [`EventReader::next_batch`] (at most): a batch stays in the core's L2
/// cache for whoever consumes it (the summary of `panoptes events info`, a representation, a
/// writer) right after it is decoded, and the buffer is reused.
pub const BATCH_EVENTS: usize = 1 << 13;

/// A sink of events written to a file.
pub trait EventWriter {
    /// Writes `events` (time-ordered, continuing the previous calls).
    fn write(&mut self, events: &[Event]) -> Result<(), CodecError>;

    /// Completes the file (trailers, tables, flushing). Must be called once at the end.
    fn finish(&mut self) -> Result<(), CodecError>;
}

/// The level each run-time-dispatched kernel of this crate runs at under the current
/// `PANOPTES_SIMD` cap (for `panoptes simd`): the EVT 3.0 count and decode, and the summary
/// of `panoptes events info` ([`Summary::add`]).
#[must_use]
pub fn simd_kernels() -> panoptes_simd::KernelLevels {
    let evt3 = evt::evt3_level();
    vec![
        ("evt3.count", evt3),
        ("evt3.decode", evt3),
        ("events.summary", summary::summary_level()),
    ]
}
