//! [`Transport`] over rusb (libusb, vendored: no system library needed).
//!
//! Streaming: asynchronous bulk transfers, `n_buffers` in flight, completed and resubmitted on
//! one libusb event thread per stream (`usb-BBB-AAA`; see [`crate::rusb_async`] for the thread
//! model, the cancel-and-drain on stop, and unplug reporting).

use std::sync::Arc;
use std::time::Duration;

use rusb::UsbContext;

use crate::stream::BulkStream;
use crate::{
    DeviceFilter, DeviceInfo, OpenError, StreamConfig, StreamError, TransferError, Transport,
    UsbStackError,
};

/// String descriptors are read with this timeout.
const STRING_TIMEOUT: Duration = Duration::from_millis(200);

fn map_error(e: rusb::Error) -> TransferError {
    match e {
        rusb::Error::Timeout => TransferError::Timeout,
        rusb::Error::Pipe => TransferError::Stall,
        rusb::Error::NoDevice | rusb::Error::NotFound => TransferError::NoDevice,
        rusb::Error::Overflow => TransferError::Overflow,
        rusb::Error::InvalidParam | rusb::Error::NotSupported => TransferError::Invalid,
        rusb::Error::Busy => TransferError::Busy,
        _ => TransferError::Io,
    }
}

/// `bcdDevice` as the raw 16-bit BCD value (rusb decodes it into a `Version`).
fn raw_bcd(v: rusb::Version) -> u16 {
    let major = u16::from(v.major());
    let hi = ((major / 10) << 4) | (major % 10);
    let lo = (u16::from(v.minor()) << 4) | u16::from(v.sub_minor());
    (hi << 8) | lo
}

fn context() -> Result<rusb::Context, OpenError> {
    rusb::Context::new().map_err(|e| OpenError::NoUsb(UsbStackError::Libusb(e)))
}

fn describe(
    device: &rusb::Device<rusb::Context>,
    desc: &rusb::DeviceDescriptor,
    handle: Option<&rusb::DeviceHandle<rusb::Context>>,
) -> DeviceInfo {
    let mut info = DeviceInfo {
        vendor_id: desc.vendor_id(),
        product_id: desc.product_id(),
        device_version: raw_bcd(desc.device_version()),
        bus: device.bus_number(),
        address: device.address(),
        ..DeviceInfo::default()
    };
    if let Some(h) = handle {
        let trace = crate::trace::global();
        let trace = trace.as_deref();
        let mut buf = [0u8; 255];
        let who = info.clone();
        // String descriptor 0: the language ids, 16-bit each after the 2-byte header.
        let lang = string_descriptor(h, &who, trace, 0, 0, &mut buf)
            .filter(|d| d.len() >= 2)
            .map(|d| u16::from_le_bytes([d[0], d[1]]));
        if let Some(lang) = lang {
            let mut read = |index: Option<u8>| {
                let d = string_descriptor(h, &who, trace, index?, lang, &mut buf)?;
                let units: Vec<u16> = d
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect();
                String::from_utf16(&units).ok()
            };
            info.serial = read(desc.serial_number_string_index());
            info.manufacturer = read(desc.manufacturer_string_index());
            info.product = read(desc.product_string_index());
        }
    }
    info
}

