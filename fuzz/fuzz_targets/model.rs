#![no_main]
//! `cargo fuzz run model`: see `derom::fuzz::model`.

libfuzzer_sys::fuzz_target!(|data: &[u8]| derom::fuzz::model(data));
