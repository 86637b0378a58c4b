//! The DAVIS 16-bit data-word decoder: pure, no I/O, allocation-free after construction.
//!
//! Word layout (little-endian u16), after libcaer `src/davis_common.h`
//! `davisCommonEventTranslator` and `src/timestamps.h`:
//!
//! - bit 15 set: timestamp, `t = wrap_add + (w & 0x7FFF)` (microseconds).
//! - otherwise code = bits 14..12, data = bits 11..0:
//!   - 0 special: 1 timestamp reset; 2/3/4 external input falling/rising/pulse; 5 IMU start;
//!     7 IMU end; 8/9 APS frame start (global/rolling shutter); 10 frame end; 11/12 reset /
//!     signal column start; 13 column end; 14/15 exposure start/end; 16/17 generator
//!     falling/rising.
//!   - 1 Y address (row; kept until the next one).
//!   - 2/3 X address (column) with polarity OFF/ON: one polarity event at the current time.
//!   - 4 APS ADC sample.
//!   - 5 misc8: sub-code bits 11..8, byte bits 7..0: 0 IMU data byte (14 per sample, big-endian
//!     pairs ax ay az temp gx gy gz), 1/2 APS ROI high/low bytes, 3 IMU scales and type.
//!   - 6 misc10: sub-code bits 11..10 = 0: 10 bits of the frame's exposure (3 parts).
//!   - 7 timestamp wrap: `wrap_add += 0x8000 * data`.
//!
//! libcaer keeps 31-bit timestamps plus an overflow counter (`generateFullTimestamp`); the
//! `i64` accumulation here gives the same full timestamps without the big-wrap bookkeeping.
//!
//! Two passes: [`Decoder::count`] says how many events, IMU samples and triggers a buffer
//! holds (without changing the decoder), then [`Decoder::decode`] writes them into slices of
//! exactly that size (a loaned shared-memory sample, for instance). Frames complete inside the
//! decoder and are fetched with [`Decoder::take_frame`].

use panoptes_proto::{Event, ImuSample, Trigger};

/// Trigger channel of external-input edges (value = level after the edge).
pub const TRIGGER_CHANNEL_EDGE: u32 = 0;
/// Trigger channel of external-input pulses (value 1).
pub const TRIGGER_CHANNEL_PULSE: u32 = 1;
/// Trigger channel of the external generator's edges.
pub const TRIGGER_CHANNEL_GENERATOR: u32 = 2;

/// libcaer `TS_WRAP_ADD`.
pub const TS_WRAP_ADD: i64 = 0x8000;
/// libcaer `IMU_TOTAL_COUNT`: data bytes of one full IMU sample.
pub const IMU_TOTAL_COUNT: u8 = 14;
const IMU_TYPE_TEMP: u8 = 0x01;
const IMU_TYPE_GYRO: u8 = 0x02;
const IMU_TYPE_ACCEL: u8 = 0x04;
/// libcaer `APS_ADC_DEPTH`.
pub const APS_ADC_DEPTH: u32 = 10;

/// What the decoder must know of the device (read from SYSINFO/DVS/APS/IMU at open).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecoderConfig {
    /// DVS columns as the device reports them (`DVS_SIZE_COLUMNS`).
    pub dvs_columns: u16,
    /// DVS rows (`DVS_SIZE_ROWS`).
    pub dvs_rows: u16,
    /// DVS orientation bit 2: row and column addresses swapped.
    pub dvs_invert_xy: bool,
    /// APS columns (`APS_SIZE_COLUMNS`).
    pub aps_columns: u16,
    /// APS rows (`APS_SIZE_ROWS`).
    pub aps_rows: u16,
    /// APS orientation bit 2.
    pub aps_invert_xy: bool,
    /// APS orientation bit 1.
    pub aps_flip_x: bool,
    /// APS orientation bit 0.
    pub aps_flip_y: bool,
    /// IMU orientation bits 2, 1, 0: negate x, y, z.
    pub imu_flip: [bool; 3],
    /// IMU type (`IMU_TYPE`); 2 (InvenSense 9250) changes the temperature formula.
    pub imu_type: u8,
}

