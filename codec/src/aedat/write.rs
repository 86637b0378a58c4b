//! [`Aedat4Writer`]: the IOHeader, packets of events, frames, IMU samples and triggers, then the
//! file data table.

use std::io::{Seek, SeekFrom, Write};

use panoptes_proto::{Event, ImuSample, Trigger};

use super::fb::Builder;
use super::xml::description_xml;
use super::{Compression, DataTableEntry, Frame, MAGIC, OutputStream, StreamKind};
use crate::error::InvalidArgument;
use crate::{CodecError, EventWriter, Geometry};

/// Events per packet the writer buffers before writing a packet.
const WRITER_PACKET_EVENTS: usize = 16_384;

/// An LZ4 frame encoder with 64 KiB blocks, as dv-processing writes them. lz4_flex would pick
/// the block size from the first write (up to 4 MiB for a whole packet), and readers reserve a
/// whole declared block per block, so small declared blocks read about twice as fast.
fn lz4_encoder() -> lz4_flex::frame::FrameEncoder<Vec<u8>> {
    lz4_flex::frame::FrameEncoder::with_frame_info(
        lz4_flex::frame::FrameInfo::new().block_size(lz4_flex::frame::BlockSize::Max64KB),
        Vec::new(),
    )
}

/// Writes an AEDAT 4.0 file: the IOHeader, packets, then the file data table (whose position
/// is patched into the header by [`EventWriter::finish`]).
#[derive(Debug)]
pub struct Aedat4Writer<W: Write + Seek> {
    out: W,
    /// Position of the file's byte 0 in `out`.
    base: u64,
    /// Bytes written so far (file offset of the next packet).
    offset: u64,
    /// File offset of the IOHeader's `dataTablePosition` field.
    dtp_field: u64,
    compression: Compression,
    streams: Vec<OutputStream>,
    table: Vec<DataTableEntry>,
    /// Buffered events of each stream (empty for the other kinds).
    pending: Vec<Vec<Event>>,
    /// Encoded packets, reused.
    scratch: Vec<Event>,
    finished: bool,
}

impl<W: Write + Seek> Aedat4Writer<W> {
    /// A writer of LZ4-compressed packets; stream `i` of the file is `streams[i]`.
    ///
    /// # Errors
    /// [`CodecError::Invalid`] when `streams` is empty, [`CodecError::Io`] when writing fails.
    pub fn new(out: W, geometry: Geometry, streams: &[StreamKind]) -> Result<Self, CodecError> {
        Self::with_compression(out, geometry, streams, Compression::Lz4)
    }

    /// A writer with the given compression (`Lz4High` is written as plain LZ4 frames, which
    /// every LZ4 decoder reads).
    ///
    /// # Errors
    /// As [`Aedat4Writer::new`].
    pub fn with_compression(
        out: W,
        geometry: Geometry,
        streams: &[StreamKind],
        compression: Compression,
    ) -> Result<Self, CodecError> {
        let streams: Vec<OutputStream> = streams
            .iter()
            .map(|kind| OutputStream::new(kind.clone(), "panoptes", geometry))
            .collect();
        Self::with_streams(out, &streams, compression)
    }

    /// A writer of the streams `streams` (stream id `i` is `streams[i]`, several of one kind
    /// allowed, e.g. the events of two cameras), each with its own source name and size, as
    /// dv-processing's camera writers describe them.
    ///
    /// # Errors
    /// As [`Aedat4Writer::new`].
    pub fn with_streams(
        mut out: W,
        streams: &[OutputStream],
        compression: Compression,
    ) -> Result<Self, CodecError> {
        if streams.is_empty() {
            return Err(InvalidArgument::Aedat4NoStream.into());
        }
        let compression = match compression {
            Compression::Lz4High => Compression::Lz4,
            c => c,
        };
        let base = out.stream_position()?;
        let xml = description_xml(streams, compression);
        // IOHeader table: soffset @0, compression i32 @4, description uoffset @8,
        // dataTablePosition i64 @16.
        let mut b = Builder::new(b"IOHE", xml.len() + 64);
        let vt = b.vtable(24, &[4, 16, 8]);
        let table = b.table(vt, 24);
        b.put(table + 4, &compression.code().to_le_bytes());
        b.put(table + 16, &(-1i64).to_le_bytes());
        let s = b.string(&xml);
        b.link(table + 8, s);
        let header = b.finish(table);
        out.write_all(MAGIC)?;
        out.write_all(&header)?;
        Ok(Aedat4Writer {
            out,
            base,
            offset: (MAGIC.len() + header.len()) as u64,
            dtp_field: (MAGIC.len() + table + 16) as u64,
            compression,
            streams: streams.to_vec(),
            table: Vec::new(),
            pending: vec![Vec::new(); streams.len()],
            scratch: Vec::new(),
            finished: false,
        })
    }

