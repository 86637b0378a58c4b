//! panoptes samples (a header from shared memory and its payload) as ROS 2 messages, written
//! straight into a reused buffer (no allocation once it has grown to the largest message).
//!
//! | stream | sample | message |
//! |---|---|---|
//! | `frames` | `gray8`, `rgb8`, `rgba8`, `bgr8`, `gray16`, `u16`, `f32`, `yuyv` | `sensor_msgs/msg/Image` `mono8`, `rgb8`, `rgba8`, `bgr8`, `mono16`, `16UC1`, `32FC1`, `yuv422_yuy2` (bytes as published) |
//! | `frames` | `nv12` | `sensor_msgs/msg/Image` `rgb8`, converted (BT.601 limited range; ROS names no NV12 encoding) |
//! | `frames`, `raw` | `mjpeg` | `sensor_msgs/msg/CompressedImage` `jpeg` |
//! | `frames`, `raw` | `h264` | `foxglove_msgs/msg/CompressedVideo` `h264` (the Annex B access unit as it came) |
//! | `raw` | `evt3` | `event_camera_msgs/msg/EventPacket` `evt3` (the sensor's words as they came) |
//! | `events` | decoded events | `event_camera_msgs/msg/EventPacket` `evt3`, encoded by [`EventsEncoder`] |
//! | `imu` | one [`ImuSample`] | `sensor_msgs/msg/Imu` (m/s^2, rad/s; orientation unknown) |
//! | `triggers` | [`Trigger`]s | `event_camera_msgs/msg/EventPacket` `trigger` ([`encode_triggers`]) |
//! | `camera_info` | a [`CameraCalibration`] | `sensor_msgs/msg/CameraInfo` ([`camera_info`]) |
//!
//! Stamps: `header.stamp` is the sample's `t_host_ns` (host `CLOCK_MONOTONIC` of the sensor time),
//! or its publish time `host_ns` while the source has no clock fit (`t_host_ns` 0). `frame_id`
//! is the caller's (panoptes: the node name). Planes of multi-plane frames (event
//! representations) are stacked: the image is `planes * height` rows.
//!
//! `EventPacket.time_base` holds the sensor time of the packet's first element in nanoseconds
//! (0 when unknown): informational for `evt3` (whose words carry the time), and the base that
//! `trigger` offsets count from.

use std::borrow::Cow;

use panoptes_codec::evt::Evt3Encoder;
use panoptes_proto::{
    CameraCalibration, Event, EventPacketHeader, FrameHeader, ImuSample, RawPacketHeader, Trigger,
    calibration_role, distortion_model, pixel_format, raw_format,
};

use crate::cdr::CdrWriter;
use crate::msg::{
    CameraInfo, CompressedImage, CompressedVideo, EventPacket, Header, Image, Imu, Message,
    Quaternion, RegionOfInterest, Time, Vector3, write_event_packet_head, write_image_head,
};
use crate::schema::{self, Schema};
use crate::{ConvertError, encodings};

/// Standard gravity, m/s^2 per g.
pub const STANDARD_GRAVITY: f64 = 9.806_65;

/// The stamp of a sample: `t_host_ns`, or `host_ns` when the source has no clock fit yet.
#[must_use]
pub const fn stamp_ns(t_host_ns: u64, host_ns: u64) -> u64 {
    if t_host_ns != 0 { t_host_ns } else { host_ns }
}

/// Sensor microseconds as the nanosecond `time_base` (0 for unknown, negative, times).
#[must_use]
pub fn time_base_ns(t_us: i64) -> u64 {
    u64::try_from(t_us).map_or(0, |t| t.saturating_mul(1000))
}

/// The message a frame of this pixel format becomes.
///
/// # Errors
/// [`ConvertError::PixelFormat`] for a format with no mapping (unknown codes).
pub fn frame_schema(pixel_format: u32) -> Result<Schema, ConvertError> {
    match pixel_format {
        pixel_format::MJPEG => Ok(schema::COMPRESSED_IMAGE),
        pixel_format::H264 => Ok(schema::COMPRESSED_VIDEO),
        code => image_encoding(code).map(|_| schema::IMAGE),
    }
}

