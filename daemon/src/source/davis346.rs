//! `davis346`: an iniVation DAVIS346 event camera through `panoptes-drivers`, on USB
//! ([`RusbTransport`](panoptes_usb::RusbTransport)) or, with `emulate = true`, on its device emulator
//! ([`EmulatedTransport`] over [`Davis346Emulator`]); everything above the transport is the
//! same code.
//!
//! Each step takes the bulk buffers the USB ring has filled (waiting at most [`WAIT`] for the
//! first, so shutdown is honoured), decodes them with the allocation-free word decoder straight
//! into preallocated staging buffers and publishes:
//! - `events`: packets cut by sensor time (windows of `packet_us`, aligned to its multiples),
//!   then by size (`max_packet_events`, and at most [`MAX_STAGED_EVENTS`]). A window is closed
//!   as soon as the device time passes its end; a closed window without events publishes an
//!   empty packet carrying the window end, so subscribers see time advance;
//! - `imu` and `triggers`: one packet per bulk buffer that holds any;
//! - `frames`: every APS frame as GRAY16 (the decoder's 10-bit ADC values normalised to 16 bits,
//!   `value << 6`), `t_us` = start of exposure, `t_end_us` = end of exposure.
//!
//! Losses are never silent: when the USB ring overflowed, the next events packet reports the
//! lost data words (an upper bound on the lost events) in `dropped_before` with
//! `flags::FIRST_AFTER_OVERFLOW`, and the next IMU, trigger and frame samples carry the flag.
//!
//! Unplugging: on USB a hotplug watch ([`panoptes_usb::DeviceWatcher`]) stops the stream when
//! the camera leaves and reopens it as soon as it is back (within [`super::REOPEN_WINDOW`],
//! otherwise the runtime restarts the node); without hotplug support, by polling.
//!
//! A camera that is missing when the source is built does not fail the daemon: the first step
//! reports the [`SourceError::Device`], and the runtime rebuilds the source with back-off until
//! the camera appears.

use std::ops::Range;
#[cfg(feature = "emulators")]
use std::sync::Arc;
use std::time::{Duration, Instant};

use panoptes_config::Davis346Config as Params;
#[cfg(feature = "emulators")]
use panoptes_drivers::cable::Cable;
#[cfg(feature = "emulators")]
use panoptes_drivers::davis346::Davis346Emulator;
use panoptes_drivers::davis346::{
    ApsFrame, Davis346, Davis346Config, Decoder, Timings, device_filter,
};
use panoptes_proto::{Event, ImuSample, Stream, Trigger, flags, pixel_format};
#[cfg(feature = "emulators")]
use panoptes_usb::EmulatedTransport;
use panoptes_usb::{BulkStream, StreamError, StreamStats, TransferError, Transport};

use super::{BuildSource, Outputs, ParamsError, Source, SourceContext, SourceError};
use crate::clock::ClockFit;
use crate::control::{self, SetError};
use crate::publish::{PublishError, StreamSpec};

/// Sensor width (DVS and APS).
pub const WIDTH: u16 = 346;
/// Sensor height.
pub const HEIGHT: u16 = 260;
/// Buffers in the USB ring (8 KiB each): an APS frame arrives as a burst of ~360 KB, and a
/// loaded host must not lose it.
const TRANSFERS: usize = 256;
/// Longest wait for the first buffer of a step.
pub const WAIT: Duration = Duration::from_millis(10);
/// Longest time one step keeps taking buffers that are already there.
const STEP_BUDGET: Duration = Duration::from_millis(20);
/// Largest staged (not yet published) events packet: bounds the preallocated staging buffer
/// whatever `max_packet_events` says.
pub const MAX_STAGED_EVENTS: usize = 1 << 20;
/// Staged IMU samples and triggers; a fuller buffer is published early.
const SIDE_CAPACITY: usize = 1024;
/// Allowance for the clock fit's error when bounding the device time of the words after a
/// loss (see [`Decoder::resync`]): wraps are 32.768 ms, so the placement stays right for data
/// up to ~24 ms older than its arrival suggests.
const RESYNC_SLACK_US: i64 = 8000;
/// Seed of the emulator's scene.
#[cfg(feature = "emulators")]
const EMULATOR_SEED: u64 = 346;

/// An opened, streaming camera; dropping it stops the stream in libcaer's order.
struct Device {
    camera: Davis346<Box<dyn Transport>>,
    stream: Option<BulkStream>,
}

impl Drop for Device {
    fn drop(&mut self) {
        if let Some(stream) = self.stream.take()
            && let Err(e) = self.camera.stop(stream)
            && !matches!(
                e,
                panoptes_drivers::davis346::DavisError::Config {
                    error: TransferError::NoDevice,
                    ..
                }
            )
        {
            tracing::warn!(error = %e, "davis346: stopping the camera failed");
        }
    }
}

