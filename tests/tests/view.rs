//! `panoptes view --foxglove`: the real daemon in its own domain, the real CLI serving the
//! Foxglove WebSocket protocol, and independent clients: tungstenite here (with its own reading
//! of the CDR fields, not panoptes-ros2's decoder) and, in the peers' virtualenv, Python's
//! `websockets` with `mcap-ros2-support`'s CDR decoder built from the advertised schema text
//! (`tests/peers/foxglove_client.py`).

use std::io::{BufRead as _, BufReader};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use panoptes_codec::evt::Evt3Decoder;
use panoptes_proto::Event;
use panoptes_tests::{Daemon, bin};
use serde_json::Value;
use tungstenite::client::IntoClientRequest as _;
use tungstenite::http::HeaderValue;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

const SUBPROTOCOL: &str = "foxglove.websocket.v1";

fn config(width: u32, height: u32, fps: f64) -> String {
    format!(
        r#"
[daemon]
status_interval_ms = 100

[[source]]
name = "pano"
kind = "sim-panoramic"
width = {width}
height = {height}
fps = {fps:.3}

[[source]]
name = "dvs"
kind = "sim-events"
width = 346
height = 260
rate_mev_s = 1.0
packet_us = 1000
"#
    )
}

/// A running `panoptes view`: its stdout lines collected by a thread, killed on drop.
struct View {
    child: Option<Child>,
    lines: Arc<Mutex<Vec<String>>>,
    url: String,
}

impl View {
    fn start(d: &Daemon, args: &[&str]) -> View {
        let mut child = Command::new(bin("panoptes"))
            .args(["--json", "view", "--foxglove", "--listen", "127.0.0.1:0"])
            .args(args)
            .env("PANOPTES_DOMAIN", &d.domain)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn panoptes view");
        let stdout = child.stdout.take().expect("stdout");
        let lines = Arc::new(Mutex::new(Vec::new()));
        {
            let lines = Arc::clone(&lines);
            std::thread::spawn(move || {
                for line in BufReader::new(stdout).lines() {
                    let Ok(line) = line else { break };
                    lines.lock().expect("lines").push(line);
                }
            });
        }
        let mut view = View {
            child: Some(child),
            lines,
            url: String::new(),
        };
        let listening = view.wait_line(Duration::from_secs(20), |v| v["event"] == "listening");
        view.url = listening["url"].as_str().expect("url").to_owned();
        assert!(view.url.starts_with("ws://127.0.0.1:"), "{listening}");
        view
    }