    /// The file's streams (id `i` is element `i`).
    #[must_use]
    pub fn streams(&self) -> &[OutputStream] {
        &self.streams
    }

    /// The first stream of `kind`.
    fn stream_of(&self, kind: &StreamKind) -> Result<usize, CodecError> {
        self.streams
            .iter()
            .position(|s| &s.kind == kind)
            .ok_or_else(|| {
                CodecError::Invalid(InvalidArgument::Aedat4MissingStream {
                    stream: kind.clone(),
                })
            })
    }

    /// Checks that stream `stream` exists and is of `kind`; its id.
    fn check_stream(&self, stream: usize, kind: &StreamKind) -> Result<i32, CodecError> {
        match self.streams.get(stream) {
            Some(s) if &s.kind == kind => {
                i32::try_from(stream).map_err(|_| InvalidArgument::Aedat4StreamId.into())
            }
            Some(s) => Err(InvalidArgument::Aedat4StreamKind {
                stream,
                is: s.kind.clone(),
                wanted: kind.clone(),
            }
            .into()),
            None => Err(InvalidArgument::Aedat4NoStreamIndex {
                stream,
                streams: self.streams.len(),
            }
            .into()),
        }
    }

    fn check_open(&self) -> Result<(), CodecError> {
        if self.finished {
            return Err(InvalidArgument::Aedat4WriterFinished.into());
        }
        Ok(())
    }

    fn write_packet(
        &mut self,
        stream: i32,
        flatbuffer: &[u8],
        num_elements: usize,
        t_start: i64,
        t_end: i64,
    ) -> Result<(), CodecError> {
        let payload = match self.compression {
            Compression::None => flatbuffer.to_vec(),
            Compression::Lz4 | Compression::Lz4High => {
                let mut enc = lz4_encoder();
                enc.write_all(flatbuffer)?;
                enc.finish()
                    .map_err(|e| CodecError::Io(std::io::Error::other(e)))?
            }
            Compression::Zstd => zstd::bulk::compress(flatbuffer, 3)?,
            Compression::ZstdHigh => zstd::bulk::compress(flatbuffer, 15)?,
        };
        let size = i32::try_from(payload.len())
            .map_err(|_| CodecError::Invalid(InvalidArgument::Aedat4PacketSize))?;
        self.out.write_all(&stream.to_le_bytes())?;
        self.out.write_all(&size.to_le_bytes())?;
        self.out.write_all(&payload)?;
        self.table.push(DataTableEntry {
            byte_offset: i64::try_from(self.offset + 8).unwrap_or(i64::MAX),
            stream,
            size,
            num_elements: i64::try_from(num_elements).unwrap_or(i64::MAX),
            t_start,
            t_end,
        });
        self.offset += 8 + payload.len() as u64;
        Ok(())
    }

    /// Writes the buffered events of stream `stream` as one packet.
    fn flush_stream(&mut self, stream: usize) -> Result<(), CodecError> {
        if self.pending[stream].is_empty() {
            return Ok(());
        }
        std::mem::swap(&mut self.scratch, &mut self.pending[stream]);
        let events = std::mem::take(&mut self.scratch);
        let fbuf = encode_events(&events);
        let (t0, t1, n) = (events[0].t, events[events.len() - 1].t, events.len());
        self.scratch = events;
        self.scratch.clear();
        let id = i32::try_from(stream).unwrap_or(i32::MAX);
        self.write_packet(id, &fbuf, n, t0, t1)
    }

