//! One thread per viewed service: an iceoryx2 subscriber (through `panoptes-client`), the
//! conversion of each sample into its ROS 2 message (`panoptes-ros2`, the recorder's encoders
//! and schemas) and the hand-over to the [`Hub`].
//!
//! A channel is advertised when its first sample shows what message it carries (a frames
//! service of `rgb8` frames is an `Image` channel, of MJPEG frames a `CompressedImage` one), and
//! replaced by a new channel if that changes. Samples are always taken from shared memory (so
//! the daemon never counts this viewer as slow); they are converted only while a client is
//! subscribed, at most at `--max-hz`. Encoded messages live in a small pool of buffers that
//! return once every client has sent them, so the steady state allocates nothing per sample.
//!
//! | stream | channel (`/panoptes/<node>/<stream>`) |
//! |---|---|
//! | `frames` | `sensor_msgs/msg/Image`; with `--jpeg` (8-bit formats) `sensor_msgs/msg/CompressedImage`; MJPEG frames `CompressedImage`, H.264 `foxglove_msgs/msg/CompressedVideo` as they came |
//! | `events` | `event_camera_msgs/msg/EventPacket` (`evt3`); with `--max-hz` the packets of each period in one message; with `--event-image-hz` also `/panoptes/<node>/events/image`, `Image` `mono8` |
//! | `raw` | EVT 3.0 words as `EventPacket`, MJPEG as `CompressedImage`, H.264 as `CompressedVideo` (other raw formats are not shown) |
//! | `imu` | `sensor_msgs/msg/Imu`, one message per sample |

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use panoptes_client::iceoryx2::prelude::{Node, SignalHandlingMode};
use panoptes_client::{
    Events, Frames, Imu, Raw, RecvError, SubscribeOptions, Subscriber, ipc, subscribe,
};
use panoptes_proto::{Event, EventPacketHeader, FrameHeader, Stream, pixel_format};
use panoptes_remap::{YuvMatrix, YuvToRgb8};
use panoptes_ros2::msg::{CompressedImage, Header, Image, Message as _, Time};
use panoptes_ros2::schema::{self, MESSAGE_ENCODING, Schema};
use panoptes_ros2::{convert, encodings};

use super::downscale::{Downscaler, Sample};
use super::event_image::EventImage;
use super::hub::{Channel, Hub};

/// What the streams are turned into.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamOptions {
    /// Box-filter factor for frames (1: full size).
    pub downscale: usize,
    /// JPEG quality for 8-bit frames (`None`: uncompressed `Image`).
    pub jpeg: Option<u8>,
    /// Rate of the event images (`None`: none).
    pub event_image_hz: Option<f64>,
    /// Highest message rate of a channel (`None`: every sample).
    pub max_hz: Option<f64>,
}

/// Wall-clock nanoseconds (the Message Data timestamp: when the viewer received the sample).
#[must_use]
pub fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Starts the thread of `service` (`panoptes/<node>/<stream>`).
///
/// # Errors
/// The thread cannot start.
pub fn spawn(
    service: String,
    node_name: String,
    stream: Stream,
    hub: Arc<Hub>,
    options: StreamOptions,
    stop: Arc<AtomicBool>,
) -> std::io::Result<JoinHandle<()>> {
    let thread_name = format!("view-{node_name}-{}", stream.as_str());
    std::thread::Builder::new().name(thread_name).spawn(move || {
        let mut ctx = Context {
            topic: format!("/panoptes/{node_name}/{}", stream.as_str()),
            node_name,
            service,
            hub,
            options,
            stop,
            pool: Pool::default(),
        };
        let result = match stream {
            Stream::Frames => ctx.frames(),
            Stream::Events => ctx.events(),
            Stream::Raw => ctx.raw(),
            Stream::Imu => ctx.imu(),
            Stream::Triggers => {
                tracing::warn!(service = %ctx.service, "triggers are not shown by the live view");
                Ok(())
            }
        };
        if let Err(e) = result {
            tracing::error!(service = %ctx.service, "stream stopped: {e:#}");
        }
    })
}

/// Encoded messages, reused once every client's queue has let go of them.
#[derive(Debug, Default)]
struct Pool {
    buffers: Vec<Arc<Vec<u8>>>,
}

/// Buffers kept; beyond that a busy pool allocates a message that is not kept.
const POOL_MAX: usize = 16;

