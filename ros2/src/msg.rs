//! The message types, field for field as their `.msg` definitions (see [`crate::schema`]).
//!
//! Strings and byte sequences borrow: encoding writes straight from the caller's slices,
//! decoding lends slices of the input. Every type encodes into a reused `Vec<u8>`
//! ([`Message::encode`]) and decodes from one message's bytes ([`Message::decode`]).

use std::borrow::Cow;

use crate::DecodeError;
use crate::cdr::{CdrReader, CdrWriter};
use crate::schema::{self, Schema};

/// A ROS 2 message this crate encodes and decodes.
pub trait Message<'a>: Sized {
    /// Its type name and complete `ros2msg` definition.
    const SCHEMA: Schema;

    /// Writes the fields (after the encapsulation header).
    fn write(&self, w: &mut CdrWriter<'_>);

    /// Reads the fields.
    ///
    /// # Errors
    /// A [`DecodeError`] for bytes that do not hold this message.
    fn read(r: &mut CdrReader<'a>) -> Result<Self, DecodeError>;

    /// The whole message (encapsulation header and fields) into `out`, cleared first.
    fn encode(&self, out: &mut Vec<u8>) {
        let mut w = CdrWriter::new(out);
        self.write(&mut w);
    }

    /// A whole message; trailing bytes are allowed (CDR senders may pad the end).
    ///
    /// # Errors
    /// A [`DecodeError`] for bytes that do not hold this message.
    fn decode(bytes: &'a [u8]) -> Result<Self, DecodeError> {
        let mut r = CdrReader::new(bytes)?;
        Self::read(&mut r)
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second, [0, 1e9).
    pub nanosec: u32,
}

impl Time {
    /// A time from nanoseconds since the clock's epoch (seconds saturate at `i32::MAX`).
    #[must_use]
    pub fn from_ns(ns: u64) -> Time {
        Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the epoch (negative times give 0).
    #[must_use]
    pub fn as_ns(self) -> u64 {
        u64::try_from(self.sec).map_or(0, |s| s * 1_000_000_000 + u64::from(self.nanosec))
    }

    fn write(&self, w: &mut CdrWriter<'_>) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }

    fn read(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
        Ok(Time {
            sec: r.i32()?,
            nanosec: r.u32()?,
        })
    }
}

impl Message<'_> for Time {
    const SCHEMA: Schema = schema::TIME;
    fn write(&self, w: &mut CdrWriter<'_>) {
        Time::write(self, w);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
        Time::read(r)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Header<'a> {
    /// Time of the data.
    pub stamp: Time,
    /// Coordinate frame (panoptes: the source or plugin name).
    pub frame_id: &'a str,
}

impl<'a> Message<'a> for Header<'a> {
    const SCHEMA: Schema = schema::HEADER;
    fn write(&self, w: &mut CdrWriter<'_>) {
        self.stamp.write(w);
        w.string(self.frame_id);
    }
    fn read(r: &mut CdrReader<'a>) -> Result<Self, DecodeError> {
        Ok(Header {
            stamp: Time::read(r)?,
            frame_id: r.string()?,
        })
    }
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Image<'a> {
    /// Stamp and frame.
    pub header: Header<'a>,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel layout (see [`crate::encodings`]).
    pub encoding: &'a str,
    /// 1 when multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// `step * height` bytes.
    pub data: &'a [u8],
}

/// Writes an `Image`'s fields up to (not including) its data.
pub(crate) fn write_image_head(w: &mut CdrWriter<'_>, img: &Image<'_>) {
    img.header.write(w);
    w.u32(img.height);
    w.u32(img.width);
    w.string(img.encoding);
    w.u8(img.is_bigendian);
    w.u32(img.step);
}

impl<'a> Message<'a> for Image<'a> {
    const SCHEMA: Schema = schema::IMAGE;
    fn write(&self, w: &mut CdrWriter<'_>) {
        write_image_head(w, self);
        w.bytes(self.data);
    }
    fn read(r: &mut CdrReader<'a>) -> Result<Self, DecodeError> {
        Ok(Image {
            header: Header::read(r)?,
            height: r.u32()?,
            width: r.u32()?,
            encoding: r.string()?,
            is_bigendian: r.u8()?,
            step: r.u32()?,
            data: r.bytes()?,
        })
    }
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CompressedImage<'a> {
    /// Stamp and frame.
    pub header: Header<'a>,
    /// `jpeg`, `png`, ...
    pub format: &'a str,
    /// The compressed image.
    pub data: &'a [u8],
}

impl<'a> Message<'a> for CompressedImage<'a> {
    const SCHEMA: Schema = schema::COMPRESSED_IMAGE;
    fn write(&self, w: &mut CdrWriter<'_>) {
        self.header.write(w);
        w.string(self.format);
        w.bytes(self.data);
    }
    fn read(r: &mut CdrReader<'a>) -> Result<Self, DecodeError> {
        Ok(CompressedImage {
            header: Header::read(r)?,
            format: r.string()?,
            data: r.bytes()?,
        })
    }
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RegionOfInterest {
    /// Left column.
    pub x_offset: u32,
    /// Top row.
    pub y_offset: u32,
    /// Rows (0: the full image).
    pub height: u32,
    /// Columns (0: the full image).
    pub width: u32,
    /// Whether the window is to be rectified.
    pub do_rectify: bool,
}

impl Message<'_> for RegionOfInterest {
    const SCHEMA: Schema = schema::REGION_OF_INTEREST;
    fn write(&self, w: &mut CdrWriter<'_>) {
        w.u32(self.x_offset);
        w.u32(self.y_offset);
        w.u32(self.height);
        w.u32(self.width);
        w.bool(self.do_rectify);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
        Ok(RegionOfInterest {
            x_offset: r.u32()?,
            y_offset: r.u32()?,
            height: r.u32()?,
            width: r.u32()?,
            do_rectify: r.bool()?,
        })
    }
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraInfo<'a> {
    /// Stamp and frame.
    pub header: Header<'a>,
    /// Rows of the calibrated image.
    pub height: u32,
    /// Columns of the calibrated image.
    pub width: u32,
    /// `plumb_bob`, `equidistant`, ... (see [`crate::distortion_models`]).
    pub distortion_model: &'a str,
    /// Distortion coefficients of the model.
    pub d: Cow<'a, [f64]>,
    /// Intrinsic matrix, row-major.
    pub k: [f64; 9],
    /// Rectification rotation, row-major.
    pub r: [f64; 9],
    /// Projection matrix, row-major.
    pub p: [f64; 12],
    /// Horizontal binning (0 and 1: none).
    pub binning_x: u32,
    /// Vertical binning.
    pub binning_y: u32,
    /// Window of the calibrated image.
    pub roi: RegionOfInterest,
}

impl<'a> Message<'a> for CameraInfo<'a> {
    const SCHEMA: Schema = schema::CAMERA_INFO;
    fn write(&self, w: &mut CdrWriter<'_>) {
        self.header.write(w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(self.distortion_model);
        w.f64_seq(&self.d);
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        w.u32(self.binning_x);
        w.u32(self.binning_y);
        self.roi.write(w);
    }
    fn read(r: &mut CdrReader<'a>) -> Result<Self, DecodeError> {
        Ok(CameraInfo {
            header: Header::read(r)?,
            height: r.u32()?,
            width: r.u32()?,
            distortion_model: r.string()?,
            d: Cow::Owned(r.f64_seq()?),
            k: r.f64_array()?,
            r: r.f64_array()?,
            p: r.f64_array()?,
            binning_x: r.u32()?,
            binning_y: r.u32()?,
            roi: RegionOfInterest::read(r)?,
        })
    }
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    /// The identity, as the definition's defaults.
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Message<'_> for Quaternion {
    const SCHEMA: Schema = schema::QUATERNION;
    fn write(&self, w: &mut CdrWriter<'_>) {
        w.f64_array(&[self.x, self.y, self.z, self.w]);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
        let [x, y, z, w] = r.f64_array()?;
        Ok(Quaternion { x, y, z, w })
    }
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

impl Message<'_> for Vector3 {
    const SCHEMA: Schema = schema::VECTOR3;
    fn write(&self, w: &mut CdrWriter<'_>) {
        w.f64_array(&[self.x, self.y, self.z]);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, DecodeError> {
        let [x, y, z] = r.f64_array()?;
        Ok(Vector3 { x, y, z })
    }
}

/// `sensor_msgs/msg/Imu`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Imu<'a> {
    /// Stamp and frame.
    pub header: Header<'a>,
    /// Orientation (unknown: `orientation_covariance[0] == -1`).
    pub orientation: Quaternion,
    /// Row-major 3x3 covariance about x, y, z.
    pub orientation_covariance: [f64; 9],
    /// rad/s.
    pub angular_velocity: Vector3,
    /// Row-major 3x3 covariance (all 0: unknown).
    pub angular_velocity_covariance: [f64; 9],
    /// m/s^2.
    pub linear_acceleration: Vector3,
    /// Row-major 3x3 covariance (all 0: unknown).
    pub linear_acceleration_covariance: [f64; 9],
}

impl<'a> Message<'a> for Imu<'a> {
    const SCHEMA: Schema = schema::IMU;
    fn write(&self, w: &mut CdrWriter<'_>) {
        self.header.write(w);
        self.orientation.write(w);
        w.f64_array(&self.orientation_covariance);
        self.angular_velocity.write(w);
        w.f64_array(&self.angular_velocity_covariance);
        self.linear_acceleration.write(w);
        w.f64_array(&self.linear_acceleration_covariance);
    }
    fn read(r: &mut CdrReader<'a>) -> Result<Self, DecodeError> {
        Ok(Imu {
            header: Header::read(r)?,
            orientation: Quaternion::read(r)?,
            orientation_covariance: r.f64_array()?,
            angular_velocity: Vector3::read(r)?,
            angular_velocity_covariance: r.f64_array()?,
            linear_acceleration: Vector3::read(r)?,
            linear_acceleration_covariance: r.f64_array()?,
        })
    }
}

