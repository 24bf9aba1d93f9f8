#![no_main]
//! `cargo +nightly fuzz run obj`: see `flowhoi_fuzz_targets::heavy::obj`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::heavy::obj(data));