impl Pool {
    /// A buffer no client holds (cleared).
    fn take(&mut self) -> Arc<Vec<u8>> {
        if let Some(i) = self.buffers.iter().position(|b| Arc::strong_count(b) == 1) {
            let mut b = self.buffers.swap_remove(i);
            if let Some(v) = Arc::get_mut(&mut b) {
                v.clear();
                return b;
            }
        }
        Arc::new(Vec::new())
    }

    /// Keeps a sent message's buffer for reuse.
    fn give_back(&mut self, b: Arc<Vec<u8>>) {
        if self.buffers.len() < POOL_MAX {
            self.buffers.push(b);
        }
    }
}

/// At most one message per period of `--max-hz`.
#[derive(Debug)]
struct Gate {
    period_ns: u64,
    next_ns: u64,
}

impl Gate {
    fn new(hz: Option<f64>) -> Gate {
        Gate {
            period_ns: hz.map_or(0, |hz| (1e9 / hz) as u64),
            next_ns: 0,
        }
    }

    /// Whether a message may go now (and if so, the next one waits a period).
    fn open(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_ns {
            return false;
        }
        // Steps of whole periods keep the rate without drifting; a long pause restarts it.
        self.next_ns = if now_ns - self.next_ns < self.period_ns {
            self.next_ns + self.period_ns
        } else {
            now_ns + self.period_ns
        };
        true
    }
}

/// A channel that follows the schema of its samples.
#[derive(Debug, Default)]
struct Advertised {
    channel: Option<(Schema, Arc<Channel>)>,
}

impl Advertised {
    fn ensure(&mut self, hub: &Hub, topic: &str, schema: Schema) -> &Arc<Channel> {
        if self.channel.as_ref().is_some_and(|(s, _)| *s != schema)
            && let Some((old, c)) = self.channel.take()
        {
            tracing::info!(
                topic,
                from = old.name,
                to = schema.name,
                "message type changed"
            );
            hub.remove_channel(&c);
        }
        let (_, c) = self.channel.get_or_insert_with(|| {
            let c = hub.add_channel(
                topic.to_owned(),
                MESSAGE_ENCODING,
                schema.name,
                schema.definition,
                schema.encoding,
            );
            tracing::info!(
                topic,
                channel = c.info.id,
                schema = schema.name,
                "advertised"
            );
            (schema, c)
        });
        c
    }

    fn subscribed(&self) -> bool {
        self.channel
            .as_ref()
            .is_some_and(|(_, c)| c.subscribers() > 0)
    }

    fn remove(&mut self, hub: &Hub) {
        if let Some((_, c)) = self.channel.take() {
            hub.remove_channel(&c);
        }
    }
}

struct Context {
    topic: String,
    node_name: String,
    service: String,
    hub: Arc<Hub>,
    options: StreamOptions,
    stop: Arc<AtomicBool>,
    pool: Pool,
}

/// How long one wait for a sample lasts (the stop flag is checked between waits).
const WAIT: Duration = Duration::from_millis(100);

