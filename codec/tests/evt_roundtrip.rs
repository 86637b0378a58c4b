//! Writer -> reader round trips for EVT 3.0, 2.0 and 2.1, and robustness on mutated input.

use panoptes_codec::evt::{EvtFormat, RawDecoder, RawHeader, RawReader, RawWriter};
use panoptes_codec::{Event, EventReader, EventWriter, Geometry};

const FORMATS: [EvtFormat; 4] = [
    EvtFormat::Evt3,
    EvtFormat::Evt2,
    EvtFormat::Evt21,
    EvtFormat::Evt21Legacy,
];
const GEOMETRY: Geometry = Geometry {
    width: 1280,
    height: 720,
};

fn write(format: EvtFormat, events: &[Event], batch: usize) -> Vec<u8> {
    let mut file = Vec::new();
    let mut w = RawWriter::new(&mut file, format, GEOMETRY).expect("writer");
    for c in events.chunks(batch.max(1)) {
        w.write(c).expect("write");
    }
    w.finish().expect("finish");
    drop(w);
    file
}

fn read(file: &[u8]) -> Vec<Event> {
    let mut r = RawReader::new(file).expect("reader");
    let mut out = Vec::new();
    while r.read(&mut out, 777).expect("read") > 0 {}
    assert_eq!(r.dropped(), 0);
    out
}

fn round_trip(events: &[Event]) {
    for format in FORMATS {
        for batch in [events.len(), 1, 7] {
            let file = write(format, events, batch);
            let back = read(&file);
            assert!(back == events, "{format:?} batch {batch}: {back:?}");
        }
    }
}

fn next(state: &mut u64) -> u64 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    *state
}

#[test]
fn single_events_and_empty() {
    round_trip(&[]);
    round_trip(&[Event::new(0, 0, 0, 0)]);
    round_trip(&[Event::new(123_456, 1279, 719, 1)]);
}

#[test]
fn runs_spanning_a_row_end_and_mixed_polarity() {
    let mut ev = Vec::new();
    for x in 1260..1280 {
        ev.push(Event::new(5000, x, 10, 1));
    }
    for x in 0..30 {
        ev.push(Event::new(5000, x, 11, 1));
    }
    for x in 100..140 {
        ev.push(Event::new(5000, x, 11, u8::from(x % 3 == 0)));
    }
    // Gaps inside and beyond one vector word, duplicates.
    for x in [200, 201, 205, 212, 213, 240, 240, 241, 1279] {
        ev.push(Event::new(5001, x, 12, 0));
    }
    for x in 0..1280 {
        ev.push(Event::new(9000, x, 719, 1));
    }
    round_trip(&ev);
}

#[test]
fn timestamps_past_the_loops() {
    let evt3_loop = 1i64 << 24;
    let evt2_loop = 1i64 << 34;
    let mut ev = Vec::new();
    for (i, t) in [
        1,
        evt3_loop - 1,
        evt3_loop,
        evt3_loop + 4095,
        3 * evt3_loop + 17,
        3 * evt3_loop + 9_000_000, // gap over half a loop
        40 * evt3_loop,            // gap over many loops
        evt2_loop - 64,
        evt2_loop - 1,
        evt2_loop,
        evt2_loop + 20_000,
        3 * evt2_loop + 5,
    ]
    .into_iter()
    .enumerate()
    {
        ev.push(Event::new(
            t,
            (i * 37) as u16,
            (i * 11) as u16,
            (i % 2) as u8,
        ));
        ev.push(Event::new(
            t,
            (i * 37 + 1) as u16,
            (i * 11) as u16,
            (i % 2) as u8,
        ));
    }
    round_trip(&ev);
    // A stream starting after the loops.
    round_trip(&[
        Event::new(evt2_loop + 77, 3, 4, 1),
        Event::new(evt2_loop + 78, 5, 6, 0),
    ]);
}

#[test]
fn random_streams() {
    let mut rng = 12345u64;
    let mut ev = Vec::new();
    let mut t = 0i64;
    while ev.len() < 50_000 {
        t += (next(&mut rng) % 300) as i64;
        let y = (next(&mut rng) % 720) as u16;
        let p = (next(&mut rng) % 2) as u8;
        let mut x = (next(&mut rng) % 1280) as u16;
        let run = next(&mut rng) % 40;
        for _ in 0..run {
            if x >= 1280 {
                break;
            }
            ev.push(Event::new(t, x, y, p));
            x += 1 + (next(&mut rng) % 3) as u16;
        }
    }
    round_trip(&ev);
}

