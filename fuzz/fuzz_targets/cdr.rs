#![no_main]
//! CDR decoding of every message type metapose reads (see `metapose::fuzzing::cdr`).
libfuzzer_sys::fuzz_target!(|data: &[u8]| metapose::fuzzing::cdr(data));
