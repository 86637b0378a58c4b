//! `kind = "davis346"`: an iniVation DAVIS346 (FX3) event camera over USB, or its emulator.
//!
//! The driver (`panoptes-drivers`) is the same either way: with `emulate = true` it talks to
//! `Davis346Emulator` through `EmulatedTransport` instead of a USB device, so the whole path
//! above the transport (configuration requests, start/stop order, decoder) runs without
//! hardware.

use std::collections::BTreeMap;

use panoptes_proto::Stream;
use serde::Deserialize;

use crate::kind::KindParams;
use crate::table::Check;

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
    /// `biases`: bias overrides by libcaer's name without the chip prefix, each two numbers:
    /// `[voltage, current]` of a voltage DAC (0..=63, 0..=7), `[coarse, fine]` of a
    /// coarse-fine current (0..=7, 0..=255), `[ref, reg]` of a shifted source (0..=63,
    /// 0..=63); for example `biases = { onbn = [5, 255], diffbn = [4, 39] }`. The other
    /// biases keep libcaer's defaults. Default: none.
    pub biases: BTreeMap<String, [u32; 2]>,
}

/// The DAVIS346 biases by name, with the largest value of each of their two numbers
/// (libcaer's names and generators; the daemon checks this table against its driver).
pub const DAVIS346_BIASES: [(&str, [u32; 2]); 28] = [
    ("apsoverflowlevel", VDAC),
    ("apscas", VDAC),
    ("adcrefhigh", VDAC),
    ("adcreflow", VDAC),
    ("adctestvoltage", VDAC),
    ("localbufbn", CF),
    ("padfollbn", CF),
    ("diffbn", CF),
    ("onbn", CF),
    ("offbn", CF),
    ("pixinvbn", CF),
    ("prbp", CF),
    ("prsfbp", CF),
    ("refrbp", CF),
    ("readoutbufbp", CF),
    ("apsrosfbn", CF),
    ("adccompbp", CF),
    ("colsellowbn", CF),
    ("dacbufbp", CF),
    ("lcoltimeoutbn", CF),
    ("aepdbn", CF),
    ("aepuxbp", CF),
    ("aepuybp", CF),
    ("ifrefrbn", CF),
    ("ifthrbn", CF),
    ("biasbuffer", CF),
    ("ssp", SS),
    ("ssn", SS),
];
const VDAC: [u32; 2] = [63, 7];
const CF: [u32; 2] = [7, 255];
const SS: [u32; 2] = [63, 63];

/// Why a DAVIS346 bias override is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum Davis346BiasError {
    /// The name is not one of [`DAVIS346_BIASES`].
    #[error("unknown bias `{name}` (known: {})", known_bias_names())]
    Unknown {
        /// The name given.
        name: String,
    },
    /// A number above the bias's field width.
    #[error("`{name}` takes [0..={}, 0..={}] (got [{}, {}])", max[0], max[1], value[0], value[1])]
    Range {
        /// The bias.
        name: String,
        /// The largest coarse/fine (or VDAC voltage/current) values it takes.
        max: [u32; 2],
        /// The pair given.
        value: [u32; 2],
    },
}

fn known_bias_names() -> String {
    let names: Vec<&str> = DAVIS346_BIASES.iter().map(|(n, _)| *n).collect();
    names.join(", ")
}

/// Checks one bias override: a known name and both numbers in range.
///
/// # Errors
/// [`Davis346BiasError`], naming the bias.
pub fn check_davis346_bias(name: &str, value: [u32; 2]) -> Result<(), Davis346BiasError> {
    let Some((_, max)) = DAVIS346_BIASES.iter().find(|(n, _)| *n == name) else {
        return Err(Davis346BiasError::Unknown {
            name: name.to_owned(),
        });
    };
    if value[0] > max[0] || value[1] > max[1] {
        return Err(Davis346BiasError::Range {
            name: name.to_owned(),
            max: *max,
            value,
        });
    }
    Ok(())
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
            biases: BTreeMap::new(),
        }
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
        for (name, value) in &self.biases {
            if let Err(reason) = check_davis346_bias(name, *value) {
                check.fail("biases", reason.to_string());
            }
        }
        check.range("packet_us", self.packet_us, 100..=1_000_000);
        check.range(
            "max_packet_events",
            self.max_packet_events,
            1..=16 * 1024 * 1024,
        );
    }
}
