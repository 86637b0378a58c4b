//! The Foxglove WebSocket protocol, subprotocol `foxglove.websocket.v1` (the specification is
//! `docs/spec.md` of the `foxglove/ws-protocol` repository): the JSON messages the server sends
//! (`serverInfo`, `advertise`, `unadvertise`, `status`), the client operations it understands
//! (`subscribe`, `unsubscribe`) and the binary Message Data frame (opcode 0x01, subscription id,
//! receive timestamp in nanoseconds, payload; integers little-endian).
//!
//! ```
//! use panoptes_cli::view::protocol::{ClientOp, message_data_prefix, parse_client_op};
//! let op = parse_client_op(r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":2}]}"#)?;
//! assert_eq!(op, ClientOp::Subscribe(vec![(7, 2)]));
//! let prefix = message_data_prefix(7, 1_000);
//! assert_eq!(prefix[0], 0x01);
//! assert_eq!(u32::from_le_bytes(prefix[1..5].try_into()?), 7);
//! assert_eq!(u64::from_le_bytes(prefix[5..13].try_into()?), 1_000);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::io::{IoSlice, Write};

use serde_json::{Value, json};
use tungstenite::protocol::frame::FrameHeader;
use tungstenite::protocol::frame::coding::{Data, OpCode};

/// The WebSocket subprotocol the server selects.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";

/// Opcode of the server's binary Message Data.
pub const OP_MESSAGE_DATA: u8 = 0x01;

/// Bytes of a Message Data message before its payload: opcode, subscription id (u32) and
/// receive timestamp (u64 ns).
pub const MESSAGE_DATA_PREFIX_LEN: usize = 13;

/// One advertised channel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// The channel id (unique while the server runs; never reused).
    pub id: u32,
    /// The topic, `/panoptes/<node>/<stream>`.
    pub topic: String,
    /// The message encoding (`cdr`).
    pub encoding: &'static str,
    /// The schema name (`sensor_msgs/msg/Image`, ...).
    pub schema_name: &'static str,
    /// The schema text (the `.msg` definition with its dependencies).
    pub schema: &'static str,
    /// The schema encoding (`ros2msg`).
    pub schema_encoding: &'static str,
}

/// `serverInfo`: sent first on every connection. No optional capability is offered (no client
/// publishing, parameters, services or time messages).
#[must_use]
pub fn server_info(name: &str, session_id: &str, metadata: &[(&str, String)]) -> String {
    let metadata: serde_json::Map<String, Value> = metadata
        .iter()
        .map(|(k, v)| ((*k).to_owned(), Value::from(v.as_str())))
        .collect();
    json!({
        "op": "serverInfo",
        "name": name,
        "capabilities": [],
        "metadata": metadata,
        "sessionId": session_id,
    })
    .to_string()
}

/// `advertise` of `channels` (an empty list is valid: the spec asks for at least one
/// advertise message on every connection).
#[must_use]
pub fn advertise<'a>(channels: impl IntoIterator<Item = &'a ChannelInfo>) -> String {
    let list: Vec<Value> = channels
        .into_iter()
        .map(|c| {
            json!({
                "id": c.id,
                "topic": c.topic,
                "encoding": c.encoding,
                "schemaName": c.schema_name,
                "schema": c.schema,
                "schemaEncoding": c.schema_encoding,
            })
        })
        .collect();
    json!({"op": "advertise", "channels": list}).to_string()
}

/// `unadvertise` of channel ids.
#[must_use]
pub fn unadvertise(ids: &[u32]) -> String {
    json!({"op": "unadvertise", "channelIds": ids}).to_string()
}

/// Level of a `status` message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatusLevel {
    /// 0.
    Info,
    /// 1.
    Warning,
    /// 2.
    Error,
}

/// `status`: a message for the client to show (a refused operation, for example).
#[must_use]
pub fn status(level: StatusLevel, message: &str) -> String {
    let level = match level {
        StatusLevel::Info => 0,
        StatusLevel::Warning => 1,
        StatusLevel::Error => 2,
    };
    json!({"op": "status", "level": level, "message": message}).to_string()
}

/// A client operation the server acts on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ClientOp {
    /// `subscribe`: (subscription id, channel id) pairs.
    Subscribe(Vec<(u32, u32)>),
    /// `unsubscribe`: subscription ids.
    Unsubscribe(Vec<u32>),
    /// Any other `op` (the server answers with a warning status).
    Unsupported(String),
}

/// Why a client's text message was not understood.
#[derive(Debug, thiserror::Error)]
pub enum ParseError {
    /// Not JSON.
    #[error("not JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// JSON, but not an object with a string `op`.
    #[error("not an object with a string \"op\"")]
    NoOp,
    /// A field of a known operation is missing or of the wrong type.
    #[error("{op}: field \"{field}\" missing or not a list of unsigned 32-bit ids")]
    Field {
        /// The operation.
        op: &'static str,
        /// The field.
        field: &'static str,
    },
}

fn id(v: &Value) -> Option<u32> {
    v.as_u64().and_then(|n| u32::try_from(n).ok())
}

