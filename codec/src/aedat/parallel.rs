//! [`Aedat4Reader::read_events_parallel`]: the events of the remaining packets with the
//! decompression spread over worker threads (same events, order and errors as
//! [`EventReader::read`], bounded memory).

use std::io::Read;
use std::ops::Range;

use panoptes_proto::Event;

use super::decode::{convert_events, decompress, event_records, events_view, normalise_in_place};
use super::{Aedat4Reader, Compression, StreamKind};
use crate::error::InvalidArgument;
use crate::{CodecError, EventReader};

impl<R: Read> Aedat4Reader<R> {
    /// Reads every remaining event, packet by packet in file order, decompressing and
    /// converting the packets on `threads` worker threads (the calling thread reads the input
    /// and calls `f`), and returns the number of events given to `f`. `f` gets the events of
    /// one packet per call (events an earlier [`EventReader::read`] left unread first), exactly
    /// the events and in the order that [`EventReader::read`] gives; memory stays bounded (at
    /// most [`PARALLEL_PACKETS_PER_THREAD`] packets in flight per thread, buffers reused).
    /// `threads <= 1` decodes on the calling thread. Packets of other streams are decompressed
    /// (as `read` does) and skipped.
    ///
    /// # Errors
    /// The first error in file order, the one [`EventReader::read`] would give after the same
    /// events (the reader then stops).
    pub fn read_events_parallel<F: FnMut(&[Event])>(
        &mut self,
        threads: usize,
        mut f: F,
    ) -> Result<u64, CodecError> {
        let mut total = 0u64;
        // Events an earlier `read` left: the rest of the current packet.
        let mut left = Vec::new();
        if self.pending_pos < self.pending.len() || !self.unread.is_empty() {
            let n = self.pending.len() - self.pending_pos + self.unread.len() / 16;
            self.read(&mut left, n)?;
            total += left.len() as u64;
            f(&left);
        }
        if threads <= 1 {
            while self.next_events()? {
                // The events straight from the decompressed packet when they are aligned.
                let unread = std::mem::take(&mut self.unread);
                let records = &mut self.buf[..self.buf_len][unread];
                let events = if normalise_in_place(records)
                    && let Some(events) = events_view(records)
                {
                    events
                } else {
                    left.clear();
                    convert_events(records, &mut left);
                    &left
                };
                total += events.len() as u64;
                if !events.is_empty() {
                    f(events);
                }
            }
            return Ok(total);
        }
        let compression = self.compression;
        let depth = PARALLEL_PACKETS_PER_THREAD;
        std::thread::scope(|scope| {
            let mut jobs = Vec::with_capacity(threads);
            let mut results = Vec::with_capacity(threads);
            for _ in 0..threads {
                let (job_tx, job_rx) = std::sync::mpsc::sync_channel::<Job>(depth);
                let (res_tx, res_rx) = std::sync::mpsc::sync_channel::<Done>(depth);
                scope.spawn(move || {
                    for mut job in job_rx {
                        let result = decode_job(compression, &mut job);
                        if res_tx.send((job, result)).is_err() {
                            break;
                        }
                    }
                });
                jobs.push(job_tx);
                results.push(res_rx);
            }
            // Spent jobs go back to the worker that decoded them, so that each worker reuses
            // the same few buffers (warm in its core's cache).
            let mut free: Vec<Vec<Job>> = (0..threads).map(|_| Vec::new()).collect();
            let (mut submitted, mut collected) = (0usize, 0usize);
            let mut read_error = None;
            let mut end = false;
            loop {
                while !end && submitted - collected < threads * depth {
                    let mut job = free[submitted % threads].pop().unwrap_or_default();
                    match self.read_packet(&mut job.raw) {
                        Ok(Some((stream, at))) => {
                            job.at = at;
                            job.events_packet = self.kind_of(stream) == Some(&StreamKind::Events);
                            // A worker only stops when its receiver is dropped, which is below.
                            let _ = jobs[submitted % threads].send(job);
                            submitted += 1;
                        }
                        Ok(None) => end = true,
                        Err(e) => {
                            read_error = Some(e);
                            end = true;
                        }
                    }
                }
                if collected == submitted {
                    break;
                }
                let worker = collected % threads;
                let Ok((job, result)) = results[worker].recv() else {
                    // Only when a worker panicked (the scope then re-raises the panic).
                    self.done = true;
                    return Err(InvalidArgument::Aedat4Worker.into());
                };
                collected += 1;
                if let Err(e) = result {
                    self.done = true;
                    return Err(e);
                }
                let events = job.events();
                total += events.len() as u64;
                if !events.is_empty() {
                    f(events);
                }
                free[worker].push(job);
            }
            drop(jobs);
            match read_error {
                Some(e) => {
                    self.done = true;
                    Err(e)
                }
                None => Ok(total),
            }
        })
    }
}

/// Packets in flight per worker thread of [`Aedat4Reader::read_events_parallel`].
pub const PARALLEL_PACKETS_PER_THREAD: usize = 4;

/// One packet for a worker of [`Aedat4Reader::read_events_parallel`], with the buffers it
/// reuses.
#[derive(Default)]
struct Job {
    raw: Vec<u8>,
    at: u64,
    events_packet: bool,
    /// The decompressed packet; its event records, normalised in place, are `buf[records]`
    /// when they are aligned as [`Event`]s, else converted into `events`.
    buf: Vec<u8>,
    records: Range<usize>,
    events: Vec<Event>,
}

impl Job {
    fn events(&self) -> &[Event] {
        if self.records.is_empty() {
            &self.events
        } else {
            events_view(&self.buf[self.records.clone()]).unwrap_or(&[])
        }
    }
}

type Done = (Job, Result<(), CodecError>);

/// Decompresses a job's packet into `job.buf` and points `job.records` at its event records
/// normalised in place (or converts them into `job.events` when they are not aligned as
/// [`Event`]s), with the errors of the sequential reader.
fn decode_job(compression: Compression, job: &mut Job) -> Result<(), CodecError> {
    job.events.clear();
    job.records = 0..0;
    let n = decompress(compression, &job.raw, &mut job.buf, job.at)?;
    if !job.events_packet {
        return Ok(());
    }
    let range = event_records(&job.buf[..n], job.at)?;
    let records = &mut job.buf[range.clone()];
    if normalise_in_place(records) {
        job.records = range;
    } else {
        convert_events(records, &mut job.events);
    }
    Ok(())
}
