//! ehs-ctl's logic, apart from the command line: the TOML text of `reference` and `gains`
//! requests, and the response as text or JSON. Only syntax is checked here; the daemon
//! validates the meaning (docs/telemetry.md, "ehs-ctl").

use std::path::Path;

use serde_json::json;

use crate::telemetry::codes::{DaemonState, FaultKind};
use crate::telemetry::status::STATUS_FLAGS;
use crate::telemetry::{CommandKind, CommandResponse, CommandResult, StatusSample};

/// `DaemonState` code → name (`unknown` for a code no daemon sends).
pub fn state_name(code: u8) -> &'static str {
    DaemonState::name_of_code(code)
}

pub use crate::telemetry::codes::controller_name;

/// Names of the set fault bits; bits without a name read `bitN`.
pub fn fault_names(bits: u16) -> Vec<String> {
    FaultKind::names_of_bits(bits)
}

/// Names of the set `STATUS_*` flags.
pub fn flag_names(flags: u8) -> Vec<&'static str> {
    STATUS_FLAGS.into_iter().filter(|(b, _)| flags & b != 0).map(|(_, n)| n).collect()
}

/// The result's name as printed.
pub fn result_name(r: &CommandResponse) -> &'static str {
    match r.command_result() {
        Some(CommandResult::Ok) => "ok",
        Some(CommandResult::Rejected) => "rejected",
        Some(CommandResult::Timeout) => "timeout",
        None => "unknown",
    }
}

/// The response as one JSON object (plus the status sample, if one was read).
pub fn response_json(
    kind: CommandKind,
    r: &CommandResponse,
    status: Option<&StatusSample>,
) -> serde_json::Value {
    let mut v = json!({
        "command": kind.name(),
        "result": result_name(r),
        "message": r.message(),
        "cycle": r.cycle,
        "state": state_name(r.state),
        "controller": controller_name(r.controller),
        "fault_bits": r.fault_bits,
        "faults": fault_names(r.fault_bits),
        "flags": flag_names(r.flags),
    });
    if let Some(s) = status {
        v["status"] = json!({
            "uptime_s": s.uptime_ns as f64 * 1e-9,
            "enabled_cycles": s.enabled_cycles,
            "overruns": s.overruns,
            "missed_cycles": s.missed_cycles,
            "envelope_violations": s.envelope_violations,
            "saturated_cycles": s.saturated_cycles,
            "commands_applied": s.commands_applied,
            "commands_rejected": s.commands_rejected,
            "rt_fifo": s.rt_fifo == 1,
            "rt_priority": s.rt_priority,
            "work_p99_us": s.work.p99_ns as f64 * 1e-3,
            "latency_p99_us": s.latency.p99_ns as f64 * 1e-3,
        });
    }
    v
}

/// The response as text lines.
pub fn response_text(
    kind: CommandKind,
    r: &CommandResponse,
    status: Option<&StatusSample>,
) -> String {
    let faults = fault_names(r.fault_bits);
    let flags = flag_names(r.flags);
    let mut s = format!(
        "{}: {}{}{}\nstate {}, controller {}, faults {}, flags {}, cycle {}",
        kind.name(),
        result_name(r),
        if r.message().is_empty() { "" } else { ": " },
        r.message(),
        state_name(r.state),
        controller_name(r.controller),
        if faults.is_empty() { "none".into() } else { faults.join(",") },
        if flags.is_empty() { "none".into() } else { flags.join(",") },
        r.cycle,
    );
    if let Some(st) = status {
        s.push_str(&format!(
            "\nuptime {:.1} s, enabled cycles {}, overruns {}, envelope violations {}, commands applied {} rejected {}",
            st.uptime_ns as f64 * 1e-9,
            st.enabled_cycles,
            st.overruns,
            st.envelope_violations,
            st.commands_applied,
            st.commands_rejected
        ));
    }
    s
}

/// A TOML key as ehs-ctl accepts it: bare words joined by dots (`k1`, `rho.rho_inf`).
pub fn check_key(key: &str) -> Result<(), String> {
    let ok = !key.is_empty()
        && key.split('.').all(|w| {
            !w.is_empty() && w.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        });
    if ok {
        Ok(())
    } else {
        Err(format!("{key:?} is not a key (letters, digits, _ and -, parts joined by dots)"))
    }
}

/// `key=value` of `--set` as a TOML line; the value must be a TOML value (number, true/false,
/// "string", array).
pub fn set_line(arg: &str) -> Result<String, String> {
    let (key, value) = arg
        .split_once('=')
        .ok_or_else(|| format!("--set {arg:?}: expected KEY=VALUE, e.g. k1=150"))?;
    let (key, value) = (key.trim(), value.trim());
    check_key(key).map_err(|e| format!("--set {arg:?}: {e}"))?;
    let line = format!("{key} = {value}");
    toml::from_str::<toml::Table>(&line).map_err(|_| {
        format!("--set {arg:?}: {value:?} is not a TOML value (a number, true/false, or a quoted \"string\")")
    })?;
    Ok(line)
}

