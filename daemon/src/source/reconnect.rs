//! Reconnecting USB cameras: one hotplug watch, departure check and reopen loop for every
//! USB camera source (DAVIS346, EVK4).
//!
//! A source keeps a [`Reconnect`]: [`Reconnect::watch`] starts the hotplug watch when the
//! source is built, [`Reconnect::departed`] tells its step that the camera left (so it stops
//! at once instead of on transfer errors), and [`Reconnect::reopen`] reopens the camera
//! within [`REOPEN_WINDOW`] (on the camera's arrival, or by polling without a watch), counts
//! the recovery, and turns a camera that does not come back into
//! [`SourceError::NotBack`], after which the runtime restarts the node with back-off.

use std::time::{Duration, Instant};

use super::{SourceContext, SourceError};

/// The reconnection state of one USB camera source.
#[derive(Debug, Default)]
pub struct Reconnect {
    /// The camera in logs (`davis346`, `evk4`).
    camera: &'static str,
    /// Hotplug watch of a USB camera (none for emulated cameras, or without USB hotplug).
    watcher: Option<panoptes_usb::DeviceWatcher>,
    /// The watcher's departures when the stream last (re)started.
    departures_seen: u64,
    /// Recoveries so far.
    reconnects: u64,
}

impl Reconnect {
    /// No watch yet; `camera` names the camera in the logs.
    #[must_use]
    pub fn new(camera: &'static str) -> Reconnect {
        Reconnect {
            camera,
            ..Reconnect::default()
        }
    }

    /// Starts the hotplug watch of the USB cameras matching `filter` ([`watch_usb`]).
    pub fn watch(&mut self, filter: &panoptes_usb::DeviceFilter) {
        self.watcher = watch_usb(self.camera, filter);
        self.started();
    }

    /// The stream (re)started: departures before now are old news.
    pub fn started(&mut self) {
        self.departures_seen = self.watcher.as_ref().map_or(0, |w| w.departures());
    }

    /// Whether the camera left since the stream started (hotplug departure).
    #[must_use]
    pub fn departed(&self) -> bool {
        self.watcher
            .as_ref()
            .is_some_and(|w| w.departures() > self.departures_seen)
    }

    /// Recoveries from unplugs so far.
    #[must_use]
    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }

    /// Reopens the camera with `open` (which must leave the source closed when it fails),
    /// within [`REOPEN_WINDOW`] ([`reopen_watched`]); on success counts and logs the
    /// recovery. `emulated` picks the emulator's quick polls; `describe` names the camera in
    /// the error.
    ///
    /// # Errors
    /// [`SourceError::NotBack`] with the last attempt's error.
    pub fn reopen(
        &mut self,
        ctx: &SourceContext,
        emulated: bool,
        describe: impl FnOnce() -> String,
        open: impl FnMut() -> Result<(), SourceError>,
    ) -> Result<(), SourceError> {
        let reopened = reopen_watched(ctx, emulated, self.watcher.as_ref(), open);
        // Count departures from now: the ones of this unplug are handled.
        self.started();
        match reopened {
            Ok(()) => {
                self.reconnects += 1;
                tracing::info!(reconnects = self.reconnects, "{} reconnected", self.camera);
                Ok(())
            }
            Err(last) => Err(SourceError::NotBack {
                camera: describe(),
                window: REOPEN_WINDOW,
                last: last.map(Box::new),
            }),
        }
    }
}

/// How long a USB camera source waits for an unplugged camera inside its step before the
/// runtime is told (which then restarts the node with back-off).
pub const REOPEN_WINDOW: Duration = Duration::from_secs(3);
/// Reopen attempts of an unplugged emulated camera.
pub const REOPEN_POLL_EMULATED: Duration = Duration::from_millis(2);
/// Reopen attempts of an unplugged USB camera.
pub const REOPEN_POLL_USB: Duration = Duration::from_millis(200);