/// The `Image` encoding of an uncompressed pixel format (NV12: `rgb8`, after conversion).
///
/// # Errors
/// [`ConvertError::PixelFormat`] for compressed or unknown formats.
pub fn image_encoding(code: u32) -> Result<&'static str, ConvertError> {
    Ok(match code {
        pixel_format::GRAY8 => encodings::MONO8,
        pixel_format::RGB8 | pixel_format::NV12 => encodings::RGB8,
        pixel_format::RGBA8 => encodings::RGBA8,
        pixel_format::BGR8 => encodings::BGR8,
        pixel_format::GRAY16 => encodings::MONO16,
        pixel_format::U16 => encodings::TYPE_16UC1,
        pixel_format::F32 => encodings::TYPE_32FC1,
        pixel_format::YUYV => encodings::YUV422_YUY2,
        _ => {
            return Err(ConvertError::PixelFormat {
                code,
                name: pixel_format::name(code),
            });
        }
    })
}

/// The message a raw packet of this format becomes.
///
/// # Errors
/// [`ConvertError::RawFormat`] for formats with no ROS 2 message (EVT 2.x, DAVIS words: record
/// the source's `events` service instead).
pub fn raw_schema(format: u32) -> Result<Schema, ConvertError> {
    match format {
        raw_format::EVT3 => Ok(schema::EVENT_PACKET),
        raw_format::MJPEG => Ok(schema::COMPRESSED_IMAGE),
        raw_format::H264 => Ok(schema::COMPRESSED_VIDEO),
        code => Err(ConvertError::RawFormat {
            code,
            name: raw_format::name(code),
        }),
    }
}

fn need(payload: &[u8], n: u64) -> Result<&[u8], ConvertError> {
    usize::try_from(n)
        .ok()
        .and_then(|n| payload.get(..n))
        .ok_or(ConvertError::PayloadTooShort {
            needed: n,
            got: payload.len() as u64,
        })
}

fn as_u32(n: u64) -> Result<u32, ConvertError> {
    u32::try_from(n).map_err(|_| ConvertError::TooLarge { bytes: n })
}

/// One frame as `Image`, `CompressedImage` or `CompressedVideo` (see the module table); returns
/// which.
///
/// # Errors
/// [`ConvertError::PixelFormat`] for unknown formats, [`ConvertError::PayloadTooShort`] when the
/// payload is shorter than the header says, [`ConvertError::TooLarge`] past 4 GiB.
pub fn encode_frame(
    h: &FrameHeader,
    payload: &[u8],
    frame_id: &str,
    out: &mut Vec<u8>,
) -> Result<Schema, ConvertError> {
    let header = Header {
        stamp: Time::from_ns(stamp_ns(h.t_host_ns, h.host_ns)),
        frame_id,
    };
    match h.pixel_format {
        pixel_format::MJPEG => {
            let data = need(payload, h.payload_len)?;
            encode_jpeg(header, data, out);
            Ok(schema::COMPRESSED_IMAGE)
        }
        pixel_format::H264 => {
            let data = need(payload, h.payload_len)?;
            encode_h264(header, data, out);
            Ok(schema::COMPRESSED_VIDEO)
        }
        pixel_format::NV12 => {
            let (w, ht) = (h.width as usize, h.height as usize);
            let luma = u64::from(h.stride) * u64::from(h.height);
            let chroma = u64::from(h.stride) * u64::from(h.height.div_ceil(2));
            let src = need(payload, luma + chroma)?;
            let step = as_u32(3 * u64::from(h.width))?;
            as_u32(u64::from(step) * u64::from(h.height))?;
            let img = Image {
                header,
                height: h.height,
                width: h.width,
                encoding: encodings::RGB8,
                is_bigendian: 0,
                step,
                data: &[],
            };
            let mut wr = CdrWriter::new(out);
            write_image_head(&mut wr, &img);
            let dst = wr.bytes_in_place(3 * w * ht);
            nv12_to_rgb8(src, h.stride as usize, w, ht, dst);
            Ok(schema::IMAGE)
        }
        code => {
            let encoding = image_encoding(code)?;
            let rows = u64::from(h.height) * u64::from(h.plane_count());
            let height = as_u32(rows)?;
            let n = u64::from(h.stride) * rows;
            as_u32(n)?;
            let img = Image {
                header,
                height,
                width: h.width,
                encoding,
                is_bigendian: 0,
                step: h.stride,
                data: need(payload, n)?,
            };
            img.encode(out);
            Ok(schema::IMAGE)
        }
    }
}

