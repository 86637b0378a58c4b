//! Arbitrary bytes as EVT3 words through the streaming decoder: `count` equals what `decode`
//! writes, and a decode split at an input-chosen point equals the one-shot decode.
#![no_main]

use libfuzzer_sys::fuzz_target;
use panoptes_codec::evt::Evt3State;

fuzz_target!(|data: &[u8]| panoptes_fuzz::check_stream::<Evt3State>(data));
