//! An EVK4 emulator: answers the Treuzell command protocol, keeps a register file (reset by the
//! reset register, read back by register reads), records every register access, and serves the
//! EVT 3.0 words of a RAW recording on the data endpoint only while the sensor is started
//! (time base enabled, readout output enabled).
//!
//! Data pacing: with `speed > 0` the words are handed out as their sensor time comes due
//! (`speed` times real time, in blocks of [`BLOCK`] bytes); with `speed = 0` as fast as the
//! host reads. With `looping`, the recording starts over at its end. A transfer returns what is
//! due, up to the buffer size (a short transfer, as the FX3 ends one on a short packet).
//!
//! What the emulator does not model: the ROI, ERC and trigger registers are stored but do not
//! filter the recording's words; the identity strings and factory biases are its own choice.
//! It is unplugged through its [`Cable`].

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use panoptes_codec::evt::{EvtFormat, RawHeader};
use panoptes_usb::{BulkIn, DeviceEmulator, DeviceInfo, TransferError};

use super::registers::{self, BIASES, COMMAND_IN, COMMAND_OUT, DATA_ENDPOINT, reg, tz};
use crate::cable::Cable;

/// Granularity of the pacing index: words are due block by block.
pub const BLOCK: usize = 1024;
/// Serial number of the emulated board.
pub const EMULATOR_SERIAL: u64 = 0x00E7_4E40;
/// Release version the emulated board reports (3.9.0).
pub const EMULATOR_RELEASE: u32 = 0x0003_0900;
/// Name of device 0.
pub const DEVICE_NAME: &str = "CCam5 Imx636 Event-Based Camera";
/// Compatible strings of device 0.
pub const COMPATIBLE: [&str; 2] = ["psee,ccam5_imx636", "psee,ccam5_gen42"];
/// Register that resets the sensor's register file when written 1.
pub const RESET_REGISTER: u32 = 0x0040_0004;

/// Why a recording cannot feed the emulator.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The file could not be read.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        error: std::io::Error,
    },
    /// Not a RAW file, or not EVT 3.0, or not 1280x720.
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

/// An EVT 3.0 recording in memory, with its pacing index (shared by the emulators of one source
/// across replugs).
#[derive(Debug)]
pub struct Recording {
    words: Vec<u8>,
    /// For each [`BLOCK`] of words (the last one shorter): end offset and the sensor time
    /// reached at its end.
    index: Vec<(usize, i64)>,
    t_first: i64,
}

impl Recording {
    /// Loads a RAW file: its header must say EVT 3.0 and 1280x720 (or nothing about geometry).
    ///
    /// # Errors
    /// [`RecordingError`].
    pub fn load(path: &Path) -> Result<Recording, RecordingError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|error| RecordingError::Io {
            path: name.clone(),
            error,
        })?;
        let format = |reason: String| RecordingError::Format {
            path: name.clone(),
            reason,
        };
        let (header, len) = RawHeader::parse(&bytes).map_err(|e| format(e.to_string()))?;
        match header.format() {
            Ok(EvtFormat::Evt3) => {}
            Ok(other) => {
                return Err(format(format!(
                    "the EVK4 streams EVT 3.0, this recording is {other:?}"
                )));
            }
            Err(e) => return Err(format(e.to_string())),
        }
        if let Some(g) = header.geometry()
            && (g.width, g.height) != (u32::from(registers::WIDTH), u32::from(registers::HEIGHT))
        {
            return Err(format(format!(
                "the EVK4's sensor is 1280x720, this recording is {}x{}",
                g.width, g.height
            )));
        }
        let mut words = bytes;
        words.drain(..len);
        words.truncate(words.len() & !1);
        Ok(Recording::from_words(words))
    }

    /// A recording of raw EVT 3.0 words (no header).
    #[must_use]
    pub fn from_words(mut words: Vec<u8>) -> Recording {
        words.truncate(words.len() & !1);
        let mut index = Vec::with_capacity(words.len() / BLOCK + 1);
        let (mut high, mut low, mut loops, mut seen_high) = (0i64, 0i64, 0i64, false);
        let mut t_first = None;
        for (i, w) in words.chunks_exact(2).enumerate() {
            let w = u16::from_le_bytes([w[0], w[1]]);
            match w >> 12 {
                0x8 => {
                    let h = i64::from(w & 0xFFF);
                    if seen_high && high >= 2048 + h {
                        loops += 1;
                    }
                    high = h;
                    seen_high = true;
                }
                0x6 => low = i64::from(w & 0xFFF),
                _ => {}
            }
            let t = (loops << 24) | (high << 12) | low;
            if seen_high && t_first.is_none() {
                t_first = Some(t);
            }
            let end = 2 * (i + 1);
            if end % BLOCK == 0 || end == words.len() {
                index.push((end, if seen_high { t } else { i64::MIN }));
            }
        }
        Recording {
            words,
            index,
            t_first: t_first.unwrap_or(0),
        }
    }

    /// The EVT 3.0 words.
    #[must_use]
    pub fn words(&self) -> &[u8] {
        &self.words
    }

    /// Sensor time of the first timed word, microseconds.
    #[must_use]
    pub fn t_first(&self) -> i64 {
        self.t_first
    }

    /// Sensor time at the end of the recording, microseconds.
    #[must_use]
    pub fn t_last(&self) -> i64 {
        self.index.last().map_or(0, |b| b.1)
    }

    /// How many bytes are due once the sensor time reached `t`.
    fn due(&self, t: i64) -> usize {
        let k = self.index.partition_point(|b| b.1 <= t);
        if k == 0 { 0 } else { self.index[k - 1].0 }
    }
}

