//! MCAP files (ROS 2 bags, Foxglove recordings): the file's channels and schemas, and its
//! messages in log-time order, read through the `mcap` crate's sans-I/O indexed reader.
//!
//! [`McapFile::open`] reads the summary (channels, schemas, the chunk index) from the end of
//! the file; [`McapFile::messages`] then yields the messages of the chosen channels in log-time
//! order, reading one compressed chunk at a time into a reused buffer, and copying each message
//! into a reused buffer of its own (no allocation per message once the buffers have grown to the
//! file's largest chunk and message). What the messages hold (CDR-encoded ROS 2 messages) is
//! decoded above this crate, by `panoptes-ros2`, which also reads an EventPacket topic as an
//! [`EventReader`](crate::EventReader) and plays MCAP files through
//! [`crate::replay::ReplayInput`].
//!
//! Errors name the byte where the reader was: the summary's position, or the offset of the
//! chunk being read ([`CodecError::Mcap`]).

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::sync::Arc;

use ::mcap::sans_io::indexed_reader::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use ::mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};

use crate::CodecError;
use crate::evt::EvtFormat;

/// The schema name of an event packet.
pub const EVENT_PACKET: &str = "event_camera_msgs/msg/EventPacket";
/// The schema name of an image.
pub const IMAGE: &str = "sensor_msgs/msg/Image";

/// The first four bytes of every MCAP file (`\x89MCAP0\r\n` is the whole magic).
pub const MAGIC: &[u8; 5] = b"\x89MCAP";

/// One channel of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// Channel id (message records name it).
    pub id: u16,
    /// Topic name, e.g. `/panoptes/dvs/events`.
    pub topic: String,
    /// Schema name, e.g. `event_camera_msgs/msg/EventPacket` (empty without a schema).
    pub schema: String,
    /// Schema encoding, e.g. `ros2msg`.
    pub schema_encoding: String,
    /// Message encoding, e.g. `cdr`.
    pub message_encoding: String,
    /// Messages of the channel, from the file's statistics (0 when the file has none).
    pub messages: u64,
}

impl ChannelInfo {
    /// A ROS 2 message of the named type (`cdr` encoded).
    #[must_use]
    pub fn is_ros2(&self, schema: &str) -> bool {
        self.schema == schema && self.message_encoding == "cdr"
    }
}

/// One message, borrowed from the reader until the next call.
#[derive(Debug, Clone, Copy)]
pub struct Message<'a> {
    /// Its channel.
    pub channel: u16,
    /// Log time (the recorder's receive time), nanoseconds.
    pub log_time_ns: u64,
    /// Publish time, nanoseconds.
    pub publish_time_ns: u64,
    /// The serialised message.
    pub data: &'a [u8],
}

/// An MCAP file opened for reading: its summary.
pub struct McapFile {
    file: File,
    summary: Arc<::mcap::Summary>,
    channels: Vec<ChannelInfo>,
}

impl core::fmt::Debug for McapFile {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("McapFile")
            .field("channels", &self.channels)
            .finish_non_exhaustive()
    }
}

fn mcap_error(offset: u64, source: ::mcap::McapError) -> CodecError {
    CodecError::Mcap { offset, source }
}

