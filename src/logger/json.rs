//! JSON encoding of [`TelemetrySample`] for MCAP (one flat object, keys = [`FIELDS`] names),
//! its JSON Schema, and an exact decoder.
//!
//! f64 values are written in Rust's shortest round-trip form and integers as integers, so a
//! reader that parses numbers correctly gets every value back bit for bit; [`decode_sample`]
//! does (serde_json's default float parser is only "best effort"). JSON has no NaN or
//! infinity: a non-finite value is written as `null` (the daemon latches `non_finite` then).

use std::fmt::Write as _;

use serde_json::{json, Value};

use crate::telemetry::sample::{field_index, FieldType};
use crate::telemetry::{TelemetrySample, FIELDS};

/// Schema name of the telemetry channel (the iceoryx2 type name).
pub const TELEMETRY_SCHEMA_NAME: &str = "ehsd.TelemetrySample.v2";

/// The u64 fields, written from the struct (exact beyond 2^53, where `value()` is not).
fn exact_u64(s: &TelemetrySample, name: &str) -> Option<u64> {
    match name {
        "cycle" => Some(s.cycle),
        "period" => Some(s.period),
        "time_ns" => Some(s.time_ns),
        _ => None,
    }
}

/// Appends `v` as a JSON number (shortest round-trip form) or `null` if not finite.
pub fn push_f64(out: &mut String, v: f64) {
    if v.is_finite() {
        let _ = write!(out, "{v:?}");
    } else {
        out.push_str("null");
    }
}

/// Appends field `i` of `s` the way the JSON and the CSV carry it.
pub fn push_field(out: &mut String, s: &TelemetrySample, i: usize) {
    let f = &FIELDS[i];
    match f.ty {
        FieldType::F64 => push_f64(out, s.value(i)),
        FieldType::U64 => {
            let v = exact_u64(s, f.name).unwrap_or(s.value(i) as u64);
            let _ = write!(out, "{v}");
        }
        FieldType::U8 | FieldType::U16 | FieldType::U32 => {
            let _ = write!(out, "{}", s.value(i) as u64);
        }
        FieldType::I32 => {
            let _ = write!(out, "{}", s.value(i) as i64);
        }
    }
}

/// Writes `s` as one flat JSON object into `out` (cleared first).
pub fn encode_sample(s: &TelemetrySample, out: &mut String) {
    out.clear();
    out.push('{');
    for (i, f) in FIELDS.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push('"');
        out.push_str(f.name);
        out.push_str("\":");
        push_field(out, s, i);
    }
    out.push('}');
}

/// JSON Schema (draft 2020-12) of the telemetry messages, from [`FIELDS`].
pub fn telemetry_schema() -> Value {
    let mut props = serde_json::Map::new();
    for f in FIELDS {
        let ty = match f.ty {
            FieldType::F64 => json!(["number", "null"]),
            _ => json!("integer"),
        };
        props.insert(
            f.name.into(),
            json!({ "type": ty, "description": format!("{} [{}]", f.doc, f.unit) }),
        );
    }
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": TELEMETRY_SCHEMA_NAME,
        "description": "One 1 kHz control cycle of ehsd (docs/telemetry.md). null = non-finite.",
        "type": "object",
        "properties": props,
        "required": FIELDS.iter().map(|f| f.name).collect::<Vec<_>>(),
    })
}

/// A decoded telemetry message: every field as f64 in [`FIELDS`] order (NaN for `null`), and
/// the u64 fields exactly.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    pub values: Vec<f64>,
    pub cycle: u64,
    pub time_ns: u64,
}

impl Decoded {
    /// True if every field equals `s` bit for bit (f64 via `to_bits`, integers exactly).
    pub fn matches(&self, s: &TelemetrySample) -> bool {
        self.cycle == s.cycle
            && self.time_ns == s.time_ns
            && (0..FIELDS.len()).all(|i| self.values[i].to_bits() == s.value(i).to_bits())
    }

    /// Field `name`, if it exists.
    pub fn get(&self, name: &str) -> Option<f64> {
        field_index(name).map(|i| self.values[i])
    }
}