/// One register access the emulator received, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RegisterAccess {
    /// A read of the address.
    Read(u32),
    /// A write of (address, value).
    Write(u32, u32),
}

/// What the emulator served so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Served {
    /// Data bytes handed to the host.
    pub bytes: u64,
    /// Times the recording started over.
    pub loops: u64,
}

/// The emulated EVK4.
#[derive(Debug)]
pub struct Evk4Emulator {
    regs: HashMap<u32, u32>,
    power_on: HashMap<u32, u32>,
    accesses: Vec<RegisterAccess>,
    /// Every command property received, in order.
    commands: Vec<u32>,
    answer: Vec<u8>,
    recording: Arc<Recording>,
    speed: f64,
    looping: bool,
    cursor: usize,
    /// Wall time and sensor time at which the current pacing started.
    paced_from: Option<(Instant, i64)>,
    cable: Arc<Cable>,
    generation: u64,
    served: Served,
    ended: bool,
}

impl Evk4Emulator {
    /// An emulator serving `recording` at `speed` (0 = as fast as read), starting over at the
    /// end with `looping`, on a cable of its own.
    #[must_use]
    pub fn new(recording: Arc<Recording>, speed: f64, looping: bool) -> Self {
        Self::on_cable(recording, speed, looping, Arc::new(Cable::new()))
    }

    /// As [`new`](Self::new), plugged into `cable` (its current generation).
    #[must_use]
    pub fn on_cable(
        recording: Arc<Recording>,
        speed: f64,
        looping: bool,
        cable: Arc<Cable>,
    ) -> Self {
        let mut power_on = HashMap::new();
        for b in &BIASES {
            power_on.insert(
                b.address,
                registers::BIAS_CONF | u32::from(b.emulator_default),
            );
        }
        power_on.insert(reg::TIME_BASE_CTRL, 0x644);
        power_on.insert(reg::RO_CTRL, 0x2);
        let generation = cable.generation();
        Evk4Emulator {
            regs: power_on.clone(),
            power_on,
            accesses: Vec::new(),
            commands: Vec::new(),
            answer: Vec::with_capacity(registers::MAX_ANSWER),
            recording,
            speed: speed.max(0.0),
            looping,
            cursor: 0,
            paced_from: None,
            cable,
            generation,
            served: Served::default(),
            ended: false,
        }
    }

    /// Every register access received, in order.
    #[must_use]
    pub fn accesses(&self) -> &[RegisterAccess] {
        &self.accesses
    }

    /// The register writes received, in order.
    #[must_use]
    pub fn writes(&self) -> Vec<(u32, u32)> {
        self.accesses
            .iter()
            .filter_map(|a| match *a {
                RegisterAccess::Write(a, v) => Some((a, v)),
                RegisterAccess::Read(_) => None,
            })
            .collect()
    }

    /// Every command property received, in order.
    #[must_use]
    pub fn commands(&self) -> &[u32] {
        &self.commands
    }

