//! The USB layer of panoptes: the [`Transport`] trait every device driver talks to, and its
//! two implementations.
//!
//! - [`RusbTransport`]: a real device through rusb with a vendored libusb (no system libusb
//!   needed); discovery by VID/PID/serial/bus address with [`find`] and [`list_devices`].
//! - `EmulatedTransport` (cargo feature `emulators`, on by default): a `DeviceEmulator` (a
//!   software model of a device answering the same requests) behind the same trait, so a
//!   driver runs unchanged on either.
//!
//! Bulk-in data arrives through a [`BulkStream`]: a producer thread fills a ring of buffers;
//! a full ring overflows into a throw-away buffer, counted and flagged on the next delivered
//! buffer ([`StreamBuffer::first_after_overflow`]), never silent.
//!
//! ```
//! use std::time::Duration;
//! use panoptes_usb::{
//!     BulkIn, ControlSetup, DeviceEmulator, DeviceInfo, EmulatedTransport, StreamConfig,
//!     Transport, TransferError,
//! };
//!
//! /// A device that echoes its last control write and streams a counter.
//! #[derive(Debug, Default)]
//! struct Echo { last: [u8; 4], counter: u8 }
//!
//! impl DeviceEmulator for Echo {
//!     fn info(&self) -> DeviceInfo { DeviceInfo::emulated(0x1234, 0x5678, "ECHO1") }
//!     fn control_out(&mut self, _s: ControlSetup, data: &[u8]) -> Result<usize, TransferError> {
//!         self.last.copy_from_slice(&data[..4]);
//!         Ok(data.len())
//!     }
//!     fn control_in(&mut self, _s: ControlSetup, buf: &mut [u8]) -> Result<usize, TransferError> {
//!         buf[..4].copy_from_slice(&self.last);
//!         Ok(4)
//!     }
//!     fn bulk_in(&mut self, _endpoint: u8, buf: &mut [u8]) -> Result<BulkIn, TransferError> {
//!         self.counter = self.counter.wrapping_add(1);
//!         buf[0] = self.counter;
//!         Ok(BulkIn::Data(1))
//!     }
//! }
//!
//! let mut t = EmulatedTransport::new(Echo::default());
//! let timeout = Duration::from_secs(1);
//! t.control_out(0x40, 0xBF, 0, 0, &[1, 2, 3, 4], timeout).unwrap();
//! let mut back = [0u8; 4];
//! assert_eq!(t.control_in(0xC0, 0xBF, 0, 0, &mut back, timeout).unwrap(), 4);
//! assert_eq!(back, [1, 2, 3, 4]);
//!
//! let stream = t.start_stream(StreamConfig::new(0x82, 64, 4)).unwrap();
//! let buf = stream.next_buffer(timeout).unwrap().expect("a buffer within a second");
//! assert_eq!(buf.len(), 1);
//! ```

#[cfg(feature = "emulators")]
mod emulated;
mod hotplug;
pub mod iso;
mod rusb_async;
pub mod rusb_iso;
mod rusb_transport;
mod stream;
pub mod trace;

use std::time::Duration;

#[cfg(feature = "emulators")]
pub use emulated::{BulkIn, DeviceEmulator, EmulatedTransport};
pub use hotplug::{DeviceWatcher, POLL_INTERVAL, WatchMode};
pub use iso::{IsoConfig, IsoError, IsoIn, IsoStats, IsoStream, IsoTransfer};
pub use rusb_transport::{RusbTransport, find, list_devices};
pub use stream::{
    BulkStream, LendError, MAX_LENT, StreamBuffer, StreamConfig, StreamError, StreamStats,
    StreamStopper,
};
pub use trace::{RegisterOp, TracingTransport};

/// `bmRequestType` of a vendor request to the device, host to device.
pub const REQUEST_TYPE_VENDOR_OUT: u8 = 0x40;
/// `bmRequestType` of a vendor request to the device, device to host.
pub const REQUEST_TYPE_VENDOR_IN: u8 = 0xC0;

/// What identifies a USB device: its descriptor and where it sits on the bus.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct DeviceInfo {
    /// `idVendor`.
    pub vendor_id: u16,
    /// `idProduct`.
    pub product_id: u16,
    /// `bcdDevice` (iniVation firmware: the low byte is the firmware version).
    pub device_version: u16,
    /// Serial number string, when the device has one and it could be read.
    pub serial: Option<String>,
    /// Manufacturer string, when readable.
    pub manufacturer: Option<String>,
    /// Product string, when readable.
    pub product: Option<String>,
    /// Bus number.
    pub bus: u8,
    /// Device address on the bus.
    pub address: u8,
    /// Whether this is a device emulator rather than hardware.
    pub emulated: bool,
}