fn encode_jpeg(header: Header<'_>, data: &[u8], out: &mut Vec<u8>) {
    CompressedImage {
        header,
        format: "jpeg",
        data,
    }
    .encode(out);
}

fn encode_h264(header: Header<'_>, data: &[u8], out: &mut Vec<u8>) {
    CompressedVideo {
        timestamp: header.stamp,
        frame_id: header.frame_id,
        data,
        format: "h264",
    }
    .encode(out);
}

/// One raw packet: EVT 3.0 words as `EventPacket` `evt3`, MJPEG as `CompressedImage`, H.264 as
/// `CompressedVideo`, the bytes as they came; returns which.
///
/// # Errors
/// [`ConvertError::RawFormat`] for other formats, [`ConvertError::PayloadTooShort`].
pub fn encode_raw(
    h: &RawPacketHeader,
    payload: &[u8],
    frame_id: &str,
    out: &mut Vec<u8>,
) -> Result<Schema, ConvertError> {
    let schema = raw_schema(h.format)?;
    let data = need(payload, h.len)?;
    let header = Header {
        stamp: Time::from_ns(stamp_ns(h.t_host_ns, h.host_ns)),
        frame_id,
    };
    match h.format {
        raw_format::MJPEG => encode_jpeg(header, data, out),
        raw_format::H264 => encode_h264(header, data, out),
        _ => EventPacket {
            header,
            height: h.height,
            width: h.width,
            seq: h.seq,
            time_base: time_base_ns(h.t_first_us),
            encoding: encodings::EVT3,
            is_bigendian: false,
            events: data,
        }
        .encode(out),
    }
    Ok(schema)
}

/// Decoded events as `EventPacket`s `evt3`, one per packet, through one EVT 3.0 writer for the
/// whole stream: the payloads concatenated are one EVT 3.0 stream, and each packet also decodes
/// on its own (it starts with TIME_HIGH and TIME_LOW, see [`Evt3Encoder::restart`]).
#[derive(Debug, Default)]
pub struct EventsEncoder {
    evt3: Evt3Encoder,
}