/// The body (after `bLength` and `bDescriptorType`) of string descriptor `index` in language
/// `lang`: GET_DESCRIPTOR as libusb's `libusb_get_string_descriptor` sends it, traced
/// (`PANOPTES_USB_TRACE`) like every other control transfer.
fn string_descriptor<'b>(
    h: &rusb::DeviceHandle<rusb::Context>,
    info: &DeviceInfo,
    trace: Option<&crate::trace::TraceWriter>,
    index: u8,
    lang: u16,
    buf: &'b mut [u8; 255],
) -> Option<&'b [u8]> {
    let setup = crate::ControlSetup {
        request_type: 0x80,
        request: rusb::constants::LIBUSB_REQUEST_GET_DESCRIPTOR,
        value: (u16::from(rusb::constants::LIBUSB_DT_STRING) << 8) | u16::from(index),
        index: lang,
    };
    let r = h
        .read_control(
            setup.request_type,
            setup.request,
            setup.value,
            setup.index,
            buf,
            STRING_TIMEOUT,
        )
        .map_err(map_error);
    if let Some(t) = trace {
        t.op(
            info,
            &crate::trace::Op::control(setup, buf.len(), STRING_TIMEOUT, r, &buf[..]),
        );
    }
    let n = r.ok()?;
    let len = usize::from(*buf.first()?).min(n);
    (len >= 2 && buf[1] == rusb::constants::LIBUSB_DT_STRING).then(|| &buf[2..len])
}

/// Every USB device the host sees, with serial numbers where the device could be opened.
///
/// A machine without USB (no bus, or libusb unable to initialise, as in containers) gives an
/// empty list, not an error: "no devices" is the truthful answer there. Use
/// [`usb_available`](RusbTransport::usb_available) to tell the two apart.
#[must_use]
pub fn list_devices() -> Vec<DeviceInfo> {
    let Ok(ctx) = context() else {
        return Vec::new();
    };
    let Ok(devices) = ctx.devices() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for device in devices.iter() {
        let Ok(desc) = device.device_descriptor() else {
            continue;
        };
        let handle = device.open().ok();
        out.push(describe(&device, &desc, handle.as_ref()));
    }
    out
}

/// Opens the first device passing `filter` and claims interface 0 (configuration 1, as
/// libcaer's `usbDeviceOpen` does).
///
/// # Errors
/// [`OpenError::NoUsb`] without a USB stack, [`OpenError::NotFound`] when nothing matches,
/// [`OpenError::Access`] when the match cannot be opened or claimed.
pub fn find(filter: &DeviceFilter) -> Result<RusbTransport, OpenError> {
    let ctx = context()?;
    let devices = ctx
        .devices()
        .map_err(|e| OpenError::NoUsb(UsbStackError::Libusb(e)))?;
    let mut last_access = None;
    for device in devices.iter() {
        let Ok(desc) = device.device_descriptor() else {
            continue;
        };
        if desc.vendor_id() != filter.vendor_id || !filter.product_ids.contains(&desc.product_id())
        {
            continue;
        }
        let access = |reason: rusb::Error| OpenError::Access {
            bus: device.bus_number(),
            address: device.address(),
            reason,
        };
        let handle = match device.open() {
            Ok(h) => h,
            Err(e) => {
                last_access = Some(access(e));
                continue;
            }
        };
        let info = describe(&device, &desc, Some(&handle));
        if !filter.matches(&info) {
            continue;
        }
        // Not every platform supports detaching; a failure here surfaces at claim time.
        let _ = handle.set_auto_detach_kernel_driver(true);
        if handle.active_configuration().ok() != Some(1)
            && let Err(e) = handle.set_active_configuration(1)
        {
            last_access = Some(access(e));
            continue;
        }
        if let Err(e) = handle.claim_interface(0) {
            last_access = Some(access(e));
            continue;
        }
        return Ok(RusbTransport {
            handle: Arc::new(handle),
            info,
            extra_interfaces: Vec::new(),
        });
    }
    Err(last_access.unwrap_or_else(|| OpenError::NotFound {
        vendor_id: filter.vendor_id,
        product_ids: filter.product_ids.clone(),
        serial: filter.serial.clone(),
    }))
}

/// A real USB device through rusb, interface 0 claimed.
#[derive(Debug)]
pub struct RusbTransport {
    handle: Arc<rusb::DeviceHandle<rusb::Context>>,
    info: DeviceInfo,
    /// Interfaces claimed after open ([`Transport::claim_interface`]), released on drop.
    extra_interfaces: Vec<u8>,
}

