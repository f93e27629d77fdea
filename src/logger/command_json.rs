//! JSON encoding of the daemon's [`CommandRecord`]s for MCAP (`/ehsd/<instance>/commands`),
//! its JSON Schema, and the way back to the request (for `ehs-sim replay`).

use serde_json::{json, Value};

use crate::telemetry::command::{CommandKind, CommandRecord, CommandRequest, COMMAND_VERSION};

/// Schema name of the commands channel (the iceoryx2 type name).
pub const COMMAND_SCHEMA_NAME: &str = "ehsd.CommandRecord.v1";

/// `c` as a JSON object: the cycle it acts from, the result, and the request's fields (its
/// text as a string; the deadline is the client's clock and not replayed).
pub fn encode_command(c: &CommandRecord) -> Value {
    let r = &c.request;
    json!({
        "cycle": c.cycle,
        "result": c.result,
        "kind": r.kind,
        "kind_name": r.command_kind().map_or("unknown", CommandKind::name),
        "source": r.source,
        "arg_u32": r.arg_u32,
        "deadline_ns": r.deadline_ns,
        "text": r.text().unwrap_or(""),
    })
}

/// The record of a logged message (the inverse of [`encode_command`]).
pub fn decode_command(v: &Value) -> Result<CommandRecord, String> {
    let u = |k: &str| v[k].as_u64().ok_or_else(|| format!("command record: no integer {k:?}"));
    let kind = u("kind")? as u32;
    let kind = CommandKind::from_u32(kind).ok_or_else(|| format!("unknown command kind {kind}"))?;
    let request = CommandRequest::new(kind, u("source")? as u32)
        .with_arg(u("arg_u32")? as u32)
        .with_deadline_ns(u("deadline_ns")?)
        .with_text(v["text"].as_str().unwrap_or(""))?;
    Ok(CommandRecord {
        cycle: u("cycle")?,
        version: COMMAND_VERSION,
        result: u("result")? as u32,
        request,
    })
}

/// JSON Schema (draft 2020-12) of the command messages.
pub fn command_schema() -> Value {
    let int = |d: &str| json!({ "type": "integer", "description": d });
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": COMMAND_SCHEMA_NAME,
        "description": "a command ehsd acted on (docs/telemetry.md, \"ehs-logger\")",
        "type": "object",
        "properties": {
            "cycle": int("telemetry cycle of the first sample that ran with the command"),
            "result": int("CommandResult code (0 ok)"),
            "kind": int("CommandKind code"),
            "kind_name": { "type": "string", "description": "CommandKind name" },
            "source": int("0 operator, 1 supervisor"),
            "arg_u32": int("the request's integer argument (controller code)"),
            "deadline_ns": int("the request's deadline, CLOCK_MONOTONIC ns (0: none)"),
            "text": { "type": "string", "description": "the request's TOML text" },
        },
        "required": ["cycle", "result", "kind", "kind_name", "source", "arg_u32", "deadline_ns", "text"],
        "additionalProperties": false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_survives_the_json_round_trip() {
        let request = CommandRequest::new(CommandKind::SetGains, 0)
            .with_arg(1)
            .with_deadline_ns(77)
            .with_text("kp_per_s = 30.0\n")
            .unwrap();
        let c = CommandRecord { cycle: 1234, version: COMMAND_VERSION, result: 0, request };
        let v = encode_command(&c);
        assert_eq!(v["kind_name"], "set-gains");
        assert_eq!(decode_command(&v).unwrap(), c);
        assert!(decode_command(&json!({"kind": 99})).is_err());
        let s = command_schema();
        let keys = s["properties"].as_object().unwrap();
        assert!(v.as_object().unwrap().keys().all(|k| keys.contains_key(k)));
    }
}