impl std::fmt::Debug for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Device")
            .field("usb", &self.camera.info().usb)
            .field("streaming", &self.stream.is_some())
            .finish()
    }
}

/// The DAVIS346 source.
#[derive(Debug)]
pub struct Davis346Source {
    params: Params,
    device: Option<Device>,
    packer: Packer,
    /// The emulated cable (`emulate = true`), unplugged on `emulate_unplug_every_ms`.
    #[cfg(feature = "emulators")]
    cable: Option<Arc<Cable>>,
    /// Hotplug watch, departures and reopening (shared with the other USB camera sources).
    link: super::Reconnect,
}

/// Decoder and staging: everything between a bulk buffer and the loans.
#[derive(Debug)]
struct Packer {
    decoder: Option<Decoder>,
    packet_us: i64,
    max_packet: usize,
    dvs: bool,
    events: Vec<Event>,
    n_events: usize,
    /// Window index (`t.div_euclid(packet_us)`) of the staged events; `None` until the first
    /// event or after a loss (the time base restarts).
    window: Option<i64>,
    imu: Vec<ImuSample>,
    n_imu: usize,
    triggers: Vec<Trigger>,
    n_triggers: usize,
    /// `FIRST_AFTER_OVERFLOW` still to be set on the next IMU, trigger and frame samples.
    imu_flag: u32,
    trigger_flag: u32,
    frame_flag: u32,
    /// `StreamStats::overflow_bytes` already reported.
    overflow_bytes_seen: u64,
    /// The first publish error of this step (the rest of the buffer is still published).
    error: Option<PublishError>,
    /// Device time to host time, from (device time after a buffer's words, its arrival).
    clock: ClockFit,
    /// When the transfer of the buffer being decoded completed (`CLOCK_MONOTONIC` ns).
    arrival_ns: u64,
}

impl Davis346Source {
    /// Builds the source and opens the camera. A camera that cannot be opened is reported by
    /// the first [`Source::step`] (so the runtime retries with back-off), not here.
    pub fn new(params: &Params) -> Result<Self, SourceError> {
        let max_packet = (params.max_packet_events as usize).clamp(1, MAX_STAGED_EVENTS);
        #[cfg(not(feature = "emulators"))]
        if params.emulate {
            return Err(SourceError::NoEmulators { key: "emulate" });
        }
        #[cfg(feature = "emulators")]
        let cable = params.emulate.then(|| {
            Arc::new(if params.emulate_unplug_every_ms > 0 {
                Cable::scheduled(
                    Duration::from_millis(u64::from(params.emulate_unplug_every_ms)),
                    Duration::from_millis(u64::from(params.emulate_unplugged_ms)),
                )
            } else {
                Cable::new()
            })
        });
        let mut source = Davis346Source {
            params: params.clone(),
            device: None,
            #[cfg(feature = "emulators")]
            cable,
            link: super::Reconnect::new("davis346"),
            packer: Packer {
                decoder: None,
                packet_us: i64::from(params.packet_us.max(1)),
                max_packet,
                dvs: params.dvs,
                events: vec![Event::default(); max_packet],
                n_events: 0,
                window: None,
                imu: vec![ImuSample::default(); SIDE_CAPACITY],
                n_imu: 0,
                triggers: vec![Trigger::default(); SIDE_CAPACITY],
                n_triggers: 0,
                imu_flag: 0,
                trigger_flag: 0,
                frame_flag: 0,
                overflow_bytes_seen: 0,
                error: None,
                clock: ClockFit::default(),
                arrival_ns: 0,
            },
        };
        if !params.emulate {
            source.watch();
        }
        if let Err(e) = source.open() {
            tracing::warn!(error = %e, "davis346: camera not available yet");
        }
        Ok(source)
    }

    /// Whether the camera is open and streaming.
    #[must_use]
    pub fn is_streaming(&self) -> bool {
        self.device.as_ref().is_some_and(|d| d.stream.is_some())
    }

    /// Recoveries from unplugs so far.
    #[must_use]
    pub fn reconnects(&self) -> u64 {
        self.link.reconnects()
    }

    /// Starts the hotplug watch of a USB camera ([`super::Reconnect::watch`]).
    fn watch(&mut self) {
        let serial = (!self.params.serial.is_empty()).then_some(self.params.serial.as_str());
        self.link.watch(&device_filter(serial));
    }

