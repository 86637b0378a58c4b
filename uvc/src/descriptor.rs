//! UVC descriptors: the video-control (VC) and video-streaming (VS) interfaces of a
//! configuration descriptor, with their formats and frames.
//!
//! [`parse_configuration`] walks the descriptor blob a device returns for
//! `GET_DESCRIPTOR(CONFIGURATION)`: standard interface and endpoint descriptors, and the
//! class-specific (`CS_INTERFACE`, 0x24) ones of UVC 1.0-1.5: `VC_HEADER`, the input terminal,
//! processing and extension units; `VS_INPUT_HEADER`, `VS_FORMAT_UNCOMPRESSED` / `VS_FRAME_UNCOMPRESSED`,
//! `VS_FORMAT_MJPEG` / `VS_FRAME_MJPEG`, `VS_FORMAT_FRAME_BASED` / `VS_FRAME_FRAME_BASED` and
//! `VS_FORMAT_H264` / `VS_FRAME_H264` (UVC 1.5 payload spec). Unknown class-specific
//! descriptors are skipped; a descriptor that does not fit its own length is an error.

/// Standard descriptor types.
pub mod dtype {
    /// `CONFIGURATION`.
    pub const CONFIGURATION: u8 = 0x02;
    /// `INTERFACE`.
    pub const INTERFACE: u8 = 0x04;
    /// `ENDPOINT`.
    pub const ENDPOINT: u8 = 0x05;
    /// `INTERFACE_ASSOCIATION`.
    pub const INTERFACE_ASSOCIATION: u8 = 0x0B;
    /// Class-specific interface descriptor.
    pub const CS_INTERFACE: u8 = 0x24;
    /// Class-specific endpoint descriptor.
    pub const CS_ENDPOINT: u8 = 0x25;
}

/// `bInterfaceClass` of video interfaces.
pub const CLASS_VIDEO: u8 = 0x0E;
/// `bInterfaceSubClass` of the video-control interface.
pub const SUBCLASS_VIDEO_CONTROL: u8 = 0x01;
/// `bInterfaceSubClass` of a video-streaming interface.
pub const SUBCLASS_VIDEO_STREAMING: u8 = 0x02;

/// Class-specific VC interface descriptor subtypes.
pub mod vc {
    /// `VC_HEADER`.
    pub const HEADER: u8 = 0x01;
    /// `VC_INPUT_TERMINAL`.
    pub const INPUT_TERMINAL: u8 = 0x02;
    /// `VC_OUTPUT_TERMINAL`.
    pub const OUTPUT_TERMINAL: u8 = 0x03;
    /// `VC_PROCESSING_UNIT`.
    pub const PROCESSING_UNIT: u8 = 0x05;
    /// `VC_EXTENSION_UNIT`.
    pub const EXTENSION_UNIT: u8 = 0x06;
    /// `ITT_CAMERA` terminal type.
    pub const ITT_CAMERA: u16 = 0x0201;
}

/// Class-specific VS interface descriptor subtypes.
pub mod vs {
    /// `VS_INPUT_HEADER`.
    pub const INPUT_HEADER: u8 = 0x01;
    /// `VS_FORMAT_UNCOMPRESSED`.
    pub const FORMAT_UNCOMPRESSED: u8 = 0x04;
    /// `VS_FRAME_UNCOMPRESSED`.
    pub const FRAME_UNCOMPRESSED: u8 = 0x05;
    /// `VS_FORMAT_MJPEG`.
    pub const FORMAT_MJPEG: u8 = 0x06;
    /// `VS_FRAME_MJPEG`.
    pub const FRAME_MJPEG: u8 = 0x07;
    /// `VS_COLORFORMAT`.
    pub const COLORFORMAT: u8 = 0x0D;
    /// `VS_FORMAT_FRAME_BASED`.
    pub const FORMAT_FRAME_BASED: u8 = 0x10;
    /// `VS_FRAME_FRAME_BASED`.
    pub const FRAME_FRAME_BASED: u8 = 0x11;
    /// `VS_FORMAT_H264` (UVC 1.5).
    pub const FORMAT_H264: u8 = 0x13;
    /// `VS_FRAME_H264` (UVC 1.5).
    pub const FRAME_H264: u8 = 0x14;
}

