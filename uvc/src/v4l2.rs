//! V4L2 format negotiation: what the kernel's uvcvideo offers (`VIDIOC_ENUM_FMT`,
//! `VIDIOC_ENUM_FRAMESIZES`, `VIDIOC_ENUM_FRAMEINTERVALS`), what to ask for (`VIDIOC_S_FMT`,
//! `VIDIOC_S_PARM`), and the errors a host with several cameras meets (`VIDIOC_STREAMON`
//! failing with `ENOSPC` when the USB bus has no bandwidth left).
//!
//! The logic runs over the [`V4l2Device`] trait, with two implementations:
//! - [`crate::v4l2_linux::V4l2Camera`]: a real `/dev/videoN` through raw ioctls (hand-written
//!   `#[repr(C)]` kernel structures, mmap streaming with `QBUF`/`DQBUF` after `poll`), and
//!   device enumeration from `/sys/class/video4linux`;
//! - [`FakeV4l2`]: a device layer for tests and `emulate = true` that behaves as uvcvideo
//!   does: it snaps `S_FMT` to an offered size, snaps the interval, reserves isochronous
//!   bandwidth on a shared [`UsbBus`] at `STREAMON`, and, given a scene, streams frames of it
//!   (YUYV and NV12 converted, MJPEG and H.264 encoded when streaming starts) paced by the
//!   wall clock.
//!
//! The code above the trait (negotiation here, the daemon's `v4l2` source) is the same for
//! both.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::emulator::SceneSource;

/// A V4L2 four-character code.
pub type FourCc = [u8; 4];

/// `V4L2_PIX_FMT_YUYV`.
pub const YUYV: FourCc = *b"YUYV";
/// `V4L2_PIX_FMT_NV12`.
pub const NV12: FourCc = *b"NV12";
/// `V4L2_PIX_FMT_MJPEG`.
pub const MJPEG: FourCc = *b"MJPG";
/// `V4L2_PIX_FMT_H264`.
pub const H264: FourCc = *b"H264";

/// A frame interval as V4L2 gives it: `numerator / denominator` seconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fraction {
    /// Numerator.
    pub numerator: u32,
    /// Denominator.
    pub denominator: u32,
}

impl Fraction {
    /// The rate of this interval, frames per second.
    #[must_use]
    pub fn fps(self) -> f64 {
        f64::from(self.denominator) / f64::from(self.numerator.max(1))
    }
}

/// One frame size with its intervals (`V4L2_FRMSIZE_TYPE_DISCRETE`, as uvcvideo reports).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SizeCaps {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Offered intervals.
    pub intervals: Vec<Fraction>,
}

/// One pixel format with its sizes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FormatCaps {
    /// Four-character code.
    pub fourcc: FourCc,
    /// `V4L2_FMT_FLAG_COMPRESSED`.
    pub compressed: bool,
    /// Offered sizes.
    pub sizes: Vec<SizeCaps>,
}

/// What `VIDIOC_S_FMT` answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AppliedFormat {
    /// Four-character code.
    pub fourcc: FourCc,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// `bytesperline`.
    pub bytes_per_line: u32,
    /// `sizeimage`.
    pub size_image: u32,
}

/// An `errno` from an ioctl (Linux numbering).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Errno(pub i32);

impl Errno {
    /// `EINVAL`.
    pub const EINVAL: Errno = Errno(22);
    /// `EBUSY`.
    pub const EBUSY: Errno = Errno(16);
    /// `ENOSPC`: uvcvideo's answer to `STREAMON` when the bus has no bandwidth left.
    pub const ENOSPC: Errno = Errno(28);
    /// `ENODEV`.
    pub const ENODEV: Errno = Errno(19);
    /// `ENOTTY`: the file does not know the ioctl (not a V4L2 device).
    pub const ENOTTY: Errno = Errno(25);
    /// `EAGAIN`: no buffer ready (non-blocking `DQBUF`).
    pub const EAGAIN: Errno = Errno(11);
    /// `EIO`.
    pub const EIO: Errno = Errno(5);
    /// `ERANGE`: a control value out of range.
    pub const ERANGE: Errno = Errno(34);
}

impl std::fmt::Display for Errno {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // "No space left on device (os error 28)": the C library's text and the number.
        write!(f, "{}", std::io::Error::from_raw_os_error(self.0))
    }
}

/// One captured frame, borrowed from the device's buffer until the callback returns.
#[derive(Debug, Clone, Copy)]
pub struct Captured<'a> {
    /// The frame's bytes (`bytesused`): one JPEG, one H.264 access unit, or a raw image of
    /// `bytes_per_line` rows.
    pub data: &'a [u8],
    /// The driver's frame counter (`sequence`): a gap means frames were dropped.
    pub sequence: u32,
    /// Capture time, microseconds (`CLOCK_MONOTONIC` on uvcvideo; the fake: since its start).
    pub timestamp_us: i64,
    /// `V4L2_BUF_FLAG_ERROR`: the driver saw a transfer error in this frame.
    pub error: bool,
}

/// What `VIDIOC_QUERYCTRL` says of a control.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControlInfo {
    /// Control id.
    pub id: u32,
    /// Its name.
    pub name: String,
    /// Smallest value.
    pub minimum: i32,
    /// Largest value.
    pub maximum: i32,
    /// Step.
    pub step: i32,
    /// Default.
    pub default: i32,
}

