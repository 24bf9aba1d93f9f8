#![no_main]
//! `cargo +nightly fuzz run roundtrip_npz`: see `flowhoi_fuzz_targets::roundtrip_npz`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::roundtrip_npz(data));
