//! Fuzz target: see `sahbvh_fuzz::scene_parse`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| sahbvh_fuzz::scene_parse(data));
