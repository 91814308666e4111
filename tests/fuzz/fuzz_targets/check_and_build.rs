//! Fuzz target: see `sahbvh_fuzz::check_and_build`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| sahbvh_fuzz::check_and_build(data));
