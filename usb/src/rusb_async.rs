//! Asynchronous bulk-in streaming on libusb (through `rusb::ffi`, i.e. libusb1-sys: rusb has
//! no safe asynchronous API). This file is the thin FFI shell; which buffer is where (owned,
//! lent, the overflow sink) is decided by the ring's safe, unit-tested core
//! ([`RingCore`](crate::stream::RingCore)), shared with the emulated stream.
//!
//! # Thread model
//!
//! One event thread per stream (`usb-BBB-AAA`), started by
//! [`RusbTransport::start_stream`](crate::RusbTransport):
//!
//! 1. it allocates `n_buffers` `libusb_transfer`s, gives each a buffer from the ring
//!    (a lent region first, then an owned buffer, else the throw-away sink) and submits them
//!    all: `n_buffers` transfers in flight;
//! 2. it loops in `libusb_handle_events_timeout_completed` (100 ms). libusb calls
//!    [`on_complete`] from inside that call for each finished transfer: the buffer goes to the
//!    ring (delivered, requeued, counted as overflow, or the stream's error recorded:
//!    `NoDevice` on unplug), the transfer takes the next free buffer and is resubmitted at once;
//! 3. on stop (the consumer's [`BulkStream::stop`](crate::BulkStream::stop) or drop, which also
//!    interrupts the event loop) or after a hard error it cancels every transfer still in
//!    flight and keeps handling events until each one has called back (cancelled or
//!    completed): the drain. Only then are the transfers freed, the ring marked ended, and the
//!    thread joined: no owned or lent memory is written after `stop` returns.
//!
//! Callbacks are serialised by libusb's event lock. They normally run on the event thread;
//! a synchronous control transfer of another thread on the same context may briefly take the
//! event lock and run them there. All state they change (which slot each transfer holds, the
//! ring) is behind mutexes, and the per-transfer context they read is immutable and outlives
//! every submission, so either thread is safe.

use std::ffi::{c_int, c_void};
use std::ptr::NonNull;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use rusb::UsbContext;
use rusb::ffi;
use rusb::ffi::constants as c;

use crate::stream::{Producer, Slot};
use crate::{StreamConfig, TransferError};

/// How long one `handle_events` call waits before the loop looks at the stop flag again
/// (a stop also interrupts it at once).
const EVENT_WAIT: Duration = Duration::from_millis(100);