/// The tail every UVC format GUID shares after its four-character code
/// (`XXXXXXXX-0000-0010-8000-00AA00389B71`).
pub const GUID_SUFFIX: [u8; 12] = [
    0x00, 0x00, 0x10, 0x00, 0x80, 0x00, 0x00, 0xAA, 0x00, 0x38, 0x9B, 0x71,
];

/// The GUID of a four-character code.
#[must_use]
pub fn guid(fourcc: [u8; 4]) -> [u8; 16] {
    let mut g = [0u8; 16];
    g[..4].copy_from_slice(&fourcc);
    g[4..].copy_from_slice(&GUID_SUFFIX);
    g
}

/// What the pixels of a format are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Codec {
    /// YUV 4:2:2 packed (`YUY2`).
    Yuyv,
    /// YUV 4:2:0, Y plane then interleaved UV (`NV12`).
    Nv12,
    /// Motion JPEG.
    Mjpeg,
    /// H.264 (frame-based with the `H264` GUID, or the UVC 1.5 H.264 format).
    H264,
    /// Anything else, by its four-character code.
    Other([u8; 4]),
}

impl Codec {
    /// The codec of an uncompressed or frame-based format GUID.
    #[must_use]
    pub fn from_guid(g: &[u8; 16]) -> Self {
        match &g[..4] {
            b"YUY2" | b"YUYV" => Codec::Yuyv,
            b"NV12" => Codec::Nv12,
            b"H264" | b"h264" | b"AVC1" | b"avc1" => Codec::H264,
            b"MJPG" => Codec::Mjpeg,
            _ => Codec::Other([g[0], g[1], g[2], g[3]]),
        }
    }

    /// Whether frames of this codec are compressed (variable size).
    #[must_use]
    pub const fn is_compressed(self) -> bool {
        matches!(self, Codec::Mjpeg | Codec::H264)
    }

    /// Lower-case name (`"yuyv"`, `"nv12"`, `"mjpeg"`, `"h264"`, or `"other"`).
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Codec::Yuyv => "yuyv",
            Codec::Nv12 => "nv12",
            Codec::Mjpeg => "mjpeg",
            Codec::H264 => "h264",
            Codec::Other(_) => "other",
        }
    }
}

/// The frame intervals a frame descriptor offers, in 100 ns units.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FrameIntervals {
    /// A list of discrete intervals.
    Discrete(Vec<u32>),
    /// Any interval `min + k * step` up to `max`.
    Continuous {
        /// Shortest interval.
        min: u32,
        /// Longest interval.
        max: u32,
        /// Granularity.
        step: u32,
    },
}

impl FrameIntervals {
    /// The offered interval closest to `wanted` (100 ns units).
    #[must_use]
    pub fn closest(&self, wanted: u32) -> Option<u32> {
        match self {
            FrameIntervals::Discrete(v) => v.iter().copied().min_by_key(|&i| i.abs_diff(wanted)),
            FrameIntervals::Continuous { min, max, step } => {
                if min > max {
                    return None;
                }
                let clamped = wanted.clamp(*min, *max);
                let step = (*step).max(1);
                let k = (clamped - min + step / 2) / step;
                Some((min + k * step).min(*max))
            }
        }
    }

    /// The shortest interval (highest rate).
    #[must_use]
    pub fn shortest(&self) -> Option<u32> {
        match self {
            FrameIntervals::Discrete(v) => v.iter().copied().min(),
            FrameIntervals::Continuous { min, .. } => Some(*min),
        }
    }
}

