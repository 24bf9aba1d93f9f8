#![no_main]
//! `cargo +nightly fuzz run roundtrip_glb`: see `flowhoi_fuzz_targets::roundtrip_glb`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::roundtrip_glb(data));