/// A V4L2 capture device (one `/dev/videoN`): the ioctls negotiation needs.
pub trait V4l2Device {
    /// The device path or name, for messages.
    fn name(&self) -> &str;
    /// `ENUM_FMT` + `ENUM_FRAMESIZES` + `ENUM_FRAMEINTERVALS`.
    ///
    /// # Errors
    /// The ioctl's errno.
    fn formats(&mut self) -> Result<Vec<FormatCaps>, Errno>;
    /// `S_FMT` (the driver may change the request; the answer says what it applied).
    ///
    /// # Errors
    /// The ioctl's errno.
    fn set_format(
        &mut self,
        fourcc: FourCc,
        width: u32,
        height: u32,
    ) -> Result<AppliedFormat, Errno>;
    /// `S_PARM` with `timeperframe`; returns what the driver applied.
    ///
    /// # Errors
    /// The ioctl's errno.
    fn set_interval(&mut self, interval: Fraction) -> Result<Fraction, Errno>;
    /// `REQBUFS` (mmap) + `STREAMON`.
    ///
    /// # Errors
    /// The ioctl's errno (`ENOSPC`: no USB bandwidth).
    fn stream_on(&mut self, buffers: u32) -> Result<(), Errno>;
    /// `STREAMOFF`.
    fn stream_off(&mut self);
    /// `S_CTRL` (exposure, gain, ...); returns the value the driver applied.
    ///
    /// # Errors
    /// The ioctl's errno (`EINVAL` for an unknown control).
    fn set_control(&mut self, id: u32, value: i32) -> Result<i32, Errno>;
    /// `QUERYCTRL`: range and default of a control.
    ///
    /// # Errors
    /// The ioctl's errno (`EINVAL` for an unknown or disabled control).
    fn query_control(&mut self, id: u32) -> Result<ControlInfo, Errno>;
    /// Waits up to `timeout` for the next frame (`poll` + `DQBUF`), hands it to `on_frame`
    /// and queues its buffer again (`QBUF`). `Ok(false)` when none came in time.
    ///
    /// # Errors
    /// The ioctl's errno (`ENODEV`: unplugged; `EINVAL`: not streaming).
    fn capture(
        &mut self,
        timeout: Duration,
        on_frame: &mut dyn FnMut(Captured<'_>),
    ) -> Result<bool, Errno>;
}

/// `V4L2_CID_EXPOSURE_ABSOLUTE` (100 us units).
pub const CID_EXPOSURE_ABSOLUTE: u32 = 0x009A_0902;
/// `V4L2_CID_EXPOSURE_AUTO`.
pub const CID_EXPOSURE_AUTO: u32 = 0x009A_0901;
/// `V4L2_CID_GAIN`.
pub const CID_GAIN: u32 = 0x0098_0913;
/// `V4L2_EXPOSURE_AUTO` (a value of the `CID_EXPOSURE_AUTO` menu).
pub const EXPOSURE_AUTO: i32 = 0;
/// `V4L2_EXPOSURE_MANUAL`.
pub const EXPOSURE_MANUAL: i32 = 1;
/// `V4L2_EXPOSURE_APERTURE_PRIORITY`: what most UVC webcams call auto exposure.
pub const EXPOSURE_APERTURE_PRIORITY: i32 = 3;

/// What the host asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct V4l2Request {
    /// Pixel formats in order of preference (the first one offered at the size wins).
    pub formats: Vec<FourCc>,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Wanted rate (the closest offered interval is taken).
    pub fps: f64,
    /// Take the nearest offered size when the exact one is missing (else an error).
    pub nearest_size: bool,
    /// Exposure in microseconds (manual exposure), if set.
    pub exposure_us: Option<u32>,
    /// Automatic exposure (ignored when `exposure_us` is set).
    pub exposure_auto: bool,
    /// Gain, if set.
    pub gain: Option<i32>,
    /// mmap buffers.
    pub buffers: u32,
}

/// What was negotiated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct V4l2Negotiated {
    /// The applied format.
    pub format: AppliedFormat,
    /// The applied interval.
    pub interval: Fraction,
}

/// Why negotiation failed; every message names the device and what it offers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum V4l2Error {
    /// The file could not be opened.
    #[error("{device}: cannot open: {reason}")]
    Open {
        /// Device.
        device: String,
        /// The system's reason.
        reason: String,
    },
    /// The file is not a V4L2 device (`VIDIOC_QUERYCAP` is unknown to it).
    #[error("{device}: not a V4L2 device (VIDIOC_QUERYCAP: {errno})")]
    NotV4l2 {
        /// Device.
        device: String,
        /// The ioctl's errno.
        errno: Errno,
    },
    /// A V4L2 device that cannot capture video by mmap streaming (a uvcvideo metadata node).
    #[error(
        "{device} ({card}): not a video capture device with streaming I/O (device capabilities {caps:#010x})"
    )]
    NotCapture {
        /// Device.
        device: String,
        /// Its card name.
        card: String,
        /// Its device capabilities.
        caps: u32,
    },
    /// No device matched a card name or by-id name.
    #[error("no V4L2 capture device matches {wanted:?} (found: {found})")]
    NotFound {
        /// What was asked for.
        wanted: String,
        /// What exists.
        found: String,
    },
    /// The camera has no such control.
    #[error("{device}: the camera has no {control} control ({errno})")]
    NoControl {
        /// Device.
        device: String,
        /// Which control.
        control: &'static str,
        /// The ioctl's errno.
        errno: Errno,
    },
    /// An ioctl failed.
    #[error("{device}: {what} failed (errno {errno})")]
    Ioctl {
        /// Device.
        device: String,
        /// Which ioctl.
        what: &'static str,
        /// Its errno.
        errno: i32,
    },
    /// None of the wanted formats is offered.
    #[error("{device}: none of the formats {wanted} is offered (it offers: {offered})")]
    NoFormat {
        /// Device.
        device: String,
        /// Wanted formats.
        wanted: String,
        /// Offered formats.
        offered: String,
    },
    /// The size is not offered in any wanted format.
    #[error("{device}: {width}x{height} is not offered in {wanted} (it offers: {offered})")]
    NoSize {
        /// Device.
        device: String,
        /// Requested width.
        width: u32,
        /// Requested height.
        height: u32,
        /// Wanted formats.
        wanted: String,
        /// Offered sizes of the wanted formats.
        offered: String,
    },
    /// The driver applied another format or size than the one it offered.
    #[error("{device}: asked for {asked}, the driver applied {applied}")]
    Changed {
        /// Device.
        device: String,
        /// What was asked.
        asked: String,
        /// What was applied.
        applied: String,
    },
    /// `STREAMON` failed with `ENOSPC`.
    #[error(
        "{device}: USB bandwidth exhausted (VIDIOC_STREAMON: No space left on device) at {format} {width}x{height} {fps:.2} fps: \
         other cameras on the same USB controller reserved it; use MJPEG or H.264 instead of an uncompressed format, \
         a lower size or rate, or another USB controller"
    )]
    BandwidthExhausted {
        /// Device.
        device: String,
        /// Format.
        format: String,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Rate.
        fps: f64,
    },
}

