#![no_main]
//! `cargo fuzz run scenario`: see `derom::fuzz::scenario`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| derom::fuzz::scenario(data));