/// Parses a client's text message.
///
/// # Errors
/// [`ParseError`] for anything that is not a JSON object with `op`, or a `subscribe` /
/// `unsubscribe` with malformed ids.
pub fn parse_client_op(text: &str) -> Result<ClientOp, ParseError> {
    let v: Value = serde_json::from_str(text)?;
    let op = v
        .get("op")
        .and_then(Value::as_str)
        .ok_or(ParseError::NoOp)?;
    match op {
        "subscribe" => {
            let field = ParseError::Field {
                op: "subscribe",
                field: "subscriptions",
            };
            let Some(list) = v.get("subscriptions").and_then(Value::as_array) else {
                return Err(field);
            };
            let mut subs = Vec::with_capacity(list.len());
            for s in list {
                match (s.get("id").and_then(id), s.get("channelId").and_then(id)) {
                    (Some(sub), Some(channel)) => subs.push((sub, channel)),
                    _ => return Err(field),
                }
            }
            Ok(ClientOp::Subscribe(subs))
        }
        "unsubscribe" => {
            let field = ParseError::Field {
                op: "unsubscribe",
                field: "subscriptionIds",
            };
            let Some(list) = v.get("subscriptionIds").and_then(Value::as_array) else {
                return Err(field);
            };
            list.iter()
                .map(id)
                .collect::<Option<Vec<u32>>>()
                .map(ClientOp::Unsubscribe)
                .ok_or(field)
        }
        other => Ok(ClientOp::Unsupported(other.to_owned())),
    }
}

/// The 13 bytes before a Message Data payload.
#[must_use]
pub fn message_data_prefix(
    subscription_id: u32,
    log_time_ns: u64,
) -> [u8; MESSAGE_DATA_PREFIX_LEN] {
    let mut p = [0u8; MESSAGE_DATA_PREFIX_LEN];
    p[0] = OP_MESSAGE_DATA;
    p[1..5].copy_from_slice(&subscription_id.to_le_bytes());
    p[5..13].copy_from_slice(&log_time_ns.to_le_bytes());
    p
}

/// Longest WebSocket frame header a server writes (no mask): 2 bytes + 8 length bytes.
const WS_HEADER_MAX: usize = 10;

/// Writes one Message Data as a single final, unmasked WebSocket binary frame straight to
/// `out`: the frame header (formatted by tungstenite's `FrameHeader`), the 13-byte prefix, then
/// `payload` from the caller's buffer. The payload is not copied into a per-connection buffer,
/// so a large frame shared by many clients costs each of them only the socket write.
///
/// The caller must have flushed the WebSocket (no partial frame pending on the stream).
///
/// # Errors
/// The stream's write errors (then the connection is unusable: a frame may be cut).
pub fn write_message_data(
    out: &mut impl Write,
    subscription_id: u32,
    log_time_ns: u64,
    payload: &[u8],
) -> std::io::Result<()> {
    let header = FrameHeader {
        is_final: true,
        rsv1: false,
        rsv2: false,
        rsv3: false,
        opcode: OpCode::Data(Data::Binary),
        mask: None,
    };
    let mut head = [0u8; WS_HEADER_MAX + MESSAGE_DATA_PREFIX_LEN];
    let len = (MESSAGE_DATA_PREFIX_LEN + payload.len()) as u64;
    let mut cursor = std::io::Cursor::new(&mut head[..]);
    header
        .format(len, &mut cursor)
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    let n = usize::try_from(cursor.position()).unwrap_or(WS_HEADER_MAX);
    head[n..n + MESSAGE_DATA_PREFIX_LEN]
        .copy_from_slice(&message_data_prefix(subscription_id, log_time_ns));
    let head = &head[..n + MESSAGE_DATA_PREFIX_LEN];
    write_all_vectored(out, &mut [IoSlice::new(head), IoSlice::new(payload)])
}