/// Decodes a message written by [`encode_sample`] with exact number parsing; the error names
/// the offending key or token.
pub fn decode_sample(data: &[u8]) -> Result<Decoded, String> {
    let text = std::str::from_utf8(data).map_err(|e| format!("not UTF-8: {e}"))?;
    let body = text
        .trim()
        .strip_prefix('{')
        .and_then(|t| t.strip_suffix('}'))
        .ok_or("not a JSON object")?;
    let mut values = vec![f64::NAN; FIELDS.len()];
    let mut seen = vec![false; FIELDS.len()];
    let (mut cycle, mut time_ns) = (None, None);
    for pair in body.split(',') {
        let (k, v) = pair.split_once(':').ok_or_else(|| format!("bad member {pair:?}"))?;
        let name = k.trim().trim_matches('"');
        let i = field_index(name).ok_or_else(|| format!("unknown field {name:?}"))?;
        let v = v.trim();
        seen[i] = true;
        if FIELDS[i].ty == FieldType::F64 {
            values[i] = if v == "null" {
                f64::NAN
            } else {
                v.parse().map_err(|_| format!("{name}: not a number: {v:?}"))?
            };
        } else {
            let n: u64 =
                v.parse().map_err(|_| format!("{name}: not an unsigned integer: {v:?}"))?;
            values[i] = n as f64;
            match name {
                "cycle" => cycle = Some(n),
                "time_ns" => time_ns = Some(n),
                _ => {}
            }
        }
    }
    if let Some(i) = seen.iter().position(|s| !s) {
        return Err(format!("field {:?} missing", FIELDS[i].name));
    }
    Ok(Decoded {
        values,
        cycle: cycle.ok_or("cycle missing")?,
        time_ns: time_ns.ok_or("time_ns missing")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn the_u64_fields_are_exactly_cycle_and_time_ns() {
        let names: Vec<_> =
            FIELDS.iter().filter(|f| f.ty == FieldType::U64).map(|f| f.name).collect();
        assert_eq!(names, ["cycle", "period", "time_ns"], "exact_u64 must list every u64 field");
    }

    #[test]
    fn encoding_is_valid_json_that_matches_the_schema_keys() {
        let mut s = TelemetrySample {
            cycle: 7,
            time_ns: u64::MAX - 1,
            rho: 1e-300,
            u_v: -0.0,
            flags: 9,
            ..Default::default()
        };
        s.rejects[6] = u32::MAX;
        s.e_m = f64::NAN;
        let mut out = String::new();
        encode_sample(&s, &mut out);
        let v: Value = serde_json::from_str(&out).unwrap();
        let schema = telemetry_schema();
        let props = schema["properties"].as_object().unwrap();
        assert_eq!(v.as_object().unwrap().len(), FIELDS.len());
        for (k, val) in v.as_object().unwrap() {
            let ty = &props[k]["type"];
            if *ty == json!("integer") {
                assert!(val.is_u64(), "{k} = {val}");
            } else {
                assert!(val.is_f64() || val.is_null(), "{k} = {val}");
            }
        }
        assert!(v["e_m"].is_null());
        let d = decode_sample(out.as_bytes()).unwrap();
        assert_eq!((d.cycle, d.time_ns), (7, u64::MAX - 1), "u64 beyond 2^53 exact");
        assert_eq!(d.get("rejects_sensor_fault"), Some(u32::MAX as f64));
        assert!(d.get("e_m").unwrap().is_nan());
        assert_eq!(d.get("u_v").unwrap().to_bits(), (-0.0f64).to_bits());
    }

    #[test]
    fn decode_errors_name_the_problem() {
        assert!(decode_sample(b"[1]").unwrap_err().contains("not a JSON object"));
        assert!(decode_sample(b"{\"cycle\":1}").unwrap_err().contains("missing"));
        assert!(decode_sample(b"{\"cycles\":1}").unwrap_err().contains("\"cycles\""));
        assert!(decode_sample(b"{\"cycle\":-1}").unwrap_err().contains("cycle"));
    }

    proptest! {
        /// Any finite values come back bit for bit.
        #[test]
        fn roundtrip_is_bitwise(bits in prop::collection::vec(any::<u64>(), 20), cycle in any::<u64>(), t in any::<u64>(), r in any::<u32>(), st in any::<u8>()) {
            let f = |k: usize| {
                let v = f64::from_bits(bits[k]);
                if v.is_finite() { v } else { k as f64 * 0.1 }
            };
            let s = TelemetrySample {
                cycle, period: cycle / 2, time_ns: t, yd_m: f(0), yd_dot_mps: f(1), x1_meas_m: f(2), x1_m: f(3), x2_mps: f(4),
                x3_pa: f(5), p_a_pa: f(6), p_b_pa: f(7), p_l_pa: f(8), e_m: f(9), rho: f(10), e_lo_m: f(11),
                e_hi_m: f(12), z1: f(13), z2: f(14), z3: f(15), s1: f(16), s2: f(17), u_raw_v: f(18), u_v: f(19),
                rejects: [r; 7], latency_ns: r, work_ns: r / 3, version: 1, fault_bits: r as u16, state: st,
                controller: st / 2, flags: st ^ 5, _pad: [0; 11],
            };
            let mut out = String::new();
            encode_sample(&s, &mut out);
            let d = decode_sample(out.as_bytes()).unwrap();
            prop_assert!(d.matches(&s), "{out}");
        }
    }
}
