//! `ehs-logger --check` and the log reader on any bytes: the strict check, `--partial`, and
//! the lenient reader used by the tests and tools.
#![no_main]

use ehsd::logger::read::{read_bytes, validate};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let strict = validate(data, false);
    let partial = validate(data, true);
    // What passes the strict check passes --partial too, with the same samples.
    if let Ok(s) = &strict {
        let p = partial.as_ref().expect("a complete log is accepted with --partial");
        assert_eq!(s.telemetry.len(), p.telemetry.len());
    }
    let _ = read_bytes(data);
});
