//! A device emulator behind the [`Transport`] trait.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::iso::{IsoConfig, IsoError, IsoIn, IsoStream};
use crate::stream::BulkStream;
use crate::{ControlSetup, DeviceInfo, StreamConfig, StreamError, TransferError, Transport};

/// The answer of an emulator to a bulk-in transfer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BulkIn {
    /// `n` bytes were written to the start of the buffer.
    Data(usize),
    /// No data yet; ask again after (at most) this long. The emulator is not locked while
    /// the transport waits, so control requests go through meanwhile.
    Pending(Duration),
}

/// A software model of a USB device: answers control requests, takes bulk-out data and
/// produces bulk-in data, as the device would.
///
/// Every method but [`info`](Self::info) has a default that stalls (what a device does with a
/// request it does not know), so an emulator implements what its device supports.
pub trait DeviceEmulator: Send + 'static {
    /// The descriptor the emulated device presents.
    fn info(&self) -> DeviceInfo;

    /// A control transfer to the host: fill `buf`, return the byte count.
    ///
    /// # Errors
    /// [`TransferError::Stall`] for unknown requests (default).
    fn control_in(&mut self, setup: ControlSetup, buf: &mut [u8]) -> Result<usize, TransferError> {
        let _ = (setup, buf);
        Err(TransferError::Stall)
    }

    /// A control transfer from the host carrying `data`.
    ///
    /// # Errors
    /// [`TransferError::Stall`] for unknown requests (default).
    fn control_out(&mut self, setup: ControlSetup, data: &[u8]) -> Result<usize, TransferError> {
        let _ = (setup, data);
        Err(TransferError::Stall)
    }

    /// Bulk-out data on `endpoint`.
    ///
    /// # Errors
    /// [`TransferError::Stall`] (default).
    fn bulk_out(&mut self, endpoint: u8, data: &[u8]) -> Result<usize, TransferError> {
        let _ = (endpoint, data);
        Err(TransferError::Stall)
    }

    /// Bulk-in data on `endpoint`: write into `buf` or say when to ask again.
    ///
    /// # Errors
    /// [`TransferError::Stall`] (default), [`TransferError::NoDevice`] for an unplugged
    /// device.
    fn bulk_in(&mut self, endpoint: u8, buf: &mut [u8]) -> Result<BulkIn, TransferError> {
        let _ = (endpoint, buf);
        Err(TransferError::Stall)
    }

    /// A clear-halt request on `endpoint`.
    ///
    /// # Errors
    /// None by default.
    fn clear_halt(&mut self, endpoint: u8) -> Result<(), TransferError> {
        let _ = endpoint;
        Ok(())
    }
    /// `SET_INTERFACE(interface, alt)` (also what claiming an interface ends in: alt 0).
    ///
    /// # Errors
    /// None by default (every interface and setting is accepted).
    fn set_interface(&mut self, interface: u8, alt: u8) -> Result<(), TransferError> {
        let _ = (interface, alt);
        Ok(())
    }

    /// One isochronous IN packet on `endpoint` (one per microframe while the host streams):
    /// write at most `packet.len()` bytes, or report the packet lost on the bus.
    ///
    /// # Errors
    /// [`TransferError::Stall`] (default: no isochronous endpoint), which ends the stream;
    /// [`TransferError::NoDevice`] for an unplugged device.
    fn iso_in(&mut self, endpoint: u8, packet: &mut [u8]) -> Result<IsoIn, TransferError> {
        let _ = (endpoint, packet);
        Err(TransferError::Stall)
    }
}

/// [`Transport`] over a [`DeviceEmulator`]. The emulator is shared (behind a mutex) between
/// the transport and its stream thread; [`emulator`](Self::emulator) gives tests access to its
/// state (recorded register writes and the like).
#[derive(Debug)]
pub struct EmulatedTransport<E: DeviceEmulator> {
    emulator: Arc<Mutex<E>>,
    info: DeviceInfo,
}

