//! Arbitrary bytes as a Prophesee RAW file (header, then words): `RawHeader::parse` and
//! `RawReader` never panic, and reading the file whole or by short reads gives the same events.
#![no_main]

use libfuzzer_sys::fuzz_target;
use panoptes_codec::evt::{RawHeader, RawReader};
use panoptes_fuzz::{Trickle, check_readers};

fuzz_target!(|data: &[u8]| {
    if let Ok((header, len)) = RawHeader::parse(data) {
        assert!(
            len <= data.len(),
            "header length {len} > input {}",
            data.len()
        );
        let _ = header.format();
        let _ = header.geometry();
    }
    let step = data.last().map_or(1, |b| usize::from(*b) + 1);
    let whole = RawReader::new(data);
    let trickled = RawReader::new(Trickle::new(data, step));
    match (whole, trickled) {
        (Ok(mut a), Ok(mut b)) => {
            assert_eq!(a.header_len(), b.header_len());
            assert_eq!(a.format(), b.format());
            check_readers(&mut a, &mut b, 4096, step);
        }
        (Err(_), Err(_)) => {}
        (a, b) => panic!("whole: {:?}, short reads: {:?}", a.err(), b.err()),
    }
});