/// `"YUYV"` from a four-character code.
#[must_use]
pub fn fourcc_name(f: FourCc) -> String {
    f.iter()
        .map(|&b| if b.is_ascii_graphic() { b as char } else { '?' })
        .collect()
}

fn names(v: impl IntoIterator<Item = FourCc>) -> String {
    v.into_iter()
        .map(fourcc_name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Chooses format, size and interval for `req` among `offered` (pure; no ioctl).
///
/// # Errors
/// [`V4l2Error::NoFormat`], [`V4l2Error::NoSize`].
pub fn choose(
    device: &str,
    offered: &[FormatCaps],
    req: &V4l2Request,
) -> Result<(FourCc, SizeCaps, Fraction), V4l2Error> {
    let wanted: Vec<&FormatCaps> = req
        .formats
        .iter()
        .filter_map(|w| offered.iter().find(|f| f.fourcc == *w))
        .collect();
    if wanted.is_empty() {
        return Err(V4l2Error::NoFormat {
            device: device.to_owned(),
            wanted: names(req.formats.iter().copied()),
            offered: names(offered.iter().map(|f| f.fourcc)),
        });
    }
    let exact = wanted.iter().find_map(|f| {
        f.sizes
            .iter()
            .find(|s| (s.width, s.height) == (req.width, req.height))
            .map(|s| (f.fourcc, s))
    });
    let chosen = match exact {
        Some(c) => Some(c),
        None if req.nearest_size => {
            // Nearest by pixel count, then aspect; in the first wanted format that has sizes.
            let target = f64::from(req.width) * f64::from(req.height);
            let aspect = f64::from(req.width) / f64::from(req.height.max(1));
            wanted.iter().find_map(|f| {
                f.sizes
                    .iter()
                    .min_by(|a, b| {
                        let cost = |s: &SizeCaps| {
                            let px = f64::from(s.width) * f64::from(s.height);
                            let a = f64::from(s.width) / f64::from(s.height.max(1));
                            (px / target).ln().abs() + (a / aspect).ln().abs()
                        };
                        cost(a).total_cmp(&cost(b))
                    })
                    .map(|s| (f.fourcc, s))
            })
        }
        None => None,
    };
    let Some((fourcc, size)) = chosen else {
        return Err(V4l2Error::NoSize {
            device: device.to_owned(),
            width: req.width,
            height: req.height,
            wanted: names(wanted.iter().map(|f| f.fourcc)),
            offered: wanted
                .iter()
                .flat_map(|f| {
                    f.sizes
                        .iter()
                        .map(move |s| format!("{} {}x{}", fourcc_name(f.fourcc), s.width, s.height))
                })
                .collect::<Vec<_>>()
                .join(", "),
        });
    };
    let interval = size
        .intervals
        .iter()
        .copied()
        .min_by(|a, b| {
            (a.fps() - req.fps)
                .abs()
                .total_cmp(&(b.fps() - req.fps).abs())
        })
        .unwrap_or(Fraction {
            numerator: 1,
            denominator: 30,
        });
    Ok((fourcc, size.clone(), interval))
}

/// What [`set_controls`] left the camera at (as `VIDIOC_S_CTRL` reported it back).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AppliedControls {
    /// The manual exposure, microseconds (the camera's 100 us unit, clamped to its range).
    pub exposure_us: Option<u32>,
    /// The gain, clamped to the camera's range.
    pub gain: Option<i32>,
}

/// Sets exposure (manual `exposure_us`, or automatic) and gain; used by [`negotiate`] and for
/// changes while streaming (`panoptes set`). Values are clamped to the camera's ranges.
///
/// # Errors
/// [`V4l2Error::NoControl`] when the camera lacks the control, [`V4l2Error::Ioctl`].
pub fn set_controls(
    dev: &mut (impl V4l2Device + ?Sized),
    exposure_us: Option<u32>,
    exposure_auto: bool,
    gain: Option<i32>,
) -> Result<AppliedControls, V4l2Error> {
    let device = dev.name().to_owned();
    let ioctl = |what: &'static str| {
        let device = device.clone();
        move |e: Errno| V4l2Error::Ioctl {
            device,
            what,
            errno: e.0,
        }
    };
    let mut applied = AppliedControls::default();
    let no_control = |control: &'static str| {
        let device = device.clone();
        move |errno: Errno| V4l2Error::NoControl {
            device,
            control,
            errno,
        }
    };
    if let Some(us) = exposure_us {
        // Manual exposure (V4L2_EXPOSURE_MANUAL), then the time in 100 us units, clamped to
        // the camera's range.
        dev.set_control(CID_EXPOSURE_AUTO, EXPOSURE_MANUAL)
            .map_err(ioctl("VIDIOC_S_CTRL(exposure_auto)"))?;
        let info = dev
            .query_control(CID_EXPOSURE_ABSOLUTE)
            .map_err(no_control("exposure_absolute"))?;
        let units = i32::try_from((us / 100).max(1)).unwrap_or(i32::MAX);
        let got = dev
            .set_control(
                CID_EXPOSURE_ABSOLUTE,
                units.clamp(info.minimum, info.maximum.max(info.minimum)),
            )
            .map_err(ioctl("VIDIOC_S_CTRL(exposure_absolute)"))?;
        applied.exposure_us = Some(u32::try_from(got).unwrap_or(0).saturating_mul(100));
    } else if exposure_auto {
        // Full auto where the camera has it, else aperture priority (uvcvideo's usual "auto").
        match dev.set_control(CID_EXPOSURE_AUTO, EXPOSURE_AUTO) {
            Ok(_) => {}
            Err(Errno::EINVAL | Errno::ERANGE) => {
                dev.set_control(CID_EXPOSURE_AUTO, EXPOSURE_APERTURE_PRIORITY)
                    .map_err(ioctl("VIDIOC_S_CTRL(exposure_auto)"))?;
            }
            Err(e) => return Err(ioctl("VIDIOC_S_CTRL(exposure_auto)")(e)),
        }
    }
    if let Some(g) = gain {
        let info = dev.query_control(CID_GAIN).map_err(no_control("gain"))?;
        let got = dev
            .set_control(
                CID_GAIN,
                g.clamp(info.minimum, info.maximum.max(info.minimum)),
            )
            .map_err(ioctl("VIDIOC_S_CTRL(gain)"))?;
        applied.gain = Some(got);
    }
    Ok(applied)
}