impl DecoderConfig {
    /// A DAVIS346 with no inversion or flips and an InvenSense 6050/6150 IMU.
    #[must_use]
    pub const fn davis346() -> Self {
        Self {
            dvs_columns: 346,
            dvs_rows: 260,
            dvs_invert_xy: false,
            aps_columns: 346,
            aps_rows: 260,
            aps_invert_xy: false,
            aps_flip_x: false,
            aps_flip_y: false,
            imu_flip: [false; 3],
            imu_type: 1,
        }
    }

    /// Width of decoded events (columns, after the X/Y inversion).
    #[must_use]
    pub fn width(&self) -> u16 {
        if self.dvs_invert_xy {
            self.dvs_rows
        } else {
            self.dvs_columns
        }
    }

    /// Height of decoded events.
    #[must_use]
    pub fn height(&self) -> u16 {
        if self.dvs_invert_xy {
            self.dvs_columns
        } else {
            self.dvs_rows
        }
    }

    fn aps_size(&self) -> (u16, u16) {
        if self.aps_invert_xy {
            (self.aps_rows, self.aps_columns)
        } else {
            (self.aps_columns, self.aps_rows)
        }
    }
}

/// Accelerometer LSB per g for full-scale code `s` (libcaer `calculateIMUAccelScale`).
#[must_use]
pub fn accel_lsb_per_g(s: u8) -> f32 {
    65536.0 / (4u32 << (s & 3)) as f32
}

/// Gyroscope LSB per deg/s for full-scale code `s` (libcaer `calculateIMUGyroScale`).
#[must_use]
pub fn gyro_lsb_per_dps(s: u8) -> f32 {
    65536.0 / (500u32 << (s & 3)) as f32
}

/// Temperature in degrees Celsius from the raw reading (libcaer IMU case 7).
#[must_use]
pub fn temperature_c(raw: i16, imu_type: u8) -> f32 {
    if imu_type == 2 {
        f32::from(raw) / 333.87 + 21.0
    } else {
        f32::from(raw) / 340.0 + 35.0
    }
}

#[derive(Debug, Clone, Copy)]
struct ImuState {
    ignore: bool,
    count: u8,
    tmp: u8,
    kind: u8,
    accel_scale: f32,
    gyro_scale: f32,
    sample: ImuSample,
}

/// The part of the state that events, IMU samples and triggers depend on (copied by
/// [`Decoder::count`]).
#[derive(Debug, Clone, Copy)]
struct WordState {
    wrap_add: i64,
    t: i64,
    last_y: u16,
    imu: ImuState,
    /// Set by [`Decoder::resync`] after lost data: the latest device time the next timestamp
    /// word can carry, used to place it (the wrap words of the lost data are unknown).
    resync_us: Option<i64>,
}

impl WordState {
    fn new() -> Self {
        Self {
            wrap_add: 0,
            t: 0,
            last_y: 0,
            resync_us: None,
            imu: ImuState {
                ignore: true,
                count: 0,
                tmp: 0,
                kind: 0,
                accel_scale: accel_lsb_per_g(1),
                gyro_scale: gyro_lsb_per_dps(1),
                sample: ImuSample::default(),
            },
        }
    }
}

/// APS commands the shared word step hands to the frame assembler.
#[derive(Debug, Clone, Copy)]
enum ApsCmd {
    FrameStart { global_shutter: bool },
    FrameEnd,
    ColumnStart { signal: bool },
    ColumnEnd,
    ExposureStart,
    ExposureEnd,
    Sample(u16),
    RoiHigh(u8),
    RoiLow(u8),
    Exposure(u16),
}

#[derive(Debug, Clone, Copy)]
enum Action {
    None,
    Event(Event),
    Imu(ImuSample),
    Trigger(Trigger),
    Aps(ApsCmd),
    InvalidAddress,
    ImuDiscarded,
    TimestampReset,
}

