//! Payload headers and frame assembly.
//!
//! Every payload (one bulk transfer, or one isochronous packet) starts with a header: byte 0
//! its length, byte 1 the bit field `FID` (bit 0), `EOF` (1), `PTS` (2, four bytes follow),
//! `SCR` (3, six bytes follow), `STI` (5), `ERR` (6), `EOH` (7). [`FrameAssembler`] appends
//! payload data to one reusable frame buffer and completes a frame on `EOF` or when `FID`
//! toggles (cameras that never send `EOF`). A frame any of whose payloads had `ERR` set, a
//! malformed header, or more data than the buffer holds is dropped and counted, never handed
//! out. Nothing allocates after construction.

/// Header bits of byte 1.
pub mod bits {
    /// Frame identifier: toggles at each new frame.
    pub const FID: u8 = 1 << 0;
    /// End of frame.
    pub const EOF: u8 = 1 << 1;
    /// A presentation time stamp follows (4 bytes).
    pub const PTS: u8 = 1 << 2;
    /// A source clock reference follows (6 bytes).
    pub const SCR: u8 = 1 << 3;
    /// Still image.
    pub const STI: u8 = 1 << 5;
    /// Error in this payload.
    pub const ERR: u8 = 1 << 6;
    /// End of header.
    pub const EOH: u8 = 1 << 7;
}

/// A source clock reference: the device clock and the USB start-of-frame counter when the
/// payload left the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Scr {
    /// Source time clock, device clock ticks (`dwClockFrequency`).
    pub stc: u32,
    /// 11-bit USB SOF counter.
    pub sof: u16,
}

/// A parsed payload header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PayloadHeader {
    /// `bHeaderLength`: where the data starts.
    pub len: u8,
    /// The raw bit field.
    pub flags: u8,
    /// Presentation time stamp, device clock ticks.
    pub pts: Option<u32>,
    /// Source clock reference.
    pub scr: Option<Scr>,
}

impl PayloadHeader {
    /// The frame identifier bit.
    #[must_use]
    pub const fn fid(&self) -> bool {
        self.flags & bits::FID != 0
    }
    /// End of frame.
    #[must_use]
    pub const fn eof(&self) -> bool {
        self.flags & bits::EOF != 0
    }
    /// Error bit.
    #[must_use]
    pub const fn err(&self) -> bool {
        self.flags & bits::ERR != 0
    }

    /// Parses the header at the start of `payload`.
    ///
    /// # Errors
    /// [`HeaderError`] when the header does not fit or is shorter than its flags need.
    pub fn parse(payload: &[u8]) -> Result<Self, HeaderError> {
        if payload.len() < 2 {
            return Err(HeaderError::Truncated(payload.len()));
        }
        let len = payload[0];
        let flags = payload[1];
        let need = 2
            + if flags & bits::PTS != 0 { 4 } else { 0 }
            + if flags & bits::SCR != 0 { 6 } else { 0 };
        if usize::from(len) < need || usize::from(len) > payload.len() {
            return Err(HeaderError::BadLength {
                len,
                flags,
                available: payload.len(),
            });
        }
        let mut at = 2;
        let pts = (flags & bits::PTS != 0).then(|| {
            let v = u32::from_le_bytes([payload[2], payload[3], payload[4], payload[5]]);
            at = 6;
            v
        });
        let scr = (flags & bits::SCR != 0).then(|| Scr {
            stc: u32::from_le_bytes([
                payload[at],
                payload[at + 1],
                payload[at + 2],
                payload[at + 3],
            ]),
            sof: u16::from_le_bytes([payload[at + 4], payload[at + 5]]) & 0x7FF,
        });
        Ok(PayloadHeader {
            len,
            flags,
            pts,
            scr,
        })
    }

