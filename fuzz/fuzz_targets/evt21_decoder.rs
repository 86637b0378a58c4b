//! Arbitrary bytes as EVT 2.1 words (both half-word orders) through the streaming decoder:
//! `count` equals what `decode` writes, and a split decode equals the one-shot decode.
#![no_main]

use libfuzzer_sys::fuzz_target;
use panoptes_codec::evt::Evt21State;

fuzz_target!(|data: &[u8]| {
    panoptes_fuzz::check_stream::<Evt21State<false>>(data);
    panoptes_fuzz::check_stream::<Evt21State<true>>(data);
});