fn step(st: &mut WordState, cfg: &DecoderConfig, w: u16) -> Action {
    if w & 0x8000 != 0 {
        let low = i64::from(w & 0x7FFF);
        if let Some(latest_us) = st.resync_us.take() {
            st.wrap_add = resync_wrap(st.wrap_add, st.t, low, latest_us);
        }
        st.t = st.wrap_add + low;
        return Action::None;
    }
    let code = (w >> 12) & 0x7;
    let data = w & 0x0FFF;
    match code {
        0 => special(st, cfg, data),
        1 => {
            if data >= cfg.dvs_rows {
                return Action::InvalidAddress;
            }
            st.last_y = data;
            Action::None
        }
        2 | 3 => {
            if data >= cfg.dvs_columns {
                return Action::InvalidAddress;
            }
            let p = (code & 1) as u8;
            let (x, y) = if cfg.dvs_invert_xy {
                (st.last_y, data)
            } else {
                (data, st.last_y)
            };
            Action::Event(Event::new(st.t, x, y, p))
        }
        4 => Action::Aps(ApsCmd::Sample(data)),
        5 => {
            let sub = (data >> 8) & 0x0F;
            let byte = (data & 0xFF) as u8;
            match sub {
                0 => imu_byte(st, cfg, byte),
                1 => Action::Aps(ApsCmd::RoiHigh(byte)),
                2 => Action::Aps(ApsCmd::RoiLow(byte)),
                3 => {
                    if st.imu.ignore {
                        return Action::None;
                    }
                    st.imu.accel_scale = accel_lsb_per_g(((data >> 2) & 0x03) as u8);
                    st.imu.gyro_scale = gyro_lsb_per_dps((data & 0x03) as u8);
                    st.imu.kind = ((data >> 5) & 0x07) as u8;
                    st.imu.count = if st.imu.kind & IMU_TYPE_ACCEL != 0 {
                        0
                    } else if st.imu.kind & IMU_TYPE_TEMP != 0 {
                        6
                    } else if st.imu.kind & IMU_TYPE_GYRO != 0 {
                        8
                    } else {
                        IMU_TOTAL_COUNT
                    };
                    Action::None
                }
                _ => Action::None,
            }
        }
        6 => {
            if (data >> 10) & 0x3 == 0 {
                Action::Aps(ApsCmd::Exposure(data & 0x03FF))
            } else {
                Action::None
            }
        }
        7 => {
            st.wrap_add += TS_WRAP_ADD * i64::from(data);
            st.t = st.wrap_add;
            Action::None
        }
        _ => Action::None,
    }
}

/// The wrap base of the first timestamp word (`low`) after lost data: the latest that does
/// not put it after `latest_us`, but at least one more wrap when `low` on the current base
/// would go back in time (device time never does).
fn resync_wrap(wrap_add: i64, t: i64, low: i64, latest_us: i64) -> i64 {
    let min_wraps = i64::from(wrap_add + low < t);
    let wraps = (latest_us - wrap_add - low).div_euclid(TS_WRAP_ADD);
    wrap_add + TS_WRAP_ADD * min_wraps.max(wraps)
}

fn trigger(t: i64, channel: u32, value: u32) -> Action {
    Action::Trigger(Trigger {
        t_us: t,
        channel,
        value,
    })
}

fn special(st: &mut WordState, cfg: &DecoderConfig, data: u16) -> Action {
    let _ = cfg;
    match data {
        1 => {
            st.wrap_add = 0;
            st.t = 0;
            st.resync_us = None;
            Action::TimestampReset
        }
        2 => trigger(st.t, TRIGGER_CHANNEL_EDGE, 0),
        3 => trigger(st.t, TRIGGER_CHANNEL_EDGE, 1),
        4 => trigger(st.t, TRIGGER_CHANNEL_PULSE, 1),
        16 => trigger(st.t, TRIGGER_CHANNEL_GENERATOR, 0),
        17 => trigger(st.t, TRIGGER_CHANNEL_GENERATOR, 1),
        5 => {
            st.imu.ignore = false;
            st.imu.count = 0;
            st.imu.kind = 0;
            st.imu.sample = ImuSample::default();
            Action::None
        }
        7 => {
            if st.imu.ignore {
                return Action::None;
            }
            if st.imu.count == IMU_TOTAL_COUNT {
                st.imu.sample.t_us = st.t;
                Action::Imu(st.imu.sample)
            } else {
                Action::ImuDiscarded
            }
        }
        8 => Action::Aps(ApsCmd::FrameStart {
            global_shutter: true,
        }),
        9 => Action::Aps(ApsCmd::FrameStart {
            global_shutter: false,
        }),
        10 => Action::Aps(ApsCmd::FrameEnd),
        11 => Action::Aps(ApsCmd::ColumnStart { signal: false }),
        12 => Action::Aps(ApsCmd::ColumnStart { signal: true }),
        13 => Action::Aps(ApsCmd::ColumnEnd),
        14 => Action::Aps(ApsCmd::ExposureStart),
        15 => Action::Aps(ApsCmd::ExposureEnd),
        _ => Action::None,
    }
}

