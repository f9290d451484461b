#![no_main]
//! `cargo fuzz run outflow`: see `derom::fuzz::outflow`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| derom::fuzz::outflow(data));