impl Context {
    fn subscriber<K: panoptes_client::StreamKind>(
        &self,
    ) -> anyhow::Result<(Node<ipc::Service>, Subscriber<K>)> {
        // Signals are the main thread's (it stops every stream thread).
        let node = ipc::node_with_signals(
            "panoptes-view",
            &ipc::iceoryx_config()?,
            SignalHandlingMode::Disabled,
        )?;
        let options = SubscribeOptions {
            // Connect whenever the service appears (a daemon started later, restarted).
            wait_for_service: None,
            ..SubscribeOptions::default()
        };
        let sub = subscribe::<K>(&node, &self.service, &options)?;
        Ok((node, sub))
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Hands an encoded message to the hub and keeps its buffer.
    fn publish(&mut self, channel: &Channel, log_time_ns: u64, msg: Arc<Vec<u8>>) {
        self.hub.publish(channel, log_time_ns, &msg);
        self.pool.give_back(msg);
    }

    fn frames(&mut self) -> anyhow::Result<()> {
        let (_node, mut sub) = self.subscriber::<Frames>()?;
        let mut channel = Advertised::default();
        let mut gate = Gate::new(self.options.max_hz);
        let mut conv = FrameConverter::default();
        let mut warned = 0u32;
        while !self.stopping() {
            let frame = match sub.recv_timeout(WAIT) {
                Ok(Some(f)) => f,
                Ok(None) => continue,
                Err(RecvError::Interrupted) => break,
                Err(e) => return Err(e.into()),
            };
            let now = wall_ns();
            let h = *frame.header();
            let schema = match conv.schema(&h, &self.options) {
                Ok(s) => s,
                Err(e) => {
                    if warned != h.pixel_format {
                        tracing::warn!(service = %self.service, "frames not shown: {e}");
                        warned = h.pixel_format;
                    }
                    continue;
                }
            };
            let c = Arc::clone(channel.ensure(&self.hub, &self.topic, schema));
            // H.264 frames depend on the ones before: never skip one.
            if c.subscribers() == 0 || (h.pixel_format != pixel_format::H264 && !gate.open(now)) {
                continue;
            }
            let mut msg = self.pool.take();
            let Some(buf) = Arc::get_mut(&mut msg) else {
                continue;
            };
            match conv.encode(&h, frame.data(), &self.node_name, &self.options, buf) {
                Ok(()) => {
                    drop(frame);
                    self.publish(&c, now, msg);
                }
                Err(e) => {
                    tracing::warn!(service = %self.service, seq = h.seq, "frame not shown: {e}")
                }
            }
        }
        channel.remove(&self.hub);
        Ok(())
    }

    fn events(&mut self) -> anyhow::Result<()> {
        let (_node, mut sub) = self.subscriber::<Events>()?;
        let mut channel = Advertised::default();
        let mut image_channel = Advertised::default();
        let image_topic = format!("{}/image", self.topic);
        let mut gate = Gate::new(self.options.max_hz);
        let mut image_gate = Gate::new(self.options.event_image_hz);
        let mut encoder = convert::EventsEncoder::new();
        let mut image = EventImage::default();
        // With --max-hz, the events of each period go out as one packet.
        let mut batch: Vec<Event> = Vec::new();
        let mut batch_header: Option<EventPacketHeader> = None;
        while !self.stopping() {
            let packet = match sub.recv_timeout(WAIT) {
                Ok(Some(p)) => p,
                Ok(None) => continue,
                Err(RecvError::Interrupted) => break,
                Err(e) => return Err(e.into()),
            };
            let now = wall_ns();
            let h = *packet.header();
            let c = Arc::clone(channel.ensure(&self.hub, &self.topic, schema::EVENT_PACKET));
            if self.options.event_image_hz.is_some() {
                let ic = Arc::clone(image_channel.ensure(&self.hub, &image_topic, schema::IMAGE));
                if ic.subscribers() > 0 {
                    image.add(h.width, h.height, packet.events());
                    if image_gate.open(now) {
                        let mut msg = self.pool.take();
                        if let Some(buf) = Arc::get_mut(&mut msg) {
                            encode_event_image(&image, &h, &self.node_name, buf);
                            image.clear();
                            self.publish(&ic, now, msg);
                        }
                    }
                }
            }
            if c.subscribers() == 0 {
                batch.clear();
                batch_header = None;
                continue;
            }
            let batched = self.options.max_hz.is_some();
            if batched {
                batch_header.get_or_insert(h);
                batch.extend_from_slice(packet.events());
                if !gate.open(now) && batch.len() < MAX_BATCH_EVENTS {
                    continue;
                }
            }
            let mut msg = self.pool.take();
            let Some(buf) = Arc::get_mut(&mut msg) else {
                continue;
            };
            let encoded = if batched {
                let mut bh = batch_header.take().unwrap_or(h);
                bh.count = batch.len() as u64;
                bh.t_last_us = h.t_last_us;
                let r = encoder.encode(&bh, &batch, &self.node_name, buf);
                batch.clear();
                r
            } else {
                encoder.encode(&h, packet.events(), &self.node_name, buf)
            };
            match encoded {
                Ok(()) => self.publish(&c, now, msg),
                Err(e) => {
                    tracing::warn!(service = %self.service, seq = h.seq, "events not shown: {e}")
                }
            }
        }
        channel.remove(&self.hub);
        image_channel.remove(&self.hub);
        Ok(())
    }

    fn raw(&mut self) -> anyhow::Result<()> {
        let (_node, mut sub) = self.subscriber::<Raw>()?;
        let mut channel = Advertised::default();
        let mut warned = 0u32;
        while !self.stopping() {
            let packet = match sub.recv_timeout(WAIT) {
                Ok(Some(p)) => p,
                Ok(None) => continue,
                Err(RecvError::Interrupted) => break,
                Err(e) => return Err(e.into()),
            };
            let now = wall_ns();
            let h = *packet.header();
            let schema = match convert::raw_schema(h.format) {
                Ok(s) => s,
                Err(e) => {
                    if warned != h.format {
                        tracing::warn!(service = %self.service, "raw packets not shown: {e}");
                        warned = h.format;
                    }
                    continue;
                }
            };
            let c = Arc::clone(channel.ensure(&self.hub, &self.topic, schema));
            if c.subscribers() == 0 {
                continue;
            }
            let mut msg = self.pool.take();
            let Some(buf) = Arc::get_mut(&mut msg) else {
                continue;
            };
            match convert::encode_raw(&h, packet.data(), &self.node_name, buf) {
                Ok(_) => {
                    drop(packet);
                    self.publish(&c, now, msg);
                }
                Err(e) => {
                    tracing::warn!(service = %self.service, seq = h.seq, "raw packet not shown: {e}")
                }
            }
        }
        channel.remove(&self.hub);
        Ok(())
    }

    fn imu(&mut self) -> anyhow::Result<()> {
        let (_node, mut sub) = self.subscriber::<Imu>()?;
        let mut channel = Advertised::default();
        let mut gate = Gate::new(self.options.max_hz);
        while !self.stopping() {
            let packet = match sub.recv_timeout(WAIT) {
                Ok(Some(p)) => p,
                Ok(None) => continue,
                Err(RecvError::Interrupted) => break,
                Err(e) => return Err(e.into()),
            };
            let now = wall_ns();
            let h = *packet.header();
            let c = Arc::clone(channel.ensure(&self.hub, &self.topic, schema::IMU));
            if !channel.subscribed() {
                continue;
            }
            for s in packet.samples() {
                if !gate.open(now) {
                    continue;
                }
                let mut msg = self.pool.take();
                if let Some(buf) = Arc::get_mut(&mut msg) {
                    convert::encode_imu(&h, s, &self.node_name, buf);
                    self.publish(&c, now, msg);
                }
            }
        }
        channel.remove(&self.hub);
        Ok(())
    }
}

/// With `--max-hz`, a batch is sent early once it holds this many events.
const MAX_BATCH_EVENTS: usize = 1 << 21;

fn encode_event_image(
    image: &EventImage,
    h: &EventPacketHeader,
    frame_id: &str,
    out: &mut Vec<u8>,
) {
    let (width, height) = image.size();
    Image {
        header: Header {
            stamp: Time::from_ns(convert::stamp_ns(h.t_host_ns, h.host_ns)),
            frame_id,
        },
        height,
        width,
        encoding: encodings::MONO8,
        is_bigendian: 0,
        step: width,
        data: image.pixels(),
    }
    .encode(out);
}

/// Why a frame cannot be shown.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// `panoptes-ros2` has no message for it, or its payload is short.
    #[error(transparent)]
    Convert(#[from] panoptes_ros2::ConvertError),
    /// JPEG encoding failed.
    #[error("JPEG encoding: {0}")]
    Jpeg(#[from] jpeg_encoder::EncodingError),
    /// Larger than JPEG allows (65535 pixels a side).
    #[error("{width}x{height} is too large for JPEG")]
    JpegSize {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
    },
    /// The payload is shorter than the header's geometry.
    #[error("payload of {got} bytes, the geometry needs {needed}")]
    Short {
        /// Bytes needed.
        needed: usize,
        /// Bytes there are.
        got: usize,
    },
}

/// Frames to messages with the view's options, in reused buffers.
#[derive(Debug, Default)]
pub struct FrameConverter {
    rgb: Vec<u8>,
    down: Downscaler,
    packed: Vec<u8>,
    jpeg: Vec<u8>,
}

/// An uncompressed frame's packed layout for the view's processing.
#[derive(Debug, Clone, Copy)]
struct Layout {
    channels: usize,
    sample: Sample,
    encoding: &'static str,
    /// Converted to RGB8 first (YUYV, NV12).
    yuv: bool,
}

fn layout(code: u32) -> Option<Layout> {
    let l = |channels, sample, encoding| {
        Some(Layout {
            channels,
            sample,
            encoding,
            yuv: false,
        })
    };
    match code {
        pixel_format::GRAY8 => l(1, Sample::U8, encodings::MONO8),
        pixel_format::RGB8 => l(3, Sample::U8, encodings::RGB8),
        pixel_format::BGR8 => l(3, Sample::U8, encodings::BGR8),
        pixel_format::RGBA8 => l(4, Sample::U8, encodings::RGBA8),
        pixel_format::GRAY16 => l(1, Sample::U16, encodings::MONO16),
        pixel_format::U16 => l(1, Sample::U16, encodings::TYPE_16UC1),
        pixel_format::F32 => l(1, Sample::F32, encodings::TYPE_32FC1),
        pixel_format::YUYV | pixel_format::NV12 => Some(Layout {
            channels: 3,
            sample: Sample::U8,
            encoding: encodings::RGB8,
            yuv: true,
        }),
        _ => None,
    }
}

impl FrameConverter {
    /// The message a frame becomes with `options`.
    ///
    /// # Errors
    /// A pixel format with no ROS 2 message.
    pub fn schema(&self, h: &FrameHeader, options: &StreamOptions) -> Result<Schema, FrameError> {
        let plain = convert::frame_schema(h.pixel_format)?;
        Ok(match layout(h.pixel_format) {
            Some(l) if options.jpeg.is_some() && l.sample == Sample::U8 => schema::COMPRESSED_IMAGE,
            _ => plain,
        })
    }

    /// Encodes one frame into `out` (the message [`FrameConverter::schema`] names).
    ///
    /// # Errors
    /// [`FrameError`]: no ROS 2 message, short payload, JPEG failure.
    pub fn encode(
        &mut self,
        h: &FrameHeader,
        payload: &[u8],
        frame_id: &str,
        options: &StreamOptions,
        out: &mut Vec<u8>,
    ) -> Result<(), FrameError> {
        let Some(l) = layout(h.pixel_format) else {
            // Compressed frames go as they came.
            convert::encode_frame(h, payload, frame_id, out)?;
            return Ok(());
        };
        let jpeg = options.jpeg.filter(|_| l.sample == Sample::U8);
        if options.downscale <= 1 && jpeg.is_none() {
            convert::encode_frame(h, payload, frame_id, out)?;
            return Ok(());
        }
        let width = h.width as usize;
        let rows = h.height as usize * h.plane_count() as usize;
        let (src, stride): (&[u8], usize) = if l.yuv {
            self.rgb.resize(3 * width * h.height as usize, 0);
            yuv_to_rgb8(h, payload, &mut self.rgb)?;
            (&self.rgb, 3 * width)
        } else {
            let stride = h.stride as usize;
            let needed = stride * rows.saturating_sub(1) + width * l.channels * l.sample.bytes();
            if rows > 0 && payload.len() < needed {
                return Err(FrameError::Short {
                    needed,
                    got: payload.len(),
                });
            }
            (payload, stride)
        };
        let rows = if l.yuv { h.height as usize } else { rows };
        let (pixels, w, ht, step) = if options.downscale > 1 {
            let (w, ht) = self.down.run(
                src,
                width,
                rows,
                stride,
                l.channels,
                l.sample,
                options.downscale,
            );
            (self.down.output(), w, ht, w * l.channels * l.sample.bytes())
        } else {
            (src, width, rows, stride)
        };
        let header = Header {
            stamp: Time::from_ns(convert::stamp_ns(h.t_host_ns, h.host_ns)),
            frame_id,
        };
        match jpeg {
            Some(quality) => {
                let (Ok(w16), Ok(h16)) = (u16::try_from(w), u16::try_from(ht)) else {
                    return Err(FrameError::JpegSize {
                        width: w,
                        height: ht,
                    });
                };
                let color = match (l.channels, l.encoding) {
                    (1, _) => jpeg_encoder::ColorType::Luma,
                    (4, _) => jpeg_encoder::ColorType::Rgba,
                    (_, e) if e == encodings::BGR8 => jpeg_encoder::ColorType::Bgr,
                    _ => jpeg_encoder::ColorType::Rgb,
                };
                self.jpeg.clear();
                // Packed rows: the encoder takes no stride.
                let packed = packed_rows(pixels, w * l.channels, ht, step, &mut self.packed);
                jpeg_encoder::Encoder::new(&mut self.jpeg, quality)
                    .encode(packed, w16, h16, color)?;
                CompressedImage {
                    header,
                    format: "jpeg",
                    data: &self.jpeg,
                }
                .encode(out);
            }
            None => Image {
                header,
                height: u32::try_from(ht).unwrap_or(u32::MAX),
                width: u32::try_from(w).unwrap_or(u32::MAX),
                encoding: l.encoding,
                is_bigendian: 0,
                step: u32::try_from(step).unwrap_or(u32::MAX),
                data: &pixels[..step * ht],
            }
            .encode(out),
        }
        Ok(())
    }
}

/// `pixels` with rows of exactly `row_bytes` (copied into `scratch` when the stride is larger).
fn packed_rows<'a>(
    pixels: &'a [u8],
    row_bytes: usize,
    rows: usize,
    stride: usize,
    scratch: &'a mut Vec<u8>,
) -> &'a [u8] {
    if stride == row_bytes {
        return &pixels[..row_bytes * rows];
    }
    scratch.clear();
    for r in 0..rows {
        scratch.extend_from_slice(&pixels[r * stride..r * stride + row_bytes]);
    }
    scratch
}