/// `foxglove_msgs/msg/CompressedVideo`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CompressedVideo<'a> {
    /// Time of the frame.
    pub timestamp: Time,
    /// Coordinate frame.
    pub frame_id: &'a str,
    /// One frame of the bitstream (H.264: an Annex B access unit).
    pub data: &'a [u8],
    /// `h264`, `h265`, `vp9`, `av1`.
    pub format: &'a str,
}

impl<'a> Message<'a> for CompressedVideo<'a> {
    const SCHEMA: Schema = schema::COMPRESSED_VIDEO;
    fn write(&self, w: &mut CdrWriter<'_>) {
        self.timestamp.write(w);
        w.string(self.frame_id);
        w.bytes(self.data);
        w.string(self.format);
    }
    fn read(r: &mut CdrReader<'a>) -> Result<Self, DecodeError> {
        Ok(CompressedVideo {
            timestamp: Time::read(r)?,
            frame_id: r.string()?,
            data: r.bytes()?,
            format: r.string()?,
        })
    }
}

/// `event_camera_msgs/msg/EventPacket`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EventPacket<'a> {
    /// Stamp (host time of the first event) and frame.
    pub header: Header<'a>,
    /// Sensor rows.
    pub height: u32,
    /// Sensor columns.
    pub width: u32,
    /// Packet sequence number.
    pub seq: u64,
    /// The encoding's time base (see [`crate::convert`] for what panoptes writes).
    pub time_base: u64,
    /// `evt3`, `trigger`, ...
    pub encoding: &'a str,
    /// Whether the words are big-endian (panoptes: never).
    pub is_bigendian: bool,
    /// The encoded events.
    pub events: &'a [u8],
}

