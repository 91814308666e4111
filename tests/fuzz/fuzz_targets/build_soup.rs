//! Fuzz target: see `sahbvh_fuzz::build_soup`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| sahbvh_fuzz::build_soup(data));