/// YUYV or NV12 to packed RGB8 through `panoptes-remap`'s BT.601 conversion.
fn yuv_to_rgb8(h: &FrameHeader, payload: &[u8], dst: &mut [u8]) -> Result<(), FrameError> {
    let (w, ht, stride) = (h.width as usize, h.height as usize, h.stride as usize);
    let conv = YuvToRgb8::new(YuvMatrix::Bt601);
    let needed = match h.pixel_format {
        pixel_format::NV12 => stride * ht + stride * ht.div_ceil(2),
        _ => stride * ht,
    };
    if payload.len() < needed
        || stride
            < if h.pixel_format == pixel_format::NV12 {
                w
            } else {
                2 * w
            }
    {
        return Err(FrameError::Short {
            needed,
            got: payload.len(),
        });
    }
    for (y, out) in dst.chunks_exact_mut(3 * w).take(ht).enumerate() {
        let row = &payload[y * stride..];
        if h.pixel_format == pixel_format::NV12 {
            let uv = &payload[stride * ht + (y / 2) * stride..];
            for (x, px) in out.chunks_exact_mut(3).enumerate() {
                let c = x & !1;
                let (u, v) = (
                    uv.get(c).copied().unwrap_or(128),
                    uv.get(c + 1).copied().unwrap_or(128),
                );
                px.copy_from_slice(&conv.rgb8(row[x], u, v));
            }
        } else {
            for (x, px) in out.chunks_exact_mut(3).enumerate() {
                // An odd last pixel has no pair: it takes the previous pair's chroma.
                let pair = match (x / 2) * 4 {
                    p if p + 3 < 2 * w => Some(p),
                    p => p.checked_sub(4),
                };
                let (u, v) = pair.map_or((128, 128), |p| (row[p + 1], row[p + 3]));
                px.copy_from_slice(&conv.rgb8(row[2 * x], u, v));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use panoptes_ros2::msg::Message;

    fn options(downscale: usize, jpeg: Option<u8>) -> StreamOptions {
        StreamOptions {
            downscale,
            jpeg,
            event_image_hz: None,
            max_hz: None,
        }
    }

    fn rgb_frame(w: u32, h: u32) -> (FrameHeader, Vec<u8>) {
        let data: Vec<u8> = (0..w * h * 3).map(|i| (i % 253) as u8).collect();
        let header = FrameHeader {
            width: w,
            height: h,
            stride: 3 * w,
            pixel_format: pixel_format::RGB8,
            payload_len: u64::from(3 * w * h),
            t_host_ns: 5_000_000_123,
            ..Default::default()
        };
        (header, data)
    }

    #[test]
    fn full_size_frames_are_the_recorders_images() {
        let (h, data) = rgb_frame(8, 4);
        let mut conv = FrameConverter::default();
        let o = options(1, None);
        assert_eq!(conv.schema(&h, &o).expect("schema"), schema::IMAGE);
        let mut ours = Vec::new();
        conv.encode(&h, &data, "cam", &o, &mut ours)
            .expect("encode");
        let mut recorder = Vec::new();
        convert::encode_frame(&h, &data, "cam", &mut recorder).expect("recorder");
        assert_eq!(ours, recorder);
    }

    #[test]
    fn downscaled_frames_are_smaller_images() {
        let (h, data) = rgb_frame(8, 6);
        let mut conv = FrameConverter::default();
        let mut out = Vec::new();
        conv.encode(&h, &data, "cam", &options(2, None), &mut out)
            .expect("encode");
        let img = Image::decode(&out).expect("decode");
        assert_eq!(
            (img.width, img.height, img.step, img.encoding),
            (4, 3, 12, "rgb8")
        );
        assert_eq!(img.data.len(), 36);
        // The first pixel's red: the mean of the 2x2 block's reds.
        let red = |x: usize, y: usize| u32::from(data[(y * 8 + x) * 3]);
        assert_eq!(
            u32::from(img.data[0]),
            (red(0, 0) + red(1, 0) + red(0, 1) + red(1, 1) + 2) / 4
        );
        assert_eq!(img.header.stamp.as_ns(), 5_000_000_123);
    }

    #[test]
    fn jpeg_frames_are_compressed_images_that_decode_to_the_size() {
        let (h, data) = rgb_frame(64, 32);
        let mut conv = FrameConverter::default();
        let o = options(2, Some(80));
        assert_eq!(
            conv.schema(&h, &o).expect("schema"),
            schema::COMPRESSED_IMAGE
        );
        let mut out = Vec::new();
        conv.encode(&h, &data, "cam", &o, &mut out).expect("encode");
        let img = CompressedImage::decode(&out).expect("decode");
        assert_eq!(img.format, "jpeg");
        let mut d =
            zune_jpeg::JpegDecoder::new(zune_jpeg::zune_core::bytestream::ZCursor::new(img.data));
        d.decode_headers().expect("jpeg headers");
        let info = d.info().expect("info");
        assert_eq!((info.width, info.height), (32, 16));
    }

    #[test]
    fn jpeg_leaves_float_frames_uncompressed() {
        let h = FrameHeader {
            width: 4,
            height: 2,
            stride: 16,
            pixel_format: pixel_format::F32,
            payload_len: 32,
            ..Default::default()
        };
        let conv = FrameConverter::default();
        assert_eq!(
            conv.schema(&h, &options(1, Some(80))).expect("schema"),
            schema::IMAGE
        );
    }

    #[test]
    fn nv12_downscaled_matches_rgb_conversion_then_box() {
        let (w, ht) = (4u32, 2u32);
        // Grey NV12: Y = 126, U = V = 128 everywhere.
        let mut data = vec![126u8; (w * ht) as usize];
        data.extend(std::iter::repeat_n(128u8, (w * ht / 2) as usize));
        let h = FrameHeader {
            width: w,
            height: ht,
            stride: w,
            pixel_format: pixel_format::NV12,
            payload_len: data.len() as u64,
            ..Default::default()
        };
        let mut conv = FrameConverter::default();
        let mut out = Vec::new();
        conv.encode(&h, &data, "cam", &options(2, None), &mut out)
            .expect("encode");
        let img = Image::decode(&out).expect("decode");
        let grey = YuvToRgb8::new(YuvMatrix::Bt601).rgb8(126, 128, 128);
        assert_eq!((img.width, img.height), (2, 1));
        assert_eq!(
            img.data,
            &[grey[0], grey[1], grey[2], grey[0], grey[1], grey[2]]
        );
    }

    #[test]
    fn gate_keeps_the_rate() {
        let mut g = Gate::new(Some(10.0));
        let sent = (0..1000u64).filter(|i| g.open(i * 1_000_000)).count();
        assert_eq!(sent, 10);
        let mut open = Gate::new(None);
        assert!((0..5).all(|i| open.open(i)));
    }

    #[test]
    fn pool_reuses_buffers_nobody_holds() {
        let mut pool = Pool::default();
        let a = pool.take();
        let ptr = Arc::as_ptr(&a);
        pool.give_back(a);
        let b = pool.take();
        assert_eq!(Arc::as_ptr(&b), ptr);
        let held = Arc::clone(&b);
        pool.give_back(b);
        let c = pool.take();
        assert_ne!(Arc::as_ptr(&c), ptr);
        drop(held);
    }
}