/// Writes an `EventPacket`'s fields up to (not including) its events.
pub(crate) fn write_event_packet_head(w: &mut CdrWriter<'_>, p: &EventPacket<'_>) {
    p.header.write(w);
    w.u32(p.height);
    w.u32(p.width);
    w.u64(p.seq);
    w.u64(p.time_base);
    w.string(p.encoding);
    w.bool(p.is_bigendian);
}

impl<'a> Message<'a> for EventPacket<'a> {
    const SCHEMA: Schema = schema::EVENT_PACKET;
    fn write(&self, w: &mut CdrWriter<'_>) {
        write_event_packet_head(w, self);
        w.bytes(self.events);
    }
    fn read(r: &mut CdrReader<'a>) -> Result<Self, DecodeError> {
        Ok(EventPacket {
            header: Header::read(r)?,
            height: r.u32()?,
            width: r.u32()?,
            seq: r.u64()?,
            time_base: r.u64()?,
            encoding: r.string()?,
            is_bigendian: r.bool()?,
            events: r.bytes()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hdr(frame_id: &str) -> Header<'_> {
        Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id,
        }
    }

    /// Little-endian words of a hand-computed message.
    fn le(parts: &[&[u8]]) -> Vec<u8> {
        parts.concat()
    }

    #[test]
    fn image_bytes_are_exactly_the_hand_computed_cdr() {
        let img = Image {
            header: hdr("cam"),
            height: 1,
            width: 2,
            encoding: "rgb8",
            is_bigendian: 0,
            step: 6,
            data: &[1, 2, 3, 4, 5, 6],
        };
        let mut out = Vec::new();
        img.encode(&mut out);
        let want = le(&[
            &[0, 1, 0, 0],
            &1i32.to_le_bytes(), // stamp.sec @0
            &2u32.to_le_bytes(), // stamp.nanosec @4
            &4u32.to_le_bytes(), // frame_id length with NUL @8
            b"cam\0",            // @12..16
            &1u32.to_le_bytes(), // height @16
            &2u32.to_le_bytes(), // width @20
            &5u32.to_le_bytes(), // encoding @24
            b"rgb8\0",           // @28..33
            &[0],                // is_bigendian @33
            &[0, 0],             // pad to 36
            &6u32.to_le_bytes(), // step @36
            &6u32.to_le_bytes(), // data count @40
            &[1, 2, 3, 4, 5, 6],
        ]);
        assert_eq!(out, want);
        assert_eq!(Image::decode(&out), Ok(img));
    }

    #[test]
    fn event_packet_bytes_are_exactly_the_hand_computed_cdr() {
        let p = EventPacket {
            header: hdr("ev"),
            height: 720,
            width: 1280,
            seq: 9,
            time_base: 1000,
            encoding: "evt3",
            is_bigendian: false,
            events: &[0xAA, 0xBB],
        };
        let mut out = Vec::new();
        p.encode(&mut out);
        let want = le(&[
            &[0, 1, 0, 0],
            &1i32.to_le_bytes(),
            &2u32.to_le_bytes(),
            &3u32.to_le_bytes(), // @8
            b"ev\0",             // @12..15
            &[0],                // pad to 16
            &720u32.to_le_bytes(),
            &1280u32.to_le_bytes(), // @20..24
            &9u64.to_le_bytes(),    // @24 (8-aligned)
            &1000u64.to_le_bytes(), // @32
            &5u32.to_le_bytes(),    // @40
            b"evt3\0",              // @44..49
            &[0],                   // is_bigendian @49
            &[0, 0],                // pad to 52
            &2u32.to_le_bytes(),    // @52
            &[0xAA, 0xBB],
        ]);
        assert_eq!(out, want);
        assert_eq!(EventPacket::decode(&out), Ok(p));
    }

    #[test]
    fn compressed_video_bytes_are_exactly_the_hand_computed_cdr() {
        let v = CompressedVideo {
            timestamp: Time { sec: 3, nanosec: 4 },
            frame_id: "t",
            data: &[0, 0, 0, 1, 0x65],
            format: "h264",
        };
        let mut out = Vec::new();
        v.encode(&mut out);
        let want = le(&[
            &[0, 1, 0, 0],
            &3i32.to_le_bytes(),
            &4u32.to_le_bytes(),
            &2u32.to_le_bytes(),
            b"t\0",
            &[0, 0],             // pad to 12
            &5u32.to_le_bytes(), // @12
            &[0, 0, 0, 1, 0x65], // @16..21
            &[0, 0, 0],          // pad to 24
            &5u32.to_le_bytes(),
            b"h264\0",
        ]);
        assert_eq!(out, want);
        assert_eq!(CompressedVideo::decode(&out), Ok(v));
    }

    #[test]
    fn camera_info_and_imu_round_trip_with_their_alignment() {
        let info = CameraInfo {
            header: hdr("lens"),
            height: 480,
            width: 640,
            distortion_model: "equidistant",
            d: Cow::Borrowed(&[0.1, -0.2, 0.03, -0.004]),
            k: [300.0, 0.0, 320.0, 0.0, 300.0, 240.0, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                300.0, 0.0, 320.0, 0.0, 0.0, 300.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest {
                do_rectify: true,
                ..RegionOfInterest::default()
            },
        };
        let mut out = Vec::new();
        info.encode(&mut out);
        // stamp 0..8, frame_id 8..17, pad to 20: height, width 20..28, model 28..44, d count
        // 44..48, then 4 d + 9 k + 9 r + 12 p doubles from 48, 2 binning + roi 4 u32 + bool.
        assert_eq!(out.len(), 4 + 48 + 34 * 8 + 2 * 4 + 4 * 4 + 1);
        assert_eq!(CameraInfo::decode(&out), Ok(info));

        let imu = Imu {
            header: hdr("imu"),
            orientation_covariance: [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            angular_velocity: Vector3 {
                x: 0.5,
                y: -0.5,
                z: 1.0,
            },
            linear_acceleration: Vector3 {
                x: 0.0,
                y: 0.0,
                z: 9.80665,
            },
            ..Imu::default()
        };
        imu.encode(&mut out);
        // header 8 + 4 + "imu\0" = 16 -> already 8-aligned: 4 + 9 + 3 + 9 + 3 + 9 doubles.
        assert_eq!(out.len(), 4 + 16 + 37 * 8);
        assert_eq!(&out[20..28], &0.0f64.to_le_bytes());
        assert_eq!(&out[44..52], &1.0f64.to_le_bytes()); // w of the identity
        assert_eq!(Imu::decode(&out), Ok(imu));
    }

    #[test]
    fn compressed_image_round_trips_and_reused_buffers_do_not_grow() {
        let c = CompressedImage {
            header: hdr("uvc"),
            format: "jpeg",
            data: &[0xFF, 0xD8, 0xFF, 0xD9],
        };
        let mut out = Vec::with_capacity(64);
        let cap = out.capacity();
        for _ in 0..3 {
            c.encode(&mut out);
            assert_eq!(CompressedImage::decode(&out), Ok(c));
        }
        assert_eq!(out.capacity(), cap);
        assert!(CompressedImage::decode(&out[..out.len() - 1]).is_err());
        assert_eq!(Time::from_ns(3_000_000_007).as_ns(), 3_000_000_007);
    }
}