    /// Writes a header of `FID`, optional `EOF`/`ERR` bits, PTS and SCR into `out`; returns its
    /// length (2, 6, 8 or 12).
    ///
    /// # Panics
    /// If `out` is shorter than 12 bytes.
    pub fn write(out: &mut [u8], flags: u8, pts: Option<u32>, scr: Option<Scr>) -> usize {
        let mut f = flags | bits::EOH;
        f &= !(bits::PTS | bits::SCR);
        let mut at = 2;
        if let Some(p) = pts {
            f |= bits::PTS;
            out[at..at + 4].copy_from_slice(&p.to_le_bytes());
            at += 4;
        }
        if let Some(s) = scr {
            f |= bits::SCR;
            out[at..at + 4].copy_from_slice(&s.stc.to_le_bytes());
            out[at + 4..at + 6].copy_from_slice(&(s.sof & 0x7FF).to_le_bytes());
            at += 6;
        }
        out[0] = at as u8;
        out[1] = f;
        at
    }
}

/// A payload header that cannot be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum HeaderError {
    /// Fewer than two bytes.
    #[error("payload of {0} bytes has no header")]
    Truncated(usize),
    /// `bHeaderLength` is shorter than the flags need or longer than the payload.
    #[error("header length {len} does not fit flags {flags:#04x} in a {available}-byte payload")]
    BadLength {
        /// `bHeaderLength`.
        len: u8,
        /// The flags.
        flags: u8,
        /// Bytes in the payload.
        available: usize,
    },
}

/// Why a frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    /// A payload had `ERR` set.
    ErrorBit,
    /// A payload header could not be read.
    BadHeader,
    /// The frame outgrew the frame buffer.
    TooLarge,
    /// Payloads were lost on the host (a full transfer ring).
    Lost,
}

/// Counters of a [`FrameAssembler`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AssemblerStats {
    /// Payloads seen (including empty transfers).
    pub payloads: u64,
    /// Zero-length transfers (ignored).
    pub empty_payloads: u64,
    /// Payloads carrying only a header.
    pub header_only_payloads: u64,
    /// Payloads with `ERR` set.
    pub error_payloads: u64,
    /// Payloads whose header could not be read.
    pub bad_headers: u64,
    /// Frames handed out.
    pub frames: u64,
    /// Frames dropped (any [`DropReason`]).
    pub dropped_frames: u64,
    /// Of those, dropped for outgrowing the buffer.
    pub oversized_frames: u64,
    /// Frames completed by a `FID` toggle rather than `EOF`.
    pub frames_ended_by_fid: u64,
    /// Payload data bytes appended.
    pub bytes: u64,
}

/// A completed frame, borrowed from the assembler until the next [`FrameAssembler::push`].
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// The frame's bytes (for MJPEG one JPEG, for H.264 one access unit).
    pub data: &'a [u8],
    /// The PTS of its first payload that had one.
    pub pts: Option<u32>,
    /// The last SCR seen in it.
    pub scr: Option<Scr>,
    /// Its FID bit.
    pub fid: bool,
    /// Whether it ended with `EOF` (else by a `FID` toggle).
    pub ended_by_eof: bool,
    /// Frames dropped between the previous handed-out frame and this one.
    pub dropped_before: u64,
}

/// Assembles payloads into frames in one reusable buffer.
#[derive(Debug)]
pub struct FrameAssembler {
    buf: Vec<u8>,
    len: usize,
    capacity: usize,
    /// FID of the frame in progress, `None` before the first payload or after a completed frame.
    fid: Option<bool>,
    /// FID of the last completed (or dropped) frame: payloads still carrying it after `EOF`
    /// are stragglers of that frame.
    done_fid: Option<bool>,
    pts: Option<u32>,
    scr: Option<Scr>,
    error: Option<DropReason>,
    /// Whether the frame in progress has seen any payload.
    started: bool,
    dropped_since_last: u64,
    stats: AssemblerStats,
    last_drop: Option<DropReason>,
    /// Data was lost before the next payload: whatever frame that payload belongs to (the one
    /// in progress, or a new one after a FID toggle) is incomplete.
    poison_next: Option<DropReason>,
}

impl FrameAssembler {
    /// An assembler for frames of at most `max_frame_bytes` (the buffer is allocated here).
    #[must_use]
    pub fn new(max_frame_bytes: usize) -> Self {
        FrameAssembler {
            buf: vec![0; max_frame_bytes],
            len: 0,
            capacity: max_frame_bytes,
            fid: None,
            done_fid: None,
            pts: None,
            scr: None,
            error: None,
            started: false,
            dropped_since_last: 0,
            stats: AssemblerStats::default(),
            last_drop: None,
            poison_next: None,
        }
    }

