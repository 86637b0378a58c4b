//! `evk4`: a Prophesee EVK4 (IMX636) event camera through `panoptes-drivers`, on USB
//! ([`RusbTransport`](panoptes_usb::RusbTransport)) or, with `emulate = "<file.raw>"`, on its
//! device emulator serving that recording ([`EmulatedTransport`] over [`Evk4Emulator`]);
//! everything above the transport is the same code.
//!
//! Each step takes the bulk buffers the USB ring has filled (waiting at most [`WAIT`] for the
//! first, so shutdown is honoured) and, for each buffer:
//! - decodes it with `panoptes-codec`'s EVT 3.0 decoder in two passes, counting the events of a
//!   slice of at most `max_packet_events` events' worth of words, loaning an `events` sample of
//!   exactly that many events and decoding straight into it (no staging copy);
//! - publishes the buffer's words unchanged on `raw` (the header names EVT 3.0 and carries the
//!   first and last event time of the buffer, -1 when it has none). The USB transfers land
//!   straight in `raw` samples: the source holds up to `max_loaned - 1` of them in the raw
//!   publisher ([`hold`](crate::publish::StreamPublisher::hold)) and lends them to the stream
//!   ([`BulkStream::lend`]); a filled one is decoded in place and sent as it is, then a fresh
//!   one is lent in its place. A buffer that landed in the ring's own memory (no lent sample
//!   was free) is copied into a `raw` loan. The driver and transport code are the same on USB
//!   and on the emulator;
//! - publishes the EXT_TRIGGER edges it held on `triggers`.
//!
//! Losses are never silent: when the USB ring overflowed, the next events packet reports the
//! lost 16-bit words in `dropped_before` (the events they held are unknown) with
//! `flags::FIRST_AFTER_OVERFLOW`, the raw and trigger packets carry the flag, and decoding
//! restarts at the next TIME_HIGH word.
//!
//! Clocks: every header carries `arrival_ns`, when the USB transfer of its buffer completed
//! (stamped by the ring's producer), and `t_host_ns`, the host time of its first sensor time from the source's
//! [`ClockFit`], fed (last event time of each slice, the buffer's
//! arrival); the fit restarts with each stream and is shown in `panoptes status`.
//!
//! Unplugging: when the device goes away (`NoDevice`), the step reopens it by itself (every
//! [`REOPEN_POLL_EMULATED`](super::REOPEN_POLL_EMULATED) for the emulator,
//! [`REOPEN_POLL_USB`](super::REOPEN_POLL_USB) for USB) for up to
//! [`REOPEN_WINDOW`](super::REOPEN_WINDOW), without a daemon or node restart; each recovery is logged with its count
//! ("evk4 reconnected"). A camera that is missing when the source starts, or does not come back
//! within the window, is reported as a [`SourceError::Device`] naming what was looked for; the
//! runtime then rebuilds the source with back-off until it appears.

use std::path::{Path, PathBuf};
#[cfg(feature = "emulators")]
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use panoptes_codec::evt::Evt3Decoder;
use panoptes_config::Evk4Config as Params;
#[cfg(feature = "emulators")]
use panoptes_drivers::cable::Cable;
#[cfg(feature = "emulators")]
use panoptes_drivers::evk4::emulator::Recording;
use panoptes_drivers::evk4::{self, Erc, Evk4, Evk4Config, Evk4Error, Roi};
#[cfg(feature = "emulators")]
use panoptes_drivers::evk4::{Board, Evk4Emulator};
use panoptes_proto::{Event, Stream, Trigger, flags, raw_format};
#[cfg(feature = "emulators")]
use panoptes_usb::EmulatedTransport;
use panoptes_usb::{BulkStream, MAX_LENT, StreamError, StreamStats, TransferError, Transport};

use super::{BuildSource, Outputs, Source, SourceContext, SourceError};
use crate::clock::ClockFit;
use crate::control::{self, SetError};
use crate::publish::{PublishError, StreamSpec};

/// Sensor width.
pub const WIDTH: u16 = evk4::registers::WIDTH;
/// Sensor height.
pub const HEIGHT: u16 = evk4::registers::HEIGHT;
/// Longest wait for the first buffer of a step.
pub const WAIT: Duration = Duration::from_millis(10);
/// Longest time one step keeps taking buffers that are already there.
const STEP_BUDGET: Duration = Duration::from_millis(20);
/// Staged triggers; a buffer with more publishes them in several packets.
const TRIGGER_CAPACITY: usize = 4096;
/// Most CD events one EVT 3.0 word holds (VECT_12).
const MAX_EVENTS_PER_WORD: usize = 12;

/// An opened camera; dropping it stops the stream (OpenEB's stop sequence).
struct Device {
    camera: Evk4<Box<dyn Transport>>,
    stream: Option<BulkStream>,
}

impl Drop for Device {
    fn drop(&mut self) {
        if let Some(stream) = self.stream.take()
            && let Err(e) = self.camera.stop(stream)
            && !e.is_gone()
        {
            tracing::warn!(error = %e, "evk4: stopping the camera failed");
        }
    }
}

impl std::fmt::Debug for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Device")
            .field("serial", &self.camera.info().serial)
            .field("streaming", &self.stream.is_some())
            .finish()
    }
}