fn write_all_vectored(out: &mut impl Write, mut bufs: &mut [IoSlice<'_>]) -> std::io::Result<()> {
    while !bufs.is_empty() {
        match out.write_vectored(bufs) {
            Ok(0) => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::WriteZero,
                    "the connection accepts no more bytes",
                ));
            }
            Ok(n) => IoSlice::advance_slices(&mut bufs, n),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use tungstenite::protocol::{Role, WebSocket};

    /// A stream over bytes for tungstenite to read (writes are discarded).
    struct Bytes(std::io::Cursor<Vec<u8>>);
    impl std::io::Read for Bytes {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            self.0.read(buf)
        }
    }
    impl Write for Bytes {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// Writes frames with `write_message_data`, reads them back with tungstenite as a client.
    fn round_trip(payload_len: usize) {
        let payload: Vec<u8> = (0..payload_len).map(|i| (i * 7 % 251) as u8).collect();
        let mut wire = Vec::new();
        write_message_data(&mut wire, 42, 0x0102_0304_0506_0708, &payload).expect("write");
        write_message_data(&mut wire, 1, 9, &[]).expect("write empty");
        let mut ws =
            WebSocket::from_raw_socket(Bytes(std::io::Cursor::new(wire)), Role::Client, None);
        let tungstenite::Message::Binary(m) = ws.read().expect("a message") else {
            panic!("not binary");
        };
        assert_eq!(m.len(), MESSAGE_DATA_PREFIX_LEN + payload_len);
        assert_eq!(m[0], OP_MESSAGE_DATA);
        assert_eq!(u32::from_le_bytes(m[1..5].try_into().expect("4")), 42);
        assert_eq!(
            u64::from_le_bytes(m[5..13].try_into().expect("8")),
            0x0102_0304_0506_0708
        );
        assert_eq!(&m[13..], &payload[..]);
        let tungstenite::Message::Binary(m) = ws.read().expect("second") else {
            panic!("not binary");
        };
        assert_eq!(&m[..], &message_data_prefix(1, 9)[..]);
    }

    #[test]
    fn message_data_frames_read_back_with_tungstenite_for_every_length_form() {
        // 7-bit, 16-bit and 64-bit payload lengths (the 13-byte prefix counts).
        for len in [0, 100, 112, 113, 1000, 65_522, 65_523, 70_000, 3 << 20] {
            round_trip(len);
        }
    }

    #[test]
    fn frame_header_bytes_follow_rfc_6455() {
        let mut wire = Vec::new();
        write_message_data(&mut wire, 3, 4, &[0xAA; 2]).expect("write");
        // FIN + binary, unmasked 7-bit length 15, then the prefix and the payload.
        assert_eq!(&wire[..2], &[0x82, 15]);
        assert_eq!(wire[2], OP_MESSAGE_DATA);
        assert_eq!(wire.len(), 2 + 15);
        let mut wire = Vec::new();
        write_message_data(&mut wire, 3, 4, &[0; 200]).expect("write");
        assert_eq!(&wire[..4], &[0x82, 126, 0, 213]);
        let mut wire = Vec::new();
        write_message_data(&mut wire, 3, 4, &vec![0; 70_000]).expect("write");
        assert_eq!(wire[1], 127);
        assert_eq!(
            u64::from_be_bytes(wire[2..10].try_into().expect("8")),
            70_013
        );
    }

    #[test]
    fn client_operations() {
        assert_eq!(
            parse_client_op(
                r#"{"op":"subscribe","subscriptions":[{"id":0,"channelId":3},{"id":1,"channelId":5}]}"#
            )
            .expect("subscribe"),
            ClientOp::Subscribe(vec![(0, 3), (1, 5)])
        );
        assert_eq!(
            parse_client_op(r#"{"op":"unsubscribe","subscriptionIds":[0,1]}"#).expect("unsub"),
            ClientOp::Unsubscribe(vec![0, 1])
        );
        assert_eq!(
            parse_client_op(r#"{"op":"getParameters","parameterNames":[]}"#).expect("other"),
            ClientOp::Unsupported("getParameters".into())
        );
        assert!(matches!(parse_client_op("nope"), Err(ParseError::Json(_))));
        assert!(matches!(parse_client_op("[1]"), Err(ParseError::NoOp)));
        assert!(matches!(
            parse_client_op(r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":3}]}"#),
            Err(ParseError::Field {
                op: "subscribe",
                ..
            })
        ));
        assert!(matches!(
            parse_client_op(r#"{"op":"unsubscribe","subscriptionIds":[4294967296]}"#),
            Err(ParseError::Field {
                op: "unsubscribe",
                ..
            })
        ));
        assert!(matches!(
            parse_client_op(r#"{"op":"subscribe"}"#),
            Err(ParseError::Field { .. })
        ));
    }

    #[test]
    fn server_messages_are_the_spec_shapes() {
        let info: Value = serde_json::from_str(&server_info(
            "panoptes",
            "s1",
            &[("domain", "d".to_owned())],
        ))
        .expect("json");
        assert_eq!(info["op"], "serverInfo");
        assert_eq!(info["capabilities"], json!([]));
        assert_eq!(info["sessionId"], "s1");
        assert_eq!(info["metadata"]["domain"], "d");
        let c = ChannelInfo {
            id: 4,
            topic: "/panoptes/cam/frames".into(),
            encoding: "cdr",
            schema_name: "sensor_msgs/msg/Image",
            schema: "uint32 height",
            schema_encoding: "ros2msg",
        };
        let adv: Value = serde_json::from_str(&advertise([&c])).expect("json");
        assert_eq!(
            adv,
            json!({"op":"advertise","channels":[{"id":4,"topic":"/panoptes/cam/frames",
                "encoding":"cdr","schemaName":"sensor_msgs/msg/Image","schema":"uint32 height",
                "schemaEncoding":"ros2msg"}]})
        );
        let empty: Value = serde_json::from_str(&advertise([])).expect("json");
        assert_eq!(empty["channels"], json!([]));
        let un: Value = serde_json::from_str(&unadvertise(&[4, 5])).expect("json");
        assert_eq!(un, json!({"op":"unadvertise","channelIds":[4,5]}));
        let st: Value =
            serde_json::from_str(&status(StatusLevel::Error, "no channel 9")).expect("json");
        assert_eq!(
            st,
            json!({"op":"status","level":2,"message":"no channel 9"})
        );
    }
}