/// One frame descriptor (a size of a format).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameDesc {
    /// `bFrameIndex` (1-based).
    pub index: u8,
    /// Width in pixels.
    pub width: u16,
    /// Height in pixels.
    pub height: u16,
    /// `dwDefaultFrameInterval`, 100 ns units.
    pub default_interval: u32,
    /// Offered intervals.
    pub intervals: FrameIntervals,
    /// `dwMaxVideoFrameBufferSize` where the descriptor has it (0 otherwise).
    pub max_frame_bytes: u32,
    /// `dwBytesPerLine` of frame-based formats (0 for compressed or unknown).
    pub bytes_per_line: u32,
    /// H.264 `wProfile` (0 for other codecs).
    pub h264_profile: u16,
    /// H.264 `bLevelIDC` (0 for other codecs).
    pub h264_level: u8,
}

/// One format descriptor with its frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FormatDesc {
    /// `bFormatIndex` (1-based).
    pub index: u8,
    /// The descriptor subtype it came from (`vs::FORMAT_*`).
    pub subtype: u8,
    /// What the pixels are.
    pub codec: Codec,
    /// Bits per pixel (uncompressed and frame-based; 0 otherwise).
    pub bits_per_pixel: u8,
    /// `bDefaultFrameIndex`.
    pub default_frame: u8,
    /// Its frames.
    pub frames: Vec<FrameDesc>,
}

impl FormatDesc {
    /// The frame of exactly `width` x `height`.
    #[must_use]
    pub fn frame(&self, width: u16, height: u16) -> Option<&FrameDesc> {
        self.frames
            .iter()
            .find(|f| f.width == width && f.height == height)
    }
}

/// USB endpoint transfer types (`bmAttributes & 3`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransferType {
    /// Control.
    Control,
    /// Isochronous.
    Isochronous,
    /// Bulk.
    Bulk,
    /// Interrupt.
    Interrupt,
}

/// An endpoint of an interface alternate setting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Endpoint {
    /// `bEndpointAddress` (0x80 = IN).
    pub address: u8,
    /// Transfer type.
    pub transfer: TransferType,
    /// Bytes per packet (`wMaxPacketSize & 0x7FF`).
    pub max_packet: u16,
    /// Transactions per microframe (1 + bits 11..12 of `wMaxPacketSize`), high-bandwidth iso.
    pub transactions: u8,
}

impl Endpoint {
    /// Bytes the endpoint moves per (micro)frame: `max_packet * transactions`.
    #[must_use]
    pub fn bytes_per_interval(&self) -> u32 {
        u32::from(self.max_packet) * u32::from(self.transactions)
    }
}

/// An alternate setting of a video-streaming interface.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AltSetting {
    /// `bAlternateSetting`.
    pub alt: u8,
    /// Its endpoints.
    pub endpoints: Vec<Endpoint>,
}

/// A video-streaming interface.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StreamingInterface {
    /// `bInterfaceNumber`.
    pub interface: u8,
    /// `bEndpointAddress` of the `VS_INPUT_HEADER`.
    pub endpoint: u8,
    /// Formats in descriptor order.
    pub formats: Vec<FormatDesc>,
    /// Alternate settings in descriptor order.
    pub alt_settings: Vec<AltSetting>,
}

impl StreamingInterface {
    /// Whether the interface streams isochronously: more than one alternate setting, as
    /// libuvc decides (bulk otherwise).
    #[must_use]
    pub fn is_isochronous(&self) -> bool {
        self.alt_settings.len() > 1
    }

    /// The alternate setting to stream `payload_bytes` per (micro)frame on, as libuvc picks
    /// it: the first whose isochronous IN endpoint moves at least that many bytes per
    /// interval. `None` when none does (or the interface is not isochronous).
    #[must_use]
    pub fn iso_alt_for(&self, payload_bytes: u32) -> Option<(u8, Endpoint)> {
        self.alt_settings.iter().find_map(|a| {
            a.endpoints
                .iter()
                .find(|e| {
                    e.transfer == TransferType::Isochronous
                        && e.address & 0x80 != 0
                        && e.bytes_per_interval() >= payload_bytes
                })
                .map(|e| (a.alt, *e))
        })
    }