    /// Writes every stream's buffered events (before a packet of another kind, so that the
    /// file stays roughly in time order).
    fn flush_events(&mut self) -> Result<(), CodecError> {
        for i in 0..self.pending.len() {
            self.flush_stream(i)?;
        }
        Ok(())
    }

    /// Buffers events (time-ordered) for the first events stream and writes full packets.
    ///
    /// # Errors
    /// [`CodecError::Invalid`] without an events stream or after `finish`,
    /// [`CodecError::Io`] when writing fails.
    pub fn write_events(&mut self, events: &[Event]) -> Result<(), CodecError> {
        let stream = self.stream_of(&StreamKind::Events)?;
        self.write_events_to(stream, events)
    }

    /// Buffers events (time-ordered) for stream `stream` and writes full packets.
    ///
    /// # Errors
    /// [`CodecError::Invalid`] when `stream` is not an events stream or after `finish`,
    /// [`CodecError::Io`] when writing fails.
    pub fn write_events_to(&mut self, stream: usize, events: &[Event]) -> Result<(), CodecError> {
        self.check_open()?;
        self.check_stream(stream, &StreamKind::Events)?;
        let mut rest = events;
        while !rest.is_empty() {
            let n = (WRITER_PACKET_EVENTS - self.pending[stream].len()).min(rest.len());
            self.pending[stream].extend_from_slice(&rest[..n]);
            rest = &rest[n..];
            if self.pending[stream].len() >= WRITER_PACKET_EVENTS {
                self.flush_stream(stream)?;
            }
        }
        Ok(())
    }

    /// Writes one frame packet (buffered events are written first).
    ///
    /// # Errors
    /// [`CodecError::Invalid`] without a frames stream, after `finish`, or when the pixels do
    /// not match the size and format; [`CodecError::Io`] when writing fails.
    pub fn write_frame(&mut self, frame: &Frame) -> Result<(), CodecError> {
        let stream = self.stream_of(&StreamKind::Frames)?;
        self.write_frame_to(stream, frame)
    }

    /// Writes one frame packet of stream `stream` (buffered events are written first).
    ///
    /// # Errors
    /// As [`Aedat4Writer::write_frame`]; `stream` is not a frames stream.
    pub fn write_frame_to(&mut self, stream: usize, frame: &Frame) -> Result<(), CodecError> {
        self.check_open()?;
        let stream = self.check_stream(stream, &StreamKind::Frames)?;
        let (Ok(w), Ok(h)) = (i16::try_from(frame.width), i16::try_from(frame.height)) else {
            return Err(InvalidArgument::Aedat4FrameSize.into());
        };
        let want = frame.width as usize * frame.height as usize * frame.format.bytes_per_pixel();
        if frame.pixels.len() != want {
            return Err(InvalidArgument::Aedat4FramePixels {
                got: frame.pixels.len(),
                expected: want,
            }
            .into());
        }
        self.flush_events()?;
        // Frame table: soffset @0, pixels uoffset @4, t @8, begin @16, end @24, exposure begin
        // @32, exposure end @40, width @48, height @50, offset x @52, offset y @54, format @56.
        let mut b = Builder::new(b"FRME", frame.pixels.len() + 128);
        let vt = b.vtable(57, &[8, 16, 24, 32, 40, 56, 48, 50, 52, 54, 4]);
        let t = b.table(vt, 57);
        for (off, v) in [
            (8, frame.t),
            (16, frame.t_begin),
            (24, frame.t_end),
            (32, frame.exposure_begin),
            (40, frame.exposure_end),
        ] {
            b.put(t + off, &v.to_le_bytes());
        }
        b.put(t + 48, &w.to_le_bytes());
        b.put(t + 50, &h.to_le_bytes());
        b.put(t + 52, &frame.offset_x.to_le_bytes());
        b.put(t + 54, &frame.offset_y.to_le_bytes());
        b.put(t + 56, &frame.format.code().to_le_bytes());
        let v = b.vector_len(frame.pixels.len(), 8);
        b.buf.extend_from_slice(&frame.pixels);
        b.link(t + 4, v);
        let fbuf = b.finish(t);
        self.write_packet(stream, &fbuf, 1, frame.t, frame.t)
    }