fn imu_byte(st: &mut WordState, cfg: &DecoderConfig, byte: u8) -> Action {
    let imu = &mut st.imu;
    if imu.ignore {
        return Action::None;
    }
    let value = i16::from_be_bytes([imu.tmp, byte]);
    let flip = |v: i16, f: bool| if f { v.wrapping_neg() } else { v };
    match imu.count {
        0 | 2 | 4 | 6 | 8 | 10 | 12 => imu.tmp = byte,
        1 => imu.sample.accel_g[0] = f32::from(flip(value, cfg.imu_flip[0])) / imu.accel_scale,
        3 => imu.sample.accel_g[1] = f32::from(flip(value, cfg.imu_flip[1])) / imu.accel_scale,
        5 => {
            imu.sample.accel_g[2] = f32::from(flip(value, cfg.imu_flip[2])) / imu.accel_scale;
            if imu.kind & IMU_TYPE_TEMP == 0 {
                imu.count =
                    imu.count
                        .saturating_add(if imu.kind & IMU_TYPE_GYRO != 0 { 2 } else { 8 });
            }
        }
        7 => {
            imu.sample.temperature_c = temperature_c(value, cfg.imu_type);
            if imu.kind & IMU_TYPE_GYRO == 0 {
                imu.count = imu.count.saturating_add(6);
            }
        }
        9 => imu.sample.gyro_dps[0] = f32::from(flip(value, cfg.imu_flip[0])) / imu.gyro_scale,
        11 => imu.sample.gyro_dps[1] = f32::from(flip(value, cfg.imu_flip[1])) / imu.gyro_scale,
        13 => imu.sample.gyro_dps[2] = f32::from(flip(value, cfg.imu_flip[2])) / imu.gyro_scale,
        _ => {}
    }
    imu.count = imu.count.saturating_add(1);
    Action::None
}

/// One APS frame: correlated double sampling (reset minus signal read) of a 10-bit ADC,
/// normalised to 16 bits, as libcaer's `apsUpdateFrame`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApsFrame {
    /// Frame start (special 8/9), microseconds.
    pub t_start_frame_us: i64,
    /// Exposure start (special 14).
    pub t_start_exposure_us: i64,
    /// Exposure end (special 15).
    pub t_end_exposure_us: i64,
    /// Frame end (special 10).
    pub t_end_frame_us: i64,
    /// ROI position, column.
    pub pos_x: u16,
    /// ROI position, row.
    pub pos_y: u16,
    /// ROI width.
    pub width: u16,
    /// ROI height.
    pub height: u16,
    /// Global (true) or rolling shutter.
    pub global_shutter: bool,
    /// Exposure the device reports, ADC clock cycles (misc10 words).
    pub exposure_cycles: u32,
    pixels: Vec<u16>,
}

impl ApsFrame {
    fn new(n: usize) -> Self {
        Self {
            t_start_frame_us: 0,
            t_start_exposure_us: 0,
            t_end_exposure_us: 0,
            t_end_frame_us: 0,
            pos_x: 0,
            pos_y: 0,
            width: 0,
            height: 0,
            global_shutter: true,
            exposure_cycles: 0,
            pixels: vec![0; n],
        }
    }

    /// Pixels, row-major, `width * height` values, 16-bit normalised (`value << 6`).
    #[must_use]
    pub fn pixels(&self) -> &[u16] {
        &self.pixels[..usize::from(self.width) * usize::from(self.height)]
    }