    /// Reopens an unplugged camera without a node restart ([`super::Reconnect::reopen`]: on a
    /// hotplug arrival, or by polling without a watch); then the runtime is told.
    fn reconnect(&mut self, ctx: &SourceContext) -> Result<(), SourceError> {
        self.device = None;
        let emulated = self.params.emulate;
        // Lent to the reopen loop, so that `open` can borrow the source.
        let mut link = std::mem::take(&mut self.link);
        let reopened = link.reopen(
            ctx,
            emulated,
            || "davis346".to_owned(),
            || {
                let r = self.open();
                if r.is_err() {
                    self.device = None;
                }
                r
            },
        );
        self.link = link;
        reopened
    }

    /// The device emulator of `emulate = true`, on the source's cable.
    #[cfg(feature = "emulators")]
    fn emulated(
        &self,
        filter: &panoptes_usb::DeviceFilter,
        which: &str,
    ) -> Result<Box<dyn Transport>, SourceError> {
        let p = &self.params;
        let mut emulator = Davis346Emulator::new(p.emulate_rate_mev_s * 1e6, EMULATOR_SEED);
        if let Some(cable) = &self.cable {
            emulator = emulator.on_cable(Arc::clone(cable));
        }
        let t = EmulatedTransport::new(emulator);
        if !filter.matches(t.info()) {
            return Err(SourceError::WrongCamera {
                camera: which.to_owned(),
                found: format!(
                    "the emulated DAVIS346 {}",
                    t.info().serial.as_deref().unwrap_or("")
                ),
            });
        }
        Ok(Box::new(t))
    }

    /// Without the `emulators` feature there is no emulator ([`Davis346Source::new`] refuses
    /// `emulate = true` already).
    #[cfg(not(feature = "emulators"))]
    fn emulated(
        &self,
        _filter: &panoptes_usb::DeviceFilter,
        _which: &str,
    ) -> Result<Box<dyn Transport>, SourceError> {
        Err(SourceError::NoEmulators { key: "emulate" })
    }

    /// Opens, configures and starts the camera.
    fn open(&mut self) -> Result<(), SourceError> {
        let p = &self.params;
        let serial = (!p.serial.is_empty()).then_some(p.serial.as_str());
        let which = serial.map_or_else(|| "a DAVIS346".to_owned(), |s| format!("DAVIS346 {s}"));
        let filter = device_filter(serial);
        let (transport, timings): (Box<dyn Transport>, Timings) = if p.emulate {
            (self.emulated(&filter, &which)?, Timings::NONE)
        } else {
            let t = panoptes_usb::find(&filter).map_err(|source| SourceError::Open {
                camera: which.clone(),
                source,
            })?;
            (Box::new(t), Timings::LIBCAER)
        };
        let transport = panoptes_usb::trace::traced(transport);
        let dev = |e: panoptes_drivers::davis346::DavisError| SourceError::Driver {
            camera: which.clone(),
            unplugged: matches!(
                e,
                panoptes_drivers::davis346::DavisError::Config {
                    error: TransferError::NoDevice,
                    ..
                } | panoptes_drivers::davis346::DavisError::ResetEndpoint(TransferError::NoDevice)
            ),
            source: e.into(),
        };
        let mut camera = Davis346::open(transport).map_err(dev)?;
        let config = driver_config(p, timings)?;
        camera.configure(&config).map_err(dev)?;
        let decoder = camera.decoder();
        let (w, h) = (decoder.config().width(), decoder.config().height());
        if (w, h) != (WIDTH, HEIGHT) {
            return Err(SourceError::Device {
                camera: which,
                fault: super::DeviceFault::SensorSize {
                    width: u32::from(w),
                    height: u32::from(h),
                    want_width: u32::from(WIDTH),
                    want_height: u32::from(HEIGHT),
                },
            });
        }
        let stream = camera.start().map_err(dev)?;
        tracing::info!(
            serial = camera.info().usb.serial.as_deref().unwrap_or(""),
            emulated = p.emulate,
            logic = camera.info().logic_version,
            "davis346 streaming"
        );
        self.packer.reset(decoder, stream.stats());
        self.link.started();
        self.device = Some(Device {
            camera,
            stream: Some(stream),
        });
        Ok(())
    }
}

impl Packer {
    fn reset(&mut self, decoder: Decoder, stats: StreamStats) {
        self.decoder = Some(decoder);
        self.n_events = 0;
        self.n_imu = 0;
        self.n_triggers = 0;
        self.window = None;
        self.overflow_bytes_seen = stats.overflow_bytes;
        // A new stream restarts the device's time base.
        self.clock.reset();
    }

    fn keep(&mut self, r: Result<(), PublishError>) {
        if let Err(e) = r
            && self.error.is_none()
        {
            self.error = Some(e);
        }
    }