/// The EVK4 source.
#[derive(Debug)]
pub struct Evk4Source {
    params: Params,
    config: Evk4Config,
    /// The recording (emulated cameras), shared by the emulators of every replug.
    #[cfg(feature = "emulators")]
    recording: Option<Arc<Recording>>,
    /// Where the recording is (emulated cameras).
    recording_path: Option<PathBuf>,
    /// The emulated cable (emulated cameras).
    #[cfg(feature = "emulators")]
    cable: Option<Arc<Cable>>,
    device: Option<Device>,
    decoder: Evt3Decoder,
    triggers: Vec<Trigger>,
    /// Where a slice is decoded when no sample could be loaned (`slice_bytes / 2 * 12` events).
    scratch: Vec<Event>,
    /// Bytes of EVT 3.0 words per events packet at most (`max_packet_events / 12` words).
    slice_bytes: usize,
    overflow_bytes_seen: u64,
    /// Whether the camera streamed once (later failures to open are unplugs to recover from).
    ever_streamed: bool,
    /// Whether the last open or start failed because the device went away.
    lost: bool,
    /// A stream was started and has no `raw` samples lent to it yet.
    lend_pending: bool,
    /// The raw publisher's slot of the buffer being published, when it is a lent sample.
    lent: Option<usize>,
    /// Raw samples to keep lent to the stream (slots `0..lend_target`).
    lend_target: usize,
    /// A slot could not be lent again (no free sample): retried at the next step.
    lend_short: bool,
    /// Hotplug watch, departures and reopening (shared with the other USB camera sources).
    link: super::Reconnect,
    /// The first publish error of this step (the rest of the buffer is still published).
    error: Option<PublishError>,
    /// Sensor time to host time, from (last event time of a buffer, its arrival).
    clock: ClockFit,
    /// When the transfer of the buffer being published completed (`CLOCK_MONOTONIC` ns).
    arrival_ns: u64,
}

fn describe(serial: &str) -> String {
    if serial.is_empty() {
        "an EVK4".to_owned()
    } else {
        format!("EVK4 {serial}")
    }
}