/// Lines joined, checked to be one valid TOML table (a key given twice is an error).
pub fn table_text(lines: &[String]) -> Result<String, String> {
    let text = lines.join("\n") + "\n";
    toml::from_str::<toml::Table>(&text).map_err(|e| e.to_string().trim_end().to_owned())?;
    Ok(text)
}

/// The `[reference]` table of a TOML file, as text; a relative profile `path` is made absolute
/// against the file's folder (the daemon has another working directory).
pub fn reference_from_file(path: &Path) -> Result<String, String> {
    let shown = path.display();
    let text = std::fs::read_to_string(path).map_err(|e| format!("{shown}: {e}"))?;
    let mut doc: toml::Table =
        toml::from_str(&text).map_err(|e| format!("{shown}: {}", e.to_string().trim_end()))?;
    let mut table = match doc.remove("reference") {
        Some(toml::Value::Table(t)) => t,
        Some(_) => return Err(format!("{shown}: `reference` must be a table ([reference])")),
        None => return Err(format!("{shown}: no [reference] table")),
    };
    if let Some(toml::Value::String(p)) = table.get("path") {
        let p = Path::new(p);
        if p.is_relative() {
            let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
            let abs =
                std::path::absolute(dir.join(p)).map_err(|e| format!("{shown}: path: {e}"))?;
            table.insert("path".into(), toml::Value::String(abs.to_string_lossy().into_owned()));
        }
    }
    toml::to_string(&table).map_err(|e| format!("{shown}: {e}"))
}

/// A CSV profile as a `[reference]` table (`kind = "profile"`, absolute path) plus `extra` lines.
pub fn reference_from_csv(csv: &Path, extra: &[String]) -> Result<String, String> {
    if !csv.is_file() {
        return Err(format!("--csv {}: no such file", csv.display()));
    }
    let abs = std::path::absolute(csv).map_err(|e| format!("--csv {}: {e}", csv.display()))?;
    let path = toml::Value::String(abs.to_string_lossy().into_owned());
    let mut lines = vec!["kind = \"profile\"".to_owned(), format!("path = {path}")];
    lines.extend_from_slice(extra);
    table_text(&lines)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::status::{STATUS_INTERLOCK, STATUS_SUPERVISOR_ALIVE};

    #[test]
    fn set_lines_are_toml_or_refused_with_the_argument_named() {
        assert_eq!(set_line("k1=150").unwrap(), "k1 = 150");
        assert_eq!(set_line("rho.rho_inf = 0.001").unwrap(), "rho.rho_inf = 0.001");
        assert_eq!(set_line("name=\"x\"").unwrap(), "name = \"x\"");
        for bad in ["k1", "=3", "k 1=3", "k1=abc", "k1=", "a..b=1"] {
            let e = set_line(bad).unwrap_err();
            assert!(e.contains(&format!("{bad:?}")), "{bad}: {e}");
        }
        let e = table_text(&[set_line("k1=1").unwrap(), set_line("k1=2").unwrap()]).unwrap_err();
        assert!(e.contains("k1"), "{e}");
    }

    #[test]
    fn reference_file_table_is_extracted_and_paths_made_absolute() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("ref.toml");
        std::fs::write(
            &f,
            "[reference]\nkind = \"profile\"\npath = \"p.csv\"\nblend_s = 0.5\n[other]\nx = 1\n",
        )
        .unwrap();
        let text = reference_from_file(&f).unwrap();
        let t: toml::Table = toml::from_str(&text).unwrap();
        assert_eq!(t["kind"].as_str(), Some("profile"));
        assert_eq!(t["path"].as_str().unwrap(), dir.path().join("p.csv").to_str().unwrap());
        assert_eq!(t["blend_s"].as_float(), Some(0.5));
        assert!(!t.contains_key("other"));
        std::fs::write(&f, "[limits]\nx = 1\n").unwrap();
        assert!(reference_from_file(&f).unwrap_err().contains("no [reference] table"));
        std::fs::write(&f, "[reference\n").unwrap();
        assert!(reference_from_file(&f).unwrap_err().contains("ref.toml"));
    }

    #[test]
    fn names_of_bits() {
        assert_eq!(fault_names(0b100_0100), ["position_limit", "non_finite"]);
        assert_eq!(fault_names(1 << 7 | 1 << 9 | 1 << 12), ["interlock", "stall", "bit12"]);
        assert_eq!(
            flag_names(STATUS_INTERLOCK | STATUS_SUPERVISOR_ALIVE),
            ["interlock", "supervisor_alive"]
        );
        let mut r = CommandResponse::new(CommandResult::Rejected, "k1: out of bounds");
        r.state = 2;
        let v = response_json(CommandKind::SetGains, &r, None);
        assert_eq!(
            (v["result"].as_str(), v["state"].as_str()),
            (Some("rejected"), Some("enabled"))
        );
        assert!(response_text(CommandKind::SetGains, &r, None)
            .starts_with("set-gains: rejected: k1: out of bounds"));
    }
}