    /// Decodes one bulk buffer and publishes what it completes.
    fn buffer(&mut self, bytes: &[u8], lost_buffers: u64, stats: StreamStats, out: &mut Outputs) {
        if lost_buffers > 0 {
            // Data is missing before this buffer: publish what came before the gap, report the
            // loss on the next packet of every stream, restart the time windows.
            self.flush_events(out);
            self.flush_side(out);
            let lost_bytes = stats
                .overflow_bytes
                .saturating_sub(self.overflow_bytes_seen);
            self.overflow_bytes_seen = stats.overflow_bytes;
            out.events()
                .note_dropped((lost_bytes / 2).max(lost_buffers));
            self.imu_flag = flags::FIRST_AFTER_OVERFLOW;
            self.trigger_flag = flags::FIRST_AFTER_OVERFLOW;
            self.frame_flag = flags::FIRST_AFTER_OVERFLOW;
            self.window = None;
            // The lost words held timestamp wraps: re-place the time base at the next
            // timestamp word, no later than the device time at this buffer's arrival.
            if let Some(d) = self.decoder.as_mut() {
                let t = d.time_us();
                let latest = self.clock.host_ns(t).map_or(t, |h| {
                    let since_us = (self.arrival_ns as i64).saturating_sub(h as i64) / 1000;
                    t.saturating_add(since_us.max(0) + RESYNC_SLACK_US)
                });
                d.resync(latest);
            }
        }
        let mut rest = bytes;
        while !rest.is_empty() {
            let Some(decoder) = self.decoder.as_mut() else {
                return;
            };
            let d = decoder.decode(
                rest,
                &mut self.events[self.n_events..],
                &mut self.imu[self.n_imu..],
                &mut self.triggers[self.n_triggers..],
            );
            // The newest event (else IMU sample) of the words had arrived with the buffer. Not
            // the decoder's time: a frame's end-of-exposure stamp may lie ahead of the events.
            let newest = match (d.events, d.imu) {
                (0, 0) => None,
                (0, k) => Some(self.imu[self.n_imu + k - 1].t_us),
                (k, _) => Some(self.events[self.n_events + k - 1].t),
            };
            if let Some(t) = newest {
                self.clock.update(t, self.arrival_ns);
            }
            rest = &rest[d.consumed..];
            self.n_imu += d.imu;
            self.n_triggers += d.triggers;
            if d.frames > 0 {
                self.send_frame(out);
            }
            self.route(d.events, out);
            if self.n_events == self.events.len() {
                // Size cut.
                self.flush_events(out);
            }
            if self.n_imu == self.imu.len() || self.n_triggers == self.triggers.len() {
                self.flush_side(out);
            }
            if d.consumed == 0 && d.events == 0 && d.imu == 0 && d.triggers == 0 {
                break;
            }
        }
        // The device time passed the staged window's end: the window is complete.
        let now = self
            .decoder
            .as_ref()
            .map_or(i64::MIN, |d| d.time_us().div_euclid(self.packet_us));
        if let Some(cur) = self.window
            && now > cur
        {
            self.flush_events(out);
            self.window = Some(now);
        }
        self.flush_side(out);
    }

    /// Cuts the `added` events just decoded behind the staged ones at window boundaries.
    fn route(&mut self, added: usize, out: &mut Outputs) {
        let p = self.packet_us;
        let end = self.n_events + added;
        let mut base = 0;
        for i in self.n_events..end {
            let w = self.events[i].t.div_euclid(p);
            match self.window {
                None => self.window = Some(w),
                Some(cur) if cur != w => {
                    if i > base {
                        let r = self.send_events(base..i, cur, out);
                        self.keep(r);
                    }
                    base = i;
                    self.window = Some(w);
                }
                Some(_) => {}
            }
        }
        if base > 0 {
            self.events.copy_within(base..end, 0);
        }
        self.n_events = end - base;
    }

    /// Publishes the staged events (or, for a closed window without events, an empty packet
    /// at its end).
    fn flush_events(&mut self, out: &mut Outputs) {
        let Some(cur) = self.window else {
            return;
        };
        if self.n_events == 0 && !self.dvs {
            return;
        }
        let r = self.send_events(0..self.n_events, cur, out);
        self.keep(r);
        self.n_events = 0;
    }

