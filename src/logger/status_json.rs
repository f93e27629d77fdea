//! JSON encoding of the 10 Hz [`StatusSample`] for MCAP, and a JSON Schema derived from it.
//!
//! The encoder destructures the struct without `..`, so a new field fails to compile here
//! until it is logged.

use serde_json::{json, Map, Value};

use crate::telemetry::status::HistStats;
use crate::telemetry::StatusSample;

/// Schema name of the status channel (the iceoryx2 type name).
pub const STATUS_SCHEMA_NAME: &str = "ehsd.StatusSample.v1";

fn hist(h: &HistStats) -> Value {
    let HistStats { count, p50_ns, p99_ns, p999_ns, max_ns, log2 } = h;
    json!({ "count": count, "p50_ns": p50_ns, "p99_ns": p99_ns, "p999_ns": p999_ns, "max_ns": max_ns, "log2": log2 })
}

/// `s` as a JSON object (nested: `latency`, `work`; arrays: `rejects`, `*.log2`).
pub fn encode_status(s: &StatusSample) -> Value {
    let StatusSample {
        cycle,
        time_ns,
        uptime_ns,
        config_hash,
        overruns,
        missed_cycles,
        long_cycles,
        enabled_cycles,
        saturated_cycles,
        envelope_violations,
        held_sample_cycles,
        sensor_timeouts,
        frames_accepted_position,
        frames_accepted_pressure,
        frames_lost,
        rx_budget_exhausted,
        tx_sent,
        tx_dropped,
        tx_link_down,
        telemetry_published,
        telemetry_failed,
        commands_applied,
        commands_rejected,
        fault_cycle,
        rejects,
        latency,
        work,
        rt_priority,
        version,
        fault_bits,
        rt_fifo,
        rt_memory_locked,
        rt_dma_latency_held,
        bus,
        state,
        controller,
        flags,
        _pad,
    } = s;
    json!({
        "cycle": cycle, "time_ns": time_ns, "uptime_ns": uptime_ns, "config_hash": config_hash,
        "overruns": overruns, "missed_cycles": missed_cycles, "long_cycles": long_cycles,
        "enabled_cycles": enabled_cycles, "saturated_cycles": saturated_cycles,
        "envelope_violations": envelope_violations, "held_sample_cycles": held_sample_cycles,
        "sensor_timeouts": sensor_timeouts, "frames_accepted_position": frames_accepted_position,
        "frames_accepted_pressure": frames_accepted_pressure, "frames_lost": frames_lost,
        "rx_budget_exhausted": rx_budget_exhausted, "tx_sent": tx_sent, "tx_dropped": tx_dropped,
        "tx_link_down": tx_link_down, "telemetry_published": telemetry_published,
        "telemetry_failed": telemetry_failed, "commands_applied": commands_applied,
        "commands_rejected": commands_rejected, "fault_cycle": fault_cycle, "rejects": rejects,
        "latency": hist(latency), "work": hist(work), "rt_priority": rt_priority,
        "version": version, "fault_bits": fault_bits, "rt_fifo": rt_fifo,
        "rt_memory_locked": rt_memory_locked, "rt_dma_latency_held": rt_dma_latency_held,
        "bus": bus, "state": state, "controller": controller, "flags": flags,
    })
}

/// JSON Schema of a value's shape: objects, arrays (of the first element's shape), integers
/// and numbers.
pub fn schema_of(v: &Value) -> Value {
    match v {
        Value::Object(m) => {
            let props: Map<String, Value> =
                m.iter().map(|(k, v)| (k.clone(), schema_of(v))).collect();
            let required: Vec<&String> = m.keys().collect();
            json!({ "type": "object", "properties": props, "required": required })
        }
        Value::Array(a) => {
            json!({ "type": "array", "items": a.first().map(schema_of).unwrap_or(json!({})) })
        }
        Value::Number(n) if n.is_f64() => json!({ "type": "number" }),
        Value::Number(_) => json!({ "type": "integer" }),
        Value::Bool(_) => json!({ "type": "boolean" }),
        Value::String(_) => json!({ "type": "string" }),
        Value::Null => json!({}),
    }
}

/// JSON Schema of the status messages.
pub fn status_schema() -> Value {
    let mut s = schema_of(&encode_status(&StatusSample::default()));
    s["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    s["title"] = json!(STATUS_SCHEMA_NAME);
    s["description"] = json!("ehsd loop statistics and state at 10 Hz (docs/telemetry.md)");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_values_and_schema_agree() {
        let mut s = StatusSample {
            cycle: 12,
            overruns: 3,
            rt_priority: -1,
            flags: 8,
            ..Default::default()
        };
        s.rejects[4] = 5;
        s.latency.log2[31] = 77;
        s.work.p99_ns = 42;
        let v = encode_status(&s);
        assert_eq!(
            (v["cycle"].as_u64(), v["overruns"].as_u64(), v["rt_priority"].as_i64()),
            (Some(12), Some(3), Some(-1))
        );
        assert_eq!(v["rejects"][4], 5);
        assert_eq!(v["latency"]["log2"][31], 77);
        assert_eq!(v["work"]["p99_ns"], 42);
        assert!(v.get("_pad").is_none());
        let schema = status_schema();
        assert_eq!(schema["properties"].as_object().unwrap().len(), v.as_object().unwrap().len());
        assert_eq!(schema["properties"]["latency"]["properties"]["log2"]["type"], "array");
        assert_eq!(schema["properties"]["cycle"]["type"], "integer");
    }
}
