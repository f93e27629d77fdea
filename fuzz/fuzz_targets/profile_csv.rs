//! A profile CSV text (`t,position`) through the checks a `profile` reference's file gets.
#![no_main]

use ehsd::reference::{check_profile_csv, Interpolation};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let interp = if data.first().is_some_and(|b| b & 1 == 1) {
        Interpolation::Cubic
    } else {
        Interpolation::Linear
    };
    let _ = check_profile_csv(data, interp);
});
