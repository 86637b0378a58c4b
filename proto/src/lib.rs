//! Wire types shared between the panoptes daemon and every subscriber.
//!
//! Everything here lives in iceoryx2 shared memory, so every type is `#[repr(C)]`, uses
//! fixed-width integers only, stores codes as `u32` instead of Rust enums, and carries an
//! explicit versioned `#[type_name]`: a subscriber built against another layout version fails
//! to open the service instead of misreading bytes.
//!
//! This crate knows nothing of the daemon or of iceoryx2's runtime; it only depends on the two
//! tiny iceoryx2 crates that define the `ZeroCopySend` marker and its derive.
//!
//! ```
//! use panoptes_proto::{service_name, Stream, Event};
//! assert_eq!(service_name("pano", Stream::Frames), "panoptes/pano/frames");
//! assert_eq!(core::mem::size_of::<Event>(), 16);
//! ```

pub mod layout;
pub mod pattern;
pub mod sched;

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Prefix of every panoptes service name.
pub const SERVICE_PREFIX: &str = "panoptes";

/// The name reserved for the daemon's own services (`panoptes/daemon/status`).
pub const DAEMON_NODE: &str = "daemon";

/// The data streams a source or plugin can publish.
///
/// This enum is API sugar only; it never enters shared memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stream {
    /// Image frames: [`FrameHeader`] + `[u8]`.
    Frames,
    /// Decoded events: [`EventPacketHeader`] + `[Event]`.
    Events,
    /// The sensor's own words: [`RawPacketHeader`] + `[u8]`.
    Raw,
    /// Inertial samples: [`EventPacketHeader`] + `[ImuSample]`.
    Imu,
    /// External trigger edges: [`EventPacketHeader`] + `[Trigger]`.
    Triggers,
}

impl Stream {
    /// All streams, in contract order.
    pub const ALL: [Stream; 5] = [
        Stream::Frames,
        Stream::Events,
        Stream::Raw,
        Stream::Imu,
        Stream::Triggers,
    ];

    /// The stream's name as it appears in service names.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Stream::Frames => "frames",
            Stream::Events => "events",
            Stream::Raw => "raw",
            Stream::Imu => "imu",
            Stream::Triggers => "triggers",
        }
    }

    /// Parses a stream name (`"frames"`, `"events"`, ...).
    #[must_use]
    pub fn parse(name: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.as_str() == name)
    }
}

impl core::fmt::Display for Stream {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// `panoptes/<node>/<stream>`: the name of a data service (and of its wake-up event service).
#[must_use]
pub fn service_name(node: &str, stream: Stream) -> String {
    format!("{SERVICE_PREFIX}/{node}/{stream}")
}

/// The daemon's status service, `panoptes/daemon/status`.
#[must_use]
pub fn status_service_name() -> String {
    format!("{SERVICE_PREFIX}/{DAEMON_NODE}/status")
}

/// Splits `panoptes/<node>/<stream>` into node and stream; `None` for anything else
/// (including the status service).
#[must_use]
pub fn parse_service_name(name: &str) -> Option<(&str, Stream)> {
    let rest = name.strip_prefix(SERVICE_PREFIX)?.strip_prefix('/')?;
    let (node, stream) = rest.rsplit_once('/')?;
    if node.is_empty() || node.contains('/') {
        return None;
    }
    Some((node, Stream::parse(stream)?))
}

/// Pixel-format codes stored in [`FrameHeader::pixel_format`].
pub mod pixel_format {
    /// Unknown / not set.
    pub const UNKNOWN: u32 = 0;
    /// 8-bit grey, 1 byte per pixel.
    pub const GRAY8: u32 = 1;
    /// 8-bit RGB, 3 bytes per pixel, R first.
    pub const RGB8: u32 = 2;
    /// 8-bit RGBA, 4 bytes per pixel.
    pub const RGBA8: u32 = 3;
    /// 8-bit BGR, 3 bytes per pixel, B first.
    pub const BGR8: u32 = 4;
    /// YUV 4:2:2 packed, Y0 U Y1 V, 2 bytes per pixel.
    pub const YUYV: u32 = 5;
    /// YUV 4:2:0, full-resolution Y plane then interleaved UV plane at half resolution.
    pub const NV12: u32 = 6;
    /// 16-bit little-endian grey.
    pub const GRAY16: u32 = 7;
    /// 32-bit little-endian float, one channel (plugin outputs such as accumulators, time
    /// surfaces and voxel grids; see [`crate::FrameHeader::planes`]).
    pub const F32: u32 = 8;
    /// 16-bit little-endian unsigned counts, one channel (event histograms).
    pub const U16: u32 = 9;
    /// A whole JPEG image (compressed; stride is 0).
    pub const MJPEG: u32 = 16;
    /// One H.264 access unit in Annex-B byte-stream form (compressed; stride is 0).
    pub const H264: u32 = 17;

