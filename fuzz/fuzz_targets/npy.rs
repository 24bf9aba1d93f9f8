#![no_main]
//! `cargo +nightly fuzz run npy`: see `flowhoi_fuzz_targets::npy`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::npy(data));
