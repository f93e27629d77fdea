//! A `[reference]` table (config file or `reference` command) through parsing and
//! `Reference::new`, then sampled at a few times: a spec that passes must give a finite demand.
#![no_main]

use ehsd::reference::{Reference, ReferenceSpec};
use libfuzzer_sys::fuzz_target;
use serde::Deserialize;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(table) = text.parse::<toml::Table>() else { return };
    let Ok(spec) = ReferenceSpec::deserialize(toml::Value::Table(table)) else { return };
    let Ok(mut r) = Reference::new(&spec) else { return };
    r.start(0.0, 0.0);
    for t in [0.0, 1e-3, 0.5, 1.0, 7.3, 100.0, 3600.0] {
        let d = r.sample(t);
        assert!(
            d.yd_m.is_finite() && d.yd_dot_mps.is_finite() && d.yd_ddot_mps2.is_finite(),
            "accepted reference {spec:?} gives {d:?} at t = {t}"
        );
    }
});