    /// Human-readable name of a code (`"rgb8"`, ...), `"unknown"` for anything else.
    #[must_use]
    pub const fn name(code: u32) -> &'static str {
        match code {
            GRAY8 => "gray8",
            RGB8 => "rgb8",
            RGBA8 => "rgba8",
            BGR8 => "bgr8",
            YUYV => "yuyv",
            NV12 => "nv12",
            GRAY16 => "gray16",
            F32 => "f32",
            U16 => "u16",
            MJPEG => "mjpeg",
            H264 => "h264",
            _ => "unknown",
        }
    }

    /// Bytes per pixel for packed uncompressed formats (`None` for planar or compressed ones).
    #[must_use]
    pub const fn bytes_per_pixel(code: u32) -> Option<u32> {
        match code {
            GRAY8 => Some(1),
            RGB8 | BGR8 => Some(3),
            RGBA8 | F32 => Some(4),
            YUYV | GRAY16 | U16 => Some(2),
            _ => None,
        }
    }

    /// Payload bytes needed for an image of this format with `stride` bytes per row (`None`
    /// for compressed formats).
    #[must_use]
    pub const fn image_len(code: u32, height: u32, stride: u32) -> Option<u64> {
        match code {
            NV12 => Some(stride as u64 * height as u64 + stride as u64 * height.div_ceil(2) as u64),
            _ => match bytes_per_pixel(code) {
                Some(_) => Some(stride as u64 * height as u64),
                None => None,
            },
        }
    }
}

/// Raw-format codes stored in [`RawPacketHeader::format`].
pub mod raw_format {
    /// Unknown / not set.
    pub const UNKNOWN: u32 = 0;
    /// Prophesee EVT 2.0 (32-bit little-endian words).
    pub const EVT2: u32 = 1;
    /// Prophesee EVT 2.1 (64-bit little-endian words).
    pub const EVT21: u32 = 2;
    /// Prophesee EVT 2.1 with the two 32-bit halves swapped (IMX636 `endianness=legacy`).
    pub const EVT21_LEGACY: u32 = 3;
    /// Prophesee EVT 3.0 (16-bit little-endian words).
    pub const EVT3: u32 = 4;
    /// iniVation DAVIS USB data words (libcaer's 16-bit little-endian protocol).
    pub const DAVIS_USB: u32 = 5;
    /// A panoptes test pattern (deterministic mode).
    pub const TEST_PATTERN: u32 = 15;
    /// Compressed MJPEG video frames as the camera sent them.
    pub const MJPEG: u32 = 16;
    /// Compressed H.264 video as the camera sent it (Annex B).
    pub const H264: u32 = 17;

    /// Human-readable name of a code (`"evt3"`, ...).
    #[must_use]
    pub const fn name(code: u32) -> &'static str {
        match code {
            EVT2 => "evt2",
            EVT21 => "evt21",
            EVT21_LEGACY => "evt21-legacy",
            EVT3 => "evt3",
            DAVIS_USB => "davis-usb",
            TEST_PATTERN => "test-pattern",
            MJPEG => "mjpeg",
            H264 => "h264",
            _ => "unknown",
        }
    }
}

