#![no_main]
//! `cargo +nightly fuzz run ply_scene`: see `flowhoi_fuzz_targets::ply_scene`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::ply_scene(data));