    fn send_events(
        &mut self,
        range: Range<usize>,
        window: i64,
        out: &mut Outputs,
    ) -> Result<(), PublishError> {
        let src = &self.events[range];
        debug_assert!(src.len() <= self.max_packet);
        let mut loan = out.events().loan(src.len())?;
        loan.payload_mut().copy_from_slice(src);
        let (t_first, t_last) = match src {
            [] => {
                let t = (window + 1) * self.packet_us;
                (t, t)
            }
            [only] => (only.t, only.t),
            [first, .., last] => (first.t, last.t),
        };
        let hdr = loan.header_mut();
        hdr.t_first_us = t_first;
        hdr.t_last_us = t_last;
        hdr.t_host_ns = self.clock.map(t_first);
        hdr.arrival_ns = self.arrival_ns;
        hdr.width = u32::from(WIDTH);
        hdr.height = u32::from(HEIGHT);
        let sent = loan.send().map(drop);
        out.events().stats().clock.store(self.clock.state());
        sent
    }

    /// Publishes the staged IMU samples and triggers.
    fn flush_side(&mut self, out: &mut Outputs) {
        if self.n_imu > 0 {
            let r = send_side(
                out.imu(),
                &self.imu[..self.n_imu],
                |s| s.t_us,
                (&self.clock, self.arrival_ns),
                std::mem::take(&mut self.imu_flag),
            );
            self.keep(r);
            self.n_imu = 0;
        }
        if self.n_triggers > 0 {
            let r = send_side(
                out.triggers(),
                &self.triggers[..self.n_triggers],
                |t| t.t_us,
                (&self.clock, self.arrival_ns),
                std::mem::take(&mut self.trigger_flag),
            );
            self.keep(r);
            self.n_triggers = 0;
        }
    }

    fn send_frame(&mut self, out: &mut Outputs) {
        let flag = std::mem::take(&mut self.frame_flag);
        let Some(frame) = self.decoder.as_mut().and_then(Decoder::take_frame) else {
            return;
        };
        let r = send_frame(out, frame, (&self.clock, self.arrival_ns), flag);
        self.keep(r);
    }
}

fn send_side<T: crate::publish::Pod>(
    publisher: &mut crate::publish::StreamPublisher<T, panoptes_proto::EventPacketHeader>,
    src: &[T],
    time: impl Fn(&T) -> i64,
    (clock, arrival_ns): (&ClockFit, u64),
    flag: u32,
) -> Result<(), PublishError> {
    let mut loan = publisher.loan(src.len())?;
    loan.payload_mut().copy_from_slice(src);
    let hdr = loan.header_mut();
    hdr.t_first_us = src.first().map_or(0, &time);
    hdr.t_last_us = src.last().map_or(0, &time);
    hdr.t_host_ns = clock.host_ns(hdr.t_first_us).unwrap_or(0);
    hdr.arrival_ns = arrival_ns;
    hdr.width = u32::from(WIDTH);
    hdr.height = u32::from(HEIGHT);
    hdr.flags |= flag;
    loan.send().map(drop)
}

/// One APS frame as GRAY16 (little-endian), written straight into the loan.
fn send_frame(
    out: &mut Outputs,
    f: &ApsFrame,
    (clock, arrival_ns): (&ClockFit, u64),
    flag: u32,
) -> Result<(), PublishError> {
    let px = f.pixels();
    let mut loan = out.frames().loan(px.len() * 2)?;
    for (dst, v) in loan.payload_mut().chunks_exact_mut(2).zip(px) {
        dst.copy_from_slice(&v.to_le_bytes());
    }
    let hdr = loan.header_mut();
    hdr.t_us = f.t_start_exposure_us;
    hdr.t_end_us = f.t_end_exposure_us.max(f.t_start_exposure_us);
    hdr.exposure_us = u32::try_from(hdr.t_end_us - hdr.t_us).unwrap_or(u32::MAX);
    hdr.t_host_ns = clock.host_ns(hdr.t_us).unwrap_or(0);
    hdr.arrival_ns = arrival_ns;
    hdr.width = u32::from(f.width);
    hdr.height = u32::from(f.height);
    hdr.stride = u32::from(f.width) * 2;
    hdr.pixel_format = pixel_format::GRAY16;
    hdr.flags |= flag;
    loan.send().map(drop)
}

impl BuildSource for Params {
    fn build(&self, _base: Option<&std::path::Path>) -> Result<Box<dyn Source>, SourceError> {
        Ok(Box::new(Davis346Source::new(self)?))
    }
}

impl Source for Davis346Source {
    fn feeder_threads(&self) -> Vec<panoptes_client::sched::Tid> {
        super::stream_feeder(self.device.as_ref().and_then(|d| d.stream.as_ref()))
    }

    fn set(&mut self, key: &str, value: &str) -> Result<String, SetError> {
        self.apply_setting(key, value)
    }

