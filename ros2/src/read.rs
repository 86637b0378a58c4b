//! Reading MCAP files of ROS 2 messages: the events of an `event_camera_msgs/msg/EventPacket`
//! topic as an [`EventReader`] (`panoptes events info / convert / render / filter`), and an
//! EventPacket topic with an `sensor_msgs/msg/Image` topic played by the daemon's `replay`
//! source ([`open_replay`], a [`ReplayInput`]).
//!
//! The file plumbing (summary, channels, messages in log-time order from reused buffers) is
//! `panoptes_codec::mcap`; this module decodes the messages ([`crate::msg`]) and their
//! EventPacket words with the codec's streaming decoders: one decoder per topic over the packets
//! in order, so a packet may cut the word stream anywhere between two words.
//!
//! Replay timing: messages are windowed by log time, mapped onto the events' sensor clock by one
//! constant (the first packet with events: its last event time minus its log time), so the file
//! plays at the pace it was recorded while the events keep their own timestamps. Images take
//! their mapped log time. A file with images only plays on its log time (microseconds).

use std::path::Path;

use panoptes_codec::evt::{EvtFormat, RawDecoder};
use panoptes_codec::mcap::{
    ChannelInfo, EVENT_PACKET, IMAGE, McapFile, Messages, TopicError, all_topics, packet_format,
    pick_event_topic, preferred_event_topics,
};
use panoptes_codec::replay::{
    Contents, Image as ReplayImage, ReplayInput, ReplayReader, Window, image_format, raw_code,
};
use panoptes_codec::{CodecError, Event, EventReader, Geometry, Opened};
use panoptes_proto::{Trigger, pixel_format};

use crate::msg::{EventPacket, Image, Message as _};

/// First EventPacket messages read at open to find the clock mapping (then log time as is).
const PROBE_MESSAGES: usize = 4096;

fn decode_error(topic: &str, log_time_ns: u64, e: crate::DecodeError) -> CodecError {
    CodecError::Message {
        topic: topic.to_owned(),
        log_time_ns,
        source: Box::new(e),
    }
}

/// Decodes one EventPacket message of `topic`.
fn event_packet<'a>(
    data: &'a [u8],
    topic: &str,
    log_time_ns: u64,
) -> Result<EventPacket<'a>, CodecError> {
    EventPacket::decode(data).map_err(|e| decode_error(topic, log_time_ns, e))
}

/// Opens the events of an MCAP file's EventPacket topic `topic` (its only one when `None`) as
/// an [`Opened`] event file (format `"mcap"`).
///
/// # Errors
/// As [`EventPacketReader::open`].
pub fn open_events(path: &Path, topic: Option<&str>) -> Result<Opened, CodecError> {
    let len = std::fs::metadata(path)?.len();
    Ok(Opened::new(
        Box::new(EventPacketReader::open(path, topic)?),
        "mcap",
        len,
    ))
}

/// The events of one EventPacket topic through [`EventReader`].
pub struct EventPacketReader {
    messages: Messages,
    topic: String,
    geometry: Option<Geometry>,
    decoder: Option<RawDecoder>,
    format: Option<(EvtFormat, &'static str)>,
    /// Decoded, not yet given events: `staging[pos..]`.
    staging: Vec<Event>,
    pos: usize,
    /// The decoder's triggers, discarded (events only).
    triggers: Vec<Trigger>,
    done: bool,
}

impl core::fmt::Debug for EventPacketReader {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("EventPacketReader")
            .field("topic", &self.topic)
            .field("geometry", &self.geometry)
            .finish_non_exhaustive()
    }
}

impl EventPacketReader {
    /// Opens `path` and its EventPacket topic `topic` (the file's only one when `None`). The
    /// sensor size is the first packet's.
    ///
    /// # Errors
    /// The file is not a readable MCAP file ([`McapFile::open`]); no such topic, or several
    /// and none named ([`pick_event_topic`]); the first packet does not decode or has an
    /// encoding our decoders do not read.
    pub fn open(path: &Path, topic: Option<&str>) -> Result<EventPacketReader, CodecError> {
        let file = McapFile::open(path)?;
        let channel = pick_event_topic(&file, topic)?.clone();
        let mut reader = EventPacketReader {
            messages: file.messages(&[channel.id])?,
            topic: channel.topic,
            geometry: None,
            decoder: None,
            format: None,
            staging: Vec::new(),
            pos: 0,
            triggers: Vec::new(),
            done: false,
        };
        // The first packet gives the sensor size and the encoding.
        reader.refill()?;
        Ok(reader)
    }

