#![no_main]
//! `cargo +nightly fuzz run roundtrip_npy`: see `flowhoi_fuzz_targets::roundtrip_npy`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::roundtrip_npy(data));