/// Bits of [`FrameHeader::flags`], [`EventPacketHeader::flags`] and [`RawPacketHeader::flags`].
pub mod flags {
    /// The payload follows the deterministic test pattern of [`crate::pattern`].
    pub const TEST_PATTERN: u32 = 1 << 0;
    /// The first sample after the source lost data (a ring overflow, a dropped transfer).
    pub const FIRST_AFTER_OVERFLOW: u32 = 1 << 1;
    /// A plugin's output computed from incomplete input: the plugin fell behind its input
    /// stream and missed samples that belong to this output (an event representation's window
    /// lacks their events). The plugin's `input_lost` in `panoptes status` counts them.
    pub const INPUT_LOST: u32 = 1 << 2;
}

/// The user header of a `frames` service; the payload is `[u8]` of `payload_len` bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("panoptes::FrameHeader.v3")]
pub struct FrameHeader {
    /// Sequence number of this frame on this service, starting at 0, without gaps at the source.
    pub seq: u64,
    /// Sensor timestamp of the frame (start of exposure), microseconds.
    pub t_us: i64,
    /// Host `CLOCK_MONOTONIC` at publish, nanoseconds.
    pub host_ns: u64,
    /// Bytes of payload that belong to the image (the shared-memory slice may be larger).
    pub payload_len: u64,
    /// Frames the source lost immediately before this one.
    pub dropped_before: u64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes per row (0 for compressed formats).
    pub stride: u32,
    /// A [`pixel_format`] code.
    pub pixel_format: u32,
    /// Exposure time, microseconds (0 when unknown).
    pub exposure_us: u32,
    /// [`flags`] bits.
    pub flags: u32,
    /// Planes of `height` rows each (0 and 1 both mean one plane). Event representations
    /// publish several: a histogram or time surface has 2 ([OFF, ON]), a voxel grid one per
    /// bin; the payload is `planes * height * stride` bytes.
    pub planes: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// End of the sensor time the frame covers, microseconds (exclusive): for an event
    /// representation, the window is [`t_us`, `t_end_us`); for a camera frame, the end of the
    /// exposure (or `t_us` when unknown).
    ///
    /// [`t_us`]: FrameHeader::t_us
    /// [`t_end_us`]: FrameHeader::t_end_us
    pub t_end_us: i64,
    /// Host `CLOCK_MONOTONIC` estimate of ``t_us``, nanoseconds: the source's clock fit (a
    /// drift-tracking map from sensor time to host time, see `panoptes status`) for cameras,
    /// exact for simulated and replayed sources; 0 when unknown (no fit yet).
    pub t_host_ns: u64,
    /// Host `CLOCK_MONOTONIC` when the data arrived (the completion of the USB buffer the
    /// frame's last data came from), nanoseconds; 0 for sources without an arrival (simulations).
    pub arrival_ns: u64,
}

impl FrameHeader {
    /// Number of planes (at least 1).
    #[must_use]
    pub const fn plane_count(&self) -> u32 {
        if self.planes == 0 { 1 } else { self.planes }
    }
}

/// The user header of an `events`, `imu` or `triggers` service; the payload is a slice of
/// `count` elements ([`Event`], [`ImuSample`] or [`Trigger`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("panoptes::EventPacketHeader.v2")]
pub struct EventPacketHeader {
    /// Sequence number of this packet on this service, starting at 0.
    pub seq: u64,
    /// Number of elements in the payload.
    pub count: u64,
    /// Timestamp of the first element, microseconds (when `count` is 0: the end of the sensor
    /// time the packet covers, so consumers see time advance through quiet periods).
    pub t_first_us: i64,
    /// Timestamp of the last element, microseconds (when `count` is 0: as `t_first_us`).
    pub t_last_us: i64,
    /// Host `CLOCK_MONOTONIC` at publish, nanoseconds.
    pub host_ns: u64,
    /// Elements the source lost between the previous packet and this one.
    pub dropped_before: u64,
    /// Sensor width in pixels.
    pub width: u32,
    /// Sensor height in pixels.
    pub height: u32,
    /// [`flags`] bits.
    pub flags: u32,
    /// Reserved, zero.
    pub reserved: u32,
    /// Host `CLOCK_MONOTONIC` estimate of ``t_first_us``, nanoseconds: the source's clock fit (a
    /// drift-tracking map from sensor time to host time, see `panoptes status`) for cameras,
    /// exact for simulated and replayed sources; 0 when unknown (no fit yet).
    pub t_host_ns: u64,
    /// Host `CLOCK_MONOTONIC` when the data arrived (the completion of the USB buffer the
    /// packet's elements came from), nanoseconds; 0 for sources without an arrival (simulations).
    pub arrival_ns: u64,
}