    /// Writes one packet of IMU samples (buffered events are written first).
    ///
    /// # Errors
    /// As [`Aedat4Writer::write_frame`].
    pub fn write_imu(&mut self, samples: &[ImuSample]) -> Result<(), CodecError> {
        let stream = self.stream_of(&StreamKind::Imu)?;
        self.write_imu_to(stream, samples)
    }

    /// Writes one packet of IMU samples of stream `stream` (buffered events are written
    /// first).
    ///
    /// # Errors
    /// As [`Aedat4Writer::write_frame`]; `stream` is not an IMU stream.
    pub fn write_imu_to(&mut self, stream: usize, samples: &[ImuSample]) -> Result<(), CodecError> {
        self.check_open()?;
        let stream = self.check_stream(stream, &StreamKind::Imu)?;
        let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
            return Ok(());
        };
        self.flush_events()?;
        // Imu table: soffset @0, temperature @4, t @8, accel @16..28, gyro @28..40,
        // magnetometer @40..52.
        let mut b = Builder::new(b"IMUS", samples.len() * 88 + 64);
        let imu_vt = b.vtable(52, &[8, 4, 16, 20, 24, 28, 32, 36, 40, 44, 48]);
        let root_vt = b.vtable(8, &[4]);
        let root = b.table(root_vt, 8);
        let v = b.vector_len(samples.len(), 4);
        b.link(root + 4, v);
        let slots = b.buf.len();
        b.buf.resize(slots + 4 * samples.len(), 0);
        for (i, s) in samples.iter().enumerate() {
            let t = b.table(imu_vt, 52);
            b.put(t + 4, &s.temperature_c.to_le_bytes());
            b.put(t + 8, &s.t_us.to_le_bytes());
            for (k, v) in s.accel_g.iter().chain(&s.gyro_dps).enumerate() {
                b.put(t + 16 + 4 * k, &v.to_le_bytes());
            }
            b.link(slots + 4 * i, t);
        }
        let fbuf = b.finish(root);
        self.write_packet(stream, &fbuf, samples.len(), first.t_us, last.t_us)
    }

    /// Writes one packet of triggers (buffered events are written first). `channel` is the
    /// AEDAT `TriggerSource` code as [`super::Packet::Triggers`] reads it; a channel above 9 is
    /// written as an external-signal rising (value 1) or falling (value 0) edge.
    ///
    /// # Errors
    /// As [`Aedat4Writer::write_frame`].
    pub fn write_triggers(&mut self, triggers: &[Trigger]) -> Result<(), CodecError> {
        let stream = self.stream_of(&StreamKind::Triggers)?;
        self.write_triggers_to(stream, triggers)
    }

    /// Writes one packet of triggers of stream `stream` (buffered events are written first);
    /// channels as [`Aedat4Writer::write_triggers`].
    ///
    /// # Errors
    /// As [`Aedat4Writer::write_frame`]; `stream` is not a triggers stream.
    pub fn write_triggers_to(
        &mut self,
        stream: usize,
        triggers: &[Trigger],
    ) -> Result<(), CodecError> {
        self.check_open()?;
        let stream = self.check_stream(stream, &StreamKind::Triggers)?;
        let (Some(first), Some(last)) = (triggers.first(), triggers.last()) else {
            return Ok(());
        };
        self.flush_events()?;
        // Trigger table: soffset @0, source i8 @4, t @8.
        let mut b = Builder::new(b"TRIG", triggers.len() * 28 + 64);
        let trig_vt = b.vtable(16, &[8, 4]);
        let root_vt = b.vtable(8, &[4]);
        let root = b.table(root_vt, 8);
        let v = b.vector_len(triggers.len(), 4);
        b.link(root + 4, v);
        let slots = b.buf.len();
        b.buf.resize(slots + 4 * triggers.len(), 0);
        for (i, tr) in triggers.iter().enumerate() {
            let source: i8 = match i8::try_from(tr.channel) {
                Ok(c) if c <= 9 => c,
                _ if tr.value == 0 => 2,
                _ => 1,
            };
            let t = b.table(trig_vt, 16);
            b.put(t + 4, &source.to_le_bytes());
            b.put(t + 8, &tr.t_us.to_le_bytes());
            b.link(slots + 4 * i, t);
        }
        let fbuf = b.finish(root);
        self.write_packet(stream, &fbuf, triggers.len(), first.t_us, last.t_us)
    }

    /// Gives back the output (after [`EventWriter::finish`]).
    pub fn into_inner(self) -> W {
        self.out
    }
}