impl EventsEncoder {
    /// A writer for a new stream.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// One packet into `out`.
    ///
    /// A packet whose time goes back before the previous one's (a source restarted) starts a
    /// new EVT 3.0 stream.
    ///
    /// # Errors
    /// [`ConvertError::Evt3`] for events EVT 3.0 cannot hold (negative or decreasing times
    /// inside the packet, addresses of 2048 and more); `out` holds no message then.
    pub fn encode(
        &mut self,
        h: &EventPacketHeader,
        events: &[Event],
        frame_id: &str,
        out: &mut Vec<u8>,
    ) -> Result<(), ConvertError> {
        let packet = EventPacket {
            header: Header {
                stamp: Time::from_ns(stamp_ns(h.t_host_ns, h.host_ns)),
                frame_id,
            },
            height: h.height,
            width: h.width,
            seq: h.seq,
            time_base: if events.is_empty() {
                0
            } else {
                time_base_ns(h.t_first_us)
            },
            encoding: encodings::EVT3,
            is_bigendian: false,
            events: &[],
        };
        let mut w = CdrWriter::new(out);
        write_event_packet_head(&mut w, &packet);
        let evt3 = &mut self.evt3;
        let result = w.bytes_appended(|buf| {
            let mark = buf.len();
            let mut trial = evt3.clone();
            trial.restart(buf);
            match trial.encode(events, buf) {
                Ok(()) => {
                    *evt3 = trial;
                    Ok(())
                }
                Err(first) => {
                    // Time went back across packets (a restart): a fresh stream, or the
                    // events themselves are out of order (the first error stands).
                    buf.truncate(mark);
                    let mut fresh = Evt3Encoder::new();
                    match fresh.encode(events, buf) {
                        Ok(()) => {
                            *evt3 = fresh;
                            Ok(())
                        }
                        Err(_) => {
                            buf.truncate(mark);
                            Err(first)
                        }
                    }
                }
            }
        });
        match result {
            Ok(()) => Ok(()),
            Err(e) => {
                out.clear();
                Err(ConvertError::Evt3(e))
            }
        }
    }
}

/// One IMU sample as `Imu`: acceleration in m/s^2, angular velocity in rad/s, orientation
/// unknown (`orientation_covariance[0] = -1`), other covariances unknown (0). The stamp is the
/// packet's host time plus the sample's offset from the packet's first sample; returned.
pub fn encode_imu(h: &EventPacketHeader, s: &ImuSample, frame_id: &str, out: &mut Vec<u8>) -> u64 {
    let base = stamp_ns(h.t_host_ns, h.host_ns);
    let offset_ns = (s.t_us - h.t_first_us).saturating_mul(1000);
    let stamp = base.saturating_add_signed(offset_ns);
    let v = |a: [f32; 3], k: f64| Vector3 {
        x: f64::from(a[0]) * k,
        y: f64::from(a[1]) * k,
        z: f64::from(a[2]) * k,
    };
    let mut orientation_covariance = [0.0; 9];
    orientation_covariance[0] = -1.0;
    Imu {
        header: Header {
            stamp: Time::from_ns(stamp),
            frame_id,
        },
        orientation: Quaternion::default(),
        orientation_covariance,
        angular_velocity: v(s.gyro_dps, std::f64::consts::PI / 180.0),
        angular_velocity_covariance: [0.0; 9],
        linear_acceleration: v(s.accel_g, STANDARD_GRAVITY),
        linear_acceleration_covariance: [0.0; 9],
    }
    .encode(out);
    stamp
}

/// Bit of a `trigger` word holding the level after the edge (1 rising).
pub const TRIGGER_POLARITY_BIT: u32 = 63;
/// First bit of a `trigger` word holding the panoptes input channel (8 bits; a panoptes
/// extension in bits event_camera_msgs leaves unused, so their decoders ignore it).
pub const TRIGGER_CHANNEL_SHIFT: u32 = 48;

