#![no_main]
//! `cargo +nightly fuzz run ply_mesh`: see `flowhoi_fuzz_targets::ply_mesh`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::ply_mesh(data));
