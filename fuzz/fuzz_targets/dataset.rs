#![no_main]
//! `cargo fuzz run dataset`: see `derom::fuzz::dataset`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| derom::fuzz::dataset(data));