/// Negotiates `req` on `dev` and starts streaming: enumerate, choose, `S_FMT` (checked),
/// `S_PARM`, exposure and gain controls, `STREAMON`.
///
/// # Errors
/// [`V4l2Error`]; `ENOSPC` at `STREAMON` is [`V4l2Error::BandwidthExhausted`].
pub fn negotiate(
    dev: &mut (impl V4l2Device + ?Sized),
    req: &V4l2Request,
) -> Result<V4l2Negotiated, V4l2Error> {
    let device = dev.name().to_owned();
    let ioctl = |what: &'static str| {
        let device = device.clone();
        move |e: Errno| V4l2Error::Ioctl {
            device,
            what,
            errno: e.0,
        }
    };
    let offered = dev.formats().map_err(ioctl("VIDIOC_ENUM_FMT"))?;
    let (fourcc, size, interval) = choose(&device, &offered, req)?;
    let applied = dev
        .set_format(fourcc, size.width, size.height)
        .map_err(ioctl("VIDIOC_S_FMT"))?;
    if (applied.fourcc, applied.width, applied.height) != (fourcc, size.width, size.height) {
        return Err(V4l2Error::Changed {
            device,
            asked: format!("{} {}x{}", fourcc_name(fourcc), size.width, size.height),
            applied: format!(
                "{} {}x{}",
                fourcc_name(applied.fourcc),
                applied.width,
                applied.height
            ),
        });
    }
    let interval = dev.set_interval(interval).map_err(ioctl("VIDIOC_S_PARM"))?;
    set_controls(dev, req.exposure_us, req.exposure_auto, req.gain)?;
    match dev.stream_on(req.buffers.max(2)) {
        Ok(()) => {}
        Err(Errno::ENOSPC) => {
            return Err(V4l2Error::BandwidthExhausted {
                device,
                format: fourcc_name(fourcc),
                width: size.width,
                height: size.height,
                fps: interval.fps(),
            });
        }
        Err(e) => return Err(ioctl("VIDIOC_STREAMON")(e)),
    }
    Ok(V4l2Negotiated {
        format: applied,
        interval,
    })
}

/// A USB bus's isochronous bandwidth, shared by the [`FakeV4l2`] cameras on it, bytes/s.
#[derive(Debug, Clone)]
pub struct UsbBus(Arc<Mutex<u64>>);

impl UsbBus {
    /// A bus with `bytes_per_s` of isochronous bandwidth (USB 2.0 high speed: 80% of 480
    /// Mbit/s for periodic transfers, about 48 MB/s).
    #[must_use]
    pub fn new(bytes_per_s: u64) -> Self {
        UsbBus(Arc::new(Mutex::new(bytes_per_s)))
    }

    /// Bandwidth still free.
    #[must_use]
    pub fn free(&self) -> u64 {
        *self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn reserve(&self, n: u64) -> bool {
        let mut free = self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if *free >= n {
            *free -= n;
            true
        } else {
            false
        }
    }

    fn release(&self, n: u64) {
        *self
            .0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner) += n;
    }
}

/// A fake V4L2 camera behaving as uvcvideo: `S_FMT` snaps to the nearest offered size of the
/// format (or the first format when the code is unknown), `S_PARM` to the nearest interval,
/// `STREAMON` reserves bandwidth on its [`UsbBus`] (uncompressed: the full data rate;
/// compressed: a quarter of the uncompressed rate, at most the largest high-bandwidth
/// alternate setting of 3 x 1024 bytes per microframe) and fails with `ENOSPC` when the bus is full.
///
/// With a scene ([`FakeV4l2::with_scene`]) `STREAMON` also films `loop_frames` pictures of it
/// at the applied size (picture `k` at `k` frame intervals), converts them to the applied
/// format (YUYV, NV12) or encodes them (MJPEG at quality 90, H.264 with an IDR at the start of
/// the loop), and [`capture`](V4l2Device::capture) serves them in a loop at the applied rate:
/// frame `n` is due `n` intervals after the first capture, its `sequence` is `n` and its
/// timestamp `n` intervals (so a consumer too slow for the rate sees sequence gaps, as with
/// uvcvideo).
pub struct FakeV4l2 {
    name: String,
    formats: Vec<FormatCaps>,
    bus: UsbBus,
    current: Option<AppliedFormat>,
    interval: Fraction,
    reserved: u64,
    controls: Vec<(u32, i32)>,
    scene: Option<Box<dyn SceneSource>>,
    loop_frames: usize,
    /// The pictures of the running stream, in the applied format.
    pictures: Vec<Vec<u8>>,
    /// When frame 0 was due.
    started: Option<Instant>,
    /// The next frame's number.
    next: u64,
    buffers: u32,
    error_every: u64,
}

impl std::fmt::Debug for FakeV4l2 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FakeV4l2")
            .field("name", &self.name)
            .field("current", &self.current)
            .field("interval", &self.interval)
            .field("reserved", &self.reserved)
            .field("scene", &self.scene.is_some())
            .field("next", &self.next)
            .finish_non_exhaustive()
    }
}