/// State shared by every transfer of a stream; outlives all of them (freed by the event
/// thread after the drain).
#[derive(Debug)]
struct Shared {
    producer: Producer,
    /// The slot each transfer is filling, `None` while it is not submitted.
    in_flight: Mutex<Vec<Option<Slot>>>,
    buffer_len: c_int,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Vec<Option<Slot>>> {
        self.in_flight
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn active(&self) -> usize {
        self.lock().iter().filter(|s| s.is_some()).count()
    }
}

/// What a transfer's `user_data` points to: immutable while the transfer exists.
#[derive(Debug)]
struct TransferCtx {
    shared: *const Shared,
    index: usize,
    /// The throw-away buffer (shared by transfers that find no free buffer; never read).
    sink: *mut u8,
}

/// A libusb error code as a [`TransferError`].
fn from_code(rc: c_int) -> TransferError {
    match rc {
        c::LIBUSB_ERROR_NO_DEVICE | c::LIBUSB_ERROR_NOT_FOUND => TransferError::NoDevice,
        c::LIBUSB_ERROR_PIPE => TransferError::Stall,
        c::LIBUSB_ERROR_BUSY => TransferError::Busy,
        c::LIBUSB_ERROR_INVALID_PARAM | c::LIBUSB_ERROR_NOT_SUPPORTED => TransferError::Invalid,
        c::LIBUSB_ERROR_OVERFLOW => TransferError::Overflow,
        c::LIBUSB_ERROR_TIMEOUT => TransferError::Timeout,
        _ => TransferError::Io,
    }
}

/// How a finished transfer ended: `None` for a cancelled one.
fn outcome(status: c_int, actual: c_int) -> Option<Result<usize, TransferError>> {
    let n = usize::try_from(actual).unwrap_or(0);
    Some(match status {
        c::LIBUSB_TRANSFER_COMPLETED => Ok(n),
        // A timed-out transfer may still have received part of its buffer.
        c::LIBUSB_TRANSFER_TIMED_OUT if n > 0 => Ok(n),
        c::LIBUSB_TRANSFER_TIMED_OUT => Err(TransferError::Timeout),
        c::LIBUSB_TRANSFER_CANCELLED => return None,
        c::LIBUSB_TRANSFER_STALL => Err(TransferError::Stall),
        c::LIBUSB_TRANSFER_NO_DEVICE => Err(TransferError::NoDevice),
        c::LIBUSB_TRANSFER_OVERFLOW => Err(TransferError::Overflow),
        _ => Err(TransferError::Io),
    })
}

/// Gives transfer `t` the next free buffer and submits it. On a refused submission the buffer
/// goes back and the error is recorded (the stream then ends).
fn submit(
    t: NonNull<ffi::libusb_transfer>,
    ctx: &TransferCtx,
    shared: &Shared,
    in_flight: &mut [Option<Slot>],
) {
    let mut slot = shared.producer.acquire();
    let buffer = slot.as_mut_ptr().unwrap_or(ctx.sink);
    in_flight[ctx.index] = Some(slot);
    #[expect(unsafe_code, reason = "submitting a libusb transfer")]
    // SAFETY: `t` was allocated by `libusb_alloc_transfer` and filled for this device, and is
    // not in flight (its callback has run, or it was never submitted), so it may be changed
    // and submitted. `buffer` is valid for `buffer_len` bytes until the transfer calls back:
    // an owned buffer lives in `in_flight` (moving the box does not move its bytes), a lent
    // region is guaranteed by `BulkStream::lend`'s contract until the stream has ended, and
    // the sink lives until every transfer is freed.
    let rc = unsafe {
        let raw = t.as_ptr();
        (*raw).buffer = buffer;
        (*raw).length = shared.buffer_len;
        ffi::libusb_submit_transfer(raw)
    };
    if rc != 0 {
        if let Some(slot) = in_flight[ctx.index].take() {
            shared.producer.release(slot);
        }
        shared.producer.fail(from_code(rc));
    }
}

/// libusb's completion callback of every stream transfer.
extern "system" fn on_complete(t: *mut ffi::libusb_transfer) {
    let Some(t) = NonNull::new(t) else {
        return;
    };
    #[expect(unsafe_code, reason = "reading a completed libusb transfer")]
    // SAFETY: libusb calls back with a transfer we submitted, which stays allocated until the
    // event thread frees it after the drain; during the callback libusb no longer uses it.
    // `user_data` is the `TransferCtx` boxed for it, alive as long as the transfer, and its
    // `shared` points to the `Shared` the event thread keeps alive until after the drain.
    let (status, actual, ctx, shared) = unsafe {
        let raw = t.as_ptr();
        let ctx = &*(*raw).user_data.cast::<TransferCtx>();
        ((*raw).status, (*raw).actual_length, ctx, &*ctx.shared)
    };
    let mut in_flight = shared.lock();
    let Some(slot) = in_flight[ctx.index].take() else {
        return;
    };
    match outcome(status, actual) {
        None => shared.producer.release(slot),
        Some(result) => {
            if shared.producer.complete(slot, result) {
                submit(t, ctx, shared, &mut in_flight);
            }
        }
    }
}

/// The event thread's body: submit, handle events until stopped or failed, cancel, drain,
/// free. Returns when no transfer is in flight.
pub(crate) fn run(
    producer: Producer,
    handle: &Arc<rusb::DeviceHandle<rusb::Context>>,
    config: StreamConfig,
) {
    let n = config.n_buffers;
    let Ok(buffer_len) = c_int::try_from(config.buffer_len) else {
        producer.fail(TransferError::Invalid);
        return;
    };
    let timeout_ms = u32::try_from(config.transfer_timeout.as_millis()).unwrap_or(u32::MAX);
    let shared = Box::new(Shared {
        producer,
        in_flight: Mutex::new((0..n).map(|_| None).collect()),
        buffer_len,
    });
    let mut sink = vec![0u8; config.buffer_len];
    let sink_ptr = sink.as_mut_ptr();
    let mut transfers: Vec<(NonNull<ffi::libusb_transfer>, Box<TransferCtx>)> =
        Vec::with_capacity(n);
    for index in 0..n {
        #[expect(unsafe_code, reason = "allocating a libusb transfer")]
        // SAFETY: plain allocation, no isochronous packets; null on failure (checked).
        let raw = unsafe { ffi::libusb_alloc_transfer(0) };
        let Some(t) = NonNull::new(raw) else {
            shared.producer.fail(TransferError::Io);
            break;
        };
        let ctx = Box::new(TransferCtx {
            shared: &raw const *shared,
            index,
            sink: sink_ptr,
        });
        #[expect(unsafe_code, reason = "filling a libusb transfer")]
        // SAFETY: `t` is a fresh transfer; the device handle outlives the stream (this thread
        // holds an `Arc` of it); `user_data` points to the boxed context, which is kept in
        // `transfers` beside the transfer until it is freed. The buffer is set at submission.
        unsafe {
            ffi::libusb_fill_bulk_transfer(
                t.as_ptr(),
                handle.as_raw(),
                config.endpoint,
                std::ptr::null_mut(),
                0,
                on_complete,
                (&raw const *ctx).cast_mut().cast::<c_void>(),
                timeout_ms,
            );
        }
        transfers.push((t, ctx));
    }
    {
        let mut in_flight = shared.lock();
        for (t, ctx) in &transfers {
            if shared.producer.has_failed() {
                break;
            }
            submit(*t, ctx, &shared, &mut in_flight);
        }
    }
    let mut cancelled = false;
    while shared.active() > 0 {
        if !cancelled && (shared.producer.should_stop() || shared.producer.has_failed()) {
            for (t, _) in &transfers {
                #[expect(unsafe_code, reason = "cancelling a libusb transfer")]
                // SAFETY: `t` is allocated until after this loop; cancelling one that is not
                // in flight only returns LIBUSB_ERROR_NOT_FOUND.
                let _ = unsafe { ffi::libusb_cancel_transfer(t.as_ptr()) };
            }
            cancelled = true;
        }
        match handle.context().handle_events(Some(EVENT_WAIT)) {
            Ok(()) | Err(rusb::Error::Interrupted) => {}
            // libusb still completes every transfer (cancelled, or failed on a gone device);
            // keep handling until they have all called back.
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    for (t, _ctx) in transfers {
        #[expect(unsafe_code, reason = "freeing a libusb transfer")]
        // SAFETY: no transfer is in flight (every slot of `in_flight` is empty, so every
        // submission has called back), so libusb holds no reference to any of them.
        unsafe {
            ffi::libusb_free_transfer(t.as_ptr())
        };
    }
    drop(sink);
    // Dropping `shared` drops the producer: the ring is marked ended and the consumer woken.
    drop(shared);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_map_to_results() {
        assert_eq!(outcome(c::LIBUSB_TRANSFER_COMPLETED, 512), Some(Ok(512)));
        assert_eq!(outcome(c::LIBUSB_TRANSFER_TIMED_OUT, 64), Some(Ok(64)));
        assert_eq!(
            outcome(c::LIBUSB_TRANSFER_TIMED_OUT, 0),
            Some(Err(TransferError::Timeout))
        );
        assert_eq!(outcome(c::LIBUSB_TRANSFER_CANCELLED, 0), None);
        assert_eq!(
            outcome(c::LIBUSB_TRANSFER_NO_DEVICE, 0),
            Some(Err(TransferError::NoDevice))
        );
        assert_eq!(
            outcome(c::LIBUSB_TRANSFER_STALL, 0),
            Some(Err(TransferError::Stall))
        );
        assert_eq!(
            outcome(c::LIBUSB_TRANSFER_ERROR, 0),
            Some(Err(TransferError::Io))
        );
        assert_eq!(
            from_code(c::LIBUSB_ERROR_NO_DEVICE),
            TransferError::NoDevice
        );
        assert_eq!(from_code(c::LIBUSB_ERROR_IO), TransferError::Io);
    }
}
