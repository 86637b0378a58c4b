//! ROS 2 messages without a ROS installation: CDR little-endian encoding and decoding of the
//! message types panoptes records and bridges, their `.msg` definitions as text, and the
//! conversions from panoptes samples.
//!
//! - [`cdr`]: the byte layer ([`cdr::CdrWriter`], [`cdr::CdrReader`]);
//! - [`msg`]: `builtin_interfaces/Time`, `std_msgs/Header`, `sensor_msgs/Image`,
//!   `CompressedImage`, `CameraInfo` (+ `RegionOfInterest`), `Imu` (+ `geometry_msgs`
//!   `Quaternion`, `Vector3`), `foxglove_msgs/CompressedVideo`, `event_camera_msgs/EventPacket`,
//!   each a [`msg::Message`] with `encode` into a reused buffer and a borrowing `decode`;
//! - [`schema`]: each type's name and complete `ros2msg` definition (MCAP schemas, rosbag2);
//! - [`convert`]: frames, raw packets, events, IMU samples and triggers as messages;
//! - [`read`]: MCAP files of these messages read back: an EventPacket topic's events as an
//!   event file, EventPacket and Image topics played by the daemon's `replay` source.
//!
//! ```
//! use panoptes_ros2::msg::{Header, Image, Message, Time};
//!
//! let img = Image {
//!     header: Header { stamp: Time::from_ns(1_500_000_000), frame_id: "pano" },
//!     height: 1,
//!     width: 1,
//!     encoding: panoptes_ros2::encodings::RGB8,
//!     is_bigendian: 0,
//!     step: 3,
//!     data: &[255, 0, 0],
//! };
//! let mut buf = Vec::new();
//! img.encode(&mut buf);
//! assert_eq!(&buf[..4], &[0, 1, 0, 0]);
//! assert_eq!(Image::decode(&buf)?, img);
//! # Ok::<(), panoptes_ros2::DecodeError>(())
//! ```

pub mod cdr;
pub mod convert;
pub mod msg;
pub mod read;
pub mod schema;

pub use schema::Schema;

/// Bytes that are not the CDR message they should be.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The input ends before a field.
    #[error("truncated at byte {offset}: {needed} more bytes needed")]
    Truncated {
        /// Offset of the field, from the start of the message.
        offset: usize,
        /// Bytes it needs.
        needed: usize,
    },
    /// Not little-endian plain CDR.
    #[error("encapsulation {found:02x?} is not CDR little-endian (00 01)")]
    Encapsulation {
        /// The first two bytes.
        found: [u8; 2],
    },
    /// A string without its NUL, empty (no NUL at all) or not UTF-8.
    #[error("malformed string at byte {offset}")]
    String {
        /// Offset of the string's bytes.
        offset: usize,
    },
    /// A `bool` byte other than 0 or 1.
    #[error("bool at byte {offset} is {value}")]
    Bool {
        /// Offset of the byte.
        offset: usize,
        /// Its value.
        value: u8,
    },
}

/// A panoptes sample that has no ROS 2 message.
#[derive(Debug, thiserror::Error)]
pub enum ConvertError {
    /// A frame pixel format without a ROS 2 encoding.
    #[error("pixel format {name} ({code}) has no ROS 2 message")]
    PixelFormat {
        /// The `pixel_format` code.
        code: u32,
        /// Its name.
        name: &'static str,
    },
    /// A raw format without a ROS 2 message.
    #[error("raw format {name} ({code}) has no ROS 2 message (record the decoded stream instead)")]
    RawFormat {
        /// The `raw_format` code.
        code: u32,
        /// Its name.
        name: &'static str,
    },
    /// The payload is shorter than its header says.
    #[error("payload of {got} bytes, its header needs {needed}")]
    PayloadTooShort {
        /// Bytes the header describes.
        needed: u64,
        /// Bytes there are.
        got: u64,
    },
    /// A message larger than a CDR sequence can hold (4 GiB).
    #[error("{bytes} bytes do not fit a ROS 2 message")]
    TooLarge {
        /// The size.
        bytes: u64,
    },
    /// The events cannot be written as EVT 3.0.
    #[error("EVT 3.0 encoding")]
    Evt3(#[source] panoptes_codec::CodecError),
}

/// `sensor_msgs/image_encodings` names (and event_camera_msgs encodings) panoptes writes.
pub mod encodings {
    /// 8-bit RGB.
    pub const RGB8: &str = "rgb8";
    /// 8-bit RGBA.
    pub const RGBA8: &str = "rgba8";
    /// 8-bit BGR.
    pub const BGR8: &str = "bgr8";
    /// 8-bit grey.
    pub const MONO8: &str = "mono8";
    /// 16-bit grey.
    pub const MONO16: &str = "mono16";
    /// One unsigned 16-bit channel (counts, not intensity).
    pub const TYPE_16UC1: &str = "16UC1";
    /// One 32-bit float channel.
    pub const TYPE_32FC1: &str = "32FC1";
    /// YUV 4:2:2 packed Y0 U Y1 V (YUYV).
    pub const YUV422_YUY2: &str = "yuv422_yuy2";
    /// `EventPacket`: Prophesee EVT 3.0 words.
    pub const EVT3: &str = "evt3";
    /// `EventPacket`: external trigger edges, 64 bits each.
    pub const TRIGGER: &str = "trigger";
}

/// `sensor_msgs/distortion_models` names.
pub mod distortion_models {
    /// Radial-tangential k1, k2, t1, t2, k3.
    pub const PLUMB_BOB: &str = "plumb_bob";
    /// Rational polynomial k1..k6 and t1, t2.
    pub const RATIONAL_POLYNOMIAL: &str = "rational_polynomial";
    /// Kannala-Brandt fisheye k1..k4 (OpenCV's fisheye model).
    pub const EQUIDISTANT: &str = "equidistant";
}