impl FakeV4l2 {
    /// A camera `name` offering `formats` on `bus`.
    #[must_use]
    pub fn new(name: &str, formats: Vec<FormatCaps>, bus: &UsbBus) -> Self {
        FakeV4l2 {
            name: name.to_owned(),
            formats,
            bus: bus.clone(),
            current: None,
            interval: Fraction {
                numerator: 1,
                denominator: 30,
            },
            reserved: 0,
            controls: Vec::new(),
            scene: None,
            loop_frames: 1,
            pictures: Vec::new(),
            started: None,
            next: 0,
            buffers: 0,
            error_every: 0,
        }
    }

    /// Films `scene` when streaming: `loop_frames` (at least 1) pictures served in a loop.
    #[must_use]
    pub fn with_scene(mut self, scene: Box<dyn SceneSource>, loop_frames: usize) -> Self {
        self.scene = Some(scene);
        self.loop_frames = loop_frames.max(1);
        self
    }

    /// Every `n`-th frame (n > 0) comes with `V4L2_BUF_FLAG_ERROR` (0: never).
    pub fn set_error_every(&mut self, n: u64) {
        self.error_every = n;
    }

    /// The pictures of the running stream in the applied format (the ground truth of
    /// captured frames), empty when not streaming or without a scene.
    #[must_use]
    pub fn pictures(&self) -> &[Vec<u8>] {
        &self.pictures
    }

    /// Renders and converts or encodes the loop for the applied format.
    fn film(&mut self, cur: AppliedFormat) -> Result<(), Errno> {
        use crate::codec::{H264Encoder, encode_jpeg, i420_to_nv12, rgb_to_i420};
        let Some(scene) = self.scene.as_mut() else {
            self.pictures = vec![vec![0u8; cur.size_image as usize]];
            return Ok(());
        };
        let (w, h) = (cur.width as usize, cur.height as usize);
        let fps = self.interval.fps();
        let frame_us = 1e6 / fps;
        let mut rgb = vec![0u8; w * h * 3];
        let mut i420 = vec![0u8; w * h * 3 / 2];
        let mut h264 = match cur.fourcc {
            H264 => Some(
                H264Encoder::new(
                    w,
                    h,
                    fps as f32,
                    ((w * h) as f64 * fps * 0.25) as u32,
                    self.loop_frames as u32,
                )
                .map_err(|_| Errno::EIO)?,
            ),
            _ => None,
        };
        let mut pictures = Vec::with_capacity(self.loop_frames);
        for k in 0..self.loop_frames {
            scene.render_rgb((k as f64 * frame_us) as i64, w as u32, h as u32, &mut rgb);
            let mut out = Vec::new();
            match cur.fourcc {
                YUYV => {
                    out.resize(w * h * 2, 0);
                    crate::convert::rgb_to_yuyv(&rgb, w, h, &mut out);
                }
                NV12 => {
                    rgb_to_i420(&rgb, w, h, &mut i420);
                    out.resize(w * h * 3 / 2, 0);
                    i420_to_nv12(&i420, w, h, &mut out);
                }
                MJPEG => {
                    encode_jpeg(&rgb, w as u16, h as u16, 90, &mut out).map_err(|_| Errno::EIO)?
                }
                H264 => {
                    rgb_to_i420(&rgb, w, h, &mut i420);
                    h264.as_mut()
                        .ok_or(Errno::EIO)?
                        .encode_i420(&i420, &mut out)
                        .map_err(|_| Errno::EIO)?;
                }
                _ => out.resize(cur.size_image as usize, 0),
            }
            pictures.push(out);
        }
        self.pictures = pictures;
        Ok(())
    }

    /// A camera offering `fourcc` at each of `sizes` with `intervals` (and YUYV at 640x480
    /// 30/15 fps unless that is the format), as uvcvideo lists a camera.
    #[must_use]
    pub fn camera(
        name: &str,
        fourcc: FourCc,
        sizes: &[(u32, u32)],
        intervals: &[Fraction],
        bus: &UsbBus,
    ) -> Self {
        let mut formats = vec![FormatCaps {
            fourcc,
            compressed: matches!(fourcc, MJPEG | H264),
            sizes: sizes
                .iter()
                .map(|&(width, height)| SizeCaps {
                    width,
                    height,
                    intervals: intervals.to_vec(),
                })
                .collect(),
        }];
        if fourcc != YUYV {
            formats.push(FormatCaps {
                fourcc: YUYV,
                compressed: false,
                sizes: vec![SizeCaps {
                    width: 640,
                    height: 480,
                    intervals: vec![
                        Fraction {
                            numerator: 1,
                            denominator: 30,
                        },
                        Fraction {
                            numerator: 1,
                            denominator: 15,
                        },
                    ],
                }],
            });
        }
        FakeV4l2::new(name, formats, bus)
    }

    /// A typical USB 2.0 webcam: YUYV up to 1280x720 (10 fps at 720p) and MJPEG up to
    /// 1920x1080 at 30/60 fps.
    #[must_use]
    pub fn webcam(name: &str, bus: &UsbBus) -> Self {
        let f = |n: u32, d: u32| Fraction {
            numerator: n,
            denominator: d,
        };
        let size = |width, height, intervals: Vec<Fraction>| SizeCaps {
            width,
            height,
            intervals,
        };
        FakeV4l2::new(
            name,
            vec![
                FormatCaps {
                    fourcc: YUYV,
                    compressed: false,
                    sizes: vec![
                        size(640, 480, vec![f(1, 30), f(1, 15)]),
                        size(1280, 720, vec![f(1, 10), f(1, 5)]),
                    ],
                },
                FormatCaps {
                    fourcc: MJPEG,
                    compressed: true,
                    sizes: vec![
                        size(640, 480, vec![f(1, 60), f(1, 30)]),
                        size(1280, 720, vec![f(1, 60), f(1, 30)]),
                        size(1920, 1080, vec![f(1, 60), f(1, 30)]),
                    ],
                },
            ],
            bus,
        )
    }

    /// Controls set so far, in order.
    #[must_use]
    pub fn controls(&self) -> &[(u32, i32)] {
        &self.controls
    }

    /// Whether it streams.
    #[must_use]
    pub fn streaming(&self) -> bool {
        self.reserved > 0
    }
}

impl V4l2Device for FakeV4l2 {
    fn name(&self) -> &str {
        &self.name
    }

