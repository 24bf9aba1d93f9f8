#![no_main]
//! `cargo +nightly fuzz run init_state`: see `flowhoi_fuzz_targets::heavy::init_state`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::heavy::init_state(data));
