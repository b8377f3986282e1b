#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| tc3r_fuzz::mp4(data));