/// The user header of a `raw` service; the payload is `[u8]` of `len` bytes of sensor words.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("panoptes::RawPacketHeader.v2")]
pub struct RawPacketHeader {
    /// Sequence number of this packet on this service, starting at 0.
    pub seq: u64,
    /// Host `CLOCK_MONOTONIC` at publish, nanoseconds.
    pub host_ns: u64,
    /// Sensor time of the first word when known, microseconds, else -1.
    pub t_first_us: i64,
    /// Sensor time of the last word when known, microseconds, else -1.
    pub t_last_us: i64,
    /// Bytes of sensor words in the payload.
    pub len: u64,
    /// A [`raw_format`] code.
    pub format: u32,
    /// Sensor width in pixels.
    pub width: u32,
    /// Sensor height in pixels.
    pub height: u32,
    /// [`flags`] bits.
    pub flags: u32,
    /// Host `CLOCK_MONOTONIC` estimate of ``t_first_us``, nanoseconds: the source's clock fit (a
    /// drift-tracking map from sensor time to host time, see `panoptes status`) for cameras,
    /// exact for simulated and replayed sources; 0 when unknown (no fit yet, or `t_first_us` is -1).
    pub t_host_ns: u64,
    /// Host `CLOCK_MONOTONIC` when the data arrived (the completion of the USB buffer the
    /// words came from), nanoseconds; 0 for sources without an arrival (simulations).
    pub arrival_ns: u64,
}

/// One change-detection event: 16 bytes, naturally aligned for numpy structured views.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, ZeroCopySend)]
#[type_name("panoptes::Event.v1")]
pub struct Event {
    /// Timestamp, microseconds.
    pub t: i64,
    /// Column.
    pub x: u16,
    /// Row.
    pub y: u16,
    /// Polarity: 1 = ON (brighter), 0 = OFF.
    pub p: u8,
    /// Padding, zero.
    pub pad: [u8; 3],
}

impl Event {
    /// An event with zeroed padding.
    #[must_use]
    pub const fn new(t: i64, x: u16, y: u16, p: u8) -> Event {
        Event {
            t,
            x,
            y,
            p,
            pad: [0; 3],
        }
    }
}

