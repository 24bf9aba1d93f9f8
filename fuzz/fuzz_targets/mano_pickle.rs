#![no_main]
//! `cargo +nightly fuzz run mano_pickle`: see `flowhoi_fuzz_targets::mano_pickle`.
libfuzzer_sys::fuzz_target!(|data: &[u8]| flowhoi_fuzz_targets::mano_pickle(data));
