//! Fuzz target `bvh_file`: see `bodies.rs`.
#![no_main]

include!("bodies.rs");

libfuzzer_sys::fuzz_target!(|data: &[u8]| bvh_file(data));