impl McapFile {
    /// Opens `path` and reads its summary.
    ///
    /// # Errors
    /// The file cannot be read, is not MCAP, or has no summary section (a recording cut before
    /// its end), or its summary is corrupt (the error names the byte).
    pub fn open(path: &Path) -> Result<McapFile, CodecError> {
        let mut file = File::open(path)?;
        let len = file.metadata()?.len();
        let mut magic = [0u8; 8];
        let n = read_up_to(&mut file, &mut magic)?;
        if n < MAGIC.len() || &magic[..MAGIC.len()] != MAGIC {
            return Err(CodecError::Corrupt {
                offset: 0,
                reason: "not an MCAP file (no MCAP magic)".into(),
            });
        }
        let mut reader =
            SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(len));
        let mut pos = 0u64;
        let (mut seeks, mut in_summary) = (0u32, false);
        let cut = |len| CodecError::Corrupt {
            offset: len,
            reason: "the MCAP file does not end with its footer (a recording cut before its \
                     end; `mcap recover` rewrites it)"
                .into(),
        };
        while let Some(event) = reader.next_event() {
            let event = match event {
                Ok(e) => e,
                Err(
                    ::mcap::McapError::BadMagic
                    | ::mcap::McapError::BadFooter
                    | ::mcap::McapError::UnexpectedEof,
                ) if !in_summary => return Err(cut(len)),
                Err(e) => return Err(mcap_error(pos, e)),
            };
            match event {
                SummaryReadEvent::ReadRequest(need) => {
                    let n = read_up_to(&mut file, reader.insert(need))?;
                    reader.notify_read(n);
                    pos += n as u64;
                }
                SummaryReadEvent::SeekRequest(to) => {
                    pos = file.seek(to)?;
                    reader.notify_seeked(pos);
                    // The first seek goes to the footer, the next to the summary.
                    in_summary = seeks > 0;
                    seeks += 1;
                }
            }
        }
        let Some(summary) = reader.finish() else {
            return Err(CodecError::Corrupt {
                offset: len,
                reason: "the MCAP file has no summary section (`mcap recover` rewrites it with \
                         one)"
                    .into(),
            });
        };
        let counts = summary.stats.as_ref().map(|s| &s.channel_message_counts);
        let mut channels: Vec<ChannelInfo> = summary
            .channels
            .values()
            .map(|c| ChannelInfo {
                id: c.id,
                topic: c.topic.clone(),
                schema: c
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default(),
                schema_encoding: c
                    .schema
                    .as_ref()
                    .map(|s| s.encoding.clone())
                    .unwrap_or_default(),
                message_encoding: c.message_encoding.clone(),
                messages: counts.and_then(|m| m.get(&c.id)).copied().unwrap_or(0),
            })
            .collect();
        channels.sort_by_key(|c| c.id);
        Ok(McapFile {
            file,
            summary: Arc::new(summary),
            channels,
        })
    }

    /// The file's channels, by id.
    #[must_use]
    pub fn channels(&self) -> &[ChannelInfo] {
        &self.channels
    }

    /// The channel named `topic`.
    #[must_use]
    pub fn channel(&self, topic: &str) -> Option<&ChannelInfo> {
        self.channels.iter().find(|c| c.topic == topic)
    }

    /// The messages of `channels` (ids) in log-time order, from the start of the file.
    ///
    /// # Errors
    /// The file cannot be reopened or its chunk index is inconsistent.
    pub fn messages(&self, channels: &[u16]) -> Result<Messages, CodecError> {
        let topics: Vec<String> = self
            .channels
            .iter()
            .filter(|c| channels.contains(&c.id))
            .map(|c| c.topic.clone())
            .collect();
        let options = IndexedReaderOptions::new().include_topics(topics);
        let reader = IndexedReader::new_with_options(&self.summary, options)
            .map_err(|e| mcap_error(0, e))?;
        Ok(Messages {
            file: self.file.try_clone()?,
            reader,
            chunk: Vec::new(),
            data: Vec::new(),
            chunk_offset: 0,
            current: None,
        })
    }
}

/// Reads until `buf` is full or the file ends; the bytes read.
fn read_up_to(file: &mut File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match file.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

/// The messages of some channels in log-time order ([`McapFile::messages`]).
pub struct Messages {
    file: File,
    reader: IndexedReader,
    /// The compressed chunk being read (reused).
    chunk: Vec<u8>,
    /// The current message (reused).
    data: Vec<u8>,
    /// File offset of the last chunk read (for errors).
    chunk_offset: u64,
    /// Channel, log and publish time of the message in `data`.
    current: Option<(u16, u64, u64)>,
}

impl core::fmt::Debug for Messages {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Messages")
            .field("chunk_offset", &self.chunk_offset)
            .finish_non_exhaustive()
    }
}