/// One inertial sample (accelerometer, gyroscope, temperature).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("panoptes::ImuSample.v1")]
pub struct ImuSample {
    /// Timestamp, microseconds.
    pub t_us: i64,
    /// Acceleration x, y, z in g.
    pub accel_g: [f32; 3],
    /// Angular velocity x, y, z in degrees per second.
    pub gyro_dps: [f32; 3],
    /// Temperature in degrees Celsius.
    pub temperature_c: f32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// One external trigger edge.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("panoptes::Trigger.v1")]
pub struct Trigger {
    /// Timestamp, microseconds.
    pub t_us: i64,
    /// Input channel.
    pub channel: u32,
    /// Level after the edge: 1 rising, 0 falling.
    pub value: u32,
}

/// The user header of the daemon's status service (`panoptes/daemon/status`); the payload is
/// `[u8]` holding `len` bytes of UTF-8 JSON (see the client library's `StatusReport`).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("panoptes::StatusHeader.v1")]
pub struct StatusHeader {
    /// Sequence number of this report.
    pub seq: u64,
    /// Host `CLOCK_MONOTONIC` at publish, nanoseconds.
    pub host_ns: u64,
    /// Bytes of JSON in the payload.
    pub len: u64,
}

/// `panoptes/<node>/camera_info`: the calibration of a lens plugin's images (`dewarp`), a
/// publish-subscribe service with history 1 (a late subscriber gets the current one at once):
/// [`CameraInfoHeader`] + `[CameraCalibration]`, published when the plugin starts and after
/// each change (a new view orientation through `panoptes set`). Not a data stream: `panoptes
/// list` does not show it; `panoptes record ... OUT.mcap` records it beside the node's frames
/// as `sensor_msgs/msg/CameraInfo`.
#[must_use]
pub fn camera_info_service_name(node: &str) -> String {
    format!("{SERVICE_PREFIX}/{node}/camera_info")
}

/// [`CameraCalibration::role`] codes.
pub mod calibration_role {
    /// The node's own output frames, plane [`crate::CameraCalibration::plane`]: an ideal
    /// pinhole view (no distortion, `r` the identity).
    pub const VIEW: u32 = 1;
    /// The lens of the node's input frames, as ROS's rectification of that view sees it: the
    /// lens's `k` and distortion, `r` the rotation from the lens's frame to the view's, `p` the
    /// view's projection, so rectifying the raw input image gives plane `plane` of the output.
    pub const LENS: u32 = 2;
}

/// [`CameraCalibration::distortion_model`] codes (ROS's `sensor_msgs/distortion_models`).
pub mod distortion_model {
    /// `plumb_bob`: `d` = k1, k2, p1, p2, k3 (all 0 for an ideal pinhole).
    pub const PLUMB_BOB: u32 = 1;
    /// `equidistant`: `d` = the Kannala-Brandt k1..k4 (OpenCV fisheye; all 0 for an ideal
    /// equidistant lens).
    pub const EQUIDISTANT: u32 = 2;

    /// ROS's name of a code (`"plumb_bob"`, `"equidistant"`), `"unknown"` otherwise.
    #[must_use]
    pub const fn name(code: u32) -> &'static str {
        match code {
            PLUMB_BOB => "plumb_bob",
            EQUIDISTANT => "equidistant",
            _ => "unknown",
        }
    }
}

/// The user header of a `camera_info` service; the payload is `count` [`CameraCalibration`]s.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("panoptes::CameraInfoHeader.v1")]
pub struct CameraInfoHeader {
    /// Sequence number of this sample, starting at 0.
    pub seq: u64,
    /// Host `CLOCK_MONOTONIC` at publish, nanoseconds.
    pub host_ns: u64,
    /// Calibrations in the payload.
    pub count: u64,
    /// Changes of the calibration since the plugin started (0: the initial one).
    pub revision: u64,
}

/// One camera calibration in ROS's `CameraInfo` terms (row-major matrices, pixels).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("panoptes::CameraCalibration.v1")]
pub struct CameraCalibration {
    /// A [`calibration_role`] code.
    pub role: u32,
    /// The output plane (view index) it belongs to.
    pub plane: u32,
    /// Width of the whole image the calibration refers to, pixels.
    pub width: u32,
    /// Height of the whole image, pixels (stacked planes: all of them).
    pub height: u32,
    /// Window of the image this camera covers: left column.
    pub roi_x: u32,
    /// Top row.
    pub roi_y: u32,
    /// Columns.
    pub roi_width: u32,
    /// Rows.
    pub roi_height: u32,
    /// A [`distortion_model`] code.
    pub distortion_model: u32,
    /// Coefficients of `d` in use.
    pub d_len: u32,
    /// Distortion coefficients.
    pub d: [f64; 8],
    /// Intrinsic matrix (3x3), in the whole image's pixels.
    pub k: [f64; 9],
    /// Rectification rotation (3x3).
    pub r: [f64; 9],
    /// Projection matrix (3x4), in the whole image's pixels.
    pub p: [f64; 12],
}

