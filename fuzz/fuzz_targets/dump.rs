#![no_main]
//! `cargo fuzz run dump`: see `derom::fuzz::dump`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| derom::fuzz::dump(data));