    fn copy_from(&mut self, other: &ApsFrame) {
        let n = usize::from(other.width) * usize::from(other.height);
        self.pixels[..n].copy_from_slice(&other.pixels[..n]);
        self.t_start_frame_us = other.t_start_frame_us;
        self.t_start_exposure_us = other.t_start_exposure_us;
        self.t_end_exposure_us = other.t_end_exposure_us;
        self.t_end_frame_us = other.t_end_frame_us;
        self.pos_x = other.pos_x;
        self.pos_y = other.pos_y;
        self.width = other.width;
        self.height = other.height;
        self.global_shutter = other.global_shutter;
        self.exposure_cycles = other.exposure_cycles;
    }
}

#[derive(Debug)]
struct ApsState {
    ignore: bool,
    signal: bool,
    count_x: [u16; 2],
    count_y: [u16; 2],
    expected_x: u16,
    expected_y: u16,
    roi_tmp: u16,
    roi_update: u8,
    roi_end: (u16, u16),
    exposure_parts: u8,
    working: ApsFrame,
}

/// Counters of anomalies and progress, never reset by decoding.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Words decoded.
    pub words: u64,
    /// Row or column addresses outside the sensor (skipped, as libcaer does).
    pub invalid_addresses: u64,
    /// IMU samples discarded at IMU end for a wrong byte count.
    pub imu_discarded: u64,
    /// Timestamp resets seen.
    pub timestamp_resets: u64,
    /// Complete frames.
    pub frames: u64,
    /// Frames ended with a wrong column count (discarded).
    pub frames_invalid: u64,
    /// Complete frames overwritten before [`Decoder::take_frame`] fetched them.
    pub frames_overwritten: u64,
    /// Trailing odd bytes dropped (libcaer truncates a partial word the same way).
    pub odd_bytes: u64,
}

/// How many outputs a buffer holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Polarity events.
    pub events: usize,
    /// IMU samples.
    pub imu: usize,
    /// Trigger edges and pulses.
    pub triggers: usize,
}

/// What one [`Decoder::decode`] call did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Decoded {
    /// Bytes consumed; less than the input only when an output slice was full.
    pub consumed: usize,
    /// Events written.
    pub events: usize,
    /// IMU samples written.
    pub imu: usize,
    /// Triggers written.
    pub triggers: usize,
    /// Frames completed (fetch the latest with [`Decoder::take_frame`]).
    pub frames: usize,
}

/// The streaming decoder of one device's data words.
#[derive(Debug)]
pub struct Decoder {
    cfg: DecoderConfig,
    st: WordState,
    aps: ApsState,
    ready: ApsFrame,
    ready_valid: bool,
    stats: DecoderStats,
}

