//! CSV and npy: fixture summaries and round trips.

#![allow(clippy::unwrap_used, reason = "tests panic on unexpected errors")]

mod common;

use std::fs::File;
use std::io::{BufRead, BufReader, Cursor};

use panoptes_codec::text::{CsvReader, CsvWriter, NpyReader, NpyWriter};
use panoptes_codec::{CodecError, Event, EventReader, EventWriter, Geometry, Summary, Unsupported};

fn read_all(r: &mut impl EventReader) -> Vec<Event> {
    let mut out = Vec::new();
    while r.read(&mut out, 9_999).unwrap() > 0 {}
    out
}

#[test]
fn dvs_csv_matches_a_simple_parse() {
    let Some(path) = common::event_fixture("dvs.csv") else {
        return;
    };
    // Independent parse: skip the header, split on commas.
    let mut want = Summary::default();
    let mut lines = BufReader::new(File::open(&path).unwrap()).lines();
    assert_eq!(lines.next().unwrap().unwrap(), "t,x@320,y@240,on");
    let ev: Vec<Event> = lines
        .map(|l| {
            let l = l.unwrap();
            let f: Vec<i64> = l.split(',').map(|s| s.parse().unwrap()).collect();
            Event::new(f[0], f[1] as u16, f[2] as u16, f[3] as u8)
        })
        .collect();
    want.add(&ev);
    assert_eq!(want.count, 473_225);
    let mut r = CsvReader::new(File::open(&path).unwrap()).unwrap();
    assert_eq!(
        r.geometry(),
        Some(Geometry {
            width: 320,
            height: 240
        })
    );
    let got = read_all(&mut r);
    let mut s = Summary::default();
    s.add(&got);
    assert_eq!(s, want);
}

#[test]
fn moving_edges_npy_summary() {
    let (Some(path), Some(exp)) = (
        common::event_fixture("moving_edges.npy"),
        common::expected("moving_edges.npy"),
    ) else {
        return;
    };
    let mut r = NpyReader::new(BufReader::new(File::open(path).unwrap())).unwrap();
    assert_eq!(r.len(), exp["count"].as_u64().unwrap());
    let mut s = Summary::default();
    let mut buf = Vec::new();
    loop {
        buf.clear();
        if r.read(&mut buf, 100_000).unwrap() == 0 {
            break;
        }
        s.add(&buf);
    }
    assert_eq!(s.count, exp["count"].as_u64().unwrap());
    assert_eq!(s.t_first, exp["t_first"].as_i64());
    assert_eq!(s.t_last, exp["t_last"].as_i64());
    assert_eq!(s.sum_dt, i128::from(exp["sum_dt"].as_i64().unwrap()));
    assert_eq!(s.sum_x, u128::from(exp["sum_x"].as_u64().unwrap()));
    assert_eq!(s.sum_y, u128::from(exp["sum_y"].as_u64().unwrap()));
    assert_eq!(s.on_count, exp["on_count"].as_u64().unwrap());
}

fn sample() -> Vec<Event> {
    (0..50_000)
        .map(|i: i64| {
            Event::new(
                1_000 + i * 3,
                (i % 1280) as u16,
                (i % 720) as u16,
                (i % 3 == 0) as u8,
            )
        })
        .collect()
}

#[test]
fn csv_round_trip() {
    let ev = sample();
    let mut buf = Vec::new();
    let g = Geometry {
        width: 1280,
        height: 720,
    };
    let mut w = CsvWriter::new(&mut buf, Some(g)).unwrap();
    for c in ev.chunks(777) {
        w.write(c).unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let mut r = CsvReader::new(buf.as_slice()).unwrap();
    assert_eq!(r.geometry(), Some(g));
    assert_eq!(read_all(&mut r), ev);
    // Without a header.
    let text = b"1,2,3,1\n4,5,6,0\r\n\n7,8,9,true\n";
    let mut r = CsvReader::new(&text[..]).unwrap();
    assert_eq!(r.geometry(), None);
    assert_eq!(
        read_all(&mut r),
        [
            Event::new(1, 2, 3, 1),
            Event::new(4, 5, 6, 0),
            Event::new(7, 8, 9, 1)
        ]
    );
    // A bad line is a clear error.
    let mut r = CsvReader::new(&b"t,x,y,p\n1,2,3,1\n1,2,x,1\n"[..]).unwrap();
    let mut out = Vec::new();
    assert!(matches!(
        r.read(&mut out, 10),
        Err(CodecError::Corrupt { .. })
    ));
}

#[test]
fn npy_round_trip_and_versions() {
    let ev = sample();
    let mut file = Cursor::new(Vec::new());
    let mut w = NpyWriter::new(&mut file).unwrap();
    for c in ev.chunks(1000) {
        w.write(c).unwrap();
    }
    w.finish().unwrap();
    let bytes = file.into_inner();
    assert_eq!((bytes.len() - 192) % 13, 0);
    assert_eq!(&bytes[191..192], b"\n");
    let mut r = NpyReader::new(bytes.as_slice()).unwrap();
    assert_eq!(read_all(&mut r), ev);

    // Version 2 header and another field order.
    let dict = "{'descr': [('p', '|u1'), ('x', '<u2'), ('y', '<u2'), ('t', '<i8')], 'fortran_order': False, 'shape': (1,), }\n";
    let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
    v2.extend_from_slice(&(dict.len() as u32).to_le_bytes());
    v2.extend_from_slice(dict.as_bytes());
    v2.push(1);
    v2.extend_from_slice(&7u16.to_le_bytes());
    v2.extend_from_slice(&9u16.to_le_bytes());
    v2.extend_from_slice(&123i64.to_le_bytes());
    let mut r = NpyReader::new(v2.as_slice()).unwrap();
    assert_eq!(read_all(&mut r), [Event::new(123, 7, 9, 1)]);

    // Other dtypes are rejected clearly.
    for (descr, want) in [
        (
            "'<f8'",
            Unsupported::NpyEventDtype {
                dtype: "<f8".into(),
            },
        ),
        (
            "[('t', '<f8'), ('x', '<u2'), ('y', '<u2'), ('p', '|u1')]",
            Unsupported::NpyEventField {
                name: "t".into(),
                ty: "<f8".into(),
            },
        ),
        (
            "[('t', '<i8'), ('x', '<u2')]",
            Unsupported::NpyMissingFields {
                fields: vec!["t".into(), "x".into()],
            },
        ),
    ] {
        let dict = format!("{{'descr': {descr}, 'fortran_order': False, 'shape': (0,), }}\n");
        let mut f = b"\x93NUMPY\x01\x00".to_vec();
        f.extend_from_slice(&(dict.len() as u16).to_le_bytes());
        f.extend_from_slice(dict.as_bytes());
        let err = NpyReader::new(f.as_slice()).unwrap_err();
        assert!(
            matches!(&err, CodecError::Unsupported(u) if *u == want),
            "{descr}: {err:?}"
        );
    }
    // Truncated data.
    let mut r = NpyReader::new(&bytes[..bytes.len() - 5]).unwrap();
    let mut out = Vec::new();
    assert!(matches!(
        r.read(&mut out, usize::MAX),
        Err(CodecError::Corrupt { .. })
    ));
}