#[test]
fn writer_rejects_invalid_events() {
    let mut file = Vec::new();
    let mut w = RawWriter::new(&mut file, EvtFormat::Evt3, GEOMETRY).expect("writer");
    assert!(
        w.write(&[Event::new(10, 0, 0, 0), Event::new(5, 0, 0, 0)])
            .is_err()
    );
    assert!(w.write(&[Event::new(-1, 0, 0, 0)]).is_err());
    assert!(w.write(&[Event::new(1, 1280, 0, 0)]).is_err());
    w.write(&[Event::new(1, 1, 0, 0)]).expect("valid");
    w.finish().expect("finish");
}

#[test]
fn mutated_inputs_never_panic() {
    let mut ev = Vec::new();
    for i in 0..400u16 {
        ev.push(Event::new(
            i64::from(i) * 5000,
            i % 1280,
            i % 720,
            (i % 2) as u8,
        ));
        ev.push(Event::new(
            i64::from(i) * 5000,
            i % 1280 + 1,
            i % 720,
            (i % 2) as u8,
        ));
    }
    let mut rng = 777u64;
    for format in FORMATS {
        let file = write(format, &ev, 64);
        let (header, hlen) = RawHeader::parse(&file).expect("header");
        for round in 0..1500 {
            let mut m = file.clone();
            match round % 4 {
                0 => {
                    for _ in 0..1 + next(&mut rng) % 8 {
                        let i = hlen + (next(&mut rng) as usize) % (m.len() - hlen);
                        m[i] ^= 1 << (next(&mut rng) % 8);
                    }
                }
                1 => m.truncate(hlen + (next(&mut rng) as usize) % (m.len() - hlen)),
                2 => {
                    for b in &mut m[hlen..] {
                        *b = next(&mut rng) as u8;
                    }
                }
                _ => {
                    let i = (next(&mut rng) as usize) % m.len();
                    m[i] = next(&mut rng) as u8;
                }
            }
            // Through the reader (the header may be damaged: errors are fine).
            if let Ok(mut r) = RawReader::new(m.as_slice()) {
                let mut out = Vec::new();
                while let Ok(n) = r.read(&mut out, 1000) {
                    if n == 0 {
                        break;
                    }
                }
            }
            // Straight through a decoder with the real geometry; count == decode.
            let mut d = RawDecoder::new(format, header.geometry());
            let words = &m[hlen.min(m.len())..];
            let c = d.count(words);
            let mut out = vec![Event::default(); c];
            assert_eq!(d.decode(words, &mut out).expect("decode"), c);
            assert!(out.iter().all(|e| e.x < 1280 && e.y < 720));
        }
    }
}

#[test]
fn unix_epoch_timestamps_round_trip_through_an_offset() {
    use panoptes_codec::evt::{EvtFormat, RawReader, RawWriter};
    use panoptes_codec::{Event, EventReader, EventWriter, Geometry};
    let t0 = 1_589_163_147_368_868_i64; // davis346.aedat4's first event
    let events: Vec<Event> = (0..5000)
        .map(|i| {
            Event::new(
                t0 + i * 37,
                (i % 346) as u16,
                (i % 260) as u16,
                (i % 2) as u8,
            )
        })
        .collect();
    for format in [EvtFormat::Evt3, EvtFormat::Evt2, EvtFormat::Evt21] {
        let mut w = RawWriter::new(
            Vec::new(),
            format,
            Geometry {
                width: 346,
                height: 260,
            },
        )
        .expect("writer");
        w.write(&events).expect("write");
        w.finish().expect("finish");
        let bytes = w.into_inner();
        assert!(
            String::from_utf8_lossy(&bytes[..200]).contains("% t_offset_us 1589163147000000"),
            "{format:?}: offset missing from the header"
        );
        let mut r = RawReader::new(bytes.as_slice()).expect("reader");
        let mut back = Vec::new();
        while r.read(&mut back, 1 << 16).expect("read") > 0 {}
        assert_eq!(back, events, "{format:?}");
    }
}