    /// The largest isochronous bandwidth of any alternate setting, bytes per interval.
    #[must_use]
    pub fn iso_max_bytes(&self) -> u32 {
        self.alt_settings
            .iter()
            .flat_map(|a| a.endpoints.iter())
            .filter(|e| e.transfer == TransferType::Isochronous)
            .map(Endpoint::bytes_per_interval)
            .max()
            .unwrap_or(0)
    }

    /// The first format of `codec`.
    #[must_use]
    pub fn format(&self, codec: Codec) -> Option<&FormatDesc> {
        self.formats.iter().find(|f| f.codec == codec)
    }

    /// The format with `bFormatIndex == index`.
    #[must_use]
    pub fn format_by_index(&self, index: u8) -> Option<&FormatDesc> {
        self.formats.iter().find(|f| f.index == index)
    }
}

/// The video-control interface.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct VideoControl {
    /// `bInterfaceNumber`.
    pub interface: u8,
    /// `bcdUVC` (0x0100, 0x0110, 0x0150).
    pub uvc_version: u16,
    /// `dwClockFrequency` of the header (deprecated in 1.1+ but still reported), Hz.
    pub clock_hz: u32,
    /// `bTerminalID` of the camera input terminal.
    pub camera_terminal: Option<u8>,
    /// `bUnitID` of the processing unit (brightness, gain, ...).
    pub processing_unit: Option<u8>,
    /// `bUnitID`s of extension units.
    pub extension_units: Vec<u8>,
}

/// The UVC part of a configuration descriptor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UvcDescriptors {
    /// The video-control interface.
    pub control: VideoControl,
    /// The video-streaming interfaces.
    pub streaming: Vec<StreamingInterface>,
}

/// Why a configuration descriptor could not be parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DescriptorError {
    /// A descriptor runs past the end of the data (or has a length below 2).
    #[error("descriptor at byte {offset} has an invalid length")]
    BadLength {
        /// Where it starts.
        offset: usize,
    },
    /// A descriptor is shorter than its type requires.
    #[error("descriptor at byte {offset} (subtype {subtype:#04x}) is too short")]
    TooShort {
        /// Where it starts.
        offset: usize,
        /// Its subtype.
        subtype: u8,
    },
    /// A frame descriptor that follows no format descriptor.
    #[error("frame descriptor at byte {offset} follows no format")]
    FrameWithoutFormat {
        /// Where it starts.
        offset: usize,
    },
    /// No video-control interface with a `VC_HEADER`.
    #[error("no UVC video-control interface")]
    NoVideoControl,
    /// No video-streaming interface with an input header.
    #[error("no UVC video-streaming interface")]
    NoStreaming,
}

fn u16_at(b: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([b[i], b[i + 1]])
}

fn u32_at(b: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]])
}

