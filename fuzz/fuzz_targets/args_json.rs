#![no_main]
//! `cargo +nightly fuzz run args_json`: see `flowhoi_fuzz_targets::heavy::args_json`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::heavy::args_json(data));