/// Trigger edges as an `EventPacket` `trigger` (event_camera_msgs' layout: one little-endian
/// `u64` per edge, bit 63 the level after the edge, bits 0-31 the time since `time_base` in
/// nanoseconds; panoptes puts the input channel in bits 48-55). `time_base` is the sensor time
/// of the first edge (ns); `seq` the packet's; the stamp the host time of the first edge.
/// Returns how many edges went in and the stamp: a packet spanning more than 2^32 ns (4.29 s)
/// stops before the first edge that does not fit, and the caller sends the rest in another
/// message.
pub fn encode_triggers(
    h: &EventPacketHeader,
    triggers: &[Trigger],
    frame_id: &str,
    out: &mut Vec<u8>,
) -> (usize, u64) {
    let t0 = triggers.first().map_or(h.t_first_us, |t| t.t_us);
    let base = stamp_ns(h.t_host_ns, h.host_ns)
        .saturating_add_signed((t0 - h.t_first_us).saturating_mul(1000));
    let n = triggers
        .iter()
        .position(|t| {
            let dt = (t.t_us - t0).saturating_mul(1000);
            !(0..=i64::from(u32::MAX)).contains(&dt)
        })
        .unwrap_or(triggers.len());
    let packet = EventPacket {
        header: Header {
            stamp: Time::from_ns(base),
            frame_id,
        },
        height: h.height,
        width: h.width,
        seq: h.seq,
        time_base: time_base_ns(t0),
        encoding: encodings::TRIGGER,
        is_bigendian: false,
        events: &[],
    };
    let mut w = CdrWriter::new(out);
    write_event_packet_head(&mut w, &packet);
    let dst = w.bytes_in_place(8 * n);
    for (t, d) in triggers[..n].iter().zip(dst.chunks_exact_mut(8)) {
        let dt = ((t.t_us - t0) * 1000) as u64;
        let word = (u64::from(t.value != 0) << TRIGGER_POLARITY_BIT)
            | (u64::from(t.channel & 0xFF) << TRIGGER_CHANNEL_SHIFT)
            | dt;
        d.copy_from_slice(&word.to_le_bytes());
    }
    (n, base)
}

/// A lens plugin's calibration ([`panoptes_proto::CameraCalibration`]) as `CameraInfo`. A window
/// covering the whole image is written as the empty ROI (ROS: the full image); `do_rectify` is
/// set for [`calibration_role::LENS`] entries (their image is to be rectified into the view).
#[must_use]
pub fn camera_info<'a>(
    c: &'a CameraCalibration,
    stamp_ns: u64,
    frame_id: &'a str,
) -> CameraInfo<'a> {
    let full = c.roi_x == 0 && c.roi_y == 0 && c.roi_width == c.width && c.roi_height == c.height;
    let roi = if full {
        RegionOfInterest::default()
    } else {
        RegionOfInterest {
            x_offset: c.roi_x,
            y_offset: c.roi_y,
            height: c.roi_height,
            width: c.roi_width,
            do_rectify: c.role == calibration_role::LENS,
        }
    };
    CameraInfo {
        header: Header {
            stamp: Time::from_ns(stamp_ns),
            frame_id,
        },
        height: c.height,
        width: c.width,
        distortion_model: distortion_model::name(c.distortion_model),
        d: Cow::Borrowed(&c.d[..(c.d_len as usize).min(c.d.len())]),
        k: c.k,
        r: c.r,
        p: c.p,
        binning_x: 0,
        binning_y: 0,
        roi,
    }
}