    /// Forgets the recorded accesses and commands (the register file keeps its values).
    pub fn clear_log(&mut self) {
        self.accesses.clear();
        self.commands.clear();
    }

    /// A register's current value.
    #[must_use]
    pub fn register(&self, address: u32) -> u32 {
        self.regs.get(&address).copied().unwrap_or(0)
    }

    /// What was served so far.
    #[must_use]
    pub fn served(&self) -> Served {
        self.served
    }

    /// The cable this emulator is plugged into.
    #[must_use]
    pub fn cable(&self) -> &Arc<Cable> {
        &self.cable
    }

    /// Whether the sensor streams: time base enabled and readout output enabled.
    #[must_use]
    pub fn started(&self) -> bool {
        self.register(reg::TIME_BASE_CTRL) & 1 == 1 && self.register(reg::RO_CTRL) & 2 == 0
    }

    fn connected(&self) -> Result<(), TransferError> {
        if self.cable.connected(self.generation) {
            Ok(())
        } else {
            Err(TransferError::NoDevice)
        }
    }

    fn write(&mut self, address: u32, value: u32) {
        self.accesses.push(RegisterAccess::Write(address, value));
        let was = self.started();
        if address == RESET_REGISTER && value & 1 == 1 {
            self.regs = self.power_on.clone();
        }
        self.regs.insert(address, value);
        match (was, self.started()) {
            (false, true) => {
                let t = self.time_at_cursor();
                self.paced_from = Some((Instant::now(), t));
            }
            (true, false) => self.paced_from = None,
            _ => {}
        }
    }

    /// The sensor time of the words before the cursor.
    fn time_at_cursor(&self) -> i64 {
        let r = &self.recording;
        let k = r.index.partition_point(|b| b.0 <= self.cursor);
        if k == 0 {
            r.t_first
        } else {
            r.index[k - 1].1.max(r.t_first)
        }
    }

    fn answer_u32s(&mut self, property: u32, values: &[u32]) {
        self.answer.clear();
        self.answer.extend_from_slice(&property.to_le_bytes());
        self.answer
            .extend_from_slice(&((4 * values.len()) as u32).to_le_bytes());
        for v in values {
            self.answer.extend_from_slice(&v.to_le_bytes());
        }
    }

    fn answer_bytes(&mut self, property: u32, payload: &[u8]) {
        self.answer.clear();
        self.answer.extend_from_slice(&property.to_le_bytes());
        self.answer
            .extend_from_slice(&(payload.len() as u32).to_le_bytes());
        self.answer.extend_from_slice(payload);
    }

    fn answer_strings(&mut self, property: u32, strings: &[&str]) {
        let mut p = 0u32.to_le_bytes().to_vec();
        for s in strings {
            p.extend_from_slice(s.as_bytes());
            p.push(0);
        }
        self.answer_bytes(property, &p);
    }

    /// Answers one command frame.
    fn command(&mut self, frame: &[u8]) {
        let u32_at = |i: usize| {
            frame
                .get(4 * i..4 * i + 4)
                .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        };
        let (Some(property), Some(size)) = (u32_at(0), u32_at(1)) else {
            self.answer_u32s(tz::UNKNOWN_CMD, &[]);
            return;
        };
        self.commands.push(property);
        let payload: Vec<u32> = (2..2 + size as usize / 4).filter_map(u32_at).collect();
        if size as usize != frame.len() - 8 {
            self.answer_u32s(property | tz::FAILURE_FLAG, &[]);
            return;
        }
        let failed = |e: &mut Self, code: u32| {
            let dev = payload.first().copied().unwrap_or(0);
            let addr = payload.get(1).copied().unwrap_or(0);
            e.answer_u32s(property | tz::FAILURE_FLAG, &[dev, addr, code]);
        };
        match property {
            tz::SERIAL => {
                let s = EMULATOR_SERIAL.to_le_bytes();
                self.answer_bytes(property, &s);
            }
            tz::RELEASE_VERSION => self.answer_u32s(property, &[EMULATOR_RELEASE]),
            tz::BUILD_DATE => {
                // 2024-01-01T00:00:00Z.
                let d = 1_704_067_200u64.to_le_bytes();
                self.answer_bytes(property, &d);
            }
            tz::DEVICES => self.answer_u32s(property, &[1]),
            tz::DEVICE_NAME | tz::DEVICE_COMPATIBLE => {
                if payload.first() != Some(&0) {
                    failed(self, 19); // ENODEV
                } else if property == tz::DEVICE_NAME {
                    self.answer_strings(property, &[DEVICE_NAME]);
                } else {
                    self.answer_strings(property, &COMPATIBLE);
                }
            }
            tz::DEVICE_REG32 => match payload[..] {
                [0, address, n] if (1..=64).contains(&n) => {
                    let mut values = vec![0, address];
                    for i in 0..n {
                        let a = address + 4 * i;
                        self.accesses.push(RegisterAccess::Read(a));
                        values.push(self.register(a));
                    }
                    self.answer_u32s(property, &values);
                }
                [0, ..] => failed(self, 22), // EINVAL
                _ => failed(self, 19),
            },
            p if p == tz::DEVICE_REG32 | tz::WRITE_FLAG => match payload[..] {
                [0, address, ref values @ ..] if !values.is_empty() => {
                    let values = values.to_vec();
                    for (i, v) in values.into_iter().enumerate() {
                        self.write(address + 4 * i as u32, v);
                    }
                    self.answer_u32s(property, &[0, address]);
                }
                [0, ..] => failed(self, 22),
                _ => failed(self, 19),
            },
            _ => self.answer_u32s(tz::UNKNOWN_CMD, &[]),
        }
    }

