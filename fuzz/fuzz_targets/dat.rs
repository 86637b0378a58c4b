//! Arbitrary bytes as a Prophesee DAT file: `DatReader` never panics, and reading the file
//! whole or by short reads gives the same events.
#![no_main]

use libfuzzer_sys::fuzz_target;
use panoptes_codec::dat::DatReader;
use panoptes_fuzz::{Trickle, check_readers};

fuzz_target!(|data: &[u8]| {
    let step = data.last().map_or(1, |b| usize::from(*b) + 1);
    match (
        DatReader::new(data),
        DatReader::new(Trickle::new(data, step)),
    ) {
        (Ok(mut a), Ok(mut b)) => {
            assert_eq!(a.header(), b.header());
            check_readers(&mut a, &mut b, 4096, step);
        }
        (Err(_), Err(_)) => {}
        (a, b) => panic!("whole: {:?}, short reads: {:?}", a.err(), b.err()),
    }
});