    fn streams(&self) -> Vec<StreamSpec> {
        let spec = |stream, max_len| StreamSpec {
            stream,
            max_len,
            width: u32::from(WIDTH),
            height: u32::from(HEIGHT),
            pixel_format: if stream == Stream::Frames {
                pixel_format::GRAY16
            } else {
                0
            },
        };
        // Payloads grow by powers of two if a denser packet needs more.
        vec![
            spec(Stream::Events, 65_536.min(self.packer.max_packet as u64)),
            spec(Stream::Frames, u64::from(WIDTH) * u64::from(HEIGHT) * 2),
            spec(Stream::Imu, SIDE_CAPACITY as u64),
            spec(Stream::Triggers, SIDE_CAPACITY as u64),
        ]
    }

    fn step(&mut self, ctx: &SourceContext, out: &mut Outputs) -> Result<(), SourceError> {
        if ctx.stopping() {
            self.device = None;
            return Ok(());
        }
        if self.device.is_none() {
            self.open()?;
        }
        let Some(stream) = self.device.as_ref().and_then(|d| d.stream.as_ref()) else {
            return Err(SourceError::Device {
                camera: "davis346".to_owned(),
                fault: super::DeviceFault::NotStreaming,
            });
        };
        let budget = Instant::now() + STEP_BUDGET;
        let mut data = false;
        let mut gone = false;
        while !ctx.stopping() {
            if self.link.departed() {
                // The camera left (hotplug): reopen now, not on its transfer errors.
                gone = true;
                break;
            }
            match stream.next_buffer(WAIT) {
                Ok(Some(buf)) => {
                    data = true;
                    self.packer.arrival_ns = buf.arrival_ns();
                    let lost = buf.dropped_before();
                    self.packer.buffer(&buf, lost, stream.stats(), out);
                }
                Ok(None) => {
                    out.update_connections();
                    break;
                }
                Err(StreamError::Transfer(TransferError::NoDevice)) => {
                    gone = true;
                    break;
                }
                Err(e) => {
                    return Err(SourceError::Stream {
                        camera: "davis346".to_owned(),
                        source: e,
                    });
                }
            }
            if Instant::now() >= budget {
                break;
            }
        }
        if data || gone {
            ctx.beat();
        }
        if gone {
            tracing::warn!("davis346 unplugged; reopening");
            self.reconnect(ctx)?;
        }
        if ctx.stopping() {
            // Producers off, then the transfers (libcaer's order).
            self.device = None;
        }
        match self.packer.error.take() {
            Some(e) => Err(e.into()),
            None => Ok(()),
        }
    }
}

/// The driver configuration of `p`: libcaer's defaults with the configured producers,
/// exposure, frame interval and bias overrides.
fn driver_config(p: &Params, timings: Timings) -> Result<Davis346Config, ParamsError> {
    let mut config = Davis346Config {
        dvs: p.dvs,
        aps: p.aps,
        imu_accel: p.imu,
        imu_gyro: p.imu,
        imu_temp: p.imu,
        aps_exposure_us: p.exposure_us,
        aps_frame_interval_us: p.frame_interval_us,
        transfers: TRANSFERS,
        timings,
        ..Davis346Config::default()
    };
    for (name, [a, b]) in &p.biases {
        let bias = config
            .biases
            .get_mut(name)
            .ok_or_else(|| ParamsError::UnknownBias { name: name.clone() })?;
        *bias = bias
            .with_pair(*a, *b)
            .map_err(|source| ParamsError::BiasRange {
                name: name.clone(),
                source,
            })?;
    }
    Ok(config)
}

/// The keys `panoptes set` accepts for a `davis346` source besides `bias_<name>`.
const SETTABLE: [&str; 6] = [
    "bias_<name>",
    "dvs",
    "aps",
    "imu",
    "exposure_us",
    "frame_interval_us",
];

/// Two numbers, `a,b` or `[a, b]`.
fn parse_pair(key: &str, value: &str) -> Result<[u32; 2], SetError> {
    let v = value.trim().trim_start_matches('[').trim_end_matches(']');
    let parts: Result<Vec<u32>, _> = v.split(',').map(|p| p.trim().parse::<u32>()).collect();
    match parts.as_deref() {
        Ok([a, b]) => Ok([*a, *b]),
        _ => Err(SetError::bad(
            key,
            format!("`{value}`: expected two numbers, e.g. 5,255"),
        )),
    }
}