/// The daemon's control service (`panoptes/daemon/control`, request-response):
/// [`ControlRequest`] in, [`ControlResponse`] out (`panoptes set`).
#[must_use]
pub fn control_service_name() -> String {
    format!("{SERVICE_PREFIX}/{DAEMON_NODE}/control")
}

/// Longest source or plugin name a control request carries, bytes.
pub const CONTROL_TARGET_MAX: usize = 128;
/// Longest key a control request carries, bytes.
pub const CONTROL_KEY_MAX: usize = 128;
/// Longest value a control request carries, bytes.
pub const CONTROL_VALUE_MAX: usize = 1024;
/// Longest message a control response carries, bytes.
pub const CONTROL_MESSAGE_MAX: usize = 1024;

/// [`ControlResponse::code`]: the change was applied (the message says what was written).
pub const CONTROL_OK: u32 = 0;
/// [`ControlResponse::code`]: no source or plugin has that name.
pub const CONTROL_UNKNOWN_TARGET: u32 = 1;
/// [`ControlResponse::code`]: the target has no such parameter.
pub const CONTROL_UNKNOWN_KEY: u32 = 2;
/// [`ControlResponse::code`]: the value is malformed or out of range.
pub const CONTROL_BAD_VALUE: u32 = 3;
/// [`ControlResponse::code`]: the device refused or failed the change.
pub const CONTROL_DEVICE: u32 = 4;
/// [`ControlResponse::code`]: the target did not answer in time (stalled or restarting).
pub const CONTROL_TIMEOUT: u32 = 5;
/// [`ControlResponse::code`]: the request itself was malformed (lengths, UTF-8).
pub const CONTROL_MALFORMED: u32 = 6;

/// Copies `text` into `buf`, returning its length; `None` when it does not fit.
fn put(buf: &mut [u8], text: &str) -> Option<u32> {
    let b = text.as_bytes();
    let dst = buf.get_mut(..b.len())?;
    dst.copy_from_slice(b);
    u32::try_from(b.len()).ok()
}

/// The first `len` bytes of `buf` as UTF-8; `None` when out of range or not UTF-8.
fn get(buf: &[u8], len: u32) -> Option<&str> {
    core::str::from_utf8(buf.get(..usize::try_from(len).ok()?)?).ok()
}

/// `panoptes set TARGET KEY VALUE`: change a runtime parameter of a source or plugin.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("panoptes::ControlRequest.v1")]
pub struct ControlRequest {
    /// Bytes of `target` in use.
    pub target_len: u32,
    /// Bytes of `key` in use.
    pub key_len: u32,
    /// Bytes of `value` in use.
    pub value_len: u32,
    /// Reserved, 0.
    pub reserved: u32,
    /// The source or plugin name, UTF-8.
    pub target: [u8; CONTROL_TARGET_MAX],
    /// The parameter, UTF-8.
    pub key: [u8; CONTROL_KEY_MAX],
    /// The new value, UTF-8.
    pub value: [u8; CONTROL_VALUE_MAX],
}

impl Default for ControlRequest {
    fn default() -> Self {
        ControlRequest {
            target_len: 0,
            key_len: 0,
            value_len: 0,
            reserved: 0,
            target: [0; CONTROL_TARGET_MAX],
            key: [0; CONTROL_KEY_MAX],
            value: [0; CONTROL_VALUE_MAX],
        }
    }
}

impl ControlRequest {
    /// A request; `None` when a part is longer than its field.
    #[must_use]
    pub fn new(target: &str, key: &str, value: &str) -> Option<Self> {
        let mut r = ControlRequest::default();
        r.target_len = put(&mut r.target, target)?;
        r.key_len = put(&mut r.key, key)?;
        r.value_len = put(&mut r.value, value)?;
        Some(r)
    }