impl Evk4Source {
    /// Builds the source: loads the recording of an emulated camera (an unreadable or wrong
    /// recording is a parameter error) and tries to open the camera (a camera that cannot be
    /// opened is reported by the first [`Source::step`], so the runtime retries with back-off).
    pub fn new(params: &Params, base: Option<&Path>) -> Result<Self, SourceError> {
        #[cfg(not(feature = "emulators"))]
        let recording_path: Option<PathBuf> = if params.emulate.is_empty() {
            let _ = base;
            None
        } else {
            return Err(SourceError::NoEmulators { key: "emulate" });
        };
        #[cfg(feature = "emulators")]
        let (recording, recording_path, cable) = if params.emulate.is_empty() {
            (None, None, None)
        } else {
            let p = Path::new(&params.emulate);
            let path = match base {
                Some(b) if p.is_relative() => b.join(p),
                _ => p.to_path_buf(),
            };
            let rec = Recording::load(&path)?;
            let cable = if params.emulate_unplug_every_ms > 0 {
                Cable::scheduled(
                    Duration::from_millis(u64::from(params.emulate_unplug_every_ms)),
                    Duration::from_millis(u64::from(params.emulate_unplugged_ms)),
                )
            } else {
                Cable::new()
            };
            (Some(Arc::new(rec)), Some(path), Some(Arc::new(cable)))
        };
        let mut bias_offsets = [0; 13];
        for (i, (_, v)) in params.biases().into_iter().enumerate() {
            bias_offsets[i] = v;
        }
        super::evk4_features::apply_bias_file(params, base, &mut bias_offsets)?;
        let roi = match params.roi[..] {
            [x, y, w, h] => Some(Roi {
                x: x as u16,
                y: y as u16,
                width: w as u16,
                height: h as u16,
            }),
            _ => None,
        };
        let erc = (params.erc_rate_mev_s > 0.0)
            .then(|| Erc::for_rate(params.erc_rate_mev_s * 1e6, params.erc_period_us as u16));
        let config = Evk4Config {
            bias_offsets,
            roi,
            erc,
            trigger_in: params.trigger_in,
            transfers: params.transfers as usize,
            transfer_len: params.transfer_kib as usize * 1024,
            delays: recording_path.is_none(),
            features: super::evk4_features::features(params),
        };
        let words = (params.max_packet_events as usize / MAX_EVENTS_PER_WORD).max(1);
        let mut source = Evk4Source {
            params: params.clone(),
            config,
            #[cfg(feature = "emulators")]
            recording,
            recording_path,
            #[cfg(feature = "emulators")]
            cable,
            device: None,
            decoder: Evt3Decoder::new(Some(panoptes_codec::Geometry {
                width: u32::from(WIDTH),
                height: u32::from(HEIGHT),
            })),
            triggers: Vec::with_capacity(TRIGGER_CAPACITY),
            scratch: vec![Event::default(); words * MAX_EVENTS_PER_WORD],
            slice_bytes: 2 * words,
            overflow_bytes_seen: 0,
            ever_streamed: false,
            lost: false,
            lend_pending: false,
            lent: None,
            lend_target: 0,
            lend_short: false,
            link: super::Reconnect::new("evk4"),
            error: None,
            clock: ClockFit::default(),
            arrival_ns: 0,
        };
        if source.recording_path.is_none() {
            source.watch();
        }
        if let Err(e) = source.open() {
            tracing::warn!(error = %e, "evk4: camera not available yet");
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

    /// The USB stream's counters (`None` while not streaming): `lent_buffers` of `buffers`
    /// landed straight in `raw` samples.
    #[must_use]
    pub fn usb_stats(&self) -> Option<StreamStats> {
        self.device
            .as_ref()
            .and_then(|d| d.stream.as_ref())
            .map(BulkStream::stats)
    }

    /// The driver configuration applied (or to apply when the camera reopens).
    #[must_use]
    pub fn driver_config(&self) -> &Evk4Config {
        &self.config
    }

    /// Register values read from the open camera through the driver (tests); 0 when not open.
    #[cfg(all(test, feature = "emulators"))]
    pub(crate) fn read_registers(&mut self, addresses: &[u32]) -> Vec<u32> {
        let Some(d) = self.device.as_mut() else {
            return vec![0; addresses.len()];
        };
        addresses
            .iter()
            .map(|&a| d.camera.read_register(a).unwrap_or(0))
            .collect()
    }

    /// The emulated cable (emulated cameras only), for tests that unplug on command.
    #[cfg(feature = "emulators")]
    #[must_use]
    pub fn cable(&self) -> Option<&Arc<Cable>> {
        self.cable.as_ref()
    }

    fn reset_decoder(&mut self) {
        self.decoder = Evt3Decoder::new(Some(panoptes_codec::Geometry {
            width: u32::from(WIDTH),
            height: u32::from(HEIGHT),
        }));
    }

    /// The device emulator serving the recording on the source's cable (emulated cameras).
    #[cfg(feature = "emulators")]
    fn emulator(&self) -> Option<Box<dyn Transport>> {
        let (rec, cable) = (self.recording.as_ref()?, self.cable.as_ref()?);
        // `emulate_board` (validated by the configuration).
        let board = match self.params.emulate_board.as_str() {
            "evk3-imx636" => Board::Evk3Imx636,
            "evk3-gen41" => Board::Evk3Gen41,
            "fx3" => Board::Fx3,
            "old-firmware" => Board::OldFirmware,
            "imx646" => Board::Imx646,
            _ => Board::Evk4,
        };
        let emulator = Evk4Emulator::on_cable(
            Arc::clone(rec),
            self.params.speed,
            self.params.repeat,
            Arc::clone(cable),
        )
        .with_board(board);
        let emulator = super::evk4_features::wire(emulator, &self.params);
        Some(Box::new(EmulatedTransport::new(emulator)))
    }

    /// Without the `emulators` feature there is none ([`Evk4Source::new`] refuses `emulate`).
    #[cfg(not(feature = "emulators"))]
    fn emulator(&self) -> Option<Box<dyn Transport>> {
        None
    }

    /// Opens and configures the camera (not started: see [`Self::start`]).
    fn open(&mut self) -> Result<(), SourceError> {
        let which = describe(&self.params.serial);
        let gone = |e: &Evk4Error| e.is_gone();
        let transport: Box<dyn Transport> = match self.emulator() {
            Some(t) => t,
            None => {
                let t = panoptes_usb::find(&evk4::device_filter()).map_err(|source| {
                    SourceError::Open {
                        camera: which.clone(),
                        source,
                    }
                })?;
                Box::new(t)
            }
        };
        let transport = panoptes_usb::trace::traced(transport);
        let lost = &mut self.lost;
        let mut dev = |e: Evk4Error| {
            *lost = gone(&e);
            SourceError::Driver {
                camera: which.clone(),
                unplugged: *lost,
                source: e.into(),
            }
        };
        let mut camera = Evk4::open(transport).map_err(&mut dev)?;
        let serial = camera.info().serial.clone();
        if !self.params.serial.is_empty() && !serial.eq_ignore_ascii_case(&self.params.serial) {
            return Err(SourceError::WrongCamera {
                camera: which,
                found: format!("EVK4 {serial}"),
            });
        }
        camera.configure(&self.config).map_err(&mut dev)?;
        tracing::info!(
            serial = %serial,
            device = %camera.info().device_name,
            emulated = self.recording_path.is_some(),
            recording = ?self.recording_path,
            "evk4 opened"
        );
        self.device = Some(Device {
            camera,
            stream: None,
        });
        Ok(())
    }

    /// Starts the opened camera's stream.
    fn start(&mut self) -> Result<(), SourceError> {
        let which = describe(&self.params.serial);
        let Some(d) = self.device.as_mut() else {
            return Err(SourceError::Device {
                camera: which,
                fault: super::DeviceFault::NotOpen,
            });
        };
        let lost = &mut self.lost;
        let stream = d.camera.start().map_err(|e| {
            *lost = e.is_gone();
            SourceError::Driver {
                camera: which.clone(),
                unplugged: *lost,
                source: e.into(),
            }
        })?;
        self.overflow_bytes_seen = stream.stats().overflow_bytes;
        d.stream = Some(stream);
        self.reset_decoder();
        self.ever_streamed = true;
        self.lend_pending = true;
        self.link.started();
        // The sensor's time base restarted with the stream.
        self.clock.reset();
        Ok(())
    }

    /// Opens and starts the camera unless it streams; waits (one [`WAIT`]) while the events
    /// service has fewer than `wait_subscribers` subscribers.
    fn ensure_streaming(
        &mut self,
        ctx: &SourceContext,
        out: &mut Outputs,
    ) -> Result<(), SourceError> {
        if self.is_streaming() {
            return Ok(());
        }
        if self.device.is_none() {
            self.open()?;
        }
        let want = u64::from(self.params.wait_subscribers);
        out.update_connections();
        let have = out.events().stats().subscribers.load(Ordering::Relaxed);
        if have < want {
            ctx.beat();
            out.sleep_until(ctx, Instant::now() + WAIT);
            return Ok(());
        }
        self.start()
    }

    /// Starts the hotplug watch of a USB camera ([`super::Reconnect::watch`]).
    fn watch(&mut self) {
        self.link.watch(&evk4::device_filter());
    }

    /// Lends `raw` samples to a freshly started stream: up to the raw publisher's
    /// `max_loaned - 1` (one loan stays free for buffers that must be copied) and at most the
    /// ring's transfer count. Samples held for an earlier stream are released first.
    fn lend_raw(&mut self, out: &mut Outputs) {
        let Some(stream) = self.device.as_ref().and_then(|d| d.stream.as_ref()) else {
            return;
        };
        let raw = out.raw();
        let stopper = stream.stopper();
        // Every release of a held sample (and dropping the publisher) stops this stream and
        // waits until it touches no memory first: the lent samples outlive their use.
        raw.set_hold_guard(Box::new(move || stopper.stop_and_wait()));
        self.lend_target = raw
            .max_loaned()
            .saturating_sub(1)
            .min(self.config.transfers)
            .min(MAX_LENT);
        self.lend_short = false;
        for slot in 0..self.lend_target {
            if !lend_sample(stream, out, slot, self.config.transfer_len) {
                self.lend_short = true;
                break;
            }
        }
    }

    /// Lends again the slots that could not be lent (subscribers held every sample then).
    fn lend_missing(&mut self, out: &mut Outputs) {
        let Some(stream) = self.device.as_ref().and_then(|d| d.stream.as_ref()) else {
            return;
        };
        self.lend_short = false;
        for slot in 0..self.lend_target {
            if !out.raw().is_held(slot) && !lend_sample(stream, out, slot, self.config.transfer_len)
            {
                self.lend_short = true;
                break;
            }
        }
    }

    /// Reopens an unplugged camera within [`REOPEN_WINDOW`].
    fn reconnect(&mut self, ctx: &SourceContext) -> Result<(), SourceError> {
        if let Some(mut d) = self.device.take() {
            // The handle is dead: nothing to stop on the device.
            if let Some(mut s) = d.stream.take() {
                s.stop();
            }
        }
        let emulated = self.recording_path.is_some();
        // Lent to the reopen loop, so that `open` and `start` can borrow the source.
        let mut link = std::mem::take(&mut self.link);
        let serial = self.params.serial.clone();
        let reopened = link.reopen(
            ctx,
            emulated,
            || describe(&serial),
            || {
                let r = self.open().and_then(|()| self.start());
                if r.is_err() {
                    self.device = None;
                }
                r
            },
        );
        self.link = link;
        reopened
    }

    fn keep(&mut self, r: Result<(), PublishError>) {
        if let Err(e) = r
            && self.error.is_none()
        {
            self.error = Some(e);
        }
    }

    /// Decodes and publishes one bulk buffer.
    fn buffer(&mut self, bytes: &[u8], lost_buffers: u64, stats: StreamStats, out: &mut Outputs) {
        let mut flag = 0;
        if lost_buffers > 0 {
            let lost_bytes = stats
                .overflow_bytes
                .saturating_sub(self.overflow_bytes_seen);
            self.overflow_bytes_seen = stats.overflow_bytes;
            out.events()
                .note_dropped((lost_bytes / 2).max(lost_buffers));
            flag = flags::FIRST_AFTER_OVERFLOW;
            // The time base is lost with the words: restart at the next TIME_HIGH.
            self.reset_decoder();
        }
        let (mut t_first, mut t_last) = (-1i64, -1i64);
        let mut rest = bytes;
        while !rest.is_empty() {
            let cut = rest.len().min(self.slice_bytes);
            let (slice, tail) = rest.split_at(cut);
            rest = tail;
            let n = self.decoder.count(slice);
            if n == 0 {
                // Time words only: advance the state.
                let r = self.decoder.decode(slice, &mut []);
                debug_assert!(r.is_ok());
            } else {
                let r = self.send_events(slice, n, out);
                if let Ok((a, b)) = r {
                    if t_first < 0 {
                        t_first = a;
                    }
                    t_last = b;
                }
                self.keep(r.map(drop));
            }
            self.flush_triggers(flag, out);
        }
        let host = (
            if t_first < 0 {
                0
            } else {
                self.clock.host_ns(t_first).unwrap_or(0)
            },
            self.arrival_ns,
        );
        let r = match self.lent.take() {
            // The words are already in the sample: send it in place.
            Some(slot) => send_lent(out, slot, bytes.len(), (t_first, t_last), host, flag),
            None => send_raw(out, bytes, (t_first, t_last), host, flag),
        };
        self.keep(r);
    }

    fn send_events(
        &mut self,
        slice: &[u8],
        n: usize,
        out: &mut Outputs,
    ) -> Result<(i64, i64), PublishError> {
        let mut loan = match out.events().loan(n) {
            Ok(l) => l,
            Err(e) => {
                // No sample: decode into the scratch to keep the decoder in step (the loss is
                // counted by the publisher).
                let _ = self.decoder.decode(slice, &mut self.scratch[..n]);
                return Err(e);
            }
        };
        let written = self.decoder.decode(slice, loan.payload_mut()).unwrap_or(0);
        debug_assert_eq!(written, n);
        let ev = loan.payload_mut();
        let (a, b) = (ev[0].t, ev[n - 1].t);
        // The buffer's newest event had arrived by `arrival_ns`.
        self.clock.update(b, self.arrival_ns);
        let hdr = loan.header_mut();
        hdr.t_first_us = a;
        hdr.t_last_us = b;
        hdr.t_host_ns = self.clock.map(a);
        hdr.arrival_ns = self.arrival_ns;
        hdr.width = u32::from(WIDTH);
        hdr.height = u32::from(HEIGHT);
        let sent = loan.send();
        out.events().stats().clock.store(self.clock.state());
        sent?;
        Ok((a, b))
    }

    fn flush_triggers(&mut self, flag: u32, out: &mut Outputs) {
        self.decoder.take_triggers(&mut self.triggers);
        if self.triggers.is_empty() {
            return;
        }
        let r = (|| {
            let mut loan = out.triggers().loan(self.triggers.len())?;
            loan.payload_mut().copy_from_slice(&self.triggers);
            let hdr = loan.header_mut();
            hdr.t_first_us = self.triggers[0].t_us;
            hdr.t_last_us = self.triggers[self.triggers.len() - 1].t_us;
            hdr.t_host_ns = self.clock.host_ns(hdr.t_first_us).unwrap_or(0);
            hdr.arrival_ns = self.arrival_ns;
            hdr.width = u32::from(WIDTH);
            hdr.height = u32::from(HEIGHT);
            hdr.flags |= flag;
            loan.send().map(drop)
        })();
        self.triggers.clear();
        self.keep(r);
    }
}

/// One buffer of EVT 3.0 words on `raw`.
fn send_raw(
    out: &mut Outputs,
    bytes: &[u8],
    (t_first, t_last): (i64, i64),
    (t_host_ns, arrival_ns): (u64, u64),
    flag: u32,
) -> Result<(), PublishError> {
    let mut loan = out.raw().loan(bytes.len())?;
    loan.payload_mut().copy_from_slice(bytes);
    let hdr = loan.header_mut();
    hdr.t_first_us = t_first;
    hdr.t_last_us = t_last;
    hdr.t_host_ns = t_host_ns;
    hdr.arrival_ns = arrival_ns;
    hdr.format = raw_format::EVT3;
    hdr.width = u32::from(WIDTH);
    hdr.height = u32::from(HEIGHT);
    hdr.flags |= flag;
    loan.send().map(drop)
}

/// Holds a `raw` sample of `len` bytes in `slot` of the raw publisher and lends it to
/// `stream`. `false` when no sample could be held or lent (the stream then fills its own
/// buffers, which are copied).
fn lend_sample(stream: &BulkStream, out: &mut Outputs, slot: usize, len: usize) -> bool {
    let Ok(ptr) = out.raw().hold(slot, len) else {
        return false;
    };
    #[expect(
        unsafe_code,
        reason = "lending a held shared-memory sample to the USB stream"
    )]
    // SAFETY: the sample stays held by the raw publisher, unwritten, until it is sent (only
    // once the stream handed it back filled: `send_lent`) or released; every release, and
    // dropping the publisher, first runs the guard `lend_raw` installed, which stops this
    // stream and waits until it touches no memory. `len` bytes were loaned.
    let lent = unsafe { stream.lend(ptr, len, slot as u64) };
    lent.is_ok()
}

