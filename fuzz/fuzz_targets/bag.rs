#![no_main]
//! MCAP bag reading and decoding (see `metapose::fuzzing::bag`).
//!
//! `BagReader` turns panics of the mcap crate on malformed records into `BagError::Damaged`
//! (`catch_unwind`); libFuzzer's panic hook would abort before that, so this target installs a
//! silent hook once. A panic that escapes metapose still aborts and is reported.
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| std::panic::set_hook(Box::new(|_| {})));
    metapose::fuzzing::bag(data)
});