impl Davis346Source {
    /// `panoptes set`: changes one setting and writes to the camera only what it changes
    /// ([`Davis346::update`]); an unplugged camera gets it when reopened.
    fn apply_setting(&mut self, key: &str, value: &str) -> Result<String, SetError> {
        let mut next = self.params.clone();
        let bias = key
            .strip_prefix("bias_")
            .or_else(|| key.strip_prefix("biases."));
        if let Some(name) = bias {
            let pair = parse_pair(key, value)?;
            panoptes_config::check_davis346_bias(name, pair)
                .map_err(|e| SetError::bad(key, e.to_string()))?;
            next.biases.insert(name.to_owned(), pair);
        } else {
            match key {
                "dvs" => next.dvs = control::parse(key, value)?,
                "aps" => next.aps = control::parse(key, value)?,
                "imu" => next.imu = control::parse(key, value)?,
                "exposure_us" => {
                    let v: u32 = control::parse(key, value)?;
                    if !(1..=1_000_000).contains(&v) {
                        return Err(SetError::bad(key, format!("{v} is outside 1..=1000000")));
                    }
                    next.exposure_us = v;
                }
                "frame_interval_us" => {
                    let v: u32 = control::parse(key, value)?;
                    if !(1000..=10_000_000).contains(&v) {
                        return Err(SetError::bad(
                            key,
                            format!("{v} is outside 1000..=10000000"),
                        ));
                    }
                    next.frame_interval_us = v;
                }
                _ => return Err(SetError::unknown(key, &SETTABLE)),
            }
        }
        if next.aps && next.exposure_us >= next.frame_interval_us {
            return Err(SetError::bad(
                key,
                format!(
                    "exposure_us ({}) must stay shorter than frame_interval_us ({})",
                    next.exposure_us, next.frame_interval_us
                ),
            ));
        }
        if next == self.params {
            return Ok("unchanged (0 registers written)".to_owned());
        }
        let Some(d) = self.device.as_mut() else {
            self.params = next;
            self.packer.dvs = self.params.dvs;
            return Ok("stored; the camera is not open, it gets it when reopened".to_owned());
        };
        let config = driver_config(&next, d.camera.config().timings)
            .map_err(|e| SetError::bad(key, crate::runtime::error_chain(&e)))?;
        let written = d
            .camera
            .update(&config, d.stream.is_some())
            .map_err(|e| SetError::Device(format!("davis346: {e}")))?;
        self.params = next;
        self.packer.dvs = self.params.dvs;
        tracing::info!(key, value, registers = written, "davis346 setting changed");
        Ok(format!("{written} register(s) written"))
    }
}

// Every test runs the emulator.
#[cfg(all(test, feature = "emulators"))]
mod tests {
    #![allow(clippy::unwrap_used)]

    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;

    use panoptes_client::iceoryx2::prelude::SignalHandlingMode;
    use panoptes_client::{Imu, SubscribeOptions, ipc};
    use panoptes_config::{Config, SourceKind};

    use super::*;

    const CONFIG: &str = r#"
[[source]]
name = "davis"
kind = "davis346"
emulate = true
emulate_rate_mev_s = 1.0
packet_us = 2000
max_packet_events = 1500

[source.qos.events]
buffer = 1024
[source.qos.imu]
buffer = 1024
[source.qos.frames]
buffer = 16
"#;

    fn params(text: &str) -> Params {
        let config = Config::from_str(text, "davis.toml").unwrap();
        match &config.sources[0].kind {
            SourceKind::Davis346(p) => p.clone(),
            other => panic!("not a davis346 source: {other:?}"),
        }
    }

    #[test]
    fn a_missing_camera_is_a_device_error_at_the_first_step() {
        let p = params(
            "[[source]]\nname = \"d\"\nkind = \"davis346\"\nemulate = true\nserial = \"NOPE\"\n",
        );
        let mut src = Davis346Source::new(&p).unwrap();
        assert!(!src.is_streaming());
        let domain = format!("davis-missing{}", std::process::id());
        let iox = ipc::iceoryx_config_for(Some(&domain)).unwrap();
        let node =
            ipc::node_with_signals("davis-missing", &iox, SignalHandlingMode::Disabled).unwrap();
        let mut out = Outputs::create(&node, "d", &src.streams(), &Default::default()).unwrap();
        let ctx = SourceContext::new(Arc::new(AtomicBool::new(false)));
        let e = src.step(&ctx, &mut out).unwrap_err();
        assert_eq!(
            crate::runtime::error_chain(&e),
            "cannot open DAVIS346 NOPE: the camera found is the emulated DAVIS346 EMU00346"
        );
    }

