#![no_main]
//! `cargo +nightly fuzz run grab_npz`: see `flowhoi_fuzz_targets::grab_npz`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::grab_npz(data));
