//! `kind = "davis346"`: an iniVation DAVIS346 (FX3) event camera over USB, or its emulator.
//!
//! The driver (`panoptes-drivers`) is the same either way: with `emulate = true` it talks to
//! `Davis346Emulator` through `EmulatedTransport` instead of a USB device, so the whole path
//! above the transport (configuration requests, start/stop order, decoder) runs without
//! hardware.

use panoptes_proto::Stream;
use serde::Deserialize;

use super::SourceKind;
use crate::parse::{Check, KindParams};

/// Settings of a `davis346` source.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Davis346Config {
    /// `serial`: the serial number of the camera to open; `""` (default) opens the first
    /// DAVIS346 found.
    pub serial: String,
    /// `emulate`: run the driver over the device emulator instead of USB. Default false.
    pub emulate: bool,
    /// `emulate_rate_mev_s`: event rate of the emulator, million events per second, 0.1..=20.
    /// Default 1. Only used with `emulate = true`.
    pub emulate_rate_mev_s: f64,
    /// `emulate_unplug_every_ms`: the emulated cable is unplugged once every this many
    /// milliseconds (for `emulate_unplugged_ms`); the source reopens the camera by itself.
    /// 0 = never (default), else 10..=3600000.
    pub emulate_unplug_every_ms: u32,
    /// `emulate_unplugged_ms`: how long each scheduled unplug lasts, 1..=60000, less than half
    /// of `emulate_unplug_every_ms`. Default 10.
    pub emulate_unplugged_ms: u32,
    /// `dvs`: polarity events on. Default true.
    pub dvs: bool,
    /// `aps`: APS (intensity) frames on. Default true.
    pub aps: bool,
    /// `imu`: IMU (accelerometer, gyroscope, temperature) on. Default true.
    pub imu: bool,
    /// `exposure_us`: APS exposure, microseconds, 1..=1000000. Default 4000.
    pub exposure_us: u32,
    /// `frame_interval_us`: APS frame interval, microseconds, 1000..=10000000. Default 40000
    /// (25 frames/s).
    pub frame_interval_us: u32,
    /// `packet_us`: time span of one published events packet, microseconds, 100..=1000000.
    /// Default 1000.
    pub packet_us: u32,
    /// `max_packet_events`: largest events packet, 1..=16777216; a window with more events is
    /// split. Default 262144.
    pub max_packet_events: u32,
}

impl Default for Davis346Config {
    fn default() -> Davis346Config {
        Davis346Config {
            serial: String::new(),
            emulate: false,
            emulate_rate_mev_s: 1.0,
            emulate_unplug_every_ms: 0,
            emulate_unplugged_ms: 10,
            dvs: true,
            aps: true,
            imu: true,
            exposure_us: 4000,
            frame_interval_us: 40_000,
            packet_us: 1000,
            max_packet_events: 262_144,
        }
    }
}

impl From<Davis346Config> for SourceKind {
    fn from(config: Davis346Config) -> SourceKind {
        SourceKind::Davis346(config)
    }
}

impl KindParams for Davis346Config {
    const KIND: &'static str = "davis346";
    const PRODUCES: &'static [Stream] = &[
        Stream::Events,
        Stream::Frames,
        Stream::Imu,
        Stream::Triggers,
    ];
    const CONSUMES: Option<Stream> = None;

    fn validate(&self, check: &mut Check<'_>) {
        super::check_usb_serial(check, &self.serial);
        check.range("emulate_rate_mev_s", self.emulate_rate_mev_s, 0.1..=20.0);
        super::check_unplug_schedule(
            check,
            self.emulate_unplug_every_ms,
            self.emulate_unplugged_ms,
        );
        check.range("exposure_us", self.exposure_us, 1..=1_000_000);
        if check.range(
            "frame_interval_us",
            self.frame_interval_us,
            1000..=10_000_000,
        ) && self.aps
            && self.exposure_us >= self.frame_interval_us
        {
            check.fail(
                "exposure_us",
                format!(
                    "must be shorter than frame_interval_us = {} (got {})",
                    self.frame_interval_us, self.exposure_us
                ),
            );
        }
        check.range("packet_us", self.packet_us, 100..=1_000_000);
        check.range(
            "max_packet_events",
            self.max_packet_events,
            1..=16 * 1024 * 1024,
        );
    }
}