impl DeviceInfo {
    /// The info of an emulated device (bus 0, address 0).
    #[must_use]
    pub fn emulated(vendor_id: u16, product_id: u16, serial: &str) -> Self {
        Self {
            vendor_id,
            product_id,
            serial: Some(serial.to_owned()),
            emulated: true,
            ..Self::default()
        }
    }
}

/// Which devices to open: a VID/PID pair, optionally narrowed to a serial number and/or a bus
/// position.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct DeviceFilter {
    /// `idVendor` to match.
    pub vendor_id: u16,
    /// `idProduct` values to match (any of them).
    pub product_ids: Vec<u16>,
    /// Serial number to match exactly.
    pub serial: Option<String>,
    /// `(bus, address)` to match.
    pub bus_address: Option<(u8, u8)>,
}

impl DeviceFilter {
    /// Whether `info` passes the filter.
    #[must_use]
    pub fn matches(&self, info: &DeviceInfo) -> bool {
        info.vendor_id == self.vendor_id
            && self.product_ids.contains(&info.product_id)
            && self
                .serial
                .as_ref()
                .is_none_or(|s| info.serial.as_deref() == Some(s.as_str()))
            && self
                .bus_address
                .is_none_or(|ba| (info.bus, info.address) == ba)
    }
}

/// The setup packet of a control transfer (without `wLength`, which is the data length).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlSetup {
    /// `bmRequestType`.
    pub request_type: u8,
    /// `bRequest`.
    pub request: u8,
    /// `wValue`.
    pub value: u16,
    /// `wIndex`.
    pub index: u16,
}

/// Why one transfer failed. `Copy`, no strings: these happen on hot paths.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TransferError {
    /// Nothing completed within the timeout.
    #[error("transfer timed out")]
    Timeout,
    /// The device stalled the request (unsupported request, or an endpoint halt).
    #[error("the device stalled the request")]
    Stall,
    /// The device is gone (unplugged).
    #[error("the device is gone")]
    NoDevice,
    /// The device sent more data than the buffer could take.
    #[error("the device sent more data than requested")]
    Overflow,
    /// The endpoint or request is not valid for this device.
    #[error("invalid endpoint or request")]
    Invalid,
    /// Transport busy (a resource is held by another operation).
    #[error("the transport is busy")]
    Busy,
    /// Any other I/O error of the host stack.
    #[error("USB I/O error")]
    Io,
}

/// Why a device could not be opened or listed.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// No device matched the filter.
    #[error("no USB device {vendor_id:04x}:{product_ids:04x?} matched{}", serial.as_ref().map(|s| format!(" serial {s}")).unwrap_or_default())]
    NotFound {
        /// The filter's vendor id.
        vendor_id: u16,
        /// The filter's product ids.
        product_ids: Vec<u16>,
        /// The filter's serial, if any.
        serial: Option<String>,
    },
    /// The host has no usable USB stack (no bus, libusb could not initialise).
    #[error("USB is not available on this machine: {0}")]
    NoUsb(UsbStackError),
    /// The device matched but could not be opened or claimed (permissions, in use).
    #[error("USB device {bus:03}:{address:03} could not be opened: {reason}")]
    Access {
        /// Bus number.
        bus: u8,
        /// Address.
        address: u8,
        /// libusb's reason.
        reason: rusb::Error,
    },
}

/// What failed of the host's USB stack ([`OpenError::NoUsb`]).
#[derive(Debug, thiserror::Error)]
pub enum UsbStackError {
    /// libusb could not initialise or list the devices.
    #[error("{0}")]
    Libusb(rusb::Error),
    /// libusb could not register the hotplug callback.
    #[error("hotplug registration: {0}")]
    Hotplug(rusb::Error),
    /// The hotplug watch's thread could not be started.
    #[error("the watcher thread: {0}")]
    Thread(std::io::Error),
}

/// What every driver talks to: one opened USB device (interface 0 claimed).
///
/// Implementations: [`RusbTransport`] (hardware) and, with the `emulators` feature,
/// `EmulatedTransport` (a `DeviceEmulator`). Driver code is written once against this trait.
pub trait Transport: Send {
    /// The device's descriptor and bus position.
    fn info(&self) -> &DeviceInfo;