/// Reads `n` intervals at `at`, or a continuous triple when `n == 0`.
fn intervals(
    d: &[u8],
    at: usize,
    n: u8,
    offset: usize,
    subtype: u8,
) -> Result<FrameIntervals, DescriptorError> {
    let short = DescriptorError::TooShort { offset, subtype };
    if n == 0 {
        if d.len() < at + 12 {
            return Err(short);
        }
        Ok(FrameIntervals::Continuous {
            min: u32_at(d, at),
            max: u32_at(d, at + 4),
            step: u32_at(d, at + 8),
        })
    } else {
        let n = usize::from(n);
        if d.len() < at + 4 * n {
            return Err(short);
        }
        Ok(FrameIntervals::Discrete(
            (0..n).map(|k| u32_at(d, at + 4 * k)).collect(),
        ))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Current {
    None,
    Control,
    Streaming,
    Other,
}

/// Parses the UVC interfaces of a full configuration descriptor (as returned for
/// `GET_DESCRIPTOR(CONFIGURATION)` with `wTotalLength` bytes).
///
/// # Errors
/// [`DescriptorError`] for malformed descriptors or a configuration without UVC interfaces.
pub fn parse_configuration(data: &[u8]) -> Result<UvcDescriptors, DescriptorError> {
    let mut control: Option<VideoControl> = None;
    let mut streaming: Vec<StreamingInterface> = Vec::new();
    let mut current = Current::None;
    let mut current_interface = 0u8;
    let mut pos = 0usize;
    while pos < data.len() {
        let len = usize::from(data[pos]);
        if len < 2 || pos + len > data.len() {
            return Err(DescriptorError::BadLength { offset: pos });
        }
        let d = &data[pos..pos + len];
        let offset = pos;
        pos += len;
        match d[1] {
            dtype::INTERFACE => {
                if len < 9 {
                    return Err(DescriptorError::TooShort { offset, subtype: 0 });
                }
                let (number, alt, class, subclass) = (d[2], d[3], d[5], d[6]);
                current_interface = number;
                current = match (class, subclass) {
                    (CLASS_VIDEO, SUBCLASS_VIDEO_CONTROL) => {
                        if control.is_none() {
                            control = Some(VideoControl {
                                interface: number,
                                ..VideoControl::default()
                            });
                        }
                        Current::Control
                    }
                    (CLASS_VIDEO, SUBCLASS_VIDEO_STREAMING) => {
                        let s = match streaming.iter_mut().find(|s| s.interface == number) {
                            Some(s) => s,
                            None => {
                                streaming.push(StreamingInterface {
                                    interface: number,
                                    endpoint: 0,
                                    formats: Vec::new(),
                                    alt_settings: Vec::new(),
                                });
                                streaming.last_mut().expect("just pushed")
                            }
                        };
                        s.alt_settings.push(AltSetting {
                            alt,
                            endpoints: Vec::new(),
                        });
                        Current::Streaming
                    }
                    _ => Current::Other,
                };
            }
            dtype::ENDPOINT => {
                if len < 7 {
                    return Err(DescriptorError::TooShort { offset, subtype: 0 });
                }
                if current == Current::Streaming
                    && let Some(s) = streaming
                        .iter_mut()
                        .find(|s| s.interface == current_interface)
                    && let Some(a) = s.alt_settings.last_mut()
                {
                    let w = u16_at(d, 4);
                    a.endpoints.push(Endpoint {
                        address: d[2],
                        transfer: match d[3] & 3 {
                            0 => TransferType::Control,
                            1 => TransferType::Isochronous,
                            2 => TransferType::Bulk,
                            _ => TransferType::Interrupt,
                        },
                        max_packet: w & 0x7FF,
                        transactions: 1 + ((w >> 11) & 3) as u8,
                    });
                }
            }
            dtype::CS_INTERFACE => {
                if len < 3 {
                    return Err(DescriptorError::TooShort { offset, subtype: 0 });
                }
                match current {
                    Current::Control => {
                        let c = control.as_mut().expect("set with Current::Control");
                        parse_vc(c, d, offset)?;
                    }
                    Current::Streaming => {
                        let s = streaming
                            .iter_mut()
                            .find(|s| s.interface == current_interface)
                            .expect("set with Current::Streaming");
                        parse_vs(s, d, offset)?;
                    }
                    Current::None | Current::Other => {}
                }
            }
            _ => {}
        }
    }
    let control = control.ok_or(DescriptorError::NoVideoControl)?;
    if control.uvc_version == 0 {
        return Err(DescriptorError::NoVideoControl);
    }
    streaming.retain(|s| s.endpoint != 0 || !s.formats.is_empty());
    if streaming.is_empty() {
        return Err(DescriptorError::NoStreaming);
    }
    Ok(UvcDescriptors { control, streaming })
}

fn parse_vc(c: &mut VideoControl, d: &[u8], offset: usize) -> Result<(), DescriptorError> {
    let subtype = d[2];
    let short = DescriptorError::TooShort { offset, subtype };
    match subtype {
        vc::HEADER => {
            if d.len() < 12 {
                return Err(short);
            }
            c.uvc_version = u16_at(d, 3);
            c.clock_hz = u32_at(d, 7);
        }
        vc::INPUT_TERMINAL => {
            if d.len() < 8 {
                return Err(short);
            }
            if u16_at(d, 4) == vc::ITT_CAMERA {
                c.camera_terminal = Some(d[3]);
            }
        }
        vc::PROCESSING_UNIT => {
            if d.len() < 8 {
                return Err(short);
            }
            c.processing_unit = Some(d[3]);
        }
        vc::EXTENSION_UNIT => {
            if d.len() < 4 {
                return Err(short);
            }
            c.extension_units.push(d[3]);
        }
        _ => {}
    }
    Ok(())
}

fn parse_vs(s: &mut StreamingInterface, d: &[u8], offset: usize) -> Result<(), DescriptorError> {
    let subtype = d[2];
    let short = DescriptorError::TooShort { offset, subtype };
    let format = |s: &mut StreamingInterface,
                  index: u8,
                  codec: Codec,
                  bits_per_pixel: u8,
                  default_frame: u8| {
        s.formats.push(FormatDesc {
            index,
            subtype,
            codec,
            bits_per_pixel,
            default_frame,
            frames: Vec::new(),
        });
    };
    match subtype {
        vs::INPUT_HEADER => {
            if d.len() < 13 {
                return Err(short);
            }
            s.endpoint = d[6];
        }
        vs::FORMAT_UNCOMPRESSED | vs::FORMAT_FRAME_BASED => {
            if d.len() < 23 {
                return Err(short);
            }
            let mut g = [0u8; 16];
            g.copy_from_slice(&d[5..21]);
            format(s, d[3], Codec::from_guid(&g), d[21], d[22]);
        }
        vs::FORMAT_MJPEG => {
            if d.len() < 11 {
                return Err(short);
            }
            format(s, d[3], Codec::Mjpeg, 0, d[6]);
        }
        vs::FORMAT_H264 => {
            if d.len() < 6 {
                return Err(short);
            }
            format(s, d[3], Codec::H264, 0, d[5]);
        }
        vs::FRAME_UNCOMPRESSED | vs::FRAME_MJPEG => {
            if d.len() < 26 {
                return Err(short);
            }
            let f = FrameDesc {
                index: d[3],
                width: u16_at(d, 5),
                height: u16_at(d, 7),
                max_frame_bytes: u32_at(d, 17),
                default_interval: u32_at(d, 21),
                intervals: intervals(d, 26, d[25], offset, subtype)?,
                bytes_per_line: 0,
                h264_profile: 0,
                h264_level: 0,
            };
            push_frame(s, f, offset)?;
        }
        vs::FRAME_FRAME_BASED => {
            if d.len() < 26 {
                return Err(short);
            }
            let f = FrameDesc {
                index: d[3],
                width: u16_at(d, 5),
                height: u16_at(d, 7),
                max_frame_bytes: 0,
                default_interval: u32_at(d, 17),
                intervals: intervals(d, 26, d[21], offset, subtype)?,
                bytes_per_line: u32_at(d, 22),
                h264_profile: 0,
                h264_level: 0,
            };
            push_frame(s, f, offset)?;
        }
        vs::FRAME_H264 => {
            if d.len() < 44 {
                return Err(short);
            }
            let n = d[43];
            if n == 0 {
                return Err(short);
            }
            let f = FrameDesc {
                index: d[3],
                width: u16_at(d, 4),
                height: u16_at(d, 6),
                h264_profile: u16_at(d, 12),
                h264_level: d[14],
                max_frame_bytes: 0,
                default_interval: u32_at(d, 39),
                intervals: intervals(d, 44, n, offset, subtype)?,
                bytes_per_line: 0,
            };
            push_frame(s, f, offset)?;
        }
        _ => {}
    }
    Ok(())
}

fn push_frame(
    s: &mut StreamingInterface,
    f: FrameDesc,
    offset: usize,
) -> Result<(), DescriptorError> {
    s.formats
        .last_mut()
        .ok_or(DescriptorError::FrameWithoutFormat { offset })?
        .frames
        .push(f);
    Ok(())
}
