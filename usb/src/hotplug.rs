//! Watching for a device to arrive or leave: libusb hotplug (rusb's `HotplugBuilder`) where the
//! platform has it, otherwise a poll of the device list.
//!
//! A [`DeviceWatcher`] runs one thread (`usb-watch`) with its own libusb context. With hotplug
//! the thread handles that context's events (100 ms waits, interrupted on drop) and libusb
//! calls back on it for every matching arrival and departure; without hotplug it lists the
//! devices every [`POLL_INTERVAL`] and compares. Either way the outcome is the same counters
//! ([`arrivals`](DeviceWatcher::arrivals), [`departures`](DeviceWatcher::departures)) and a
//! wait ([`wait_arrival`](DeviceWatcher::wait_arrival)), so a source reopens its camera as soon
//! as it is plugged back in, and stops its stream when it leaves.
//!
//! Matching is by VID/PID (and bus position when the filter has one). Serial numbers cannot be
//! read inside a hotplug callback (libusb forbids synchronous requests there), so the serial
//! is checked by the open that follows an arrival.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rusb::UsbContext;

use crate::{DeviceFilter, OpenError, UsbStackError};

/// Period of the device-list poll when libusb has no hotplug support.
pub const POLL_INTERVAL: Duration = Duration::from_millis(250);
/// How long the hotplug thread waits in libusb before looking at its stop flag.
const EVENT_WAIT: Duration = Duration::from_millis(100);
/// Devices tracked at once (bus positions matching the filter).
const MAX_TRACKED: usize = 32;

/// How a [`DeviceWatcher`] learns of changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WatchMode {
    /// libusb hotplug callbacks.
    Hotplug,
    /// A poll of the device list every [`POLL_INTERVAL`].
    Poll,
}

/// Which matching devices are present, and how many came and went: the watcher's bookkeeping,
/// the same for hotplug callbacks and polls.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub(crate) struct Presence {
    present: Vec<(u8, u8)>,
    arrivals: u64,
    departures: u64,
}

impl Presence {
    fn with_capacity() -> Self {
        Self {
            present: Vec::with_capacity(MAX_TRACKED),
            ..Self::default()
        }
    }

    /// A matching device appeared at `(bus, address)`.
    pub(crate) fn arrived(&mut self, at: (u8, u8)) {
        if !self.present.contains(&at) {
            if self.present.len() < MAX_TRACKED {
                self.present.push(at);
            }
            self.arrivals += 1;
        }
    }

    /// The device at `(bus, address)` left.
    pub(crate) fn left(&mut self, at: (u8, u8)) {
        if let Some(i) = self.present.iter().position(|p| *p == at) {
            self.present.swap_remove(i);
            self.departures += 1;
        }
    }

    /// A poll saw exactly `now`: what is new arrived, what is missing left.
    pub(crate) fn sync(&mut self, now: &[(u8, u8)]) {
        let mut i = 0;
        while i < self.present.len() {
            let p = self.present[i];
            if now.contains(&p) {
                i += 1;
            } else {
                self.left(p);
            }
        }
        for &p in now {
            self.arrived(p);
        }
    }
}

#[derive(Debug)]
struct Shared {
    presence: Mutex<Presence>,
    changed: Condvar,
    stop: AtomicBool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Presence> {
        self.presence
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn update(&self, f: impl FnOnce(&mut Presence)) {
        f(&mut self.lock());
        self.changed.notify_all();
    }
}

fn position_matches(filter: &DeviceFilter, at: (u8, u8)) -> bool {
    filter.bus_address.is_none_or(|ba| ba == at)
}

fn matching(filter: &DeviceFilter, device: &rusb::Device<rusb::Context>) -> Option<(u8, u8)> {
    let desc = device.device_descriptor().ok()?;
    let at = (device.bus_number(), device.address());
    (desc.vendor_id() == filter.vendor_id
        && filter.product_ids.contains(&desc.product_id())
        && position_matches(filter, at))
    .then_some(at)
}

struct Callback {
    filter: DeviceFilter,
    shared: Arc<Shared>,
}

impl rusb::Hotplug<rusb::Context> for Callback {
    fn device_arrived(&mut self, device: rusb::Device<rusb::Context>) {
        if let Some(at) = matching(&self.filter, &device) {
            self.shared.update(|p| p.arrived(at));
        }
    }