    fn json(&self) -> Vec<Value> {
        self.lines
            .lock()
            .expect("lines")
            .iter()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    fn wait_line(&mut self, timeout: Duration, f: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(v) = self.json().into_iter().find(|v| f(v)) {
                return v;
            }
            if let Some(c) = self.child.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                let mut err = String::new();
                if let Some(mut e) = c.stderr.take() {
                    let _ = std::io::Read::read_to_string(&mut e, &mut err);
                }
                panic!("panoptes view exited with {status}: {err}");
            }
            assert!(
                Instant::now() < deadline,
                "no such line from panoptes view within {timeout:?}: {:?}",
                self.lines.lock().expect("lines")
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGTERM, then the exit status and the time it took.
    fn terminate(&mut self) -> (std::process::ExitStatus, Duration, String) {
        let mut c = self.child.take().expect("running");
        let t0 = Instant::now();
        let ok = Command::new("kill")
            .args(["-TERM", &c.id().to_string()])
            .status()
            .expect("kill")
            .success();
        assert!(ok);
        loop {
            if let Some(status) = c.try_wait().expect("wait") {
                let mut err = String::new();
                if let Some(mut e) = c.stderr.take() {
                    let _ = std::io::Read::read_to_string(&mut e, &mut err);
                }
                return (status, t0.elapsed(), err);
            }
            if t0.elapsed() > Duration::from_secs(20) {
                let _ = c.kill();
                panic!("panoptes view did not stop within 20 s of SIGTERM");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for View {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

type Ws = WebSocket<MaybeTlsStream<TcpStream>>;

/// Connects as Foxglove does: the subprotocol offered, and checked in the answer.
fn connect(url: &str) -> Ws {
    let mut request = url.into_client_request().expect("request");
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        HeaderValue::from_static(SUBPROTOCOL),
    );
    let (ws, response) = tungstenite::connect(request).expect("connect");
    assert_eq!(
        response
            .headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok()),
        Some(SUBPROTOCOL)
    );
    if let MaybeTlsStream::Plain(s) = ws.get_ref() {
        s.set_read_timeout(Some(Duration::from_secs(10)))
            .expect("timeout");
    }
    ws
}

fn local_port(ws: &Ws) -> u16 {
    match ws.get_ref() {
        MaybeTlsStream::Plain(s) => s.local_addr().expect("local addr").port(),
        _ => unreachable!("plain TCP"),
    }
}

fn text(ws: &mut Ws) -> Value {
    loop {
        match ws.read().expect("read") {
            Message::Text(t) => return serde_json::from_str(t.as_str()).expect("JSON"),
            Message::Binary(_) => panic!("binary before the expected text message"),
            _ => {}
        }
    }
}

/// serverInfo, then advertisements until every topic of `want` is there: topic -> channel.
fn handshake(ws: &mut Ws, want: &[&str]) -> Vec<(String, Value)> {
    let info = text(ws);
    assert_eq!(info["op"], "serverInfo", "{info}");
    assert!(
        info["name"]
            .as_str()
            .is_some_and(|n| n.starts_with("panoptes"))
    );
    assert!(info["capabilities"].is_array());
    assert!(info["sessionId"].is_string());
    let mut channels: Vec<(String, Value)> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    while !want.iter().all(|t| channels.iter().any(|(c, _)| c == t)) {
        assert!(
            Instant::now() < deadline,
            "not advertised in time: {want:?}, got {channels:?}"
        );
        let v = text(ws);
        assert_eq!(v["op"], "advertise", "{v}");
        for c in v["channels"].as_array().expect("channels") {
            assert_eq!(c["encoding"], "cdr");
            assert_eq!(c["schemaEncoding"], "ros2msg");
            channels.push((c["topic"].as_str().expect("topic").to_owned(), c.clone()));
        }
    }
    channels
}

fn channel<'a>(channels: &'a [(String, Value)], topic: &str) -> &'a Value {
    &channels.iter().find(|(t, _)| t == topic).expect(topic).1
}

fn subscribe(ws: &mut Ws, subs: &[(u32, &Value)]) {
    let list: Vec<Value> = subs
        .iter()
        .map(|(id, c)| serde_json::json!({"id": id, "channelId": c["id"]}))
        .collect();
    let msg = serde_json::json!({"op": "subscribe", "subscriptions": list});
    ws.send(Message::text(msg.to_string())).expect("subscribe");
}

/// One Message Data: (subscription id, log time ns, CDR payload).
fn message_data(m: &[u8]) -> (u32, u64, &[u8]) {
    assert!(m.len() >= 13, "short Message Data");
    assert_eq!(m[0], 0x01, "opcode");
    let sub = u32::from_le_bytes(m[1..5].try_into().expect("4"));
    let t = u64::from_le_bytes(m[5..13].try_into().expect("8"));
    (sub, t, &m[13..])
}

/// A minimal CDR little-endian reader (the test's own, independent of panoptes-ros2).
struct Cdr<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Cdr<'a> {
    fn new(b: &'a [u8]) -> Cdr<'a> {
        assert_eq!(&b[..2], &[0x00, 0x01], "CDR little-endian encapsulation");
        Cdr { b: &b[4..], pos: 0 }
    }
    fn align(&mut self, n: usize) {
        self.pos = self.pos.div_ceil(n) * n;
    }
    fn u8(&mut self) -> u8 {
        let v = self.b[self.pos];
        self.pos += 1;
        v
    }
    fn u32(&mut self) -> u32 {
        self.align(4);
        let v = u32::from_le_bytes(self.b[self.pos..self.pos + 4].try_into().expect("4"));
        self.pos += 4;
        v
    }
    fn i32(&mut self) -> i32 {
        self.u32() as i32
    }
    fn u64(&mut self) -> u64 {
        self.align(8);
        let v = u64::from_le_bytes(self.b[self.pos..self.pos + 8].try_into().expect("8"));
        self.pos += 8;
        v
    }
    fn string(&mut self) -> String {
        let n = self.u32() as usize;
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        assert_eq!(s.last(), Some(&0), "NUL-terminated string");
        String::from_utf8(s[..n - 1].to_vec()).expect("UTF-8")
    }
    fn bytes(&mut self) -> &'a [u8] {
        let n = self.u32() as usize;
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        s
    }
    /// std_msgs/Header: (stamp ns, frame_id).
    fn header(&mut self) -> (u64, String) {
        let sec = self.i32();
        let nsec = self.u32();
        (sec as u64 * 1_000_000_000 + u64::from(nsec), self.string())
    }
}

#[derive(Debug)]
struct RosImage {
    frame_id: String,
    height: u32,
    width: u32,
    encoding: String,
    step: u32,
    data_len: usize,
    data: Vec<u8>,
}

fn image(cdr: &[u8]) -> RosImage {
    let mut r = Cdr::new(cdr);
    let (_, frame_id) = r.header();
    let height = r.u32();
    let width = r.u32();
    let encoding = r.string();
    let _bigendian = r.u8();
    let step = r.u32();
    let data = r.bytes();
    RosImage {
        frame_id,
        height,
        width,
        encoding,
        step,
        data_len: data.len(),
        data: data.to_vec(),
    }
}

/// event_camera_msgs/EventPacket: (width, height, encoding, decoded events).
fn event_packet(cdr: &[u8]) -> (u32, u32, String, Vec<Event>) {
    let mut r = Cdr::new(cdr);
    let (_, frame_id) = r.header();
    assert_eq!(frame_id, "dvs");
    let height = r.u32();
    let width = r.u32();
    let _seq = r.u64();
    let _time_base = r.u64();
    let encoding = r.string();
    let _bigendian = r.u8();
    let words = r.bytes();
    let mut events = Vec::new();
    Evt3Decoder::new(None)
        .decode_to_vec(words, &mut events)
        .expect("EVT 3.0 decodes");
    (width, height, encoding, events)
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_nanos() as u64
}

#[test]
fn a_foxglove_client_subscribes_to_frames_and_events_and_decodes_them() {
    let d = Daemon::start(&config(512, 256, 30.0));
    let mut view = View::start(&d, &["pano/frames", "dvs/events", "--event-image-hz", "10"]);
    let mut ws = connect(&view.url);
    let topics = [
        "/panoptes/pano/frames",
        "/panoptes/dvs/events",
        "/panoptes/dvs/events/image",
    ];
    let channels = handshake(&mut ws, &topics);
    let frames = channel(&channels, topics[0]);
    let events = channel(&channels, topics[1]);
    let event_image = channel(&channels, topics[2]);
    assert_eq!(frames["schemaName"], "sensor_msgs/msg/Image");
    assert!(
        frames["schema"]
            .as_str()
            .expect("schema")
            .contains("uint32 height")
    );
    assert_eq!(events["schemaName"], "event_camera_msgs/msg/EventPacket");
    assert_eq!(event_image["schemaName"], "sensor_msgs/msg/Image");

    // A subscription to a channel that does not exist: an error status, nothing else changes.
    ws.send(Message::text(
        serde_json::json!({"op": "subscribe", "subscriptions": [{"id": 9, "channelId": 99_999}]})
            .to_string(),
    ))
    .expect("send");
    let status = text(&mut ws);
    assert_eq!(status["op"], "status", "{status}");
    assert_eq!(status["level"], 2, "{status}");

    subscribe(&mut ws, &[(1, frames), (2, events), (3, event_image)]);
    let (mut n_frames, mut n_packets, mut n_images, mut n_events) = (0, 0, 0, 0u64);
    let deadline = Instant::now() + Duration::from_secs(30);
    while n_frames < 5 || n_packets < 50 || n_images < 2 {
        assert!(
            Instant::now() < deadline,
            "got {n_frames} frames, {n_packets} event packets, {n_images} event images"
        );
        let m = match ws.read().expect("read") {
            Message::Binary(b) => b,
            Message::Text(t) => panic!("unexpected text {t}"),
            _ => continue,
        };
        let (sub, log_ns, cdr) = message_data(&m);
        let now = wall_ns();
        assert!(
            log_ns <= now + 1_000_000_000 && now - log_ns < 60_000_000_000,
            "log time"
        );
        match sub {
            1 => {
                let img = image(cdr);
                assert_eq!((img.width, img.height), (512, 256), "{img:?}");
                assert_eq!(img.encoding, "rgb8");
                assert_eq!(img.step, 512 * 3);
                assert_eq!(img.data_len, 512 * 3 * 256);
                assert_eq!(img.frame_id, "pano");
                n_frames += 1;
            }
            2 => {
                let (w, h, encoding, evs) = event_packet(cdr);
                assert_eq!((w, h, encoding.as_str()), (346, 260, "evt3"));
                assert!(evs.iter().all(|e| e.x < 346 && e.y < 260 && e.p <= 1));
                assert!(evs.windows(2).all(|p| p[0].t <= p[1].t), "time order");
                n_events += evs.len() as u64;
                n_packets += 1;
            }
            3 => {
                let img = image(cdr);
                assert_eq!(
                    (img.width, img.height, img.encoding.as_str()),
                    (346, 260, "mono8")
                );
                assert_eq!(img.data_len, 346 * 260);
                assert!(img.data.iter().all(|&p| p == 0 || p == 128 || p == 255));
                assert!(img.data.iter().any(|&p| p != 128), "an image with events");
                n_images += 1;
            }
            other => panic!("message for subscription {other}"),
        }
    }
    assert!(n_events > 0, "the packets hold events");

    // Unsubscribed, the frames stop (after what was already on the way).
    ws.send(Message::text(
        serde_json::json!({"op": "unsubscribe", "subscriptionIds": [1, 3]}).to_string(),
    ))
    .expect("unsubscribe");
    let t_unsub = Instant::now();
    let mut late_frames = 0;
    while t_unsub.elapsed() < Duration::from_millis(1500) {
        if let Message::Binary(b) = ws.read().expect("read") {
            let (sub, _, _) = message_data(&b);
            if sub != 2 && t_unsub.elapsed() > Duration::from_millis(700) {
                late_frames += 1;
            }
        }
    }
    assert_eq!(late_frames, 0, "frames or images after unsubscribing");

    let (status, took, stderr) = view.terminate();
    assert!(status.success(), "panoptes view exit {status}: {stderr}");
    assert!(took < Duration::from_secs(5), "stopping took {took:?}");
    assert!(view.json().iter().any(|v| v["event"] == "stopped"));
    // The server said goodbye: a close frame, then the end of the stream.
    let mut closed = false;
    for _ in 0..10_000 {
        match ws.read() {
            Ok(Message::Close(_)) | Err(_) => {
                closed = true;
                break;
            }
            Ok(_) => {}
        }
    }
    assert!(closed, "the connection closed");
}

#[test]
fn jpeg_and_downscale_shrink_the_frames() {
    let d = Daemon::start(&config(512, 256, 30.0));
    for (args, schema) in [
        (
            vec!["pano/frames", "--jpeg", "70", "--downscale", "4"],
            "sensor_msgs/msg/CompressedImage",
        ),
        (
            vec!["pano/frames", "--downscale", "2", "--max-hz", "5"],
            "sensor_msgs/msg/Image",
        ),
    ] {
        let mut view = View::start(&d, &args);
        let mut ws = connect(&view.url);
        let channels = handshake(&mut ws, &["/panoptes/pano/frames"]);
        let frames = channel(&channels, "/panoptes/pano/frames");
        assert_eq!(frames["schemaName"], schema);
        subscribe(&mut ws, &[(1, frames)]);
        let t0 = Instant::now();
        for i in 0..6 {
            let m = loop {
                if let Message::Binary(b) = ws.read().expect("read") {
                    break b;
                }
            };
            let (sub, _, cdr) = message_data(&m);
            assert_eq!(sub, 1);
            if schema.ends_with("CompressedImage") {
                let mut r = Cdr::new(cdr);
                let (_, frame_id) = r.header();
                assert_eq!(frame_id, "pano");
                assert_eq!(r.string(), "jpeg");
                let jpeg = r.bytes();
                let mut dec = zune_jpeg::JpegDecoder::new(
                    zune_jpeg::zune_core::bytestream::ZCursor::new(jpeg),
                );
                let pixels = dec.decode().expect("the JPEG decodes");
                let info = dec.info().expect("info");
                assert_eq!((info.width, info.height), (128, 64));
                assert_eq!(pixels.len(), 128 * 64 * 3);
            } else {
                let img = image(cdr);
                assert_eq!(
                    (img.width, img.height, img.step),
                    (256, 128, 768),
                    "{img:?}"
                );
                assert_eq!(img.data_len, 256 * 128 * 3);
                // 5 Hz at most: the sixth frame comes a second after the first at the earliest.
                if i == 5 {
                    assert!(
                        t0.elapsed() >= Duration::from_millis(900),
                        "{:?}",
                        t0.elapsed()
                    );
                }
            }
        }
        let (status, _, stderr) = view.terminate();
        assert!(status.success(), "{stderr}");
    }
}

#[test]
fn a_client_without_the_subprotocol_is_refused() {
    let d = Daemon::start(&config(64, 32, 10.0));
    let view = View::start(&d, &["pano/frames"]);
    match tungstenite::connect(view.url.as_str()) {
        Err(tungstenite::Error::Http(response)) => assert_eq!(response.status(), 400),
        other => panic!("expected an HTTP 400 refusal, got {:?}", other.map(|_| ())),
    }
}

#[test]
fn a_slow_client_is_dropped_and_counted_and_blocks_nobody() {
    // 1024 x 512 RGB at 30 fps: 47 MB/s, far more than a client that does not read can take.
    let d = Daemon::start(&config(1024, 512, 30.0));
    let mut view = View::start(
        &d,
        &[
            "pano/frames",
            "--queue-mib",
            "4",
            "--stats-interval-s",
            "0.5",
        ],
    );
    let mut slow = connect(&view.url);
    let mut fast = connect(&view.url);
    let (slow_port, fast_port) = (local_port(&slow), local_port(&fast));
    let ch = handshake(&mut slow, &["/panoptes/pano/frames"]);
    subscribe(&mut slow, &[(1, channel(&ch, "/panoptes/pano/frames"))]);
    let ch = handshake(&mut fast, &["/panoptes/pano/frames"]);
    subscribe(&mut fast, &[(1, channel(&ch, "/panoptes/pano/frames"))]);
    // The slow client reads nothing from now on; the fast one reads everything for 4 s.
    let t0 = Instant::now();
    let mut received = 0u32;
    while t0.elapsed() < Duration::from_secs(4) {
        if let Message::Binary(b) = fast.read().expect("fast read") {
            let (_, _, cdr) = message_data(&b);
            assert_eq!(image(cdr).data_len, 1024 * 512 * 3);
            received += 1;
        }
    }
    // 4 s at 30 fps is 120 frames; the slow client must not hold the fast one back.
    assert!(
        received >= 60,
        "the fast client got only {received} frames in 4 s"
    );
    let is = |v: &Value, port: u16| {
        v["event"] == "client_stats"
            && v["addr"]
                .as_str()
                .is_some_and(|a| a.ends_with(&format!(":{port}")))
    };
    let slow_stats = view.wait_line(Duration::from_secs(5), |v| {
        is(v, slow_port) && v["dropped_messages"].as_u64() > Some(30)
    });
    assert_eq!(
        slow_stats["subscriptions"][0]["topic"],
        "/panoptes/pano/frames"
    );
    assert!(
        slow_stats["subscriptions"][0]["dropped"].as_u64() > Some(30),
        "{slow_stats}"
    );
    let fast_stats: Vec<Value> = view
        .json()
        .into_iter()
        .filter(|v| is(v, fast_port))
        .collect();
    let last = fast_stats.last().expect("stats of the fast client");
    assert!(
        last["dropped_messages"].as_u64() < Some(received as u64 / 10),
        "the fast client lost frames: {last}"
    );
    // The slow client leaves: its summary counts what it lost.
    drop(slow);
    let closed = view.wait_line(Duration::from_secs(20), |v| {
        v["event"] == "client_closed"
            && v["addr"]
                .as_str()
                .is_some_and(|a| a.ends_with(&format!(":{slow_port}")))
    });
    assert!(closed["dropped_messages"].as_u64() > Some(30), "{closed}");
    let (status, took, stderr) = view.terminate();
    assert!(status.success(), "{stderr}");
    assert!(took < Duration::from_secs(5), "stopping took {took:?}");
    drop(fast);
}

#[test]
fn the_python_websockets_client_decodes_with_the_advertised_schemas() {
    let Some(python) = std::env::var_os("PANOPTES_PEERS_PYTHON") else {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "PANOPTES_PEERS_PYTHON is not set (.ci/run sets it to the peers' virtualenv)"
        );
        println!(
            "skipped: PANOPTES_PEERS_PYTHON not set (a Python with websockets and mcap-ros2-support)"
        );
        return;
    };
    let d = Daemon::start(&config(512, 256, 30.0));
    let mut view = View::start(&d, &["pano/frames", "dvs/events"]);
    let dump = d.scratch_path("events.evt3");
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("peers/foxglove_client.py");
    let out = Command::new(python)
        .arg(&script)
        .args([&view.url, "/panoptes/pano/frames", "/panoptes/dvs/events"])
        .arg(&dump)
        .output()
        .expect("run foxglove_client.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "foxglove_client.py failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_str(stdout.lines().last().expect("a line")).expect("JSON");
    assert_eq!(v["image"]["width"], 512, "{v}");
    assert_eq!(v["image"]["height"], 256, "{v}");
    assert_eq!(v["image"]["encoding"], "rgb8", "{v}");
    assert_eq!(v["image"]["data_len"], 512 * 256 * 3, "{v}");
    assert_eq!(v["events"]["width"], 346, "{v}");
    assert_eq!(v["events"]["encoding"], "evt3", "{v}");
    let (status, _, stderr) = view.terminate();
    assert!(status.success(), "{stderr}");
    // The EVT 3.0 bytes the Python client received, decoded by our decoder: inside the sensor.
    let words = std::fs::read(&dump).expect("the dumped EventPacket payloads");
    let mut events = Vec::new();
    Evt3Decoder::new(None)
        .decode_to_vec(&words, &mut events)
        .expect("decodes");
    assert!(!events.is_empty());
    assert!(events.iter().all(|e| e.x < 346 && e.y < 260));
}
