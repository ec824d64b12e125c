//! Fuzz target `rig_file`: see `bodies.rs`.
#![no_main]

include!("bodies.rs");

libfuzzer_sys::fuzz_target!(|data: &[u8]| rig_file(data));
