//! `kind = "replay"`: plays an event file as a live camera.
//!
//! The streams a replay publishes depend on the file (known only when it is opened), so the
//! kind declares every stream a file can hold: `events` (always), `raw` and `triggers` (RAW
//! files, MCAP EventPacket topics), `frames` (AEDAT4, MCAP Image topics), `imu` and `triggers`
//! (AEDAT4). QoS may be set for any of them; the daemon
//! creates only the services the file has.

use panoptes_proto::Stream;
use serde::Deserialize;

use crate::kind::KindParams;
use crate::table::Check;

/// Settings of a `replay` source.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// `path`: the recording (`.raw`, `.aedat4`, `.dat`, `.csv`, `.npy`, `.mcap`); a relative
    /// path is taken from the configuration file's directory. Required.
    pub path: String,
    /// `speed`: playback speed relative to the recording's timestamps, 0.01..=1000; `0` plays
    /// as fast as possible (subscribers that cannot keep up lose packets, counted). Default 1.
    pub speed: f64,
    /// `loop`: start again at the end (sensor time keeps increasing across loops). Default
    /// false: the source then stays idle at the end.
    #[serde(rename = "loop")]
    pub repeat: bool,
    /// `start_offset_us`: skip the first microseconds of the recording. Default 0.
    pub start_offset_us: u64,
    /// `packet_us`: time span of one published packet, microseconds, 100..=1000000. Default 1000.
    pub packet_us: u32,
    /// `max_packet_events`: largest packet, 1..=16777216; longer windows are split. Default
    /// 262144.
    pub max_packet_events: u32,
    /// `width` / `height`: the sensor size for files that do not declare it (CSV, npy);
    /// 0 = from the file. Default 0.
    pub width: u32,
    /// See `width`.
    pub height: u32,
    /// `wait_subscribers`: hold playback until the events service has this many subscribers
    /// (so a recorder or test sees the first event), 0..=64. Default 0: start at once.
    /// Applies to the events stream only; see `wait_streams` for the others.
    pub wait_subscribers: u32,
    /// `wait_streams`: also hold playback until each of these streams (`"events"`, `"raw"`,
    /// `"frames"`, `"imu"`, `"triggers"`) has at least one subscriber, e.g. `["raw"]` or
    /// `["frames", "imu", "triggers"]`; playback starts once both conditions hold. A stream the
    /// file does not have is an error when the source starts. Default empty.
    pub wait_streams: Vec<String>,
    /// `topics`: for an MCAP file, the topics to play: at most one
    /// `event_camera_msgs/msg/EventPacket` topic (events, raw, triggers) and one
    /// `sensor_msgs/msg/Image` topic (frames), e.g. `["/panoptes/dvs/events"]`. Default empty:
    /// the file's EventPacket and Image topics (an error names them when it has several of one
    /// type). Only MCAP files have topics.
    pub topics: Vec<String>,
}

impl Default for ReplayConfig {
    fn default() -> ReplayConfig {
        ReplayConfig {
            path: String::new(),
            speed: 1.0,
            repeat: false,
            start_offset_us: 0,
            packet_us: 1000,
            max_packet_events: 262_144,
            width: 0,
            height: 0,
            wait_subscribers: 0,
            wait_streams: Vec::new(),
            topics: Vec::new(),
        }
    }
}

impl KindParams for ReplayConfig {
    const KIND: &'static str = "replay";
    const PRODUCES: &'static [Stream] = &[
        Stream::Events,
        Stream::Raw,
        Stream::Frames,
        Stream::Imu,
        Stream::Triggers,
    ];
    const CONSUMES: Option<Stream> = None;

    fn validate(&self, check: &mut Check<'_>) {
        if self.path.is_empty() {
            check.fail(
                "path",
                "the recording to play is required (path = \"FILE\")",
            );
        }
        if self.speed != 0.0 {
            check.range("speed", self.speed, 0.01..=1000.0);
        }
        check.range("packet_us", self.packet_us, 100..=1_000_000);
        check.range("max_packet_events", self.max_packet_events, 1..=16_777_216);
        check.range("width", self.width, 0..=65_535);
        check.range("height", self.height, 0..=65_535);
        check.range("wait_subscribers", self.wait_subscribers, 0..=64);
        if let Some(bad) = self
            .wait_streams
            .iter()
            .find(|s| Stream::parse(s).is_none())
        {
            check.fail(
                "wait_streams",
                format!("unknown stream `{bad}` (one of: events, raw, frames, imu, triggers)"),
            );
        }
        if !self.topics.is_empty() {
            let is_mcap = std::path::Path::new(&self.path)
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
            if !is_mcap {
                check.fail(
                    "topics",
                    "only MCAP recordings (path = \"FILE.mcap\") have topics",
                );
            } else if let Some(bad) = self.topics.iter().find(|t| !t.starts_with('/')) {
                check.fail(
                    "topics",
                    format!("`{bad}` is not a topic name (topics start with `/`)"),
                );
            } else if let Some((i, dup)) = self
                .topics
                .iter()
                .enumerate()
                .find(|(i, t)| self.topics[..*i].contains(t))
            {
                check.fail("topics", format!("`{dup}` is named twice (entry {i})"));
            }
        }
    }
}