    #[test]
    fn publishes_events_imu_and_frames_from_the_emulator() {
        // Every header carries the clock fit's host time of its sensor time (not in the
        // future) and the arrival of its USB buffer.
        let host_times = |t_host_ns: u64, arrival_ns: u64, what: &dyn std::fmt::Debug| {
            let now = crate::clock::monotonic_ns();
            assert!(
                arrival_ns > 0 && arrival_ns <= now,
                "arrival {arrival_ns}, now {now}: {what:?}"
            );
            assert!(
                t_host_ns > 0 && t_host_ns <= now + 5_000_000,
                "t_host {t_host_ns}, now {now}: {what:?}"
            );
        };
        let p = params(CONFIG);
        let config = Config::from_str(CONFIG, "davis.toml").unwrap();
        let qos = &config.sources[0].qos;
        let domain = format!("davis-unit{}", std::process::id());
        let iox = ipc::iceoryx_config_for(Some(&domain)).unwrap();
        let node =
            ipc::node_with_signals("davis-unit", &iox, SignalHandlingMode::Disabled).unwrap();
        let mut src = Davis346Source::new(&p).unwrap();
        assert!(src.is_streaming());
        let mut out = Outputs::create(&node, "davis", &src.streams(), qos).unwrap();
        let options = SubscribeOptions::default();
        let mut events =
            panoptes_client::subscribe_events(&node, "panoptes/davis/events", &options).unwrap();
        let mut imu =
            panoptes_client::subscribe::<Imu>(&node, "panoptes/davis/imu", &options).unwrap();
        let mut frames =
            panoptes_client::subscribe_frames(&node, "panoptes/davis/frames", &options).unwrap();
        let ctx = SourceContext::new(Arc::new(AtomicBool::new(false)));

        let (mut n_ev, mut n_imu, mut n_frames, mut packets) = (0u64, 0u64, 0u64, 0u64);
        let mut last_t = i64::MIN;
        let mut overflowed = false;
        let mut hist: Vec<(u64, i64, i64, u64)> = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(30);
        while (n_ev < 300_000 || n_imu < 100 || n_frames < 3) && Instant::now() < deadline {
            src.step(&ctx, &mut out).unwrap();
            while let Some(pk) = events.recv_timeout(Duration::ZERO).unwrap() {
                let h = *pk.header();
                let ev = pk.events();
                assert!(ev.len() <= 1500, "size cut");
                if h.flags & flags::FIRST_AFTER_OVERFLOW != 0 {
                    // A loaded machine may lose USB buffers: reported, and time restarts.
                    assert!(h.dropped_before > 0);
                    overflowed = true;
                    last_t = i64::MIN;
                }
                assert_eq!((h.width, h.height), (346, 260));
                host_times(h.t_host_ns, h.arrival_ns, &h);
                hist.push((h.seq, h.t_first_us, h.t_last_us, h.count));
                if hist.len() > 8 {
                    hist.remove(0);
                }
                if let (Some(a), Some(b)) = (ev.first(), ev.last()) {
                    assert_eq!((h.t_first_us, h.t_last_us), (a.t, b.t));
                    // One packet never spans two 2 ms windows.
                    assert_eq!(a.t.div_euclid(2000), b.t.div_euclid(2000));
                } else {
                    assert_eq!(h.t_first_us % 2000, 0);
                }
                for e in ev {
                    assert!(
                        e.t >= last_t,
                        "time order: {last_t} then {} in {h:?}; last packets (seq, t_first, t_last, count): {hist:?}",
                        e.t
                    );
                    assert!(e.x < 346 && e.y < 260 && e.p <= 1);
                    last_t = e.t;
                }
                n_ev += ev.len() as u64;
                packets += 1;
            }
            while let Some(s) = imu.recv_timeout(Duration::ZERO).unwrap() {
                host_times(s.header().t_host_ns, s.header().arrival_ns, s.header());
                for x in s.payload() {
                    if !overflowed {
                        assert_eq!(x.accel_g[1], -1.0);
                    }
                }
                n_imu += s.payload().len() as u64;
            }
            while let Some(f) = frames.recv_timeout(Duration::ZERO).unwrap() {
                let h = *f.header();
                assert_eq!((h.width, h.height, h.stride), (346, 260, 692));
                assert_eq!(h.pixel_format, pixel_format::GRAY16);
                host_times(h.t_host_ns, h.arrival_ns, &h);
                assert_eq!(h.exposure_us, 4000);
                assert_eq!(h.t_end_us - h.t_us, 4000);
                let d = f.data();
                assert_eq!(d.len(), 346 * 260 * 2);
                // The emulator's gradient: 10-bit column ramp, << 6.
                let px = |x: usize| u16::from_le_bytes([d[2 * x], d[2 * x + 1]]);
                assert_eq!(px(0), 0);
                assert_eq!(px(345), 1023 << 6);
                n_frames += 1;
            }
        }
        assert!(n_ev >= 300_000, "events {n_ev}");
        assert!(n_imu >= 100, "imu {n_imu}");
        assert!(n_frames >= 3, "frames {n_frames}");
        assert!(packets > n_ev / 1500, "packets {packets}");
        assert!(ctx.last_beat_ns() > 0);
        drop(src);
    }
}