    /// Counters so far.
    #[must_use]
    pub fn stats(&self) -> AssemblerStats {
        self.stats
    }

    /// Why the last dropped frame was dropped.
    #[must_use]
    pub fn last_drop(&self) -> Option<DropReason> {
        self.last_drop
    }

    /// The largest frame the buffer holds.
    #[must_use]
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    fn reset(&mut self) {
        self.len = 0;
        self.fid = None;
        self.pts = None;
        self.scr = None;
        self.error = None;
        self.started = false;
    }

    /// Ends the frame in progress: hands it to `on_frame` or counts it dropped.
    fn finish(&mut self, by_eof: bool, on_frame: &mut impl FnMut(Frame<'_>)) {
        if !self.started {
            return;
        }
        self.done_fid = self.fid;
        if let Some(reason) = self.error {
            self.stats.dropped_frames += 1;
            if reason == DropReason::TooLarge {
                self.stats.oversized_frames += 1;
            }
            self.dropped_since_last += 1;
            self.last_drop = Some(reason);
        } else if self.len > 0 {
            self.stats.frames += 1;
            if !by_eof {
                self.stats.frames_ended_by_fid += 1;
            }
            on_frame(Frame {
                data: &self.buf[..self.len],
                pts: self.pts,
                scr: self.scr,
                fid: self.fid.unwrap_or(false),
                ended_by_eof: by_eof,
                dropped_before: self.dropped_since_last,
            });
            self.dropped_since_last = 0;
        }
        self.reset();
    }

    /// Records that payloads were lost before the next one (the host's transfer ring
    /// overflowed): the frame in progress, or the next one if none is, is dropped.
    pub fn mark_lost(&mut self) {
        self.poison(DropReason::Lost);
    }

    /// Data was lost here: the frame in progress is incomplete, and so is the frame the next
    /// payload belongs to (the lost data may have held the end of one and the start of the
    /// next).
    fn poison(&mut self, reason: DropReason) {
        if self.started {
            self.error.get_or_insert(reason);
        }
        self.poison_next = Some(reason);
    }

    /// Takes one payload (one bulk transfer or iso packet); calls `on_frame` for each frame it
    /// completes (at most two: the previous one ended by a `FID` toggle, and this one if it
    /// also carries `EOF`).
    pub fn push(&mut self, payload: &[u8], mut on_frame: impl FnMut(Frame<'_>)) {
        self.stats.payloads += 1;
        if payload.is_empty() {
            self.stats.empty_payloads += 1;
            return;
        }
        let header = match PayloadHeader::parse(payload) {
            Ok(h) => h,
            Err(_) => {
                self.stats.bad_headers += 1;
                // The data of this payload is lost, and its FID unknown: it may have ended the
                // frame in progress or started the next one.
                self.poison(DropReason::BadHeader);
                return;
            }
        };
        let fid = header.fid();
        if self.started && self.fid.is_some_and(|f| f != fid) {
            self.finish(false, &mut on_frame);
        }
        if !self.started
            && self.done_fid == Some(fid)
            && !header.err()
            && self.poison_next.is_none()
        {
            // A straggler of a frame already completed by EOF (a header-only payload some
            // cameras send after EOF): ignore it rather than start a frame with the old FID.
            if payload.len() == usize::from(header.len) {
                self.stats.header_only_payloads += 1;
                return;
            }
        }
        self.started = true;
        self.fid = Some(fid);
        if let Some(reason) = self.poison_next.take() {
            self.error.get_or_insert(reason);
        }
        if header.err() {
            self.stats.error_payloads += 1;
            self.error.get_or_insert(DropReason::ErrorBit);
        }
        if self.pts.is_none() {
            self.pts = header.pts;
        }
        if header.scr.is_some() {
            self.scr = header.scr;
        }
        let data = &payload[usize::from(header.len)..];
        if data.is_empty() {
            self.stats.header_only_payloads += 1;
        } else if self.error.is_none() {
            if self.len + data.len() > self.capacity {
                self.error = Some(DropReason::TooLarge);
            } else {
                self.buf[self.len..self.len + data.len()].copy_from_slice(data);
                self.len += data.len();
                self.stats.bytes += data.len() as u64;
            }
        }
        if header.eof() {
            self.finish(true, &mut on_frame);
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests panic on unexpected errors")]
mod tests {
    use super::*;

    fn payload(flags: u8, pts: Option<u32>, data: &[u8]) -> Vec<u8> {
        let mut p = vec![0u8; 12 + data.len()];
        let n = PayloadHeader::write(&mut p, flags, pts, Some(Scr { stc: 7, sof: 0x7FF }));
        p.truncate(n);
        p.extend_from_slice(data);
        p
    }

    fn run(a: &mut FrameAssembler, payloads: &[Vec<u8>]) -> Vec<(Vec<u8>, Option<u32>, bool, u64)> {
        let mut out = Vec::new();
        for p in payloads {
            a.push(p, |f| {
                out.push((f.data.to_vec(), f.pts, f.ended_by_eof, f.dropped_before))
            });
        }
        out
    }

    #[test]
    fn header_fields_round_trip() {
        let p = payload(bits::FID | bits::EOF, Some(0xDEAD_BEEF), b"xy");
        let h = PayloadHeader::parse(&p).unwrap();
        assert_eq!(h.len, 12);
        assert!(h.fid() && h.eof() && !h.err());
        assert_eq!(h.flags & bits::EOH, bits::EOH);
        assert_eq!(h.pts, Some(0xDEAD_BEEF));
        assert_eq!(h.scr, Some(Scr { stc: 7, sof: 0x7FF }));
        let mut short = [0u8; 12];
        assert_eq!(PayloadHeader::write(&mut short, 0, None, None), 2);
        assert_eq!(PayloadHeader::write(&mut short, 0, Some(1), None), 6);
    }

    #[test]
    fn malformed_headers_are_rejected() {
        assert_eq!(PayloadHeader::parse(&[2]), Err(HeaderError::Truncated(1)));
        // PTS flagged but a 2-byte header.
        assert!(matches!(
            PayloadHeader::parse(&[2, bits::EOH | bits::PTS, 0, 0, 0, 0]),
            Err(HeaderError::BadLength { .. })
        ));
        // Header longer than the payload.
        assert!(matches!(
            PayloadHeader::parse(&[12, bits::EOH, 0]),
            Err(HeaderError::BadLength { .. })
        ));
    }

    #[test]
    fn frames_end_on_eof_and_keep_the_first_pts() {
        let mut a = FrameAssembler::new(64);
        let frames = run(
            &mut a,
            &[
                payload(0, Some(10), b"ab"),
                payload(0, Some(11), b"cd"),
                payload(bits::EOF, Some(12), b"e"),
                payload(bits::FID, Some(20), b"fg"),
                payload(bits::FID | bits::EOF, Some(20), b""),
            ],
        );
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[0], (b"abcde".to_vec(), Some(10), true, 0));
        assert_eq!(frames[1], (b"fg".to_vec(), Some(20), true, 0));
        assert_eq!(a.stats().frames, 2);
        assert_eq!(a.stats().bytes, 7);
    }

    #[test]
    fn a_fid_toggle_ends_a_frame_without_eof() {
        let mut a = FrameAssembler::new(64);
        let frames = run(
            &mut a,
            &[
                payload(0, None, b"one"),
                payload(bits::FID, None, b"two"),
                payload(0, None, b"three"),
            ],
        );
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[0].0, b"one");
        assert!(!frames[0].2);
        assert_eq!(frames[1].0, b"two");
        assert_eq!(a.stats().frames_ended_by_fid, 2);
    }

    #[test]
    fn a_single_payload_frame_after_a_toggle_completes_both() {
        let mut a = FrameAssembler::new(64);
        let frames = run(
            &mut a,
            &[
                payload(0, None, b"a"),
                payload(bits::FID | bits::EOF, None, b"b"),
            ],
        );
        assert_eq!(
            frames.iter().map(|f| f.0.clone()).collect::<Vec<_>>(),
            [b"a".to_vec(), b"b".to_vec()]
        );
    }

    #[test]
    fn error_frames_are_dropped_and_counted_never_handed_out() {
        let mut a = FrameAssembler::new(64);
        let frames = run(
            &mut a,
            &[
                payload(0, None, b"good"),
                payload(bits::EOF, None, b"1"),
                payload(bits::FID, None, b"bad"),
                payload(bits::FID | bits::ERR, None, b"xx"),
                payload(bits::FID | bits::EOF, None, b"z"),
                payload(0, None, b"next"),
                payload(bits::EOF, None, b"!"),
            ],
        );
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[0], (b"good1".to_vec(), None, true, 0));
        assert_eq!(frames[1], (b"next!".to_vec(), None, true, 1));
        let s = a.stats();
        assert_eq!((s.frames, s.dropped_frames, s.error_payloads), (2, 1, 1));
        assert_eq!(a.last_drop(), Some(DropReason::ErrorBit));
    }

    #[test]
    fn short_and_empty_payloads_are_handled() {
        let mut a = FrameAssembler::new(64);
        let frames = run(
            &mut a,
            &[
                payload(0, None, b"a"),
                Vec::new(),
                payload(0, None, b""),
                payload(0, None, b"bc"),
                payload(bits::EOF, None, b""),
                // Header-only straggler after EOF with the old FID.
                payload(0, None, b""),
                payload(bits::FID, None, b"d"),
                payload(bits::FID | bits::EOF, None, b"e"),
            ],
        );
        assert_eq!(frames.len(), 2);
        assert_eq!(frames[0].0, b"abc");
        assert_eq!(frames[1].0, b"de");
        assert_eq!(a.stats().empty_payloads, 1);
        assert_eq!(a.stats().dropped_frames, 0);
    }

    #[test]
    fn lost_payloads_drop_both_frames_around_the_gap() {
        let mut a = FrameAssembler::new(64);
        let mut out = Vec::new();
        for p in [payload(0, None, b"a1"), payload(0, None, b"a2")] {
            a.push(&p, |f| out.push(f.data.to_vec()));
        }
        // Lost: the end of frame A (with EOF) and the start of frame B.
        a.mark_lost();
        for p in [
            payload(bits::FID, None, b"b3"),
            payload(bits::FID | bits::EOF, None, b"b4"),
            payload(0, None, b"c1"),
            payload(bits::EOF, None, b"c2"),
        ] {
            a.push(&p, |f| out.push(f.data.to_vec()));
        }
        assert_eq!(out, [b"c1c2".to_vec()]);
        assert_eq!(a.stats().dropped_frames, 2);
        // Lost right after a completed frame: only the next one is incomplete.
        a.mark_lost();
        for p in [
            payload(bits::FID, None, b"d2"),
            payload(bits::FID | bits::EOF, None, b"d3"),
            payload(0, None, b"e1"),
            payload(bits::EOF, None, b""),
        ] {
            a.push(&p, |f| out.push(f.data.to_vec()));
        }
        assert_eq!(out, [b"c1c2".to_vec(), b"e1".to_vec()]);
        assert_eq!(a.last_drop(), Some(DropReason::Lost));
    }

    #[test]
    fn bad_headers_and_oversized_frames_drop_the_frame() {
        let mut a = FrameAssembler::new(4);
        let frames = run(
            &mut a,
            &[
                payload(0, None, b"ab"),
                vec![40, bits::EOH, 1, 2],
                payload(bits::EOF, None, b"c"),
                payload(bits::FID, None, b"abc"),
                payload(bits::FID | bits::EOF, None, b"de"),
                payload(0, None, b"ok"),
                payload(bits::EOF, None, b""),
            ],
        );
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0], (b"ok".to_vec(), None, true, 2));
        let s = a.stats();
        assert_eq!(
            (s.bad_headers, s.dropped_frames, s.oversized_frames),
            (1, 2, 1)
        );
    }
}