/// Calls `open` every [`REOPEN_POLL_EMULATED`] (`emulated`) or [`REOPEN_POLL_USB`] until it
/// succeeds, for up to [`REOPEN_WINDOW`] and while the node is not stopping. The error is
/// the last attempt's (`None`: stopping before any attempt failed).
pub fn reopen(
    ctx: &SourceContext,
    emulated: bool,
    mut open: impl FnMut() -> Result<(), SourceError>,
) -> Result<(), Option<SourceError>> {
    let poll = if emulated {
        REOPEN_POLL_EMULATED
    } else {
        REOPEN_POLL_USB
    };
    let deadline = Instant::now() + REOPEN_WINDOW;
    let mut last = None;
    while !ctx.stopping() && Instant::now() < deadline {
        match open() {
            Ok(()) => return Ok(()),
            Err(e) => last = Some(e),
        }
        std::thread::sleep(poll);
    }
    Err(last)
}

/// The hotplug watch of a USB camera matching `filter` (`camera` names it in the logs); `None`
/// without USB (the open says so, and the runtime retries with back-off) or without hotplug
/// and device listing (an unplugged camera is then looked for by [`reopen`]'s polls).
pub fn watch_usb(
    camera: &str,
    filter: &panoptes_usb::DeviceFilter,
) -> Option<panoptes_usb::DeviceWatcher> {
    match panoptes_usb::DeviceWatcher::new(filter) {
        Ok(w) => {
            tracing::info!(mode = ?w.mode(), "{camera}: watching USB for the camera");
            Some(w)
        }
        Err(e @ panoptes_usb::OpenError::NoUsb(_)) => {
            tracing::debug!(error = %e, "{camera}: no USB hotplug watch");
            None
        }
        Err(e) => {
            tracing::warn!(
                error = %e,
                "{camera}: no USB hotplug watch; an unplugged camera is looked for by polling"
            );
            None
        }
    }
}

/// Longest wait for a hotplug arrival between two attempts of [`reopen_watched`] (a safety
/// net should an event be missed).
pub const REOPEN_WATCH_WAIT: Duration = Duration::from_secs(1);
/// After an arrival, attempts follow each other this quickly for [`REOPEN_AFTER_ARRIVAL`] (a
/// device that just appeared may need a moment before it can be opened: udev permissions).
pub const REOPEN_POLL_ARRIVED: Duration = Duration::from_millis(20);
/// See [`REOPEN_POLL_ARRIVED`].
pub const REOPEN_AFTER_ARRIVAL: Duration = Duration::from_millis(500);

/// [`reopen`] driven by a hotplug `watcher` (USB cameras): after a failed attempt it waits for
/// the camera's arrival and tries again at once, instead of polling (one attempt per
/// [`REOPEN_WATCH_WAIT`] at most without an arrival). Without a watcher, [`reopen`].
pub fn reopen_watched(
    ctx: &SourceContext,
    emulated: bool,
    watcher: Option<&panoptes_usb::DeviceWatcher>,
    mut open: impl FnMut() -> Result<(), SourceError>,
) -> Result<(), Option<SourceError>> {
    let Some(w) = watcher else {
        return reopen(ctx, emulated, open);
    };
    let deadline = Instant::now() + REOPEN_WINDOW;
    let mut last = None;
    let mut seen = w.arrivals();
    let mut quick_until = None::<Instant>;
    while !ctx.stopping() && Instant::now() < deadline {
        match open() {
            Ok(()) => return Ok(()),
            Err(e) => last = Some(e),
        }
        if quick_until.is_some_and(|t| Instant::now() < t) {
            std::thread::sleep(REOPEN_POLL_ARRIVED);
            continue;
        }
        // Wait for an arrival in short slices, so a stop is honoured.
        let until = (Instant::now() + REOPEN_WATCH_WAIT).min(deadline);
        while !ctx.stopping() {
            let now = Instant::now();
            if now >= until {
                break;
            }
            let n = w.wait_arrival(seen, (until - now).min(REOPEN_POLL_EMULATED * 25));
            if n > seen {
                seen = n;
                quick_until = Some(Instant::now() + REOPEN_AFTER_ARRIVAL);
                break;
            }
        }
    }
    Err(last)
}
