#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| heli_tests::fuzz_checks::radio_link::check(data));
