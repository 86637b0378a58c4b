//! Arbitrary bytes as EVT2 words through the streaming decoder: `count` equals what `decode`
//! writes, and a decode split at an input-chosen point equals the one-shot decode.
#![no_main]

use libfuzzer_sys::fuzz_target;
use panoptes_codec::evt::Evt2State;

fuzz_target!(|data: &[u8]| panoptes_fuzz::check_stream::<Evt2State>(data));
