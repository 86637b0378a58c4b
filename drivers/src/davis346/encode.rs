//! The inverse of [`decode`](super::decode): writes DAVIS data words. Used by the emulator
//! and by round-trip tests; pure, appends to a byte vector.

use panoptes_proto::Event;

use super::decode::TS_WRAP_ADD;

/// Raw IMU readings as the device sends them, with the full-scale codes of the sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImuRaw {
    /// Accelerometer x, y, z, LSB.
    pub accel: [i16; 3],
    /// Temperature, LSB.
    pub temp: i16,
    /// Gyroscope x, y, z, LSB.
    pub gyro: [i16; 3],
    /// Accelerometer full-scale code `0..=3`.
    pub accel_scale: u8,
    /// Gyroscope full-scale code `0..=3`.
    pub gyro_scale: u8,
}

/// Trigger kinds of the external input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TriggerKind {
    /// Falling edge (special 2).
    Falling,
    /// Rising edge (special 3).
    Rising,
    /// Pulse (special 4).
    Pulse,
    /// Generator falling edge (special 16).
    GeneratorFalling,
    /// Generator rising edge (special 17).
    GeneratorRising,
}

/// Stateful word writer: keeps the wrap base and the last row so it emits timestamp, wrap and
/// row words only when they change.
#[derive(Debug, Clone, Default)]
pub struct Encoder {
    wrap_add: i64,
    t: Option<i64>,
    last_y: Option<u16>,
}

fn push(out: &mut Vec<u8>, w: u16) {
    out.extend_from_slice(&w.to_le_bytes());
}

fn special(out: &mut Vec<u8>, code: u16) {
    push(out, code & 0x0FFF);
}

impl Encoder {
    /// A writer at device time 0 (as after a timestamp reset).
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves the device time to `t_us` (not before the current time, which is kept then):
    /// wrap words (each at most 4095 wraps), then a timestamp word.
    pub fn time(&mut self, out: &mut Vec<u8>, t_us: i64) {
        let t_us = t_us.max(self.t.unwrap_or(0)).max(self.wrap_add);
        if self.t == Some(t_us) {
            return;
        }
        let mut wraps = (t_us - self.wrap_add) / TS_WRAP_ADD;
        while wraps > 0 {
            let k = wraps.min(0x0FFF);
            push(out, 0x7000 | k as u16);
            self.wrap_add += k * TS_WRAP_ADD;
            wraps -= k;
        }
        push(out, 0x8000 | (t_us - self.wrap_add) as u16);
        self.t = Some(t_us);
    }

    /// A timestamp reset (special 1): device time back to 0.
    pub fn timestamp_reset(&mut self, out: &mut Vec<u8>) {
        special(out, 1);
        self.wrap_add = 0;
        self.t = Some(0);
    }

    /// One polarity event at its time (row word if the row changed, then column + polarity).
    pub fn event(&mut self, out: &mut Vec<u8>, e: &Event) {
        self.time(out, e.t);
        if self.last_y != Some(e.y) {
            push(out, 0x1000 | (e.y & 0x0FFF));
            self.last_y = Some(e.y);
        }
        let code = if e.p != 0 { 0x3000 } else { 0x2000 };
        push(out, code | (e.x & 0x0FFF));
    }

    /// One IMU sample at `t_us`: IMU start, scales/type, 14 data bytes, IMU end.
    pub fn imu(&mut self, out: &mut Vec<u8>, t_us: i64, s: &ImuRaw) {
        self.time(out, t_us);
        special(out, 5);
        // Type bits: accel 0x04, gyro 0x02, temp 0x01 (all three), in bits 7..5.
        let header =
            (0x07 << 5) | (u16::from(s.accel_scale & 3) << 2) | u16::from(s.gyro_scale & 3);
        push(out, 0x5000 | (3 << 8) | header);
        let values = [
            s.accel[0], s.accel[1], s.accel[2], s.temp, s.gyro[0], s.gyro[1], s.gyro[2],
        ];
        for v in values {
            for b in v.to_be_bytes() {
                push(out, 0x5000 | u16::from(b));
            }
        }
        special(out, 7);
    }

    /// One external-input trigger at `t_us`.
    pub fn trigger(&mut self, out: &mut Vec<u8>, t_us: i64, kind: TriggerKind) {
        self.time(out, t_us);
        special(
            out,
            match kind {
                TriggerKind::Falling => 2,
                TriggerKind::Rising => 3,
                TriggerKind::Pulse => 4,
                TriggerKind::GeneratorFalling => 16,
                TriggerKind::GeneratorRising => 17,
            },
        );
    }

    /// One full-sensor global-shutter APS frame of `width x height` 10-bit `pixels`
    /// (row-major): frame start at `t_start_us`, ROI words, exposure start, reset reads
    /// (1023), exposure end at `t_start_us + exposure_us`, signal reads `1023 - pixel` so CDS
    /// gives back `pixel` exactly, exposure cycles, frame end one microsecond later.
    #[allow(clippy::too_many_arguments)]
    pub fn frame(
        &mut self,
        out: &mut Vec<u8>,
        t_start_us: i64,
        exposure_us: i64,
        exposure_cycles: u32,
        width: u16,
        height: u16,
        pixels: &[u16],
    ) {
        self.time(out, t_start_us);
        special(out, 8);
        for v in [0u16, 0, width.saturating_sub(1), height.saturating_sub(1)] {
            let [hi, lo] = v.to_be_bytes();
            push(out, 0x5000 | (1 << 8) | u16::from(hi));
            push(out, 0x5000 | (2 << 8) | u16::from(lo));
        }
        special(out, 14);
        for signal in [false, true] {
            if signal {
                self.time(out, t_start_us + exposure_us);
                special(out, 15);
            }
            for x in 0..usize::from(width) {
                special(out, if signal { 12 } else { 11 });
                for y in 0..usize::from(height) {
                    let p = pixels
                        .get(y * usize::from(width) + x)
                        .copied()
                        .unwrap_or(0)
                        .min(1023);
                    push(out, 0x4000 | if signal { 1023 - p } else { 1023 });
                }
                special(out, 13);
            }
        }
        for part in 0..3 {
            push(
                out,
                0x6000 | ((exposure_cycles >> (10 * part)) & 0x3FF) as u16,
            );
        }
        self.time(out, t_start_us + exposure_us + 1);
        special(out, 10);
    }
}