    /// The data due now into `buf`.
    fn data(&mut self, buf: &mut [u8]) -> BulkIn {
        if !self.started() {
            return BulkIn::Pending(Duration::from_millis(1));
        }
        let total = self.recording.words.len();
        if self.cursor >= total {
            if self.looping && total > 0 {
                self.cursor = 0;
                self.served.loops += 1;
                self.paced_from = Some((Instant::now(), self.recording.t_first));
            } else {
                self.ended = true;
                return BulkIn::Pending(Duration::from_millis(5));
            }
        }
        let end = if self.speed == 0.0 {
            total
        } else {
            let (since, t0) = self
                .paced_from
                .get_or_insert_with(|| (Instant::now(), self.recording.t_first));
            let t = *t0 + (since.elapsed().as_secs_f64() * 1e6 * self.speed) as i64;
            self.recording.due(t)
        };
        let n = end.saturating_sub(self.cursor).min(buf.len()) & !1;
        if n == 0 {
            return BulkIn::Pending(Duration::from_micros(200));
        }
        buf[..n].copy_from_slice(&self.recording.words[self.cursor..self.cursor + n]);
        self.cursor += n;
        self.served.bytes += n as u64;
        BulkIn::Data(n)
    }

    /// Whether a non-looping recording has been served to its end.
    #[must_use]
    pub fn ended(&self) -> bool {
        self.ended
    }
}

impl DeviceEmulator for Evk4Emulator {
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            device_version: 0x0100,
            manufacturer: Some("Prophesee (emulated)".to_owned()),
            product: Some("EVK4 (emulated)".to_owned()),
            // The EVK4's serial is not in its USB descriptor: it comes from TZ_PROP_SERIAL.
            serial: None,
            ..DeviceInfo::emulated(registers::VID, registers::PID_EVK4, "")
        }
    }

    fn bulk_out(&mut self, endpoint: u8, data: &[u8]) -> Result<usize, TransferError> {
        self.connected()?;
        if endpoint != COMMAND_OUT {
            return Err(TransferError::Stall);
        }
        self.command(data);
        Ok(data.len())
    }

    fn bulk_in(&mut self, endpoint: u8, buf: &mut [u8]) -> Result<BulkIn, TransferError> {
        self.connected()?;
        match endpoint {
            COMMAND_IN => {
                if self.answer.is_empty() {
                    return Ok(BulkIn::Pending(Duration::from_micros(100)));
                }
                if self.answer.len() > buf.len() {
                    return Err(TransferError::Overflow);
                }
                let n = self.answer.len();
                buf[..n].copy_from_slice(&self.answer);
                self.answer.clear();
                Ok(BulkIn::Data(n))
            }
            DATA_ENDPOINT => Ok(self.data(buf)),
            _ => Err(TransferError::Stall),
        }
    }

    fn clear_halt(&mut self, _endpoint: u8) -> Result<(), TransferError> {
        self.connected()
    }
}
