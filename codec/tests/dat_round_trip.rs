//! Prophesee DAT: round trip, header parsing, errors.

#![allow(clippy::unwrap_used, reason = "tests panic on unexpected errors")]

use panoptes_codec::dat::{DatReader, DatWriter};
use panoptes_codec::{
    CodecError, Event, EventReader, EventWriter, Geometry, InvalidArgument, Unsupported,
};

#[test]
fn dat_round_trip() {
    let ev: Vec<Event> = (0..30_000)
        .map(|i: i64| Event::new(i * 7, (i % 1280) as u16, (i % 720) as u16, (i % 2) as u8))
        .collect();
    let g = Geometry {
        width: 1280,
        height: 720,
    };
    let mut file = Vec::new();
    let mut w = DatWriter::new(&mut file, Some(g)).unwrap();
    for c in ev.chunks(4000) {
        w.write(c).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let mut r = DatReader::new(file.as_slice()).unwrap();
    assert_eq!(r.geometry(), Some(g));
    assert!(r.header().iter().any(|l| l == "% Version 2"));
    let mut out = Vec::new();
    while r.read(&mut out, 1234).unwrap() > 0 {}
    assert_eq!(out, ev);
}

#[test]
fn dat_record_layout_and_errors() {
    // x = 5, y = 3, p = 1 -> 5 | 3 << 14 | 1 << 28.
    let mut file = b"% Width 640\n% Height 480\n".to_vec();
    file.extend_from_slice(&[12, 8]);
    file.extend_from_slice(&42u32.to_le_bytes());
    file.extend_from_slice(&(5u32 | 3 << 14 | 1 << 28).to_le_bytes());
    let mut r = DatReader::new(file.as_slice()).unwrap();
    let mut out = Vec::new();
    r.read(&mut out, 10).unwrap();
    assert_eq!(out, [Event::new(42, 5, 3, 1)]);
    // Truncated record.
    let mut r = DatReader::new(&file[..file.len() - 3]).unwrap();
    assert!(matches!(
        r.read(&mut out, 10),
        Err(CodecError::Corrupt { .. })
    ));
    // Other event types.
    let bad = [b'%', b'\n', 14, 8];
    assert!(matches!(
        DatReader::new(&bad[..]),
        Err(CodecError::Unsupported(Unsupported::DatEventType {
            ty: 14
        }))
    ));
    // Writer limits.
    let mut sink = Vec::new();
    let mut w = DatWriter::new(&mut sink, None).unwrap();
    assert!(matches!(
        w.write(&[Event::new(-1, 0, 0, 0)]),
        Err(CodecError::Invalid(InvalidArgument::DatTimestamp { t: -1 }))
    ));
    assert!(matches!(
        w.write(&[Event::new(0, 20_000, 0, 0)]),
        Err(CodecError::Invalid(InvalidArgument::DatPixel {
            x: 20_000,
            y: 0
        }))
    ));
}
