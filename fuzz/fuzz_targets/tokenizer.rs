#![no_main]
//! `cargo +nightly fuzz run tokenizer`: see `flowhoi_fuzz_targets::heavy::tokenizer`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::heavy::tokenizer(data));