impl<E: DeviceEmulator> EmulatedTransport<E> {
    /// Wraps `emulator`.
    pub fn new(emulator: E) -> Self {
        let info = emulator.info();
        Self {
            emulator: Arc::new(Mutex::new(emulator)),
            info,
        }
    }

    /// Locks the emulator (for inspection and commands such as unplugging).
    pub fn emulator(&self) -> MutexGuard<'_, E> {
        lock(&self.emulator)
    }

    /// A second handle to the shared emulator.
    #[must_use]
    pub fn shared(&self) -> Arc<Mutex<E>> {
        Arc::clone(&self.emulator)
    }
}

fn lock<E>(m: &Mutex<E>) -> MutexGuard<'_, E> {
    // A panic inside the emulator poisons the lock; its state is still the best we have.
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Waits for bulk-in data from the emulator until `deadline`.
fn bulk_in_until<E: DeviceEmulator>(
    emulator: &Mutex<E>,
    endpoint: u8,
    buf: &mut [u8],
    deadline: Instant,
    stop: impl Fn() -> bool,
) -> Result<usize, TransferError> {
    loop {
        let answer = lock(emulator).bulk_in(endpoint, buf)?;
        match answer {
            BulkIn::Data(n) if n > buf.len() => return Err(TransferError::Overflow),
            BulkIn::Data(n) => return Ok(n),
            BulkIn::Pending(wait) => {
                let now = Instant::now();
                if now >= deadline || stop() {
                    return Err(TransferError::Timeout);
                }
                std::thread::sleep(wait.min(deadline - now).max(Duration::from_micros(50)));
            }
        }
    }
}

impl<E: DeviceEmulator> Transport for EmulatedTransport<E> {
    fn info(&self) -> &DeviceInfo {
        &self.info
    }

    fn control_in(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
        _timeout: Duration,
    ) -> Result<usize, TransferError> {
        let setup = ControlSetup {
            request_type,
            request,
            value,
            index,
        };
        let n = self.emulator().control_in(setup, buf)?;
        if n > buf.len() {
            return Err(TransferError::Overflow);
        }
        Ok(n)
    }

    fn control_out(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
        _timeout: Duration,
    ) -> Result<usize, TransferError> {
        let setup = ControlSetup {
            request_type,
            request,
            value,
            index,
        };
        self.emulator().control_out(setup, data)
    }

    fn bulk_out(
        &mut self,
        endpoint: u8,
        data: &[u8],
        _timeout: Duration,
    ) -> Result<usize, TransferError> {
        self.emulator().bulk_out(endpoint, data)
    }

    fn bulk_in(
        &mut self,
        endpoint: u8,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, TransferError> {
        bulk_in_until(
            &self.emulator,
            endpoint,
            buf,
            Instant::now() + timeout,
            || false,
        )
    }

    fn clear_halt(&mut self, endpoint: u8) -> Result<(), TransferError> {
        self.emulator().clear_halt(endpoint)
    }

    fn claim_interface(&mut self, interface: u8) -> Result<(), TransferError> {
        self.emulator().set_interface(interface, 0)
    }

    fn set_alternate_setting(&mut self, interface: u8, alt: u8) -> Result<(), TransferError> {
        self.emulator().set_interface(interface, alt)
    }

    fn start_iso_stream(&mut self, config: IsoConfig) -> Result<IsoStream, IsoError> {
        crate::iso::spawn_emulated(Arc::clone(&self.emulator), config)
    }

    fn start_stream(&mut self, config: StreamConfig) -> Result<BulkStream, StreamError> {
        let emulator = Arc::clone(&self.emulator);
        let name = format!("usb-emu-{:02x}", config.endpoint);
        BulkStream::spawn(name, config, move |mut producer| {
            let stop = producer.stop_handle();
            loop {
                let deadline = Instant::now() + config.transfer_timeout;
                let keep_going = producer.transfer(|buf| {
                    bulk_in_until(&emulator, config.endpoint, buf, deadline, || stop.is_set())
                });
                if !keep_going {
                    break;
                }
            }
        })
    }
}
