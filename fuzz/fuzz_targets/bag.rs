#![no_main]
//! MCAP bag reading and decoding (see `metapose::fuzzing::bag`).
libfuzzer_sys::fuzz_target!(|data: &[u8]| metapose::fuzzing::bag(data));