impl Messages {
    /// The next message, `None` at the end.
    ///
    /// # Errors
    /// Reading the file failed, or a chunk is corrupt (the error names the chunk's offset).
    pub fn next_message(&mut self) -> Result<Option<Message<'_>>, CodecError> {
        Ok(if self.advance()? {
            self.current()
        } else {
            None
        })
    }

    /// The message the last [`Messages::advance`] moved to (`None` before the first and at
    /// the end).
    #[must_use]
    pub fn current(&self) -> Option<Message<'_>> {
        self.current
            .map(|(channel, log_time_ns, publish_time_ns)| Message {
                channel,
                log_time_ns,
                publish_time_ns,
                data: &self.data,
            })
    }

    /// Moves to the next message; false at the end.
    ///
    /// # Errors
    /// As [`Messages::next_message`].
    pub fn advance(&mut self) -> Result<bool, CodecError> {
        self.current = None;
        loop {
            let event = match self.reader.next_event() {
                None => return Ok(false),
                Some(e) => e.map_err(|e| mcap_error(self.chunk_offset, e))?,
            };
            match event {
                IndexedReadEvent::Message { header, data } => {
                    self.data.clear();
                    self.data.extend_from_slice(data);
                    self.current = Some((header.channel_id, header.log_time, header.publish_time));
                    return Ok(true);
                }
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    self.chunk_offset = offset;
                    self.chunk.resize(length, 0);
                    self.file.seek(SeekFrom::Start(offset))?;
                    let n = read_up_to(&mut self.file, &mut self.chunk)?;
                    if n < length {
                        return Err(CodecError::Corrupt {
                            offset: offset + n as u64,
                            reason: format!(
                                "the MCAP file ends inside a chunk ({length} bytes from byte \
                                 {offset} declared)"
                            ),
                        });
                    }
                    self.reader
                        .insert_chunk_record_data(offset, &self.chunk)
                        .map_err(|e| mcap_error(offset, e))?;
                }
            }
        }
    }
}

/// What is wrong with the topics of an MCAP file for what was asked of it.
#[derive(Debug, thiserror::Error)]
pub enum TopicError {
    /// A topic asked for is not in the file.
    #[error("no topic `{topic}` in the file (its topics: {available})")]
    NoSuchTopic {
        /// The topic asked for.
        topic: String,
        /// The file's topics with their schemas.
        available: String,
    },
    /// A topic asked for carries messages that are not played.
    #[error(
        "topic `{topic}` carries `{schema}` ({encoding}); panoptes reads {EVENT_PACKET} and {IMAGE} (cdr)"
    )]
    NotPlayable {
        /// The topic.
        topic: String,
        /// Its schema name.
        schema: String,
        /// Its message encoding.
        encoding: String,
    },
    /// The file has no topic of the kind needed.
    #[error("the file has no {wanted} topic (its topics: {available})")]
    Nothing {
        /// What was looked for.
        wanted: &'static str,
        /// The file's topics with their schemas.
        available: String,
    },
    /// Several topics of one kind where one is played.
    #[error(
        "the file has several {schema} topics ({topics}); pick one (`--topic` for `panoptes events`, `topics = [..]` for a replay source)"
    )]
    Several {
        /// The schema.
        schema: &'static str,
        /// The topics.
        topics: String,
    },
    /// An EventPacket encoding our decoders do not read.
    #[error("{topic}: EventPacket encoding `{encoding}` (panoptes reads evt3, evt2 and evt21)")]
    EventEncoding {
        /// The topic.
        topic: String,
        /// The packet's encoding.
        encoding: String,
    },
    /// The EventPacket encoding changes inside a topic.
    #[error("{topic}: the EventPacket encoding changes from `{from}` to `{to}` inside the topic")]
    EncodingChanged {
        /// The topic.
        topic: String,
        /// The first packets' encoding.
        from: &'static str,
        /// The new one.
        to: String,
    },
    /// An image encoding the frames stream has no pixel format for.
    #[error(
        "{topic}: image encoding `{encoding}` (panoptes plays rgb8, bgr8, rgba8, mono8, mono16, 32FC1, yuv422_yuy2 and nv12)"
    )]
    ImageEncoding {
        /// The topic.
        topic: String,
        /// The image's encoding.
        encoding: String,
    },
    /// An image whose data is shorter than its size says.
    #[error("{topic}: a {width}x{height} `{encoding}` image with step {step} has only {len} bytes")]
    ImageSize {
        /// The topic.
        topic: String,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// Bytes per row.
        step: u32,
        /// Its encoding.
        encoding: String,
        /// Bytes of data.
        len: usize,
    },
}

