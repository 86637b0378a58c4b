//! Arbitrary bytes as an AEDAT 4.0 file: `next_packet` until the end or an error never panics,
//! frames hold `width * height * bytes_per_pixel` bytes, and when every packet decodes the
//! `EventReader` view (whole or by short reads) gives the same events.
#![no_main]

use libfuzzer_sys::fuzz_target;
use panoptes_codec::aedat::{Aedat4Reader, Packet};
use panoptes_fuzz::{End, MAX_EVENTS, Trickle, drain};

fuzz_target!(|data: &[u8]| {
    let Ok(mut reader) = Aedat4Reader::new(data) else {
        return;
    };
    let mut events = Vec::new();
    let mut clean = false;
    // Every packet consumes at least its 8-byte header, so this ends.
    while events.len() < MAX_EVENTS {
        match reader.next_packet() {
            Ok(None) => {
                clean = true;
                // The end is sticky.
                assert!(matches!(reader.next_packet(), Ok(None)));
                break;
            }
            Ok(Some(Packet::Events { events: e, .. })) => events.extend(e),
            Ok(Some(Packet::Frame { frame, .. })) => {
                let want = u64::from(frame.width)
                    * u64::from(frame.height)
                    * frame.format.bytes_per_pixel() as u64;
                assert_eq!(frame.pixels.len() as u64, want, "frame size");
            }
            Ok(Some(_)) => {}
            Err(_) => break,
        }
    }
    if !clean {
        return;
    }
    let step = data.last().map_or(1, |b| usize::from(*b) + 1);
    for (input, max) in [
        (
            &mut Trickle::new(data, usize::MAX) as &mut dyn std::io::Read,
            4096,
        ),
        (&mut Trickle::new(data, step), step),
    ] {
        let mut r = Aedat4Reader::new(input).expect("header parsed once already");
        let (got, end) = drain(&mut r, max);
        assert_eq!(
            end,
            End::Clean,
            "next_packet ended cleanly but read did not"
        );
        assert_eq!(got, events, "read() events != next_packet() events");
    }
});