/// NV12 (`stride`-byte luma rows, then interleaved U/V rows at half resolution) to packed RGB8,
/// BT.601 limited range, each chroma sample shared by its 2x2 luma block.
///
/// # Panics
/// When `src` or `dst` is shorter than the image.
pub fn nv12_to_rgb8(src: &[u8], stride: usize, width: usize, height: usize, dst: &mut [u8]) {
    let (luma, chroma) = src.split_at(stride * height);
    for (y, row) in dst.chunks_exact_mut(3 * width).take(height).enumerate() {
        let yr = &luma[y * stride..][..width];
        let cr = &chroma[(y / 2) * stride..][..width.div_ceil(2) * 2];
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            let c = 298 * (i32::from(yr[x]) - 16) + 128;
            let u = i32::from(cr[x & !1]) - 128;
            let v = i32::from(cr[(x & !1) + 1]) - 128;
            px[0] = ((c + 409 * v) >> 8).clamp(0, 255) as u8;
            px[1] = ((c - 100 * u - 208 * v) >> 8).clamp(0, 255) as u8;
            px[2] = ((c + 516 * u) >> 8).clamp(0, 255) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use panoptes_codec::evt::Evt3Decoder;

    fn frame(code: u32, w: u32, h: u32, stride: u32, len: u64) -> FrameHeader {
        FrameHeader {
            seq: 3,
            host_ns: 5_000_000_000,
            t_host_ns: 4_000_000_123,
            width: w,
            height: h,
            stride,
            pixel_format: code,
            payload_len: len,
            ..FrameHeader::default()
        }
    }

    #[test]
    fn frames_become_images_with_ros_encodings() {
        let payload: Vec<u8> = (0..48).collect();
        let mut out = Vec::new();
        for (code, enc, stride) in [
            (pixel_format::RGB8, "rgb8", 12),
            (pixel_format::GRAY8, "mono8", 4),
            (pixel_format::GRAY16, "mono16", 8),
            (pixel_format::F32, "32FC1", 16),
            (pixel_format::BGR8, "bgr8", 12),
            (pixel_format::YUYV, "yuv422_yuy2", 8),
        ] {
            let h = frame(code, 4, 3, stride, u64::from(stride) * 3);
            assert_eq!(
                encode_frame(&h, &payload, "pano", &mut out).ok(),
                Some(schema::IMAGE)
            );
            let img = Image::decode(&out).expect("decodes");
            assert_eq!(img.encoding, enc);
            assert_eq!((img.width, img.height, img.step), (4, 3, stride));
            assert_eq!(img.data, &payload[..stride as usize * 3]);
            assert_eq!(img.header.frame_id, "pano");
            assert_eq!(
                img.header.stamp,
                Time {
                    sec: 4,
                    nanosec: 123
                }
            );
        }
        // No clock fit: the publish time.
        let mut h = frame(pixel_format::GRAY8, 4, 2, 4, 8);
        h.t_host_ns = 0;
        h.planes = 2; // stacked planes: 4 rows
        encode_frame(&h, &payload, "hist", &mut out).expect("encodes");
        let img = Image::decode(&out).expect("decodes");
        assert_eq!((img.height, img.data.len()), (4, 16));
        assert_eq!(img.header.stamp.sec, 5);
        let h = frame(pixel_format::RGB8, 4, 5, 12, 60);
        assert!(matches!(
            encode_frame(&h, &payload, "x", &mut out),
            Err(ConvertError::PayloadTooShort {
                needed: 60,
                got: 48
            })
        ));
        let h = frame(77, 4, 1, 4, 4);
        assert!(matches!(
            encode_frame(&h, &payload, "x", &mut out),
            Err(ConvertError::PixelFormat { code: 77, .. })
        ));
    }

    #[test]
    fn nv12_is_converted_to_rgb8() {
        // 2x2 image, stride 4: grey luma 16 / 235 with neutral chroma, then pure chroma.
        let mut src = vec![16, 235, 0, 0, 126, 126, 0, 0, 128, 128, 0, 0];
        let h = frame(pixel_format::NV12, 2, 2, 4, 12);
        let mut out = Vec::new();
        encode_frame(&h, &src, "uvc", &mut out).expect("encodes");
        let img = Image::decode(&out).expect("decodes");
        assert_eq!((img.encoding, img.step), ("rgb8", 6));
        assert_eq!(
            img.data,
            &[0, 0, 0, 255, 255, 255, 128, 128, 128, 128, 128, 128]
        );
        src[8..10].copy_from_slice(&[90, 240]); // BT.601 red: Y 81, U 90, V 240
        src[..2].copy_from_slice(&[81, 81]);
        encode_frame(&h, &src, "uvc", &mut out).expect("encodes");
        let img = Image::decode(&out).expect("decodes");
        assert_eq!(&img.data[..3], &[255, 0, 0]);
    }

    #[test]
    fn compressed_frames_pass_through() {
        let jpeg = [0xFF, 0xD8, 1, 2, 0xFF, 0xD9, 9, 9];
        let mut out = Vec::new();
        let h = frame(pixel_format::MJPEG, 64, 32, 0, 6);
        assert_eq!(
            encode_frame(&h, &jpeg, "uvc", &mut out).ok(),
            Some(schema::COMPRESSED_IMAGE)
        );
        let c = CompressedImage::decode(&out).expect("decodes");
        assert_eq!((c.format, c.data), ("jpeg", &jpeg[..6]));

        let au = [0, 0, 0, 1, 0x67, 0, 0, 0, 1, 0x68, 0, 0, 0, 1, 0x65];
        let raw = RawPacketHeader {
            format: raw_format::H264,
            len: au.len() as u64,
            host_ns: 7,
            ..RawPacketHeader::default()
        };
        assert_eq!(
            encode_raw(&raw, &au, "theta", &mut out).ok(),
            Some(schema::COMPRESSED_VIDEO)
        );
        let v = CompressedVideo::decode(&out).expect("decodes");
        assert_eq!((v.format, v.data, v.frame_id), ("h264", &au[..], "theta"));
        assert_eq!(v.timestamp.as_ns(), 7);
        let raw = RawPacketHeader {
            format: raw_format::EVT2,
            ..RawPacketHeader::default()
        };
        assert!(matches!(
            encode_raw(&raw, &au, "x", &mut out),
            Err(ConvertError::RawFormat { code: 1, .. })
        ));
    }

    #[test]
    fn raw_evt3_words_pass_through() {
        let words = [0x00u8, 0x80, 0x05, 0x00];
        let raw = RawPacketHeader {
            seq: 11,
            format: raw_format::EVT3,
            len: 4,
            width: 1280,
            height: 720,
            t_first_us: 5,
            ..RawPacketHeader::default()
        };
        let mut out = Vec::new();
        encode_raw(&raw, &words, "evk4", &mut out).expect("encodes");
        let p = EventPacket::decode(&out).expect("decodes");
        assert_eq!((p.encoding, p.events, p.seq), ("evt3", &words[..], 11));
        assert_eq!((p.width, p.height, p.time_base), (1280, 720, 5000));
    }

    #[test]
    fn event_packets_decode_alone_and_concatenated() {
        let packets: Vec<Vec<Event>> = vec![
            (0..20u16).map(|x| Event::new(100, x, 7, 1)).collect(),
            vec![Event::new(100, 3, 9, 0), Event::new(5_000, 1, 2, 1)],
            vec![],
            vec![
                Event::new(20_000_000, 1, 1, 0),
                Event::new(20_000_001, 2, 1, 0),
            ],
        ];
        let mut enc = EventsEncoder::new();
        let mut out = Vec::new();
        let mut stream = Vec::new();
        for (i, events) in packets.iter().enumerate() {
            let h = EventPacketHeader {
                seq: i as u64,
                count: events.len() as u64,
                t_first_us: events.first().map_or(0, |e| e.t),
                width: 640,
                height: 480,
                ..EventPacketHeader::default()
            };
            enc.encode(&h, events, "dvs", &mut out).expect("encodes");
            let p = EventPacket::decode(&out).expect("decodes");
            assert_eq!((p.seq, p.encoding, p.width), (i as u64, "evt3", 640));
            stream.extend_from_slice(p.events);
            let mut alone = Vec::new();
            Evt3Decoder::new(None)
                .decode_to_vec(p.events, &mut alone)
                .expect("decodes alone");
            // Alone, time is known modulo the 2^24 us EVT 3.0 loop (or exactly, when the packet
            // steps TIME_HIGH across loops itself).
            let wrap = |v: &[Event]| -> Vec<Event> {
                v.iter()
                    .map(|e| Event::new(e.t % (1 << 24), e.x, e.y, e.p))
                    .collect()
            };
            let (alone, wrapped) = (wrap(&alone), wrap(events));
            assert_eq!(alone, wrapped, "packet {i}");
        }
        let mut all = Vec::new();
        Evt3Decoder::new(None)
            .decode_to_vec(&stream, &mut all)
            .expect("decodes");
        assert_eq!(all, packets.concat());

        // Time going back (a restarted source) starts a fresh stream; disorder inside a packet
        // is an error and leaves no message.
        let h = EventPacketHeader::default();
        enc.encode(&h, &[Event::new(10, 1, 1, 1)], "dvs", &mut out)
            .expect("a restart encodes");
        let bad = [Event::new(10, 1, 1, 1), Event::new(9, 1, 1, 1)];
        assert!(matches!(
            enc.encode(&h, &bad, "dvs", &mut out),
            Err(ConvertError::Evt3(_))
        ));
        assert!(out.is_empty());
    }

    #[test]
    fn calibrations_become_camera_info() {
        let c = CameraCalibration {
            role: calibration_role::LENS,
            width: 3840,
            height: 1920,
            roi_width: 1920,
            roi_height: 1920,
            distortion_model: distortion_model::EQUIDISTANT,
            d_len: 4,
            d: [0.1, 0.2, 0.3, 0.4, 9.0, 9.0, 9.0, 9.0],
            k: [563.0, 0.0, 959.5, 0.0, 563.0, 959.5, 0.0, 0.0, 1.0],
            ..CameraCalibration::default()
        };
        let mut out = Vec::new();
        camera_info(&c, 42, "pano").encode(&mut out);
        let m = CameraInfo::decode(&out).expect("decodes");
        assert_eq!(
            (m.distortion_model, &m.d[..]),
            ("equidistant", &[0.1, 0.2, 0.3, 0.4][..])
        );
        assert_eq!((m.width, m.height, m.k[2]), (3840, 1920, 959.5));
        assert_eq!(
            (m.roi.width, m.roi.height, m.roi.do_rectify),
            (1920, 1920, true)
        );
        let full = CameraCalibration {
            role: calibration_role::VIEW,
            roi_width: 3840,
            roi_height: 1920,
            distortion_model: distortion_model::PLUMB_BOB,
            d_len: 5,
            ..c
        };
        let m = camera_info(&full, 42, "views");
        assert_eq!(
            (m.roi, m.distortion_model, m.d.len()),
            (RegionOfInterest::default(), "plumb_bob", 5)
        );
    }

    #[test]
    fn imu_samples_in_si_units_and_triggers_as_words() {
        let h = EventPacketHeader {
            t_first_us: 1_000,
            t_host_ns: 2_000_000,
            ..EventPacketHeader::default()
        };
        let s = ImuSample {
            t_us: 1_500,
            accel_g: [0.0, 0.0, 1.0],
            gyro_dps: [180.0, 0.0, -90.0],
            ..ImuSample::default()
        };
        let mut out = Vec::new();
        assert_eq!(encode_imu(&h, &s, "davis", &mut out), 2_500_000);
        let imu = Imu::decode(&out).expect("decodes");
        assert_eq!(imu.header.stamp.as_ns(), 2_500_000);
        assert_eq!(imu.linear_acceleration.z, STANDARD_GRAVITY);
        assert_eq!(imu.angular_velocity.x, std::f64::consts::PI);
        assert_eq!(imu.angular_velocity.z, -std::f64::consts::FRAC_PI_2);
        assert_eq!(imu.orientation_covariance[0], -1.0);

        let tr = [
            Trigger {
                t_us: 1_000,
                channel: 0,
                value: 1,
            },
            Trigger {
                t_us: 1_003,
                channel: 2,
                value: 0,
            },
            Trigger {
                t_us: 5_000_000,
                channel: 0,
                value: 1,
            },
        ];
        assert_eq!(encode_triggers(&h, &tr, "davis", &mut out), (2, 2_000_000));
        let p = EventPacket::decode(&out).expect("decodes");
        assert_eq!((p.encoding, p.time_base), ("trigger", 1_000_000));
        let words: Vec<u64> = p
            .events
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        assert_eq!(words, vec![1 << 63, (2 << 48) | 3000]);
        assert_eq!(
            encode_triggers(&h, &tr[2..], "davis", &mut out),
            (1, 2_000_000 + 4_999_000_000)
        );
    }
}