    /// The target, key and value; `None` when the lengths or the UTF-8 are wrong.
    #[must_use]
    pub fn parts(&self) -> Option<(&str, &str, &str)> {
        Some((
            get(&self.target, self.target_len)?,
            get(&self.key, self.key_len)?,
            get(&self.value, self.value_len)?,
        ))
    }
}

/// The daemon's answer to a [`ControlRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("panoptes::ControlResponse.v1")]
pub struct ControlResponse {
    /// `CONTROL_OK`, `CONTROL_UNKNOWN_TARGET`, ... (u32 code, never a Rust enum).
    pub code: u32,
    /// Bytes of `message` in use.
    pub message_len: u32,
    /// What was done, or why not, UTF-8 (cut at a character boundary when too long).
    pub message: [u8; CONTROL_MESSAGE_MAX],
}

impl Default for ControlResponse {
    fn default() -> Self {
        ControlResponse {
            code: CONTROL_OK,
            message_len: 0,
            message: [0; CONTROL_MESSAGE_MAX],
        }
    }
}

impl ControlResponse {
    /// A response; a message longer than the field is cut at a character boundary.
    #[must_use]
    pub fn new(code: u32, message: &str) -> Self {
        let mut end = message.len().min(CONTROL_MESSAGE_MAX);
        while !message.is_char_boundary(end) {
            end -= 1;
        }
        let mut r = ControlResponse {
            code,
            ..ControlResponse::default()
        };
        r.message_len = put(&mut r.message, &message[..end]).unwrap_or(0);
        r
    }

    /// The message; empty when malformed.
    #[must_use]
    pub fn message(&self) -> &str {
        get(&self.message, self.message_len).unwrap_or("")
    }
}

// Compile-time proof that every wire type is ZeroCopySend.
const _: () = {
    const fn assert_zero_copy<T: ZeroCopySend>() {}
    assert_zero_copy::<FrameHeader>();
    assert_zero_copy::<EventPacketHeader>();
    assert_zero_copy::<RawPacketHeader>();
    assert_zero_copy::<Event>();
    assert_zero_copy::<ImuSample>();
    assert_zero_copy::<Trigger>();
    assert_zero_copy::<StatusHeader>();
    assert_zero_copy::<ControlRequest>();
    assert_zero_copy::<ControlResponse>();
    assert_zero_copy::<CameraInfoHeader>();
    assert_zero_copy::<CameraCalibration>();
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_messages_round_trip_and_refuse_overlong_parts() {
        let Some(r) = ControlRequest::new("cam", "bias_diff_on", "20") else {
            panic!("a short request fits");
        };
        assert_eq!(r.parts(), Some(("cam", "bias_diff_on", "20")));
        assert!(ControlRequest::new("cam", &"k".repeat(CONTROL_KEY_MAX + 1), "1").is_none());
        let mut bad = r;
        bad.key_len = 4000;
        assert_eq!(bad.parts(), None);
        let long = "é".repeat(CONTROL_MESSAGE_MAX);
        let resp = ControlResponse::new(CONTROL_BAD_VALUE, &long);
        assert_eq!(resp.code, CONTROL_BAD_VALUE);
        assert!(resp.message().len() <= CONTROL_MESSAGE_MAX && resp.message().starts_with('é'));
        assert_eq!(control_service_name(), "panoptes/daemon/control");
    }

    #[test]
    fn service_names_round_trip() {
        for s in Stream::ALL {
            let name = service_name("cam0", s);
            assert_eq!(parse_service_name(&name), Some(("cam0", s)));
        }
        assert_eq!(parse_service_name(&status_service_name()), None);
        assert_eq!(parse_service_name("panoptes/a/b/frames"), None);
        assert_eq!(parse_service_name("other/a/frames"), None);
        assert_eq!(parse_service_name("panoptes//frames"), None);
    }

    #[test]
    fn image_lengths() {
        use pixel_format::*;
        assert_eq!(image_len(RGB8, 2, 12), Some(24));
        assert_eq!(image_len(NV12, 3, 4), Some(12 + 8));
        assert_eq!(image_len(MJPEG, 3, 0), None);
    }
}
