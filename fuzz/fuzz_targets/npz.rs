#![no_main]
//! `cargo +nightly fuzz run npz`: see `flowhoi_fuzz_targets::npz`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::npz(data));