    /// A control transfer from the device into `buf`; returns the bytes received.
    ///
    /// # Errors
    /// The [`TransferError`] of the failed transfer.
    fn control_in(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, TransferError>;

    /// A control transfer of `data` to the device; returns the bytes sent.
    ///
    /// # Errors
    /// The [`TransferError`] of the failed transfer.
    fn control_out(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, TransferError>;

    /// A bulk transfer of `data` to OUT `endpoint`; returns the bytes sent.
    ///
    /// # Errors
    /// The [`TransferError`] of the failed transfer.
    fn bulk_out(
        &mut self,
        endpoint: u8,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, TransferError>;

    /// One bulk transfer from IN `endpoint` into `buf`; returns the bytes received.
    ///
    /// # Errors
    /// The [`TransferError`] of the failed transfer.
    fn bulk_in(
        &mut self,
        endpoint: u8,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, TransferError>;

    /// Clears a halt on `endpoint` (libcaer resets the data endpoint this way before
    /// streaming).
    ///
    /// # Errors
    /// The [`TransferError`] of the failed request.
    fn clear_halt(&mut self, endpoint: u8) -> Result<(), TransferError>;

    /// Starts a bulk-in stream: `config.n_buffers` transfers in flight, into a ring of twice
    /// as many buffers.
    ///
    /// # Errors
    /// [`StreamError::InvalidConfig`], [`StreamError::Spawn`].
    fn start_stream(&mut self, config: StreamConfig) -> Result<BulkStream, StreamError>;
    /// Claims a further interface (interface 0 is claimed at open), detaching a kernel driver
    /// where the platform allows: a UVC camera streams on interface 1. Released on drop.
    ///
    /// # Errors
    /// [`TransferError::Invalid`] from transports without interfaces (the default),
    /// [`TransferError::Busy`] when another driver holds it.
    fn claim_interface(&mut self, interface: u8) -> Result<(), TransferError> {
        let _ = interface;
        Err(TransferError::Invalid)
    }

    /// Selects alternate setting `alt` of a claimed `interface` (`SET_INTERFACE`).
    ///
    /// # Errors
    /// [`TransferError::Invalid`] from transports without interfaces (the default), others
    /// from the device.
    fn set_alternate_setting(&mut self, interface: u8, alt: u8) -> Result<(), TransferError> {
        let _ = (interface, alt);
        Err(TransferError::Invalid)
    }

    /// Starts an isochronous IN stream (see [`iso`]); select the alternate setting with the
    /// bandwidth first ([`set_alternate_setting`](Self::set_alternate_setting)).
    ///
    /// # Errors
    /// [`IsoError::Unsupported`] from transports without isochronous streaming (the
    /// default), [`IsoError::InvalidConfig`], [`IsoError::Spawn`].
    fn start_iso_stream(&mut self, config: IsoConfig) -> Result<IsoStream, IsoError> {
        let _ = config;
        Err(IsoError::Unsupported)
    }

    /// A register operation a driver decoded from its transfers (the EVK4's register reads
    /// and writes): written to the USB trace by [`TracingTransport`] (`PANOPTES_USB_TRACE`,
    /// see [`trace`]); nothing by default.
    fn trace_register(&mut self, op: RegisterOp, address: u32, value: u32) {
        let _ = (op, address, value);
    }
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn info(&self) -> &DeviceInfo {
        (**self).info()
    }
    fn control_in(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, TransferError> {
        (**self).control_in(request_type, request, value, index, buf, timeout)
    }
    fn control_out(
        &mut self,
        request_type: u8,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, TransferError> {
        (**self).control_out(request_type, request, value, index, data, timeout)
    }
    fn bulk_out(
        &mut self,
        endpoint: u8,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, TransferError> {
        (**self).bulk_out(endpoint, data, timeout)
    }
    fn bulk_in(
        &mut self,
        endpoint: u8,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, TransferError> {
        (**self).bulk_in(endpoint, buf, timeout)
    }
    fn clear_halt(&mut self, endpoint: u8) -> Result<(), TransferError> {
        (**self).clear_halt(endpoint)
    }
    fn start_stream(&mut self, config: StreamConfig) -> Result<BulkStream, StreamError> {
        (**self).start_stream(config)
    }
    fn claim_interface(&mut self, interface: u8) -> Result<(), TransferError> {
        (**self).claim_interface(interface)
    }
    fn set_alternate_setting(&mut self, interface: u8, alt: u8) -> Result<(), TransferError> {
        (**self).set_alternate_setting(interface, alt)
    }
    fn start_iso_stream(&mut self, config: IsoConfig) -> Result<IsoStream, IsoError> {
        (**self).start_iso_stream(config)
    }
    fn trace_register(&mut self, op: RegisterOp, address: u32, value: u32) {
        (**self).trace_register(op, address, value);
    }
}
