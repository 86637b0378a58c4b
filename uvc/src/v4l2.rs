//! V4L2 format negotiation: what the kernel's uvcvideo offers (`VIDIOC_ENUM_FMT`,
//! `VIDIOC_ENUM_FRAMESIZES`, `VIDIOC_ENUM_FRAMEINTERVALS`), what to ask for (`VIDIOC_S_FMT`,
//! `VIDIOC_S_PARM`), and the errors a host with several cameras meets (`VIDIOC_STREAMON`
//! failing with `ENOSPC` when the USB bus has no bandwidth left).
//!
//! The logic runs over the [`V4l2Device`] trait. [`FakeV4l2`] is a device layer for tests
//! that behaves as uvcvideo does: it snaps `S_FMT` to an offered size, snaps the interval,
//! and reserves isochronous bandwidth on a shared [`UsbBus`] at `STREAMON`. The ioctl
//! backend for `/dev/video*` is not part of this crate yet (the `v4l` crate needs libclang
//! for its bindings, which this build machine lacks).

use std::sync::{Arc, Mutex};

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
}

/// `V4L2_CID_EXPOSURE_ABSOLUTE` (100 us units).
pub const CID_EXPOSURE_ABSOLUTE: u32 = 0x009A_0902;
/// `V4L2_CID_EXPOSURE_AUTO`.
pub const CID_EXPOSURE_AUTO: u32 = 0x009A_0901;
/// `V4L2_CID_GAIN`.
pub const CID_GAIN: u32 = 0x0098_0913;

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

/// Negotiates `req` on `dev` and starts streaming: enumerate, choose, `S_FMT` (checked),
/// `S_PARM`, exposure and gain controls, `STREAMON`.
///
/// # Errors
/// [`V4l2Error`]; `ENOSPC` at `STREAMON` is [`V4l2Error::BandwidthExhausted`].
pub fn negotiate(
    dev: &mut impl V4l2Device,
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
    if let Some(us) = req.exposure_us {
        // Manual exposure (V4L2_EXPOSURE_MANUAL = 1), then the time in 100 us units.
        dev.set_control(CID_EXPOSURE_AUTO, 1)
            .map_err(ioctl("VIDIOC_S_CTRL(exposure_auto)"))?;
        dev.set_control(CID_EXPOSURE_ABSOLUTE, (us / 100).max(1) as i32)
            .map_err(ioctl("VIDIOC_S_CTRL(exposure_absolute)"))?;
    }
    if let Some(g) = req.gain {
        dev.set_control(CID_GAIN, g)
            .map_err(ioctl("VIDIOC_S_CTRL(gain)"))?;
    }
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
#[derive(Debug)]
pub struct FakeV4l2 {
    name: String,
    formats: Vec<FormatCaps>,
    bus: UsbBus,
    current: Option<AppliedFormat>,
    interval: Fraction,
    reserved: u64,
    controls: Vec<(u32, i32)>,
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
        }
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
        if !self.bus.reserve(need) {
            return Err(Errno::ENOSPC);
        }
        self.reserved = need;
        Ok(())
    }

    fn stream_off(&mut self) {
        self.bus.release(self.reserved);
        self.reserved = 0;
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
}