    fn device_left(&mut self, device: rusb::Device<rusb::Context>) {
        // The descriptor may be gone with the device: a tracked position is enough.
        let at = (device.bus_number(), device.address());
        self.shared.update(|p| p.left(at));
    }
}

/// Watches for devices passing a filter to arrive and leave (see the module docs). Dropping it
/// stops its thread.
#[derive(Debug)]
pub struct DeviceWatcher {
    shared: Arc<Shared>,
    mode: WatchMode,
    context: rusb::Context,
    thread: Option<JoinHandle<()>>,
}

impl DeviceWatcher {
    /// Starts watching for devices passing `filter` (VID/PID and bus position; see the module
    /// docs about serials). Devices present at the start count as arrivals.
    ///
    /// # Errors
    /// [`OpenError::NoUsb`] on a machine without a usable USB stack (libusb cannot initialise
    /// or list devices), with libusb's reason.
    pub fn new(filter: &DeviceFilter) -> Result<Self, OpenError> {
        let context =
            rusb::Context::new().map_err(|e| OpenError::NoUsb(UsbStackError::Libusb(e)))?;
        let shared = Arc::new(Shared {
            presence: Mutex::new(Presence::with_capacity()),
            changed: Condvar::new(),
            stop: AtomicBool::new(false),
        });
        let spawn = |body: Box<dyn FnOnce() + Send>| {
            std::thread::Builder::new()
                .name("usb-watch".into())
                .spawn(body)
                .map_err(|e| OpenError::NoUsb(UsbStackError::Thread(e)))
        };
        let (mode, thread) = if rusb::has_hotplug() {
            let mut builder = rusb::HotplugBuilder::new();
            builder.vendor_id(filter.vendor_id).enumerate(true);
            if let [pid] = filter.product_ids[..] {
                builder.product_id(pid);
            }
            let registration = builder
                .register(
                    context.clone(),
                    Box::new(Callback {
                        filter: filter.clone(),
                        shared: Arc::clone(&shared),
                    }),
                )
                .map_err(|e| OpenError::NoUsb(UsbStackError::Hotplug(e)))?;
            let (ctx, sh) = (context.clone(), Arc::clone(&shared));
            let thread = spawn(Box::new(move || {
                let _registration = registration;
                while !sh.stop.load(Ordering::Acquire) {
                    if ctx.handle_events(Some(EVENT_WAIT)).is_err() {
                        std::thread::sleep(EVENT_WAIT);
                    }
                }
            }))?;
            (WatchMode::Hotplug, thread)
        } else {
            // Fail now, with the reason, if the device list cannot be read at all.
            context
                .devices()
                .map_err(|e| OpenError::NoUsb(UsbStackError::Libusb(e)))?;
            let (ctx, sh, filter) = (context.clone(), Arc::clone(&shared), filter.clone());
            let thread = spawn(Box::new(move || {
                let mut now = Vec::with_capacity(MAX_TRACKED);
                while !sh.stop.load(Ordering::Acquire) {
                    if let Ok(list) = ctx.devices() {
                        now.clear();
                        now.extend(list.iter().filter_map(|d| matching(&filter, &d)));
                        sh.update(|p| p.sync(&now));
                    }
                    let guard = sh.lock();
                    // Woken early by a stop.
                    let _ = sh.changed.wait_timeout_while(guard, POLL_INTERVAL, |_| {
                        !sh.stop.load(Ordering::Acquire)
                    });
                }
            }))?;
            (WatchMode::Poll, thread)
        };
        Ok(Self {
            shared,
            mode,
            context,
            thread: Some(thread),
        })
    }

    /// How changes are detected.
    #[must_use]
    pub fn mode(&self) -> WatchMode {
        self.mode
    }

    /// Matching devices that arrived so far (present at the start included).
    #[must_use]
    pub fn arrivals(&self) -> u64 {
        self.shared.lock().arrivals
    }

    /// Matching devices that left so far.
    #[must_use]
    pub fn departures(&self) -> u64 {
        self.shared.lock().departures
    }

    /// Whether a matching device is present now.
    #[must_use]
    pub fn present(&self) -> bool {
        !self.shared.lock().present.is_empty()
    }

    /// Waits until more than `seen` arrivals have happened or `timeout` passed; returns the
    /// arrival count.
    pub fn wait_arrival(&self, seen: u64, timeout: Duration) -> u64 {
        let deadline = Instant::now() + timeout;
        let mut p = self.shared.lock();
        while p.arrivals <= seen {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            p = self
                .shared
                .changed
                .wait_timeout(p, deadline - now)
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .0;
        }
        p.arrivals
    }
}

impl Drop for DeviceWatcher {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.shared.changed.notify_all();
        if self.mode == WatchMode::Hotplug {
            self.context.interrupt_handle_events();
        }
        if let Some(t) = self.thread.take() {
            // The thread only loops on the flag; a panic in it has nothing to report.
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presence_counts_arrivals_and_departures_once_each() {
        let mut p = Presence::with_capacity();
        p.arrived((1, 4));
        p.arrived((1, 4));
        assert_eq!((p.arrivals, p.departures), (1, 0));
        p.left((1, 9));
        assert_eq!(p.departures, 0);
        p.left((1, 4));
        assert_eq!((p.arrivals, p.departures), (1, 1));
        // Replugged: a new address.
        p.arrived((1, 5));
        assert_eq!((p.arrivals, p.present.clone()), (2, vec![(1, 5)]));
    }

    #[test]
    fn a_poll_diffs_the_device_list() {
        let mut p = Presence::with_capacity();
        p.sync(&[(1, 2), (2, 3)]);
        assert_eq!((p.arrivals, p.departures), (2, 0));
        p.sync(&[(2, 3)]);
        assert_eq!((p.arrivals, p.departures), (2, 1));
        p.sync(&[(2, 3), (1, 7)]);
        assert_eq!((p.arrivals, p.departures), (3, 1));
        p.sync(&[]);
        assert_eq!((p.arrivals, p.departures), (3, 3));
        assert!(p.present.is_empty());
    }

    /// This container has no USB: the watcher must say so, not crash or spin.
    #[test]
    fn without_usb_the_watcher_names_the_reason() {
        let filter = DeviceFilter {
            vendor_id: 0x04B4,
            product_ids: vec![0x00F4, 0x00F5],
            ..DeviceFilter::default()
        };
        match DeviceWatcher::new(&filter) {
            Err(e) => {
                assert!(!crate::RusbTransport::usb_available());
                let msg = e.to_string();
                assert!(
                    msg.starts_with("USB is not available on this machine: "),
                    "{msg}"
                );
            }
            Ok(w) => {
                // A machine with USB: nothing matching is expected to be plugged in.
                let seen = w.arrivals();
                let _ = w.wait_arrival(seen, Duration::from_millis(50));
                drop(w);
            }
        }
    }
}
