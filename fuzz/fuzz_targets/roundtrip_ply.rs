#![no_main]
//! `cargo +nightly fuzz run roundtrip_ply`: see `flowhoi_fuzz_targets::roundtrip_ply`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::roundtrip_ply(data));