/// The lent `raw` sample in `slot`, filled in place with `len` bytes of EVT 3.0 words, sent
/// as it is (the header as [`send_raw`] writes it).
fn send_lent(
    out: &mut Outputs,
    slot: usize,
    len: usize,
    (t_first, t_last): (i64, i64),
    (t_host_ns, arrival_ns): (u64, u64),
    flag: u32,
) -> Result<(), PublishError> {
    let Some(mut loan) = out.raw().send_held(slot, len) else {
        return Ok(());
    };
    let hdr = loan.header_mut();
    hdr.t_first_us = t_first;
    hdr.t_last_us = t_last;
    hdr.t_host_ns = t_host_ns;
    hdr.arrival_ns = arrival_ns;
    hdr.format = raw_format::EVT3;
    hdr.width = u32::from(WIDTH);
    hdr.height = u32::from(HEIGHT);
    hdr.flags |= flag;
    loan.send().map(drop)
}

impl BuildSource for Params {
    fn build(&self, base: Option<&Path>) -> Result<Box<dyn Source>, SourceError> {
        Ok(Box::new(Evk4Source::new(self, base)?))
    }
}

impl Source for Evk4Source {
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
            pixel_format: 0,
        };
        // Payloads grow by powers of two if a denser packet needs more.
        vec![
            spec(
                Stream::Events,
                65_536.min(u64::from(self.params.max_packet_events)),
            ),
            spec(Stream::Raw, self.config.transfer_len as u64),
            spec(Stream::Triggers, 1024),
        ]
    }

    fn step(&mut self, ctx: &SourceContext, out: &mut Outputs) -> Result<(), SourceError> {
        if ctx.stopping() {
            self.device = None;
            return Ok(());
        }
        if let Err(e) = self.ensure_streaming(ctx, out) {
            self.device = None;
            if !self.ever_streamed && !std::mem::take(&mut self.lost) {
                return Err(e);
            }
            // Unplugged while being opened or started: recover as from any unplug.
            tracing::warn!(error = %e, "evk4 lost while opening; reopening");
            self.reconnect(ctx)?;
        }
        if !self.is_streaming() {
            return Ok(());
        }
        if std::mem::take(&mut self.lend_pending) {
            self.lend_raw(out);
        } else if self.lend_short {
            self.lend_missing(out);
        }
        let budget = Instant::now() + STEP_BUDGET;
        let mut data = false;
        let mut gone = false;
        while !ctx.stopping() {
            if self.link.departed() {
                // The camera left (hotplug): stop the stream now, not on its transfer errors.
                gone = true;
                break;
            }
            let Some(stream) = self.device.as_mut().and_then(|d| d.stream.take()) else {
                break;
            };
            let r = match stream.next_buffer(WAIT) {
                Ok(Some(buf)) => {
                    data = true;
                    self.arrival_ns = buf.arrival_ns();
                    let lost = buf.dropped_before();
                    let lent = buf.lent_token().and_then(|t| usize::try_from(t).ok());
                    self.lent = lent;
                    self.buffer(&buf, lost, stream.stats(), out);
                    drop(buf);
                    // The sample went out; lend a fresh one in its place.
                    if let Some(slot) = lent
                        && !lend_sample(&stream, out, slot, self.config.transfer_len)
                    {
                        self.lend_short = true;
                    }
                    Ok(true)
                }
                Ok(None) => {
                    out.update_connections();
                    Ok(false)
                }
                Err(e) => Err(e),
            };
            if let Some(d) = self.device.as_mut() {
                d.stream = Some(stream);
            }
            match r {
                Ok(true) => {}
                Ok(false) => break,
                Err(StreamError::Transfer(TransferError::NoDevice)) => {
                    gone = true;
                    break;
                }
                Err(e) => {
                    self.device = None;
                    return Err(SourceError::Stream {
                        camera: describe(&self.params.serial),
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
            tracing::warn!("evk4 unplugged; reopening");
            self.reconnect(ctx)?;
        }
        if ctx.stopping() {
            self.device = None;
        }
        match self.error.take() {
            Some(e) => Err(e.into()),
            None => Ok(()),
        }
    }
}

/// The keys `panoptes set` accepts for an `evk4` source (the configuration's names).
const SETTABLE: [&str; 17] = [
    "bias_pr",
    "bias_fo",
    "bias_hpf",
    "bias_diff_on",
    "bias_diff",
    "bias_diff_off",
    "bias_inv",
    "bias_refr",
    "bias_reqpuy",
    "bias_reqpux",
    "bias_sendreqpdy",
    "bias_unknown_1",
    "bias_unknown_2",
    "roi",
    "erc_rate_mev_s",
    "erc_period_us",
    "trigger_in",
];

/// `x, y, width, height` (brackets optional) inside the sensor, or `off` / `none` / `full`.
fn parse_roi(value: &str) -> Result<Option<Roi>, SetError> {
    let v = value
        .trim()
        .trim_start_matches('[')
        .trim_end_matches(']')
        .trim();
    if v.is_empty() || ["off", "none", "full"].contains(&v.to_ascii_lowercase().as_str()) {
        return Ok(None);
    }
    let parts: Result<Vec<u32>, _> = v.split(',').map(|p| p.trim().parse::<u32>()).collect();
    match parts.as_deref() {
        Ok([x, y, w, h])
            if *w > 0 && *h > 0 && x + w <= u32::from(WIDTH) && y + h <= u32::from(HEIGHT) =>
        {
            Ok(Some(Roi {
                x: *x as u16,
                y: *y as u16,
                width: *w as u16,
                height: *h as u16,
            }))
        }
        _ => Err(SetError::bad(
            "roi",
            format!(
                "`{value}`: expected x,y,width,height with width, height > 0 inside {WIDTH}x{HEIGHT}, or off"
            ),
        )),
    }
}

impl Evk4Source {
    /// `panoptes set`: changes one setting of the configuration and writes to the camera only
    /// the registers it changes ([`Evk4::update`]). An unplugged camera gets the new
    /// configuration when it is reopened.
    fn apply_setting(&mut self, key: &str, value: &str) -> Result<String, SetError> {
        let mut next = self.config.clone();
        if let Some(r) = super::evk4_features::set(&mut self.params, &mut next, key, value) {
            if let Some(done) = r? {
                return Ok(done);
            }
        } else if let Some(b) = evk4::BIASES.iter().position(|b| b.name == key) {
            let v: i32 = control::parse(key, value)?;
            // OpenEB's allowed offset range of this bias (the driver's `BiasInfo::offset_range`).
            let info = &evk4::BIASES[b];
            if !info.allows(v) {
                let (lo, hi) = info.offset_range;
                return Err(SetError::bad(key, format!("{v} is outside {lo}..={hi}")));
            }
            next.bias_offsets[b] = v;
        } else {
            match key {
                "roi" => next.roi = parse_roi(value)?,
                "erc_rate_mev_s" => {
                    let rate: f64 = control::parse(key, value)?;
                    if rate == 0.0 {
                        next.erc = None;
                    } else if (0.001..=1000.0).contains(&rate) {
                        let period = self
                            .config
                            .erc
                            .map_or(self.params.erc_period_us as u16, |e| e.reference_period_us);
                        next.erc = Some(Erc::for_rate(rate * 1e6, period));
                    } else {
                        return Err(SetError::bad(
                            key,
                            format!("{rate} is neither 0 (off) nor in 0.001..=1000"),
                        ));
                    }
                }
                "erc_period_us" => {
                    let period: u16 = control::parse(key, value)?;
                    if !(1..=1023).contains(&period) {
                        return Err(SetError::bad(key, format!("{period} is outside 1..=1023")));
                    }
                    self.params.erc_period_us = u32::from(period);
                    if let Some(e) = self.config.erc {
                        let rate = f64::from(e.max_events_per_period) * 1e6
                            / f64::from(e.reference_period_us);
                        next.erc = Some(Erc::for_rate(rate, period));
                    }
                }
                "trigger_in" => next.trigger_in = control::parse(key, value)?,
                _ => {
                    let all: Vec<&str> = SETTABLE
                        .iter()
                        .chain(&super::evk4_features::SETTABLE)
                        .copied()
                        .collect();
                    return Err(SetError::unknown(key, &all));
                }
            }
        }
        if next == self.config {
            return Ok("unchanged (0 registers written)".to_owned());
        }
        let Some(d) = self.device.as_mut() else {
            self.config = next;
            return Ok("stored; the camera is not open, it gets it when reopened".to_owned());
        };
        let before = d.camera.register_writes();
        d.camera
            .update(&next)
            .map_err(|e| SetError::Device(format!("{}: {e}", describe(&self.params.serial))))?;
        let written = d.camera.register_writes() - before;
        self.config = next;
        tracing::info!(key, value, registers = written, "evk4 setting changed");
        Ok(format!("{written} register(s) written"))
    }
}

// Every test but a part of one runs the emulator.
#[cfg(all(test, feature = "emulators"))]
mod tests {
    #![allow(clippy::unwrap_used)]

    use std::sync::atomic::AtomicBool;

    use panoptes_client::iceoryx2::prelude::SignalHandlingMode;
    use panoptes_client::{SubscribeOptions, ipc};
    use panoptes_config::{Config, SourceKind};

    use super::*;

    use panoptes_test_support::fixture;

    fn expected(name: &str) -> serde_json::Value {
        let path = fixture("events/expected.json").unwrap();
        let all: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        all[name].clone()
    }

    fn setup(text: &str) -> (Config, Params) {
        let config = Config::from_str(text, "evk4.toml").unwrap();
        let p = match &config.sources[0].kind {
            SourceKind::Evk4(p) => p.clone(),
            other => panic!("not an evk4 source: {other:?}"),
        };
        (config, p)
    }

    fn node(tag: &str) -> iceoryx2::node::Node<iceoryx2::prelude::ipc::Service> {
        let domain = format!("evk4{tag}{}", std::process::id());
        let iox = ipc::iceoryx_config_for(Some(&domain)).unwrap();
        ipc::node_with_signals("evk4-unit", &iox, SignalHandlingMode::Disabled).unwrap()
    }

    #[test]
    fn set_writes_only_the_registers_a_change_needs() {
        let Some(path) = fixture("events/moving_edges_evt3.raw") else {
            return;
        };
        let text = format!(
            "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nemulate = {path:?}\nbias_diff_on = 5\n"
        );
        let (_, p) = setup(&text);
        let mut src = Evk4Source::new(&p, None).unwrap();
        assert!(src.device.is_some(), "the emulated camera opens at build");
        // One bias: one register; the same value again: none.
        assert_eq!(
            src.set("bias_diff_on", "20").unwrap(),
            "1 register(s) written"
        );
        assert_eq!(src.config.bias_offsets[3], 20);
        assert_eq!(
            src.set("bias_diff_on", " 20 ").unwrap(),
            "unchanged (0 registers written)"
        );
        // A window: the 40 column and 23 row masks and the apply bit.
        assert_eq!(
            src.set("roi", "[100, 50, 200, 100]").unwrap(),
            "64 register(s) written"
        );
        assert_eq!(
            src.config.roi,
            Some(Roi {
                x: 100,
                y: 50,
                width: 200,
                height: 100
            })
        );
        assert_eq!(src.set("roi", "off").unwrap(), "64 register(s) written");
        assert_eq!(src.config.roi, None);
        assert!(
            src.set("erc_rate_mev_s", "2.5")
                .unwrap()
                .ends_with("register(s) written")
        );
        let erc = src.config.erc.unwrap();
        assert_eq!(erc.reference_period_us, 200);
        assert_eq!(erc.max_events_per_period, 500);
        src.set("erc_period_us", "100").unwrap();
        assert_eq!(src.config.erc.unwrap().max_events_per_period, 250);
        assert_eq!(
            src.set("trigger_in", "false").unwrap(),
            "1 register(s) written"
        );
        // Refusals name the key and what is wrong; nothing changes.
        let before = src.config.clone();
        let e = src.set("bias_nope", "1").unwrap_err().to_string();
        assert!(
            e.starts_with("unknown key `bias_nope` (settable: bias_pr, "),
            "{e}"
        );
        let e = src.set("bias_fo", "300").unwrap_err().to_string();
        assert_eq!(e, "bias_fo: 300 is outside -150..=200");
        let e = src.set("bias_refr", "-51").unwrap_err().to_string();
        assert_eq!(e, "bias_refr: -51 is outside -50..=255");
        let e = src.set("bias_pr", "-256").unwrap_err().to_string();
        assert_eq!(e, "bias_pr: -256 is outside -255..=255");
        let e = src.set("roi", "1200,0,100,10").unwrap_err().to_string();
        assert!(
            e.starts_with("roi: `1200,0,100,10`: expected x,y,width,height"),
            "{e}"
        );
        let e = src.set("erc_rate_mev_s", "fast").unwrap_err().to_string();
        assert!(e.starts_with("erc_rate_mev_s: `fast`: "), "{e}");
        assert_eq!(src.config, before);
    }

    #[test]
    fn a_board_the_driver_refuses_is_a_device_error_naming_it() {
        let Some(path) = fixture("events/moving_edges_evt3.raw") else {
            return;
        };
        for (board, words) in [
            ("evk3-gen41", "Gen4.1"),
            ("fx3", "no Treuzell interface"),
            ("old-firmware", "firmware 3.7.1"),
            ("imx646", "IMX646"),
        ] {
            let (_, p) = setup(&format!(
                "[[source]]\nname = \"c\"\nkind = \"evk4\"\nemulate = {path:?}\n\
                 emulate_board = \"{board}\"\n"
            ));
            let mut src = Evk4Source::new(&p, None).unwrap();
            let node = node(board);
            let mut out = Outputs::create(&node, "c", &src.streams(), &Default::default()).unwrap();
            let ctx = SourceContext::new(Arc::new(AtomicBool::new(false)));
            let e = crate::runtime::error_chain(&src.step(&ctx, &mut out).unwrap_err());
            assert!(e.starts_with("an EVK4: "), "{e}");
            assert!(e.contains(words), "{board}: {e}");
        }
    }

    #[test]
    fn the_configs_bias_ranges_are_the_drivers() {
        let config: Vec<(&str, i32, i32)> = panoptes_config::BIAS_OFFSET_RANGES.to_vec();
        let driver: Vec<(&str, i32, i32)> = evk4::BIASES
            .iter()
            .map(|b| (b.name, b.offset_range.0, b.offset_range.1))
            .collect();
        assert_eq!(config, driver);
    }

    #[test]
    fn no_camera_is_a_device_error_naming_what_was_looked_for() {
        let (_, p) = setup("[[source]]\nname = \"c\"\nkind = \"evk4\"\nserial = \"0000abcd\"\n");
        let mut src = Evk4Source::new(&p, None).unwrap();
        assert!(!src.is_streaming());
        let node = node("missing");
        let mut out = Outputs::create(&node, "c", &src.streams(), &Default::default()).unwrap();
        let ctx = SourceContext::new(Arc::new(AtomicBool::new(false)));
        let e = crate::runtime::error_chain(&src.step(&ctx, &mut out).unwrap_err());
        assert!(
            e.starts_with("cannot open EVK4 0000abcd (is it plugged in"),
            "{e}"
        );
        // A missing recording is a parameter error at build time.
        let (_, p) =
            setup("[[source]]\nname = \"c\"\nkind = \"evk4\"\nemulate = \"/nonexistent.raw\"\n");
        let e = crate::runtime::error_chain(&Evk4Source::new(&p, None).unwrap_err());
        assert!(
            e.starts_with("the emulator's recording: /nonexistent.raw: "),
            "{e}"
        );
    }

    #[test]
    fn delivers_every_event_and_the_raw_words_of_the_recording() {
        let Some(path) = fixture("events/moving_edges_evt3.raw") else {
            return;
        };
        let want = expected("moving_edges_evt3.raw");
        let text = format!(
            "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nemulate = {path:?}\nspeed = 0.0\n\
             max_packet_events = 65536\n\n[source.qos.events]\nbuffer = 1024\n\n\
             [source.qos.raw]\nbuffer = 1024\n"
        );
        let (config, p) = setup(&text);
        let node = node("all");
        let mut src = Evk4Source::new(&p, None).unwrap();
        let mut out =
            Outputs::create(&node, "cam", &src.streams(), &config.sources[0].qos).unwrap();
        let options = SubscribeOptions::default();
        let mut events =
            panoptes_client::subscribe_events(&node, "panoptes/cam/events", &options).unwrap();
        let mut raw = panoptes_client::subscribe_raw(&node, "panoptes/cam/raw", &options).unwrap();
        let ctx = SourceContext::new(Arc::new(AtomicBool::new(false)));
        let words = Recording::load(&path).unwrap().words().to_vec();
        let count = want["count"].as_u64().unwrap();
        let (mut n, mut sum_x, mut sum_y, mut on, mut first) = (0u64, 0u64, 0u64, 0u64, None);
        let mut sum_dt = 0i128;
        let mut bytes = Vec::new();
        let mut last_t = i64::MIN;
        let deadline = Instant::now() + Duration::from_secs(60);
        while (n < count || bytes.len() < words.len()) && Instant::now() < deadline {
            src.step(&ctx, &mut out).unwrap();
            while let Some(pk) = events.recv_timeout(Duration::ZERO).unwrap() {
                let h = *pk.header();
                assert_eq!(h.dropped_before, 0, "loss: {h:?}");
                assert_eq!((h.width, h.height), (1280, 720));
                let ev = pk.events();
                assert!(ev.len() <= 65536);
                assert_eq!((h.t_first_us, h.t_last_us), (ev[0].t, ev[ev.len() - 1].t));
                for e in ev {
                    let t0 = *first.get_or_insert(e.t);
                    assert!(e.t >= last_t);
                    last_t = e.t;
                    sum_dt += i128::from(e.t - t0);
                    sum_x += u64::from(e.x);
                    sum_y += u64::from(e.y);
                    on += u64::from(e.p);
                }
                n += ev.len() as u64;
            }
            while let Some(r) = raw.recv_timeout(Duration::ZERO).unwrap() {
                assert_eq!(r.header().format, raw_format::EVT3);
                bytes.extend_from_slice(r.data());
            }
        }
        assert_eq!(n, count);
        assert_eq!(first, want["t_first"].as_i64());
        assert_eq!(last_t, want["t_last"].as_i64().unwrap());
        assert_eq!(sum_dt, i128::from(want["sum_dt"].as_i64().unwrap()));
        assert_eq!(sum_x, want["sum_x"].as_u64().unwrap());
        assert_eq!(sum_y, want["sum_y"].as_u64().unwrap());
        assert_eq!(on, want["on_count"].as_u64().unwrap());
        assert!(bytes == words, "raw payloads differ from the file's words");
        // Transfers landed in lent raw samples (the raw QoS allows 4 loans: 3 lent).
        let usb = src.usb_stats().unwrap();
        assert!(usb.lent_buffers > 0, "{usb:?}");
        assert_eq!(usb.overflow_buffers, 0, "{usb:?}");
    }

    #[test]
    fn a_stalled_reader_overflows_the_ring_and_the_loss_is_reported() {
        let Some(path) = fixture("events/moving_edges_evt3.raw") else {
            return;
        };
        let text = format!(
            "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nemulate = {path:?}\nspeed = 0.0\n\
             loop = true\ntransfers = 2\ntransfer_kib = 4\n\n[source.qos.events]\nbuffer = 1024\n"
        );
        let (config, p) = setup(&text);
        let node = node("stall");
        let mut src = Evk4Source::new(&p, None).unwrap();
        let mut out =
            Outputs::create(&node, "cam", &src.streams(), &config.sources[0].qos).unwrap();
        let mut events = panoptes_client::subscribe_events(
            &node,
            "panoptes/cam/events",
            &SubscribeOptions::default(),
        )
        .unwrap();
        let ctx = SourceContext::new(Arc::new(AtomicBool::new(false)));
        src.step(&ctx, &mut out).unwrap();
        assert!(src.is_streaming());
        // The reader of the USB ring stalls: the emulator keeps producing.
        std::thread::sleep(Duration::from_millis(100));
        let mut reported = 0;
        let deadline = Instant::now() + Duration::from_secs(10);
        while reported == 0 && Instant::now() < deadline {
            src.step(&ctx, &mut out).unwrap();
            while let Some(pk) = events.recv_timeout(Duration::ZERO).unwrap() {
                let h = pk.header();
                if h.dropped_before > 0 {
                    assert_ne!(h.flags & flags::FIRST_AFTER_OVERFLOW, 0);
                    reported += h.dropped_before;
                }
            }
        }
        assert!(reported > 0, "no loss reported");
        let stats = out.events().stats();
        assert!(stats.source_drops.load(Ordering::Relaxed) >= reported);
    }

    #[test]
    fn recovers_from_fifty_unplugs_without_a_restart() {
        let Some(path) = fixture("events/moving_edges_evt3.raw") else {
            return;
        };
        let text = format!(
            "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nemulate = {path:?}\nspeed = 4.0\n\
             loop = true\nemulate_unplug_every_ms = 100\nemulate_unplugged_ms = 10\n\n\
             [source.qos.events]\nbuffer = 1024\n"
        );
        // (100 ms plugged per cycle: a CI run on 2 loaded cores once spent two 40 ms windows
        // reopening and delivered nothing in them.)
        let (config, p) = setup(&text);
        let node = node("unplug");
        let mut src = Evk4Source::new(&p, None).unwrap();
        let mut out =
            Outputs::create(&node, "cam", &src.streams(), &config.sources[0].qos).unwrap();
        let mut events = panoptes_client::subscribe_events(
            &node,
            "panoptes/cam/events",
            &SubscribeOptions::default(),
        )
        .unwrap();
        let ctx = SourceContext::new(Arc::new(AtomicBool::new(false)));
        // Events must arrive between consecutive recoveries.
        let mut with_events = 0u64;
        let mut seen_since = 0u64;
        let mut last_reconnects = 0;
        let deadline = Instant::now() + Duration::from_secs(30);
        while src.reconnects() < 50 && Instant::now() < deadline {
            src.step(&ctx, &mut out).unwrap();
            while let Some(pk) = events.recv_timeout(Duration::ZERO).unwrap() {
                seen_since += pk.events().len() as u64;
            }
            if src.reconnects() > last_reconnects {
                if seen_since > 0 {
                    with_events += 1;
                }
                seen_since = 0;
                last_reconnects = src.reconnects();
            }
        }
        assert!(src.reconnects() >= 50, "{} recoveries", src.reconnects());
        assert!(src.cable().unwrap().generation() >= 50);
        // Every cycle but possibly the first delivered events.
        assert!(with_events >= 49, "{with_events} cycles with events");
    }
}