impl RusbTransport {
    /// Whether libusb can initialise on this machine at all.
    #[must_use]
    pub fn usb_available() -> bool {
        context()
            .and_then(|c| {
                c.devices()
                    .map(|_| ())
                    .map_err(|e| OpenError::NoUsb(UsbStackError::Libusb(e)))
            })
            .is_ok()
    }
}

impl Drop for RusbTransport {
    fn drop(&mut self) {
        // Releasing fails only when the device is gone, which releases it anyway.
        for &i in &self.extra_interfaces {
            let _ = self.handle.release_interface(i);
        }
        let _ = self.handle.release_interface(0);
    }
}

impl Transport for RusbTransport {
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
        timeout: Duration,
    ) -> Result<usize, TransferError> {
        self.handle
            .read_control(request_type, request, value, index, buf, timeout)
            .map_err(map_error)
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
        self.handle
            .write_control(request_type, request, value, index, data, timeout)
            .map_err(map_error)
    }

    fn bulk_out(
        &mut self,
        endpoint: u8,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, TransferError> {
        self.handle
            .write_bulk(endpoint, data, timeout)
            .map_err(map_error)
    }

    fn bulk_in(
        &mut self,
        endpoint: u8,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, TransferError> {
        self.handle
            .read_bulk(endpoint, buf, timeout)
            .map_err(map_error)
    }

    fn clear_halt(&mut self, endpoint: u8) -> Result<(), TransferError> {
        self.handle.clear_halt(endpoint).map_err(map_error)
    }

    fn claim_interface(&mut self, interface: u8) -> Result<(), TransferError> {
        self.handle.claim_interface(interface).map_err(map_error)?;
        if !self.extra_interfaces.contains(&interface) {
            self.extra_interfaces.push(interface);
        }
        Ok(())
    }

    fn set_alternate_setting(&mut self, interface: u8, alt: u8) -> Result<(), TransferError> {
        self.handle
            .set_alternate_setting(interface, alt)
            .map_err(map_error)
    }

    fn start_stream(&mut self, config: StreamConfig) -> Result<BulkStream, StreamError> {
        let handle = Arc::clone(&self.handle);
        let name = format!("usb-{:03}-{:03}", self.info.bus, self.info.address);
        // A stop interrupts the event thread's `handle_events` at once.
        let context = self.handle.context().clone();
        let waker: Box<dyn Fn() + Send + Sync> =
            Box::new(move || context.interrupt_handle_events());
        BulkStream::spawn_with_waker(name, config, Some(waker), move |producer| {
            crate::rusb_async::run(producer, &handle, config);
        })
    }

    fn start_iso_stream(
        &mut self,
        config: crate::IsoConfig,
    ) -> Result<crate::IsoStream, crate::IsoError> {
        let name = format!("usb-{:03}-{:03}-iso", self.info.bus, self.info.address);
        crate::rusb_iso::start_iso_stream(Arc::clone(&self.handle), name, config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bcd_round_trips() {
        for raw in [0x0000u16, 0x0006, 0x0106, 0x1234, 0x9999] {
            assert_eq!(raw_bcd(rusb::Version::from_bcd(raw)), raw);
        }
    }

    /// This container has no USB bus: listing must answer "nothing", not fail or panic.
    #[test]
    fn listing_without_usb_is_empty_not_an_error() {
        let devices = list_devices();
        if !RusbTransport::usb_available() {
            assert!(devices.is_empty());
        }
        let filter = DeviceFilter {
            vendor_id: 0x152A,
            product_ids: vec![0x841A],
            ..DeviceFilter::default()
        };
        let err = find(&filter).expect_err("no DAVIS here");
        // In this container libusb_init itself fails (rusb: `Error::Other`): no /dev/bus/usb.
        if !RusbTransport::usb_available() {
            assert!(matches!(err, OpenError::NoUsb(_)), "{err}");
        }
        assert!(matches!(
            err,
            OpenError::NoUsb(_) | OpenError::NotFound { .. }
        ));
    }
}