    /// The topic read.
    #[must_use]
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Decodes packets into `staging` until one gives events; false at the end.
    fn refill(&mut self) -> Result<bool, CodecError> {
        self.staging.clear();
        self.pos = 0;
        while !self.done {
            let Some(msg) = self.messages.next_message()? else {
                self.done = true;
                break;
            };
            let p = event_packet(msg.data, &self.topic, msg.log_time_ns)?;
            let (format, name) = packet_format(p.encoding, &self.topic)?;
            match (self.format, &mut self.decoder) {
                (Some((f, _)), Some(d)) if f == format => {
                    d.decode_to_vec(p.events, &mut self.staging)?;
                }
                (Some((_, from)), _) => {
                    return Err(TopicError::EncodingChanged {
                        topic: self.topic.clone(),
                        from,
                        to: p.encoding.to_owned(),
                    }
                    .into());
                }
                (None, _) => {
                    let g = Geometry {
                        width: p.width,
                        height: p.height,
                    };
                    self.geometry = Some(g);
                    self.format = Some((format, name));
                    let mut d = RawDecoder::new(format, Some(g));
                    d.decode_to_vec(p.events, &mut self.staging)?;
                    self.decoder = Some(d);
                }
            }
            if let Some(d) = &mut self.decoder {
                d.take_triggers(&mut self.triggers);
                self.triggers.clear();
            }
            if !self.staging.is_empty() {
                return Ok(true);
            }
        }
        Ok(false)
    }
}

impl EventReader for EventPacketReader {
    fn geometry(&self) -> Option<Geometry> {
        self.geometry
    }

    fn read(&mut self, out: &mut Vec<Event>, max: usize) -> Result<usize, CodecError> {
        let mut n = 0;
        while n < max {
            if self.pos == self.staging.len() && !self.refill()? {
                break;
            }
            let k = (max - n).min(self.staging.len() - self.pos);
            out.extend_from_slice(&self.staging[self.pos..self.pos + k]);
            self.pos += k;
            n += k;
        }
        Ok(n)
    }

    fn next_batch<'a>(
        &'a mut self,
        _scratch: &'a mut Vec<Event>,
    ) -> Result<&'a [Event], CodecError> {
        if self.pos == self.staging.len() && !self.refill()? {
            return Ok(&[]);
        }
        let batch = &self.staging[self.pos..];
        self.pos = self.staging.len();
        Ok(batch)
    }
}

/// Opens an MCAP file for the `replay` source: the EventPacket and Image topics named in
/// `topics` (at most one of each), or with `topics` empty the file's EventPacket and Image
/// topics (at most one of each; of several EventPacket topics the only one named
/// `.../events`). The events stream gets the packets' decoded events, `raw`
/// their words as stored, `triggers` the words' external triggers; `frames` the images.
///
/// # Errors
/// The file is not a readable MCAP file; a topic named is not in it or carries another
/// message type; several topics of one type and none named; no topic to play; the first
/// packet or image does not decode or has an encoding panoptes does not read.
pub fn open_replay(path: &Path, topics: &[String]) -> Result<ReplayReader, CodecError> {
    let (input, geometry, contents) = McapReplay::open(path, topics)?;
    Ok(ReplayReader::from_input(
        Box::new(input),
        geometry,
        contents,
    ))
}