impl Decoder {
    /// A decoder for `cfg`; allocates the two frame buffers (working and completed).
    #[must_use]
    pub fn new(cfg: DecoderConfig) -> Self {
        let (w, h) = cfg.aps_size();
        let n = usize::from(w) * usize::from(h);
        Self {
            cfg,
            st: WordState::new(),
            aps: ApsState {
                ignore: true,
                signal: false,
                count_x: [0; 2],
                count_y: [0; 2],
                expected_x: 0,
                expected_y: 0,
                roi_tmp: 0,
                roi_update: 0,
                roi_end: (0, 0),
                exposure_parts: 0,
                working: ApsFrame::new(n),
            },
            ready: ApsFrame::new(n),
            ready_valid: false,
            stats: DecoderStats::default(),
        }
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &DecoderConfig {
        &self.cfg
    }

    /// Counters so far.
    #[must_use]
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// The current device time, microseconds.
    #[must_use]
    pub fn time_us(&self) -> i64 {
        self.st.t
    }

    /// Data words were lost before the next bytes (a host ring overflow): the wrap words among
    /// them are unknown, so the time base is re-derived at the next timestamp word: the
    /// latest wrap that does not put it after `latest_us` (an upper bound of the device time
    /// of the next words, e.g. from the host's clock fit at their arrival; pass
    /// [`time_us`](Self::time_us) when unknown), and never back in time. Words before that
    /// timestamp word keep the last known time. libcaer has no such case: its transfers
    /// never drop data on the host.
    pub fn resync(&mut self, latest_us: i64) {
        self.st.resync_us = Some(latest_us);
    }

    /// Counts the outputs `bytes` will give, without changing the decoder.
    #[must_use]
    pub fn count(&self, bytes: &[u8]) -> Counts {
        let mut st = self.st;
        let mut c = Counts::default();
        for pair in bytes.chunks_exact(2) {
            match step(&mut st, &self.cfg, u16::from_le_bytes([pair[0], pair[1]])) {
                Action::Event(_) => c.events += 1,
                Action::Imu(_) => c.imu += 1,
                Action::Trigger(_) => c.triggers += 1,
                _ => {}
            }
        }
        c
    }

    /// Decodes `bytes` into the three output slices, in order. Stops before the first word
    /// whose output does not fit (see [`Decoded::consumed`]); with slices sized by
    /// [`count`](Self::count) everything fits. A trailing odd byte is dropped and counted.
    pub fn decode(
        &mut self,
        bytes: &[u8],
        events: &mut [Event],
        imu: &mut [ImuSample],
        triggers: &mut [Trigger],
    ) -> Decoded {
        let mut d = Decoded::default();
        let mut pos = 0;
        while pos + 1 < bytes.len() {
            let w = u16::from_le_bytes([bytes[pos], bytes[pos + 1]]);
            if d.events == events.len() || d.imu == imu.len() || d.triggers == triggers.len() {
                // Some output is full: look ahead on a copy before committing the word.
                let mut probe = self.st;
                let full = match step(&mut probe, &self.cfg, w) {
                    Action::Event(_) => d.events == events.len(),
                    Action::Imu(_) => d.imu == imu.len(),
                    Action::Trigger(_) => d.triggers == triggers.len(),
                    _ => false,
                };
                if full {
                    d.consumed = pos;
                    return d;
                }
            }
            pos += 2;
            self.stats.words += 1;
            match step(&mut self.st, &self.cfg, w) {
                Action::None => {}
                Action::Event(e) => {
                    events[d.events] = e;
                    d.events += 1;
                }
                Action::Imu(s) => {
                    imu[d.imu] = s;
                    d.imu += 1;
                }
                Action::Trigger(t) => {
                    triggers[d.triggers] = t;
                    d.triggers += 1;
                }
                Action::Aps(cmd) => {
                    if self.aps_cmd(cmd) {
                        d.frames += 1;
                    }
                }
                Action::InvalidAddress => self.stats.invalid_addresses += 1,
                Action::ImuDiscarded => self.stats.imu_discarded += 1,
                Action::TimestampReset => self.stats.timestamp_resets += 1,
            }
        }
        if pos < bytes.len() {
            self.stats.odd_bytes += 1;
            pos = bytes.len();
        }
        d.consumed = pos;
        d
    }

    /// The latest completed frame not yet taken.
    pub fn take_frame(&mut self) -> Option<&ApsFrame> {
        if self.ready_valid {
            self.ready_valid = false;
            Some(&self.ready)
        } else {
            None
        }
    }

    fn roi_update_sizes(&mut self) {
        // libcaer `apsROIUpdateSizes`.
        let (max_w, max_h) = self.cfg.aps_size();
        let a = &mut self.aps;
        let f = &mut a.working;
        let (end_x, end_y) = a.roi_end;
        f.width = end_x.wrapping_add(1).wrapping_sub(f.pos_x);
        f.height = end_y.wrapping_add(1).wrapping_sub(f.pos_y);
        if f.width == 0 || f.width > max_w {
            f.width = max_w;
        }
        if f.height == 0 || f.height > max_h {
            f.height = max_h;
        }
        if u32::from(f.pos_x) + u32::from(f.width) > u32::from(max_w) {
            f.pos_x = 0;
        }
        if u32::from(f.pos_y) + u32::from(f.height) > u32::from(max_h) {
            f.pos_y = 0;
        }
        if self.cfg.aps_invert_xy {
            a.expected_x = f.height;
            a.expected_y = f.width;
        } else {
            a.expected_x = f.width;
            a.expected_y = f.height;
        }
    }

    /// Returns whether a frame completed.
    fn aps_cmd(&mut self, cmd: ApsCmd) -> bool {
        let t = self.st.t;
        match cmd {
            ApsCmd::FrameStart { global_shutter } => {
                let (w, h) = self.cfg.aps_size();
                let a = &mut self.aps;
                a.ignore = false;
                a.signal = false;
                a.count_x = [0; 2];
                a.count_y = [0; 2];
                a.roi_tmp = 0;
                a.roi_update = 0;
                a.exposure_parts = 0;
                a.working.exposure_cycles = 0;
                a.working.global_shutter = global_shutter;
                a.working.t_start_frame_us = t;
                // Full sensor until ROI words say otherwise.
                a.working.pos_x = 0;
                a.working.pos_y = 0;
                a.roi_end = (w.saturating_sub(1), h.saturating_sub(1));
                self.roi_update_sizes();
            }
            ApsCmd::RoiHigh(b) => self.aps.roi_tmp = u16::from(b) << 8,
            ApsCmd::RoiLow(b) => {
                let v = self.aps.roi_tmp | u16::from(b);
                match self.aps.roi_update & 0x03 {
                    0 => self.aps.working.pos_x = v,
                    1 => self.aps.working.pos_y = v,
                    2 => self.aps.roi_end.0 = v,
                    _ => {
                        self.aps.roi_end.1 = v;
                        self.roi_update_sizes();
                    }
                }
                self.aps.roi_update = self.aps.roi_update.wrapping_add(1);
            }
            _ if self.aps.ignore => {}
            ApsCmd::ColumnStart { signal } => {
                self.aps.signal = signal;
                self.aps.count_y[usize::from(signal)] = 0;
            }
            ApsCmd::ColumnEnd => {
                let r = usize::from(self.aps.signal);
                self.aps.count_x[r] = self.aps.count_x[r].saturating_add(1);
            }
            ApsCmd::ExposureStart => self.aps.working.t_start_exposure_us = t,
            ApsCmd::ExposureEnd => self.aps.working.t_end_exposure_us = t,
            ApsCmd::Exposure(bits) => {
                if self.aps.exposure_parts < 3 {
                    self.aps.working.exposure_cycles |=
                        u32::from(bits) << (10 * u32::from(self.aps.exposure_parts));
                    self.aps.exposure_parts += 1;
                }
            }
            ApsCmd::Sample(data) => self.aps_sample(data),
            ApsCmd::FrameEnd => {
                let a = &mut self.aps;
                a.working.t_end_frame_us = t;
                if a.count_x[0] != a.expected_x || a.count_x[1] != a.expected_x {
                    self.stats.frames_invalid += 1;
                    return false;
                }
                if self.ready_valid {
                    self.stats.frames_overwritten += 1;
                }
                self.ready.copy_from(&self.aps.working);
                self.ready_valid = true;
                self.stats.frames += 1;
                return true;
            }
        }
        false
    }

    fn aps_sample(&mut self, data: u16) {
        let a = &mut self.aps;
        let r = usize::from(a.signal);
        if a.count_x[r] >= a.expected_x || a.count_y[r] >= a.expected_y {
            return;
        }
        let mut x = if self.cfg.aps_flip_x {
            a.expected_x - 1 - a.count_x[r]
        } else {
            a.count_x[r]
        };
        let mut y = if self.cfg.aps_flip_y {
            a.expected_y - 1 - a.count_y[r]
        } else {
            a.count_y[r]
        };
        if self.cfg.aps_invert_xy {
            std::mem::swap(&mut x, &mut y);
        }
        let i = usize::from(y) * usize::from(a.working.width) + usize::from(x);
        if let Some(px) = a.working.pixels.get_mut(i) {
            if a.signal {
                let reset = i32::from(*px);
                let signal = i32::from(data);
                let v = if reset < 384 || signal == 0 {
                    1023
                } else {
                    (reset - signal).clamp(0, 1023)
                };
                *px = (v as u16) << (16 - APS_ADC_DEPTH);
            } else {
                *px = data;
            }
        }
        a.count_y[r] += 1;
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::super::encode::Encoder;
    use super::*;

    fn ev(t: i64) -> Event {
        Event::new(t, (t % 346) as u16, ((t / 346) % 260) as u16, (t & 1) as u8)
    }

    fn decode_times(dec: &mut Decoder, bytes: &[u8]) -> Vec<i64> {
        let c = dec.count(bytes);
        let mut out = vec![Event::default(); c.events];
        let mut imu = vec![ImuSample::default(); c.imu];
        let mut tr = vec![Trigger::default(); c.triggers];
        let d = dec.decode(bytes, &mut out, &mut imu, &mut tr);
        assert_eq!(d.consumed, bytes.len());
        out.iter().map(|e| e.t).collect()
    }

    /// The stream of a ring overflow in the middle of an APS frame: events every 10 us up to
    /// 121 047 us, a frame there (end of exposure 4 ms later, ahead of the events), then events
    /// again; the bytes from the middle of the frame up to just after the timestamp word of
    /// the event at `resume_us` are lost, taking the wrap words in between with them.
    /// Returns the decoded times after the loss.
    fn after_loss(resume_us: i64, latest: impl Fn(&Decoder) -> i64) -> Vec<i64> {
        let cfg = DecoderConfig::davis346();
        let mut enc = Encoder::new();
        let mut head = Vec::new();
        enc.timestamp_reset(&mut head);
        for t in (100_007..=121_047).step_by(10) {
            enc.event(&mut head, &ev(t));
        }
        let pixels = vec![512u16; 346 * 260];
        enc.frame(&mut head, 121_047, 4000, 4000 * 30, 346, 260, &pixels);
        let mut tail = Vec::new();
        let mut cut = None;
        for t in (121_057..=resume_us + 5000).step_by(10) {
            if t == resume_us {
                // Lost up to and with this event's timestamp word: its row and column words
                // come first after the gap.
                cut = Some(tail.len() + 2);
            }
            enc.event(&mut tail, &ev(t));
        }
        let mid = (head.len() * 3 / 4) & !1;
        let mut dec = Decoder::new(cfg);
        let before = decode_times(&mut dec, &head[..mid]);
        assert_eq!(*before.last().unwrap(), 121_047);
        assert_eq!(dec.time_us(), 125_047, "stopped after the end of exposure");
        let latest_us = latest(&dec);
        dec.resync(latest_us);
        let after = decode_times(&mut dec, &tail[cut.unwrap()..]);
        let mut all = before.clone();
        all.extend_from_slice(&after);
        assert!(
            all.windows(2).all(|w| w[0] <= w[1]),
            "time order after the loss: {:?}",
            &after[..4]
        );
        after
    }

    #[test]
    fn a_loss_over_one_wrap_never_goes_back_in_time() {
        // 139 997 us is 107 229 us on the pre-gap wrap base: behind the last time, so one
        // wrap was lost, even without a time estimate.
        let after = after_loss(139_997, Decoder::time_us);
        // The first event came before any timestamp word: the last known time.
        assert_eq!(after[0], 125_047);
        let expected: Vec<i64> = (140_007..=144_997).step_by(10).collect();
        assert_eq!(after[1..], expected[..]);
    }

    #[test]
    fn a_loss_over_several_wraps_is_placed_by_the_latest_time() {
        // Three wraps lost (131 072, 163 840, 196 608): 200 007 us would decode as 101 703 us.
        // Any bound less than one wrap above the true time places it exactly.
        for latest_us in [200_007, 210_000, 232_000] {
            let after = after_loss(199_997, |_| latest_us);
            assert_eq!(after[0], 125_047);
            let expected: Vec<i64> = (200_007..=204_997).step_by(10).collect();
            assert_eq!(after[1..], expected[..], "latest {latest_us}");
        }
        // A bound below the true time gives a wrap less; without one the times still never
        // go back (one wrap, the least possible).
        assert_eq!(after_loss(199_997, |_| 199_000)[1], 200_007 - TS_WRAP_ADD);
        let after = after_loss(199_997, Decoder::time_us);
        assert_eq!(after[1], 200_007 - 2 * TS_WRAP_ADD);
    }

    #[test]
    fn without_a_loss_the_stream_decodes_as_before() {
        let mut enc = Encoder::new();
        let mut bytes = Vec::new();
        enc.timestamp_reset(&mut bytes);
        let times: Vec<i64> = (0..200_000).step_by(997).collect();
        for &t in &times {
            enc.event(&mut bytes, &ev(t));
        }
        let mut dec = Decoder::new(DecoderConfig::davis346());
        assert_eq!(decode_times(&mut dec, &bytes), times);
    }
}