    fn formats(&mut self) -> Result<Vec<FormatCaps>, Errno> {
        Ok(self.formats.clone())
    }

    fn set_format(
        &mut self,
        fourcc: FourCc,
        width: u32,
        height: u32,
    ) -> Result<AppliedFormat, Errno> {
        if self.reserved > 0 {
            return Err(Errno::EBUSY);
        }
        let f = self
            .formats
            .iter()
            .find(|f| f.fourcc == fourcc)
            .or(self.formats.first())
            .ok_or(Errno::EINVAL)?;
        let s = f
            .sizes
            .iter()
            .min_by_key(|s| s.width.abs_diff(width) + s.height.abs_diff(height))
            .ok_or(Errno::EINVAL)?;
        let (bytes_per_line, size_image) = match f.fourcc {
            YUYV => (s.width * 2, s.width * s.height * 2),
            NV12 => (s.width, s.width * s.height * 3 / 2),
            _ => (0, s.width * s.height * 2),
        };
        let a = AppliedFormat {
            fourcc: f.fourcc,
            width: s.width,
            height: s.height,
            bytes_per_line,
            size_image,
        };
        self.current = Some(a);
        Ok(a)
    }

    fn set_interval(&mut self, interval: Fraction) -> Result<Fraction, Errno> {
        let cur = self.current.ok_or(Errno::EINVAL)?;
        let f = self
            .formats
            .iter()
            .find(|f| f.fourcc == cur.fourcc)
            .ok_or(Errno::EINVAL)?;
        let s = f
            .sizes
            .iter()
            .find(|s| (s.width, s.height) == (cur.width, cur.height))
            .ok_or(Errno::EINVAL)?;
        let applied = s
            .intervals
            .iter()
            .copied()
            .min_by(|a, b| {
                (a.fps() - interval.fps())
                    .abs()
                    .total_cmp(&(b.fps() - interval.fps()).abs())
            })
            .ok_or(Errno::EINVAL)?;
        self.interval = applied;
        Ok(applied)
    }

    fn stream_on(&mut self, buffers: u32) -> Result<(), Errno> {
        let cur = self.current.ok_or(Errno::EINVAL)?;
        if buffers == 0 {
            return Err(Errno::EINVAL);
        }
        let compressed = self
            .formats
            .iter()
            .any(|f| f.fourcc == cur.fourcc && f.compressed);
        let raw_rate =
            (f64::from(cur.width) * f64::from(cur.height) * 2.0 * self.interval.fps()) as u64;
        // The largest high-bandwidth alternate setting: 3 x 1024 bytes per microframe.
        let need = if compressed {
            (raw_rate / 4).min(3 * 1024 * 8000)
        } else {
            raw_rate
        };
        let need = need.max(1);
        if !self.bus.reserve(need) {
            return Err(Errno::ENOSPC);
        }
        self.reserved = need;
        if let Err(e) = self.film(cur) {
            self.stream_off();
            return Err(e);
        }
        self.buffers = buffers;
        self.started = None;
        self.next = 0;
        Ok(())
    }

    fn stream_off(&mut self) {
        self.bus.release(self.reserved);
        self.reserved = 0;
        self.pictures.clear();
    }

    fn query_control(&mut self, id: u32) -> Result<ControlInfo, Errno> {
        let (name, minimum, maximum, default) = match id {
            CID_EXPOSURE_AUTO => ("Auto Exposure", 0, 3, EXPOSURE_APERTURE_PRIORITY),
            CID_EXPOSURE_ABSOLUTE => ("Exposure Time, Absolute", 1, 10_000, 333),
            CID_GAIN => ("Gain", 0, 255, 64),
            _ => return Err(Errno::EINVAL),
        };
        Ok(ControlInfo {
            id,
            name: name.to_owned(),
            minimum,
            maximum,
            step: 1,
            default,
        })
    }

