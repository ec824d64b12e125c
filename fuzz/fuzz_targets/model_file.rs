//! Fuzz target `model_file`: see `bodies.rs`.
#![no_main]

include!("bodies.rs");

libfuzzer_sys::fuzz_target!(|data: &[u8]| model_file(data));
