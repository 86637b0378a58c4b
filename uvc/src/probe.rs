//! The video probe and commit control (`VS_PROBE_CONTROL` / `VS_COMMIT_CONTROL`): the
//! structure host and device exchange to agree on format, frame, interval and payload size.
//!
//! Three lengths exist: 26 bytes (UVC 1.0), 34 (1.1) and 48 (1.5, adding the H.264 fields).
//! Probe is `SET_CUR(PROBE)` then `GET_CUR(PROBE)`; commit is `SET_CUR(COMMIT)` with what the
//! device answered.

/// Class-specific request codes (UVC A.8).
pub mod request {
    /// `SET_CUR`.
    pub const SET_CUR: u8 = 0x01;
    /// `GET_CUR`.
    pub const GET_CUR: u8 = 0x81;
    /// `GET_MIN`.
    pub const GET_MIN: u8 = 0x82;
    /// `GET_MAX`.
    pub const GET_MAX: u8 = 0x83;
    /// `GET_RES`.
    pub const GET_RES: u8 = 0x84;
    /// `GET_LEN`.
    pub const GET_LEN: u8 = 0x85;
    /// `GET_INFO`.
    pub const GET_INFO: u8 = 0x86;
    /// `GET_DEF`.
    pub const GET_DEF: u8 = 0x87;
}

/// `bmRequestType` of a class request to an interface, host to device.
pub const REQUEST_TYPE_CLASS_OUT: u8 = 0x21;
/// `bmRequestType` of a class request to an interface, device to host.
pub const REQUEST_TYPE_CLASS_IN: u8 = 0xA1;
/// VS control selector `VS_PROBE_CONTROL`.
pub const VS_PROBE_CONTROL: u8 = 0x01;
/// VS control selector `VS_COMMIT_CONTROL`.
pub const VS_COMMIT_CONTROL: u8 = 0x02;

/// Length of the control for a `bcdUVC` version: 26 (1.0), 34 (1.1), 48 (1.5 and later).
#[must_use]
pub const fn control_len(uvc_version: u16) -> usize {
    if uvc_version < 0x0110 {
        26
    } else if uvc_version < 0x0150 {
        34
    } else {
        48
    }
}

/// The probe / commit control, every field of the 48-byte UVC 1.5 layout (shorter layouts
/// leave the later fields zero).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StreamControl {
    /// `bmHint` (bit 0: keep `dwFrameInterval`).
    pub hint: u16,
    /// `bFormatIndex`.
    pub format_index: u8,
    /// `bFrameIndex`.
    pub frame_index: u8,
    /// `dwFrameInterval`, 100 ns units.
    pub frame_interval: u32,
    /// `wKeyFrameRate`.
    pub key_frame_rate: u16,
    /// `wPFrameRate`.
    pub p_frame_rate: u16,
    /// `wCompQuality`.
    pub comp_quality: u16,
    /// `wCompWindowSize`.
    pub comp_window_size: u16,
    /// `wDelay`, ms.
    pub delay_ms: u16,
    /// `dwMaxVideoFrameSize`, bytes.
    pub max_video_frame_size: u32,
    /// `dwMaxPayloadTransferSize`, bytes (one bulk transfer = one payload).
    pub max_payload_transfer_size: u32,
    /// `dwClockFrequency`, Hz (1.1+): the unit of PTS and SCR.
    pub clock_frequency_hz: u32,
    /// `bmFramingInfo` (1.1+): bit 0 FID required, bit 1 EOF may be present.
    pub framing_info: u8,
    /// `bPreferredVersion` (1.1+).
    pub preferred_version: u8,
    /// `bMinVersion` (1.1+).
    pub min_version: u8,
    /// `bMaxVersion` (1.1+).
    pub max_version: u8,
    /// `bUsage` (1.5).
    pub usage: u8,
    /// `bBitDepthLuma` (1.5).
    pub bit_depth_luma: u8,
    /// `bmSettings` (1.5).
    pub settings: u8,
    /// `bMaxNumberOfRefFramesPlus1` (1.5).
    pub max_ref_frames_plus1: u8,
    /// `bmRateControlModes` (1.5).
    pub rate_control_modes: u16,
    /// `bmLayoutPerStream` (1.5).
    pub layout_per_stream: u64,
}

/// A probe control shorter than 26 bytes (or not one of 26, 34, 48 bytes when writing).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a probe/commit control of {0} bytes is not 26, 34 or 48 bytes long")]
pub struct ControlLenError(pub usize);