    fn capture(
        &mut self,
        timeout: Duration,
        on_frame: &mut dyn FnMut(Captured<'_>),
    ) -> Result<bool, Errno> {
        if self.reserved == 0 || self.pictures.is_empty() {
            return Err(Errno::EINVAL);
        }
        let period = Duration::from_secs_f64(1.0 / self.interval.fps());
        let now = Instant::now();
        let started = *self.started.get_or_insert(now);
        let due = started + period.mul_f64(self.next as f64);
        if due > now {
            if due - now > timeout {
                std::thread::sleep(timeout);
                return Ok(false);
            }
            std::thread::sleep(due - now);
        } else {
            // The driver fills the queued buffers while nobody dequeues, then drops frames:
            // a consumer more than the ring behind skips to the frame being captured now.
            let latest = ((now - started).as_secs_f64() / period.as_secs_f64()) as u64;
            if latest >= self.next + u64::from(self.buffers.max(1)) {
                self.next = latest;
            }
        }
        let n = self.next;
        self.next += 1;
        let data = &self.pictures[(n % self.pictures.len() as u64) as usize];
        on_frame(Captured {
            data,
            sequence: n as u32,
            timestamp_us: (n as f64 * period.as_secs_f64() * 1e6).round() as i64,
            error: self.error_every > 0 && n % self.error_every == self.error_every - 1,
        });
        Ok(true)
    }

    fn set_control(&mut self, id: u32, value: i32) -> Result<i32, Errno> {
        match id {
            CID_EXPOSURE_AUTO | CID_EXPOSURE_ABSOLUTE | CID_GAIN => {
                let v = if id == CID_GAIN {
                    value.clamp(0, 255)
                } else {
                    value
                };
                self.controls.push((id, v));
                Ok(v)
            }
            _ => Err(Errno::EINVAL),
        }
    }
}

impl Drop for FakeV4l2 {
    fn drop(&mut self) {
        self.stream_off();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests panic on unexpected errors")]
mod tests {
    use super::*;

    const USB2_ISO: u64 = 48_000_000;

    fn request(formats: &[FourCc], width: u32, height: u32, fps: f64) -> V4l2Request {
        V4l2Request {
            formats: formats.to_vec(),
            width,
            height,
            fps,
            nearest_size: false,
            exposure_us: None,
            exposure_auto: false,
            gain: None,
            buffers: 4,
        }
    }

    #[test]
    fn the_first_wanted_format_at_the_size_wins_and_the_rate_snaps() {
        let bus = UsbBus::new(USB2_ISO);
        let mut cam = FakeV4l2::webcam("/dev/video0", &bus);
        // YUYV preferred but 1920x1080 only exists in MJPEG.
        let n = negotiate(&mut cam, &request(&[YUYV, MJPEG], 1920, 1080, 50.0)).unwrap();
        assert_eq!(n.format.fourcc, MJPEG);
        assert_eq!((n.format.width, n.format.height), (1920, 1080));
        assert_eq!(
            n.interval,
            Fraction {
                numerator: 1,
                denominator: 60
            }
        );
        assert!(cam.streaming());
        cam.stream_off();
        let n = negotiate(&mut cam, &request(&[YUYV, MJPEG], 640, 480, 20.0)).unwrap();
        assert_eq!(n.format.fourcc, YUYV);
        assert_eq!(n.format.bytes_per_line, 1280);
        assert_eq!(n.interval.denominator, 15);
    }

    #[test]
    fn missing_formats_and_sizes_name_what_is_offered() {
        let bus = UsbBus::new(USB2_ISO);
        let mut cam = FakeV4l2::webcam("/dev/video0", &bus);
        let e = negotiate(&mut cam, &request(&[NV12, H264], 640, 480, 30.0)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "/dev/video0: none of the formats NV12, H264 is offered (it offers: YUYV, MJPG)"
        );
        let e = negotiate(&mut cam, &request(&[YUYV], 1920, 1080, 30.0)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "/dev/video0: 1920x1080 is not offered in YUYV (it offers: YUYV 640x480, YUYV 1280x720)"
        );
        assert!(!cam.streaming());
    }

    #[test]
    fn nearest_size_when_allowed() {
        let bus = UsbBus::new(USB2_ISO);
        let mut cam = FakeV4l2::webcam("/dev/video0", &bus);
        let mut r = request(&[MJPEG], 1280, 800, 30.0);
        r.nearest_size = true;
        let n = negotiate(&mut cam, &r).unwrap();
        assert_eq!((n.format.width, n.format.height), (1280, 720));
    }

    #[test]
    fn a_driver_that_changes_the_size_is_an_error() {
        let bus = UsbBus::new(USB2_ISO);
        let mut cam = FakeV4l2::webcam("/dev/video0", &bus);
        // The offered list says 800x600 exists, the driver snaps it to 640x480.
        let mut offered = cam.formats().unwrap();
        offered[0].sizes.push(SizeCaps {
            width: 800,
            height: 600,
            intervals: vec![Fraction {
                numerator: 1,
                denominator: 30,
            }],
        });
        struct Lying(FakeV4l2, Vec<FormatCaps>);
        impl V4l2Device for Lying {
            fn name(&self) -> &str {
                self.0.name()
            }
            fn formats(&mut self) -> Result<Vec<FormatCaps>, Errno> {
                Ok(self.1.clone())
            }
            fn set_format(&mut self, f: FourCc, w: u32, h: u32) -> Result<AppliedFormat, Errno> {
                self.0.set_format(f, w, h)
            }
            fn set_interval(&mut self, i: Fraction) -> Result<Fraction, Errno> {
                self.0.set_interval(i)
            }
            fn stream_on(&mut self, b: u32) -> Result<(), Errno> {
                self.0.stream_on(b)
            }
            fn stream_off(&mut self) {
                self.0.stream_off();
            }
            fn set_control(&mut self, id: u32, v: i32) -> Result<i32, Errno> {
                self.0.set_control(id, v)
            }
            fn query_control(&mut self, id: u32) -> Result<ControlInfo, Errno> {
                self.0.query_control(id)
            }
            fn capture(
                &mut self,
                t: Duration,
                f: &mut dyn FnMut(Captured<'_>),
            ) -> Result<bool, Errno> {
                self.0.capture(t, f)
            }
        }
        let mut lying = Lying(cam, offered);
        let e = negotiate(&mut lying, &request(&[YUYV], 800, 600, 30.0)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "/dev/video0: asked for YUYV 800x600, the driver applied YUYV 640x480"
        );
    }

    #[test]
    fn several_cameras_exhaust_the_bus_with_a_clear_error() {
        let bus = UsbBus::new(USB2_ISO);
        // 640x480 YUYV at 30 fps = 18.4 MB/s: two fit in 48 MB/s, the third does not.
        let mut cams: Vec<FakeV4l2> = (0..3)
            .map(|i| FakeV4l2::webcam(&format!("/dev/video{}", 2 * i), &bus))
            .collect();
        let r = request(&[YUYV], 640, 480, 30.0);
        negotiate(&mut cams[0], &r).unwrap();
        negotiate(&mut cams[1], &r).unwrap();
        let e = negotiate(&mut cams[2], &r).unwrap_err();
        assert!(matches!(e, V4l2Error::BandwidthExhausted { .. }));
        let msg = e.to_string();
        assert!(msg.starts_with("/dev/video4: USB bandwidth exhausted (VIDIOC_STREAMON: No space left on device) at YUYV 640x480 30.00 fps"), "{msg}");
        assert!(msg.contains("use MJPEG"), "{msg}");
        // MJPEG needs a quarter of it: the third camera fits that way.
        let n = negotiate(&mut cams[2], &request(&[MJPEG], 640, 480, 30.0)).unwrap();
        assert_eq!(n.format.fourcc, MJPEG);
        // Stopping a camera frees its share.
        let before = bus.free();
        cams[0].stream_off();
        assert!(bus.free() > before);
    }

    #[test]
    fn exposure_and_gain_are_set_in_v4l2_units() {
        let bus = UsbBus::new(USB2_ISO);
        let mut cam = FakeV4l2::webcam("/dev/video0", &bus);
        let mut r = request(&[MJPEG], 1280, 720, 30.0);
        r.exposure_us = Some(10_000);
        r.gain = Some(300);
        negotiate(&mut cam, &r).unwrap();
        assert_eq!(
            cam.controls(),
            &[
                (CID_EXPOSURE_AUTO, 1),
                (CID_EXPOSURE_ABSOLUTE, 100),
                (CID_GAIN, 255)
            ]
        );
    }

    #[derive(Debug)]
    struct Gradient;
    impl SceneSource for Gradient {
        fn render_rgb(&mut self, t_us: i64, w: u32, _h: u32, out: &mut [u8]) {
            let shift = (t_us / 1000) as usize;
            for (i, px) in out.chunks_exact_mut(3).enumerate() {
                let x = i % w as usize;
                px.copy_from_slice(&[((x + shift) % 256) as u8, 128, (i / w as usize) as u8]);
            }
        }
    }

    #[test]
    fn auto_exposure_falls_back_to_aperture_priority() {
        struct NoFullAuto(FakeV4l2);
        impl V4l2Device for NoFullAuto {
            fn name(&self) -> &str {
                self.0.name()
            }
            fn formats(&mut self) -> Result<Vec<FormatCaps>, Errno> {
                self.0.formats()
            }
            fn set_format(&mut self, f: FourCc, w: u32, h: u32) -> Result<AppliedFormat, Errno> {
                self.0.set_format(f, w, h)
            }
            fn set_interval(&mut self, i: Fraction) -> Result<Fraction, Errno> {
                self.0.set_interval(i)
            }
            fn stream_on(&mut self, b: u32) -> Result<(), Errno> {
                self.0.stream_on(b)
            }
            fn stream_off(&mut self) {
                self.0.stream_off();
            }
            fn set_control(&mut self, id: u32, v: i32) -> Result<i32, Errno> {
                if id == CID_EXPOSURE_AUTO && v == EXPOSURE_AUTO {
                    return Err(Errno::EINVAL);
                }
                self.0.set_control(id, v)
            }
            fn query_control(&mut self, id: u32) -> Result<ControlInfo, Errno> {
                self.0.query_control(id)
            }
            fn capture(
                &mut self,
                t: Duration,
                f: &mut dyn FnMut(Captured<'_>),
            ) -> Result<bool, Errno> {
                self.0.capture(t, f)
            }
        }
        let bus = UsbBus::new(USB2_ISO);
        let mut cam = NoFullAuto(FakeV4l2::webcam("/dev/video0", &bus));
        let mut r = request(&[MJPEG], 640, 480, 30.0);
        r.exposure_auto = true;
        negotiate(&mut cam, &r).unwrap();
        assert_eq!(
            cam.0.controls(),
            &[(CID_EXPOSURE_AUTO, EXPOSURE_APERTURE_PRIORITY)]
        );
        // Manual exposure is clamped to the camera's range (1..=10000 x 100 us).
        cam.0.stream_off();
        r.exposure_us = Some(5_000_000);
        negotiate(&mut cam, &r).unwrap();
        assert_eq!(cam.0.controls()[2], (CID_EXPOSURE_ABSOLUTE, 10_000));
    }

    #[test]
    fn a_fake_camera_streams_its_scene_in_the_applied_format() {
        let bus = UsbBus::new(USB2_ISO);
        let fps = Fraction {
            numerator: 1,
            denominator: 100,
        };
        for fourcc in [YUYV, NV12, MJPEG] {
            let mut cam = FakeV4l2::camera("/dev/video9", fourcc, &[(64, 32)], &[fps], &bus)
                .with_scene(Box::new(Gradient), 3);
            assert!(matches!(
                cam.capture(Duration::from_millis(1), &mut |_| {}),
                Err(Errno::EINVAL)
            ));
            let n = negotiate(&mut cam, &request(&[fourcc], 64, 32, 100.0)).unwrap();
            assert_eq!(n.format.fourcc, fourcc);
            assert_eq!(cam.pictures().len(), 3);
            let mut seen = Vec::new();
            while seen.len() < 4 {
                cam.capture(Duration::from_millis(200), &mut |c| {
                    seen.push((c.sequence, c.timestamp_us, c.data.to_vec()));
                })
                .unwrap();
            }
            for (k, (seq, t, data)) in seen.iter().enumerate() {
                assert_eq!(*seq as usize, k);
                assert_eq!(*t, k as i64 * 10_000);
                assert_eq!(data, &cam.pictures()[k % 3]);
            }
            match fourcc {
                YUYV => assert_eq!(seen[0].2.len(), 64 * 32 * 2),
                NV12 => assert_eq!(seen[0].2.len(), 64 * 32 * 3 / 2),
                _ => assert_eq!(&seen[0].2[..2], &[0xFF, 0xD8]),
            }
            // The pictures differ in time (the scene moves).
            assert_ne!(cam.pictures()[0], cam.pictures()[1]);
        }
        assert_eq!(bus.free(), USB2_ISO);
    }

    #[test]
    fn a_slow_consumer_sees_sequence_gaps() {
        let bus = UsbBus::new(USB2_ISO);
        let fps = Fraction {
            numerator: 1,
            denominator: 200,
        };
        let mut cam = FakeV4l2::camera("/dev/video9", YUYV, &[(16, 16)], &[fps], &bus)
            .with_scene(Box::new(Gradient), 1);
        cam.set_error_every(2);
        let mut r = request(&[YUYV], 16, 16, 200.0);
        r.buffers = 2;
        negotiate(&mut cam, &r).unwrap();
        let mut seqs = Vec::new();
        let mut errors = 0;
        cam.capture(Duration::from_millis(100), &mut |c| seqs.push(c.sequence))
            .unwrap();
        std::thread::sleep(Duration::from_millis(60));
        for _ in 0..3 {
            cam.capture(Duration::from_millis(100), &mut |c| {
                seqs.push(c.sequence);
                errors += u32::from(c.error);
            })
            .unwrap();
        }
        assert_eq!(seqs[0], 0);
        assert!(seqs[1] >= 10, "{seqs:?}");
        assert_eq!(seqs[2], seqs[1] + 1);
        assert!(errors >= 1);
    }
}