impl<W: Write + Seek> EventWriter for Aedat4Writer<W> {
    fn write(&mut self, events: &[Event]) -> Result<(), CodecError> {
        self.write_events(events)
    }

    fn finish(&mut self) -> Result<(), CodecError> {
        self.check_open()?;
        self.flush_events()?;
        self.finished = true;
        let table = encode_data_table(&self.table);
        let compressed = match self.compression {
            Compression::None => table,
            Compression::Lz4 | Compression::Lz4High => {
                let mut enc = lz4_encoder();
                enc.write_all(&table)?;
                enc.finish()
                    .map_err(|e| CodecError::Io(std::io::Error::other(e)))?
            }
            Compression::Zstd | Compression::ZstdHigh => zstd::bulk::compress(&table, 3)?,
        };
        self.out.write_all(&compressed)?;
        let dtp = i64::try_from(self.offset).unwrap_or(i64::MAX);
        self.out.seek(SeekFrom::Start(self.base + self.dtp_field))?;
        self.out.write_all(&dtp.to_le_bytes())?;
        self.out.seek(SeekFrom::End(0))?;
        self.out.flush()?;
        Ok(())
    }
}

fn encode_events(events: &[Event]) -> Vec<u8> {
    // EventPacket table: soffset @0, elements uoffset @4; then the 16-byte structs.
    let mut b = Builder::new(b"EVTS", events.len() * 16 + 32);
    let vt = b.vtable(8, &[4]);
    let root = b.table(vt, 8);
    let v = b.vector_len(events.len(), 8);
    b.link(root + 4, v);
    for e in events {
        let mut rec = [0u8; 16];
        rec[..8].copy_from_slice(&e.t.to_le_bytes());
        rec[8..10].copy_from_slice(&e.x.to_le_bytes());
        rec[10..12].copy_from_slice(&e.y.to_le_bytes());
        rec[12] = u8::from(e.p != 0);
        b.buf.extend_from_slice(&rec);
    }
    b.finish(root)
}

fn encode_data_table(entries: &[DataTableEntry]) -> Vec<u8> {
    // FileDataDefinition: soffset @0, PacketInfo {stream, size} @4, ByteOffset @16,
    // NumElements @24, TimestampStart @32, TimestampEnd @40.
    let mut b = Builder::new(b"FTAB", entries.len() * 60 + 64);
    let def_vt = b.vtable(48, &[16, 4, 24, 32, 40]);
    let root_vt = b.vtable(8, &[4]);
    let root = b.table(root_vt, 8);
    let v = b.vector_len(entries.len(), 4);
    b.link(root + 4, v);
    let slots = b.buf.len();
    b.buf.resize(slots + 4 * entries.len(), 0);
    for (i, e) in entries.iter().enumerate() {
        let t = b.table(def_vt, 48);
        b.put(t + 4, &e.stream.to_le_bytes());
        b.put(t + 8, &e.size.to_le_bytes());
        b.put(t + 16, &e.byte_offset.to_le_bytes());
        b.put(t + 24, &e.num_elements.to_le_bytes());
        b.put(t + 32, &e.t_start.to_le_bytes());
        b.put(t + 40, &e.t_end.to_le_bytes());
        b.link(slots + 4 * i, t);
    }
    b.finish(root)
}
