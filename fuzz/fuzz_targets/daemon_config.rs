//! The daemon's config file (`AxisConfig`): TOML text through parsing and every validation that
//! `ehsd --check-config` runs (the logger's, supervisor's and telemetry sections included).
#![no_main]

use ehsd::config::AxisConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = AxisConfig::from_toml(text);
    }
});