impl StreamControl {
    /// Writes the first `out.len()` bytes of the layout (26, 34 or 48).
    ///
    /// # Errors
    /// [`ControlLenError`] for any other length.
    pub fn write(&self, out: &mut [u8]) -> Result<(), ControlLenError> {
        let n = out.len();
        if !matches!(n, 26 | 34 | 48) {
            return Err(ControlLenError(n));
        }
        out[0..2].copy_from_slice(&self.hint.to_le_bytes());
        out[2] = self.format_index;
        out[3] = self.frame_index;
        out[4..8].copy_from_slice(&self.frame_interval.to_le_bytes());
        out[8..10].copy_from_slice(&self.key_frame_rate.to_le_bytes());
        out[10..12].copy_from_slice(&self.p_frame_rate.to_le_bytes());
        out[12..14].copy_from_slice(&self.comp_quality.to_le_bytes());
        out[14..16].copy_from_slice(&self.comp_window_size.to_le_bytes());
        out[16..18].copy_from_slice(&self.delay_ms.to_le_bytes());
        out[18..22].copy_from_slice(&self.max_video_frame_size.to_le_bytes());
        out[22..26].copy_from_slice(&self.max_payload_transfer_size.to_le_bytes());
        if n >= 34 {
            out[26..30].copy_from_slice(&self.clock_frequency_hz.to_le_bytes());
            out[30] = self.framing_info;
            out[31] = self.preferred_version;
            out[32] = self.min_version;
            out[33] = self.max_version;
        }
        if n >= 48 {
            out[34] = self.usage;
            out[35] = self.bit_depth_luma;
            out[36] = self.settings;
            out[37] = self.max_ref_frames_plus1;
            out[38..40].copy_from_slice(&self.rate_control_modes.to_le_bytes());
            out[40..48].copy_from_slice(&self.layout_per_stream.to_le_bytes());
        }
        Ok(())
    }

    /// Reads a control of 26 bytes or more; fields beyond the data stay zero.
    ///
    /// # Errors
    /// [`ControlLenError`] below 26 bytes.
    pub fn read(b: &[u8]) -> Result<Self, ControlLenError> {
        let n = b.len();
        if n < 26 {
            return Err(ControlLenError(n));
        }
        let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]);
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let mut c = StreamControl {
            hint: u16_at(0),
            format_index: b[2],
            frame_index: b[3],
            frame_interval: u32_at(4),
            key_frame_rate: u16_at(8),
            p_frame_rate: u16_at(10),
            comp_quality: u16_at(12),
            comp_window_size: u16_at(14),
            delay_ms: u16_at(16),
            max_video_frame_size: u32_at(18),
            max_payload_transfer_size: u32_at(22),
            ..StreamControl::default()
        };
        if n >= 34 {
            c.clock_frequency_hz = u32_at(26);
            c.framing_info = b[30];
            c.preferred_version = b[31];
            c.min_version = b[32];
            c.max_version = b[33];
        }
        if n >= 48 {
            c.usage = b[34];
            c.bit_depth_luma = b[35];
            c.settings = b[36];
            c.max_ref_frames_plus1 = b[37];
            c.rate_control_modes = u16_at(38);
            let mut l = [0u8; 8];
            l.copy_from_slice(&b[40..48]);
            c.layout_per_stream = u64::from_le_bytes(l);
        }
        Ok(c)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests panic on unexpected errors")]
mod tests {
    use super::*;

    fn sample() -> StreamControl {
        StreamControl {
            hint: 1,
            format_index: 2,
            frame_index: 3,
            frame_interval: 333_667,
            key_frame_rate: 4,
            p_frame_rate: 5,
            comp_quality: 6,
            comp_window_size: 7,
            delay_ms: 8,
            max_video_frame_size: 3840 * 1920 * 2,
            max_payload_transfer_size: 512 * 1024,
            clock_frequency_hz: 48_000_000,
            framing_info: 3,
            preferred_version: 1,
            min_version: 1,
            max_version: 2,
            usage: 9,
            bit_depth_luma: 8,
            settings: 10,
            max_ref_frames_plus1: 11,
            rate_control_modes: 0x1234,
            layout_per_stream: 0x0102_0304_0506_0708,
        }
    }

    #[test]
    fn lengths_follow_the_uvc_version() {
        assert_eq!(control_len(0x0100), 26);
        assert_eq!(control_len(0x0110), 34);
        assert_eq!(control_len(0x0150), 48);
    }

    #[test]
    fn the_48_byte_layout_round_trips_at_the_documented_offsets() {
        let c = sample();
        let mut b = [0u8; 48];
        c.write(&mut b).unwrap();
        assert_eq!(b[2], 2, "bFormatIndex at 2");
        assert_eq!(b[3], 3, "bFrameIndex at 3");
        assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), 333_667);
        assert_eq!(
            u32::from_le_bytes(b[18..22].try_into().unwrap()),
            3840 * 1920 * 2
        );
        assert_eq!(
            u32::from_le_bytes(b[22..26].try_into().unwrap()),
            512 * 1024
        );
        assert_eq!(
            u32::from_le_bytes(b[26..30].try_into().unwrap()),
            48_000_000
        );
        assert_eq!(b[30], 3, "bmFramingInfo at 30");
        assert_eq!(&b[31..34], &[1, 1, 2]);
        assert_eq!(StreamControl::read(&b).unwrap(), c);
    }

    #[test]
    fn shorter_layouts_keep_only_their_fields() {
        let c = sample();
        let mut b26 = [0u8; 26];
        c.write(&mut b26).unwrap();
        let r = StreamControl::read(&b26).unwrap();
        assert_eq!(r.max_payload_transfer_size, c.max_payload_transfer_size);
        assert_eq!(r.clock_frequency_hz, 0);
        let mut b34 = [0u8; 34];
        c.write(&mut b34).unwrap();
        let r = StreamControl::read(&b34).unwrap();
        assert_eq!(r.max_version, 2);
        assert_eq!(r.usage, 0);
        assert_eq!(r.layout_per_stream, 0);
    }

    #[test]
    fn bad_lengths_are_errors() {
        assert_eq!(StreamControl::read(&[0; 25]), Err(ControlLenError(25)));
        assert_eq!(sample().write(&mut [0; 30]), Err(ControlLenError(30)));
    }
}