/// The replay input of an MCAP file (see the module documentation).
struct McapReplay {
    messages: Messages,
    /// The EventPacket channel and topic.
    events: Option<(u16, String)>,
    /// The Image channel and topic.
    images: Option<(u16, String)>,
    decoder: Option<RawDecoder>,
    format: Option<(EvtFormat, &'static str)>,
    geometry: Option<Geometry>,
    /// Replay time = log time (us) + `offset_us`.
    offset_us: i64,
    /// `messages.current()` is the next message to play.
    pending: bool,
    done: bool,
    scratch: Vec<Event>,
}

/// What a channel is to the replay: events (`Some(true)`), images (`Some(false)`), neither.
fn playable(c: &ChannelInfo) -> Option<bool> {
    if c.is_ros2(EVENT_PACKET) {
        Some(true)
    } else if c.is_ros2(IMAGE) {
        Some(false)
    } else {
        None
    }
}

/// The only element of `v`, or an error naming them all.
fn at_most_one(
    v: Vec<(u16, String)>,
    schema: &'static str,
) -> Result<Option<(u16, String)>, TopicError> {
    if v.len() > 1 {
        return Err(TopicError::Several {
            schema,
            topics: v
                .iter()
                .map(|(_, t)| t.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    Ok(v.into_iter().next())
}

impl McapReplay {
    fn open(
        path: &Path,
        topics: &[String],
    ) -> Result<(McapReplay, Option<Geometry>, Contents), CodecError> {
        let file = McapFile::open(path)?;
        let mut events: Vec<(u16, String)> = Vec::new();
        let mut images: Vec<(u16, String)> = Vec::new();
        if topics.is_empty() {
            for c in file.channels() {
                match playable(c) {
                    Some(true) => events.push((c.id, c.topic.clone())),
                    Some(false) => images.push((c.id, c.topic.clone())),
                    None => {}
                }
            }
            let names: Vec<String> = events.iter().map(|(_, t)| t.clone()).collect();
            let keep = preferred_event_topics(&names);
            events.retain(|(_, t)| keep.contains(t));
            if events.is_empty() && images.is_empty() {
                return Err(TopicError::Nothing {
                    wanted: "EventPacket or Image",
                    available: all_topics(&file),
                }
                .into());
            }
        } else {
            for t in topics {
                let c = file.channel(t).ok_or_else(|| TopicError::NoSuchTopic {
                    topic: t.clone(),
                    available: all_topics(&file),
                })?;
                match playable(c) {
                    Some(true) => events.push((c.id, c.topic.clone())),
                    Some(false) => images.push((c.id, c.topic.clone())),
                    None => {
                        return Err(TopicError::NotPlayable {
                            topic: t.clone(),
                            schema: c.schema.clone(),
                            encoding: c.message_encoding.clone(),
                        }
                        .into());
                    }
                }
            }
        }
        let events = at_most_one(events, EVENT_PACKET)?;
        let images = at_most_one(images, IMAGE)?;

        // The events' sensor size and encoding, and the clock mapping: the first packet with
        // events (its last event time minus its log time).
        let mut format = None;
        let mut geometry = None;
        let mut offset_us = None;
        if let Some((id, topic)) = &events {
            let mut probe = file.messages(&[*id])?;
            let mut decoder: Option<RawDecoder> = None;
            let mut scratch = Vec::new();
            for _ in 0..PROBE_MESSAGES {
                let Some(msg) = probe.next_message()? else {
                    break;
                };
                let p = event_packet(msg.data, topic, msg.log_time_ns)?;
                let (f, name) = packet_format(p.encoding, topic)?;
                let d = decoder.get_or_insert_with(|| {
                    let g = Geometry {
                        width: p.width,
                        height: p.height,
                    };
                    geometry = Some(g);
                    format = Some((f, name));
                    RawDecoder::new(f, Some(g))
                });
                scratch.clear();
                d.decode_to_vec(p.events, &mut scratch)?;
                if let Some(last) = scratch.last() {
                    offset_us = Some(last.t - log_us(msg.log_time_ns));
                    break;
                }
            }
        }
        let mut frames = None;
        if let Some((id, topic)) = &images {
            let mut probe = file.messages(&[*id])?;
            if let Some(msg) = probe.next_message()? {
                let img =
                    Image::decode(msg.data).map_err(|e| decode_error(topic, msg.log_time_ns, e))?;
                let g = Geometry {
                    width: img.width,
                    height: img.height,
                };
                if image_format(img.encoding).is_none() {
                    return Err(TopicError::ImageEncoding {
                        topic: topic.clone(),
                        encoding: img.encoding.to_owned(),
                    }
                    .into());
                }
                frames = Some(g);
                geometry = geometry.or(Some(g));
            }
        }
        let mut channels = Vec::new();
        channels.extend(events.iter().map(|(id, _)| *id));
        channels.extend(images.iter().map(|(id, _)| *id));
        let contents = Contents {
            raw_format: format.map(|(f, _)| raw_code(f)),
            frames,
            imu: false,
            triggers: format.is_some(),
        };
        let input = McapReplay {
            messages: file.messages(&channels)?,
            events,
            images,
            decoder: None,
            format,
            geometry,
            offset_us: offset_us.unwrap_or(0),
            pending: false,
            done: false,
            scratch: Vec::new(),
        };
        Ok((input, geometry, contents))
    }

    /// Makes the next message current; false at the end.
    fn peek(&mut self) -> Result<bool, CodecError> {
        if !self.pending && !self.done {
            self.pending = self.messages.advance()?;
            self.done = !self.pending;
        }
        Ok(self.pending)
    }
}

/// Nanoseconds to whole microseconds.
fn log_us(ns: u64) -> i64 {
    i64::try_from(ns / 1000).unwrap_or(i64::MAX)
}

impl ReplayInput for McapReplay {
    fn first_time(&mut self) -> Result<Option<i64>, CodecError> {
        if !self.peek()? {
            return Ok(None);
        }
        Ok(self
            .messages
            .current()
            .map(|m| log_us(m.log_time_ns) + self.offset_us))
    }

    fn advance(&mut self, until: i64, w: &mut Window) -> Result<bool, CodecError> {
        while self.peek()? {
            let Some(msg) = self.messages.current() else {
                break;
            };
            let t = log_us(msg.log_time_ns) + self.offset_us;
            if t >= until {
                return Ok(false);
            }
            if let Some((_, topic)) = self.events.as_ref().filter(|(id, _)| *id == msg.channel) {
                let p = event_packet(msg.data, topic, msg.log_time_ns)?;
                let (f, _) = packet_format(p.encoding, topic)?;
                if let Some((want, from)) = self.format
                    && want != f
                {
                    return Err(TopicError::EncodingChanged {
                        topic: topic.clone(),
                        from,
                        to: p.encoding.to_owned(),
                    }
                    .into());
                }
                let geometry = self.geometry;
                let d = self
                    .decoder
                    .get_or_insert_with(|| RawDecoder::new(f, geometry));
                self.scratch.clear();
                d.decode_to_vec(p.events, &mut self.scratch)?;
                d.take_triggers(&mut w.triggers);
                w.events.extend_from_slice(&self.scratch);
                w.raw.extend_from_slice(p.events);
            } else if let Some((_, topic)) =
                self.images.as_ref().filter(|(id, _)| *id == msg.channel)
            {
                let img =
                    Image::decode(msg.data).map_err(|e| decode_error(topic, msg.log_time_ns, e))?;
                copy_image(&img, topic, t, w.push_image())?;
            }
            self.pending = false;
        }
        Ok(true)
    }
}

/// Copies `img` into `dst` without row padding, little-endian.
fn copy_image(
    img: &Image<'_>,
    topic: &str,
    t_us: i64,
    dst: &mut ReplayImage,
) -> Result<(), CodecError> {
    let (code, bpp) = image_format(img.encoding).ok_or_else(|| TopicError::ImageEncoding {
        topic: topic.to_owned(),
        encoding: img.encoding.to_owned(),
    })?;
    let rows = if code == pixel_format::NV12 {
        img.height as usize + img.height.div_ceil(2) as usize
    } else {
        img.height as usize
    };
    let row = img.width as usize * bpp as usize;
    let step = img.step as usize;
    if step < row || (rows > 0 && img.data.len() < (rows - 1) * step + row) {
        return Err(TopicError::ImageSize {
            topic: topic.to_owned(),
            width: img.width,
            height: img.height,
            step: img.step,
            encoding: img.encoding.to_owned(),
            len: img.data.len(),
        }
        .into());
    }
    dst.t_us = t_us;
    dst.width = img.width;
    dst.height = img.height;
    dst.stride = u32::try_from(row).unwrap_or(u32::MAX);
    dst.pixel_format = code;
    dst.pixels.clear();
    for r in 0..rows {
        dst.pixels
            .extend_from_slice(&img.data[r * step..r * step + row]);
    }
    // Multi-byte samples arrive big-endian when the message says so; ours are little-endian.
    let sample = match code {
        pixel_format::GRAY16 | pixel_format::U16 => 2,
        pixel_format::F32 => 4,
        _ => 1,
    };
    if img.is_bigendian != 0 && sample > 1 {
        for v in dst.pixels.chunks_exact_mut(sample) {
            v.reverse();
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::path::PathBuf;

    use panoptes_codec::evt::RawEncoder;

    use super::*;
    use crate::msg::{Header, Message};

    /// A scratch file name of this test process.
    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("panoptes-ros2-read-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch dir");
        dir.join(name)
    }

    /// Writes an MCAP file: `channels` are (topic, schema name, message encoding), messages
    /// (channel index, log time ns, bytes); small chunks so that several are read.
    fn write_mcap(
        path: &Path,
        channels: &[(&str, &str, &str)],
        messages: &[(usize, u64, Vec<u8>)],
    ) {
        let file = std::fs::File::create(path).expect("create");
        let mut w = ::mcap::WriteOptions::new()
            .chunk_size(Some(4096))
            .create(std::io::BufWriter::new(file))
            .expect("writer");
        let ids: Vec<u16> = channels
            .iter()
            .map(|(topic, schema, encoding)| {
                let s = w.add_schema(schema, "ros2msg", b"# test").expect("schema");
                w.add_channel(s, topic, encoding, &BTreeMap::new())
                    .expect("channel")
            })
            .collect();
        for (seq, (c, t, data)) in messages.iter().enumerate() {
            w.write_to_known_channel(
                &::mcap::records::MessageHeader {
                    channel_id: ids[*c],
                    sequence: seq as u32,
                    log_time: *t,
                    publish_time: *t,
                },
                data,
            )
            .expect("message");
        }
        w.finish().expect("finish");
    }

    fn packet(encoding: &str, words: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        EventPacket {
            header: Header::default(),
            height: 720,
            width: 1280,
            seq: 0,
            time_base: 0,
            encoding,
            is_bigendian: false,
            events: words,
        }
        .encode(&mut out);
        out
    }

    /// 3000 events over 30 ms, as EVT 3.0 words.
    fn events_and_words() -> (Vec<Event>, Vec<u8>) {
        let events: Vec<Event> = (0..3000u16)
            .map(|i| Event::new(1_000 + i64::from(i) * 10, i % 1280, i % 720, (i % 2) as u8))
            .collect();
        let mut words = Vec::new();
        RawEncoder::new(EvtFormat::Evt3)
            .encode(&events, &mut words)
            .expect("encode");
        (events, words)
    }

    /// The words cut into packets at arbitrary (even) offsets, logged 1 ms apart.
    fn packets(words: &[u8], topic: usize) -> Vec<(usize, u64, Vec<u8>)> {
        let cuts = [0, 2, 1000, 1002, 3000, words.len()];
        cuts.windows(2)
            .enumerate()
            .map(|(i, c)| {
                (
                    topic,
                    5_000_000 + i as u64 * 1_000_000,
                    packet("evt3", &words[c[0]..c[1]]),
                )
            })
            .collect()
    }

    #[test]
    fn reads_the_events_of_an_event_packet_topic_across_packet_cuts() {
        let (events, words) = events_and_words();
        let path = scratch("events.mcap");
        let mut msgs = packets(&words, 0);
        msgs.push((1, 5_500_000, b"\x00\x01\x00\x00hello".to_vec()));
        write_mcap(
            &path,
            &[
                ("/panoptes/dvs/events", EVENT_PACKET, "cdr"),
                ("/chatter", "std_msgs/msg/String", "cdr"),
            ],
            &msgs,
        );
        let mut opened = open_events(&path, None).expect("open");
        assert_eq!(opened.format, "mcap");
        assert_eq!(
            opened.reader.geometry(),
            Some(Geometry {
                width: 1280,
                height: 720
            })
        );
        let mut got = Vec::new();
        while opened.reader.read(&mut got, 777).expect("read") > 0 {}
        assert_eq!(got, events);
    }

    #[test]
    fn several_event_topics_need_a_choice_and_errors_name_the_topics() {
        let (events, words) = events_and_words();
        let path = scratch("two.mcap");
        let mut msgs = packets(&words, 0);
        msgs.push((1, 6_000_000, packet("evt3", &words[..1000])));
        write_mcap(
            &path,
            &[
                ("/a/events", EVENT_PACKET, "cdr"),
                ("/b/events", EVENT_PACKET, "cdr"),
            ],
            &msgs,
        );
        let err = EventPacketReader::open(&path, None).expect_err("two topics");
        assert_eq!(
            err.to_string(),
            "MCAP: the file has several event_camera_msgs/msg/EventPacket topics (/a/events, \
             /b/events); pick one (`--topic` for `panoptes events`, `topics = [..]` for a replay \
             source)"
        );
        let err = EventPacketReader::open(&path, Some("/c")).expect_err("no such topic");
        assert_eq!(
            err.to_string(),
            "MCAP: no topic `/c` in the file (its topics: /a/events \
             (event_camera_msgs/msg/EventPacket), /b/events (event_camera_msgs/msg/EventPacket))"
        );
        let mut r = EventPacketReader::open(&path, Some("/a/events")).expect("a");
        let mut got = Vec::new();
        while r.read(&mut got, 1 << 20).expect("read") > 0 {}
        assert_eq!(got, events);
    }

    #[test]
    fn an_unknown_encoding_and_a_non_event_topic_are_refused() {
        let path = scratch("mono.mcap");
        write_mcap(
            &path,
            &[
                ("/ev", EVENT_PACKET, "cdr"),
                ("/s", "std_msgs/msg/String", "cdr"),
            ],
            &[(0, 1_000, packet("mono", &[0, 0]))],
        );
        let err = EventPacketReader::open(&path, None).expect_err("mono");
        assert_eq!(
            err.to_string(),
            "MCAP: /ev: EventPacket encoding `mono` (panoptes reads evt3, evt2 and evt21)"
        );
        let err = EventPacketReader::open(&path, Some("/s")).expect_err("string");
        assert_eq!(
            err.to_string(),
            "MCAP: topic `/s` carries `std_msgs/msg/String` (cdr); panoptes reads \
             event_camera_msgs/msg/EventPacket and sensor_msgs/msg/Image (cdr)"
        );
        let err = open_replay(&path, &["/s".to_owned()]).expect_err("replay of a string");
        assert!(
            err.to_string().contains("carries `std_msgs/msg/String`"),
            "{err}"
        );
        let only_strings = scratch("strings.mcap");
        write_mcap(&only_strings, &[("/s", "std_msgs/msg/String", "cdr")], &[]);
        let err = open_replay(&only_strings, &[]).expect_err("nothing to play");
        assert_eq!(
            err.to_string(),
            "MCAP: the file has no EventPacket or Image topic (its topics: /s \
             (std_msgs/msg/String))"
        );
    }

    #[test]
    fn a_message_that_is_not_an_event_packet_names_the_topic_and_time() {
        let path = scratch("garbage.mcap");
        write_mcap(
            &path,
            &[("/ev", EVENT_PACKET, "cdr")],
            &[(0, 42_000, vec![0, 1, 0, 0, 9])],
        );
        let err = EventPacketReader::open(&path, None).expect_err("garbage");
        let text = err.to_string();
        assert!(
            text.starts_with("MCAP: /ev: a message logged at 42000 ns does not decode: "),
            "{text}"
        );
    }

    #[test]
    fn a_corrupt_chunk_names_its_byte_and_a_cut_file_is_refused() {
        let (_, words) = events_and_words();
        let path = scratch("corrupt.mcap");
        write_mcap(&path, &[("/ev", EVENT_PACKET, "cdr")], &packets(&words, 0));
        let mut bytes = std::fs::read(&path).expect("read");
        // The file without its end: no footer, no summary.
        let cut = scratch("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
        let err = EventPacketReader::open(&cut, None).expect_err("cut");
        assert!(
            err.to_string().contains("a recording cut before its end"),
            "{err}"
        );
        // Break the zstd frame of a chunk (its magic number): the chunk cannot decompress.
        let zstd = [0x28, 0xB5, 0x2F, 0xFD];
        let at = bytes
            .windows(4)
            .position(|w| w == zstd)
            .expect("a zstd chunk");
        bytes[at] ^= 0xFF;
        std::fs::write(&path, &bytes).expect("write");
        let err = match EventPacketReader::open(&path, None) {
            Err(e) => e,
            Ok(mut r) => {
                let mut v = Vec::new();
                loop {
                    match r.read(&mut v, 1 << 20) {
                        Ok(0) => panic!("a corrupt chunk read without error"),
                        Ok(_) => {}
                        Err(e) => break e,
                    }
                }
            }
        };
        let text = err.to_string();
        assert!(text.contains("at byte "), "{text}");
    }

    #[test]
    fn replay_windows_follow_log_time_and_keep_event_times_and_words() {
        let (events, words) = events_and_words();
        let path = scratch("replay.mcap");
        let mut msgs = packets(&words, 0);
        // A 4x2 rgb8 image with rows padded to 16 bytes, logged between packets 2 and 3.
        let mut data = vec![0u8; 32];
        for (i, b) in data.iter_mut().enumerate() {
            *b = i as u8;
        }
        let mut img = Vec::new();
        Image {
            header: Header::default(),
            height: 2,
            width: 4,
            encoding: "rgb8",
            is_bigendian: 0,
            step: 16,
            data: &data,
        }
        .encode(&mut img);
        msgs.insert(2, (1, 6_500_000, img));
        write_mcap(
            &path,
            &[("/ev", EVENT_PACKET, "cdr"), ("/cam", IMAGE, "cdr")],
            &msgs,
        );
        let mut r = open_replay(&path, &[]).expect("open");
        let contents = r.contents();
        assert_eq!(contents.raw_format, Some(panoptes_proto::raw_format::EVT3));
        assert_eq!(
            contents.frames,
            Some(Geometry {
                width: 4,
                height: 2
            })
        );
        // The first packet (2 bytes: a TIME_HIGH) has no event; the second's last event maps
        // its log time (6 ms) onto sensor time.
        let mut second = Vec::new();
        let mut d = RawDecoder::new(EvtFormat::Evt3, None);
        d.decode_to_vec(&words[..1000], &mut second)
            .expect("decode");
        let offset = second.last().expect("events").t - 6_000;
        let first = r.first_time().expect("first").expect("a message");
        assert_eq!(first, 5_000 + offset);
        let mut all_events = Vec::new();
        let mut all_words = Vec::new();
        let mut images = Vec::new();
        let mut w = Window::default();
        let mut until = first + 1;
        loop {
            w.clear();
            let ended = r.advance(until, &mut w).expect("advance");
            assert!(w.images.iter().all(|i| i.t_us < until));
            all_events.extend_from_slice(&w.events);
            all_words.extend_from_slice(&w.raw);
            images.extend(w.images.iter().cloned());
            if ended {
                break;
            }
            until += 250;
        }
        assert_eq!(all_events, events);
        assert_eq!(all_words, words);
        assert_eq!(images.len(), 1);
        let i = &images[0];
        assert_eq!(
            (i.width, i.height, i.stride, i.pixel_format),
            (4, 2, 12, pixel_format::RGB8)
        );
        assert_eq!(i.t_us, 6_500 + offset);
        let want: Vec<u8> = (0u8..12).chain(16..28).collect();
        assert_eq!(i.pixels, want);
        // Only the image topic.
        let mut r = open_replay(&path, &["/cam".to_owned()]).expect("open /cam");
        assert_eq!(r.contents().raw_format, None);
        assert_eq!(r.first_time().expect("first"), Some(6_500));
    }

    #[test]
    fn big_endian_mono16_images_become_little_endian() {
        let data = [0x01, 0x02, 0x03, 0x04];
        let img = Image {
            header: Header::default(),
            height: 1,
            width: 2,
            encoding: "mono16",
            is_bigendian: 1,
            step: 4,
            data: &data,
        };
        let mut dst = ReplayImage::default();
        copy_image(&img, "/t", 7, &mut dst).expect("copy");
        assert_eq!(dst.pixels, [0x02, 0x01, 0x04, 0x03]);
        assert_eq!(dst.pixel_format, pixel_format::GRAY16);
        let short = Image {
            data: &data[..3],
            ..img
        };
        let err = copy_image(&short, "/t", 7, &mut dst).expect_err("short");
        assert_eq!(
            err.to_string(),
            "MCAP: /t: a 2x1 `mono16` image with step 4 has only 3 bytes"
        );
        let yuv = Image {
            encoding: "bayer_rggb8",
            ..img
        };
        let err = copy_image(&yuv, "/t", 7, &mut dst).expect_err("bayer");
        assert!(
            err.to_string().contains("image encoding `bayer_rggb8`"),
            "{err}"
        );
    }
}