/// The word format of an EventPacket `encoding` our decoders read, and its name.
///
/// # Errors
/// [`TopicError::EventEncoding`] naming the encoding and the topic.
pub fn packet_format(encoding: &str, topic: &str) -> Result<(EvtFormat, &'static str), TopicError> {
    match encoding {
        "evt3" => Ok((EvtFormat::Evt3, "evt3")),
        "evt2" => Ok((EvtFormat::Evt2, "evt2")),
        "evt21" => Ok((EvtFormat::Evt21, "evt21")),
        other => Err(TopicError::EventEncoding {
            topic: topic.to_owned(),
            encoding: other.to_owned(),
        }),
    }
}

/// The EventPacket topics of a file.
#[must_use]
pub fn event_topics(file: &McapFile) -> Vec<&ChannelInfo> {
    file.channels()
        .iter()
        .filter(|c| c.is_ros2(EVENT_PACKET))
        .collect()
}

fn topic_list(topics: &[&ChannelInfo]) -> String {
    topics
        .iter()
        .map(|c| c.topic.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Of several EventPacket topics, the one named `.../events` when exactly one is (a panoptes
/// recording of a camera has `/panoptes/NODE/events`, and also `raw` and `triggers` as
/// EventPackets); else all of them.
#[must_use]
pub fn preferred_event_topics<T: AsRef<str> + Clone>(topics: &[T]) -> Vec<T> {
    let named: Vec<&T> = topics
        .iter()
        .filter(|t| t.as_ref().ends_with("/events"))
        .collect();
    match named.as_slice() {
        [one] if topics.len() > 1 => vec![(*one).clone()],
        _ => topics.to_vec(),
    }
}

impl AsRef<str> for ChannelInfo {
    fn as_ref(&self) -> &str {
        &self.topic
    }
}

/// The EventPacket channel to read: `topic` when given, else the file's only one (or the only
/// one named `.../events`, [`preferred_event_topics`]).
///
/// # Errors
/// [`TopicError`] naming the topics there are (none, several, or not the one asked).
pub fn pick_event_topic<'f>(
    file: &'f McapFile,
    topic: Option<&str>,
) -> Result<&'f ChannelInfo, TopicError> {
    let topics = preferred_event_topics(&event_topics(file));
    match topic {
        Some(t) => {
            let c = file.channel(t).ok_or_else(|| TopicError::NoSuchTopic {
                topic: t.to_owned(),
                available: all_topics(file),
            })?;
            if c.is_ros2(EVENT_PACKET) {
                Ok(c)
            } else {
                Err(TopicError::NotPlayable {
                    topic: t.to_owned(),
                    schema: c.schema.clone(),
                    encoding: c.message_encoding.clone(),
                })
            }
        }
        None => match topics.as_slice() {
            [only] => Ok(only),
            [] => Err(TopicError::Nothing {
                wanted: EVENT_PACKET,
                available: all_topics(file),
            }),
            _ => Err(TopicError::Several {
                schema: EVENT_PACKET,
                topics: topic_list(&topics),
            }),
        },
    }
}

/// Every topic of the file with its schema, for messages.
#[must_use]
pub fn all_topics(file: &McapFile) -> String {
    if file.channels().is_empty() {
        return "none".into();
    }
    file.channels()
        .iter()
        .map(|c| format!("{} ({})", c.topic, c.schema))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("panoptes-codec-mcap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch dir");
        dir.join(name)
    }

    /// Two channels whose messages are written out of log-time order, in small chunks.
    fn two_channels(path: &Path) {
        let file = std::fs::File::create(path).expect("create");
        let mut w = ::mcap::WriteOptions::new()
            .chunk_size(Some(64))
            .create(std::io::BufWriter::new(file))
            .expect("writer");
        let s = w.add_schema(EVENT_PACKET, "ros2msg", b"").expect("schema");
        let a = w.add_channel(s, "/a", "cdr", &BTreeMap::new()).expect("a");
        let i = w.add_schema(IMAGE, "ros2msg", b"").expect("schema");
        let b = w.add_channel(i, "/b", "cdr", &BTreeMap::new()).expect("b");
        for (seq, (ch, t)) in [(a, 30u64), (b, 10), (a, 20), (b, 40), (a, 50)]
            .into_iter()
            .enumerate()
        {
            let header = ::mcap::records::MessageHeader {
                channel_id: ch,
                sequence: seq as u32,
                log_time: t,
                publish_time: t + 1,
            };
            w.write_to_known_channel(&header, &[seq as u8; 40])
                .expect("message");
        }
        w.finish().expect("finish");
    }

    #[test]
    fn channels_and_messages_in_log_time_order() {
        let path = scratch("order.mcap");
        two_channels(&path);
        let f = McapFile::open(&path).expect("open");
        let topics: Vec<(&str, &str, u64)> = f
            .channels()
            .iter()
            .map(|c| (c.topic.as_str(), c.schema.as_str(), c.messages))
            .collect();
        assert_eq!(topics, [("/a", EVENT_PACKET, 3), ("/b", IMAGE, 2)]);
        assert!(f.channel("/a").is_some_and(|c| c.is_ros2(EVENT_PACKET)));
        let ids: Vec<u16> = f.channels().iter().map(|c| c.id).collect();
        let mut m = f.messages(&ids).expect("messages");
        let mut got = Vec::new();
        while let Some(msg) = m.next_message().expect("next") {
            got.push((msg.log_time_ns, msg.publish_time_ns, msg.data[0]));
        }
        assert_eq!(
            got,
            [
                (10, 11, 1),
                (20, 21, 2),
                (30, 31, 0),
                (40, 41, 3),
                (50, 51, 4)
            ]
        );
        // One channel only.
        let mut m = f.messages(&ids[1..]).expect("messages");
        let mut n = 0;
        while m.advance().expect("advance") {
            assert_eq!(m.current().map(|c| c.channel), Some(ids[1]));
            n += 1;
        }
        assert_eq!(n, 2);
        assert_eq!(pick_event_topic(&f, None).map(|c| c.id).ok(), Some(ids[0]));
    }

    #[test]
    fn not_mcap_and_cut_files_are_refused_with_a_position() {
        let path = scratch("not.mcap");
        std::fs::write(&path, b"% evt 3.0\n").expect("write");
        let err = McapFile::open(&path).expect_err("not mcap");
        assert_eq!(
            err.to_string(),
            "corrupt input at byte 0: not an MCAP file (no MCAP magic)"
        );
        let good = scratch("good.mcap");
        two_channels(&good);
        let bytes = std::fs::read(&good).expect("read");
        let cut = scratch("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() - 30]).expect("write");
        let err = McapFile::open(&cut).expect_err("cut");
        assert_eq!(
            err.to_string(),
            format!(
                "corrupt input at byte {}: the MCAP file does not end with its footer (a \
                 recording cut before its end; `mcap recover` rewrites it)",
                bytes.len() - 30
            )
        );
    }
}
