//! `config/ehsd.dbc` and the codec must never drift apart: every message and signal of the
//! DBC is compared with `ehsd::can::MESSAGES`, and frames encoded by the codec are decoded here
//! with the DBC's own start bits and factors (an independent bit extractor) to the same values.

use can_dbc::{ByteOrder, Dbc, MessageId, MultiplexIndicator, NumericValue, Signal, ValueType};
use ehsd::can::*;
use proptest::prelude::*;

fn load() -> Dbc {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/ehsd.dbc");
    let text = std::fs::read_to_string(path).expect("read config/ehsd.dbc");
    Dbc::try_from(text.as_str()).unwrap_or_else(|e| panic!("parse {path}: {e}"))
}

fn num(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()) || a == b
}

fn dbc_message<'a>(dbc: &'a Dbc, spec: &MessageSpec) -> &'a can_dbc::Message {
    dbc.messages
        .iter()
        .find(|m| m.name == spec.name)
        .unwrap_or_else(|| panic!("message {} missing from DBC", spec.name))
}

/// Raw value of a little-endian DBC signal, read bit by bit (not the codec's code path).
fn dbc_raw(sig: &Signal, data: &[u8; 8]) -> i64 {
    assert_eq!(sig.byte_order, ByteOrder::LittleEndian);
    let mut raw: u64 = 0;
    for i in 0..sig.size {
        let bit = sig.start_bit + i;
        let b = (data[(bit / 8) as usize] >> (bit % 8)) & 1;
        raw |= u64::from(b) << i;
    }
    if sig.value_type == ValueType::Signed && raw >> (sig.size - 1) & 1 == 1 {
        (raw | !((1u64 << sig.size) - 1)) as i64
    } else {
        raw as i64
    }
}

fn dbc_physical(dbc: &Dbc, id: u32, name: &str, data: &[u8; 8]) -> f64 {
    let sig = dbc.signal_by_name(MessageId::Standard(id as u16), name).unwrap();
    dbc_raw(sig, data) as f64 * sig.factor + sig.offset
}

/// Bits of `data` that no DBC signal of the message covers.
fn uncovered_bits(msg: &can_dbc::Message, data: &[u8; 8]) -> u64 {
    let mut covered = 0u64;
    for s in &msg.signals {
        for i in 0..s.size {
            covered |= 1 << (s.start_bit + i);
        }
    }
    u64::from_le_bytes(*data) & !covered
}

#[test]
fn every_message_and_signal_matches_the_codec_table() {
    let dbc = load();
    assert_eq!(dbc.messages.len(), MESSAGES.len(), "DBC has messages the codec does not know");
    for spec in &MESSAGES {
        let m = dbc_message(&dbc, spec);
        assert_eq!(m.id, MessageId::Standard(spec.default_id as u16), "{} id", spec.name);
        assert_eq!(
            spec.default_id,
            CanProtocol::default().id(spec.kind),
            "{} default id",
            spec.name
        );
        assert_eq!(m.size, u64::from(spec.dlc), "{} DLC", spec.name);
        assert_eq!(m.signals.len(), spec.signals.len(), "{} signal count", spec.name);
        for s in spec.signals {
            let d = m
                .signals
                .iter()
                .find(|d| d.name == s.name)
                .unwrap_or_else(|| panic!("{}.{} missing from DBC", spec.name, s.name));
            let ctx = format!("{}.{}", spec.name, s.name);
            assert_eq!(d.start_bit, u64::from(s.start_bit), "{ctx} start bit");
            assert_eq!(d.size, u64::from(s.len), "{ctx} length");
            assert!(s.little_endian);
            assert_eq!(d.byte_order, ByteOrder::LittleEndian, "{ctx} byte order");
            let vt = if s.signed { ValueType::Signed } else { ValueType::Unsigned };
            assert_eq!(d.value_type, vt, "{ctx} signedness");
            assert!(close(d.factor, s.factor), "{ctx} factor {} vs codec {}", d.factor, s.factor);
            assert_eq!(d.offset, s.offset, "{ctx} offset");
            assert!(close(num(&d.min), s.min), "{ctx} min");
            assert!(close(num(&d.max), s.max), "{ctx} max");
            assert_eq!(d.unit, s.unit, "{ctx} unit");
            assert_eq!(d.multiplexer_indicator, MultiplexIndicator::Plain, "{ctx} multiplexing");
        }
    }
}

#[test]
fn default_scaling_is_the_dbc_scaling() {
    let dbc = load();
    let c = Codec::default();
    let factor = |id: u32, name: &str| {
        dbc.signal_by_name(MessageId::Standard(id as u16), name).unwrap().factor
    };
    assert!(close(factor(0x181, "Position"), c.position_m_per_bit()));
    assert!(close(factor(0x182, "PressureA"), c.pressure_pa_per_bit()));
    // The valve command is in % of spool stroke: 100 % is raw 1 000 000 and the codec's
    // full scale in volts, whatever the volts are.
    let cmd = dbc.signal_by_name(MessageId::Standard(0x201), "ValveCommand").unwrap();
    assert_eq!(cmd.unit, "%");
    assert!(close(num(&cmd.max), 100.0) && close(num(&cmd.min), -100.0));
    assert!(close(factor(0x201, "ValveCommand") * 1e6, 100.0));
    for fs in [10.0, CanProtocol::default().valve_full_scale_v] {
        let c = Codec::new(CanProtocol { valve_full_scale_v: fs, ..Default::default() }).unwrap();
        assert!(close(c.pct_from_v(fs), num(&cmd.max)), "{fs} V is 100 %");
    }
}

#[test]
fn valve_mode_value_table_matches_enum() {
    let dbc = load();
    let vals = dbc
        .value_descriptions_for_signal(MessageId::Standard(0x201), "ValveMode")
        .expect("VAL_ ValveMode");
    assert_eq!(vals.len(), ValveMode::ALL.len());
    for mode in ValveMode::ALL {
        let v =
            vals.iter().find(|v| v.id == mode as i64).unwrap_or_else(|| panic!("{mode:?} missing"));
        assert_eq!(v.description, mode.name());
        assert_eq!(ValveMode::from_bits(mode as u8), Some(mode));
    }
    // Mode 3 is not defined: no value, and the DBC's range stops at 2.
    assert_eq!(ValveMode::from_bits(3), None);
    let sig = dbc.signal_by_name(MessageId::Standard(0x201), "ValveMode").unwrap();
    assert_eq!(num(&sig.max), 2.0);
}

/// One item of a message comment's "Layout:" list: a name (a signal or `reserved`) and the bits.
#[derive(Debug)]
struct LayoutItem {
    name: String,
    start_bit: u64,
    len: u64,
}

/// Parses `Layout: Name bytes 0-3; Other byte 4 bit 0; reserved byte 4 bits 1-7; ...` from a
/// message comment (byte ranges inclusive; bits within the byte).
fn parse_layout(comment: &str) -> Vec<LayoutItem> {
    let list = comment.split("Layout:").nth(1).unwrap_or_else(|| panic!("no Layout: in {comment}"));
    let list = list.trim().trim_end_matches('.');
    let range = |s: &str| -> (u64, u64) {
        let mut it =
            s.split('-').map(|n| n.parse::<u64>().unwrap_or_else(|_| panic!("bad range {s}")));
        let a = it.next().unwrap();
        (a, it.next().unwrap_or(a))
    };
    list.split(';')
        .map(|item| {
            let w: Vec<&str> = item.split_whitespace().collect();
            assert!(
                w.len() == 3 || w.len() == 5,
                "layout item `{item}` is not `NAME byte(s) A[-B] [bit(s) C[-D]]`"
            );
            assert!(matches!(w[1], "byte" | "bytes"), "`{item}`");
            let (b0, b1) = range(w[2]);
            assert_eq!(w[1] == "bytes", b1 > b0, "`{item}`: byte vs bytes");
            let (start_bit, len) = if w.len() == 5 {
                assert!(matches!(w[3], "bit" | "bits") && b0 == b1, "`{item}`");
                let (c0, c1) = range(w[4]);
                assert!(c1 < 8, "`{item}`");
                (8 * b0 + c0, c1 - c0 + 1)
            } else {
                (8 * b0, 8 * (b1 - b0 + 1))
            };
            LayoutItem { name: w[0].to_owned(), start_bit, len }
        })
        .collect()
}

#[test]
fn every_message_comment_states_the_byte_layout_of_its_signals() {
    let dbc = load();
    for spec in MESSAGES.iter().filter(|m| m.dlc > 0) {
        let m = dbc_message(&dbc, spec);
        let id = MessageId::Standard(spec.default_id as u16);
        let comment =
            dbc.message_comment(id).unwrap_or_else(|| panic!("{} has no comment", spec.name));
        let items = parse_layout(comment);
        let mut covered = 0u64;
        for it in &items {
            let bits = if it.len == 64 { u64::MAX } else { ((1u64 << it.len) - 1) << it.start_bit };
            assert_eq!(covered & bits, 0, "{}: `{}` overlaps another item", spec.name, it.name);
            covered |= bits;
            if it.name != "reserved" {
                let sig = m.signals.iter().find(|s| s.name == it.name).unwrap_or_else(|| {
                    panic!("{}: comment names `{}`, not a signal", spec.name, it.name)
                });
                assert_eq!(
                    (sig.start_bit, sig.size),
                    (it.start_bit, it.len),
                    "{}: comment puts {} at bit {} length {}, the signal is {}|{}",
                    spec.name,
                    it.name,
                    it.start_bit,
                    it.len,
                    sig.start_bit,
                    sig.size
                );
            }
        }
        for sig in &m.signals {
            assert_eq!(
                items.iter().filter(|it| it.name == sig.name).count(),
                1,
                "{}: signal {} is not in the comment's layout exactly once",
                spec.name,
                sig.name
            );
        }
        assert_eq!(
            covered,
            u64::MAX >> (64 - 8 * spec.dlc),
            "{}: layout leaves bits undescribed",
            spec.name
        );
    }
}

#[test]
fn every_signal_comment_states_sign_and_unit() {
    let dbc = load();
    for spec in &MESSAGES {
        let id = MessageId::Standard(spec.default_id as u16);
        for s in spec.signals {
            let c = dbc
                .signal_comment(id, s.name)
                .unwrap_or_else(|| panic!("{} has no comment", s.name));
            let lower = c.to_lowercase();
            let says_unsigned = lower.contains("unsigned");
            let says_signed = lower.replace("unsigned", "").contains("signed");
            assert_eq!(
                (says_signed, says_unsigned),
                (s.signed, !s.signed),
                "{}: sign: {c}",
                s.name
            );
            if !s.unit.is_empty() {
                assert!(
                    c.contains(s.unit),
                    "{}: comment does not name the unit {}: {c}",
                    s.name,
                    s.unit
                );
            }
        }
    }
}

#[test]
fn crc_comments_name_the_polynomial() {
    let dbc = load();
    for spec in MESSAGES.iter().filter(|m| m.kind.has_counter_and_crc()) {
        let crc = spec.signals.iter().find(|s| s.name.ends_with("Crc")).unwrap();
        let c = dbc
            .signal_comment(MessageId::Standard(spec.default_id as u16), crc.name)
            .unwrap_or_default();
        assert!(c.contains("SAE-J1850") && c.contains("0x1D"), "{}: {c}", crc.name);
    }
}

/// Checks every DBC signal of `frame` against `expect` (name, physical value) and that the codec
/// set no bit outside the DBC's signals.
fn check_frame(dbc: &Dbc, kind: FrameKind, frame: &RawFrame, expect: &[(&str, f64)]) {
    let spec = kind.spec();
    let msg = dbc_message(dbc, spec);
    assert_eq!(frame.len as u64, msg.size);
    assert_eq!(uncovered_bits(msg, &frame.data), 0, "codec wrote reserved bits of {}", spec.name);
    assert_eq!(expect.len(), msg.signals.len(), "test covers every signal of {}", spec.name);
    for (name, want) in expect {
        let got = dbc_physical(dbc, spec.default_id, name, &frame.data);
        assert!(close(got, *want), "{}.{name}: DBC says {got}, codec {want}", spec.name);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn position_codec_agrees_with_dbc(pos in -0.25f64..0.25, fault: bool, counter in 0u8..16) {
        let dbc = load();
        let c = Codec::default();
        let s = PositionSample { position_m: pos, sensor_fault: fault, counter };
        let f = c.encode_position(&s).frame;
        let q = c.quantise_position(&PositionSample { sensor_fault: false, ..s }).unwrap();
        check_frame(&dbc, FrameKind::Position, &f, &[
            ("Position", q.position_m),
            ("PositionSensorFault", f64::from(u8::from(fault))),
            ("PositionCounter", f64::from(counter)),
            ("PositionCrc", f64::from(frame_crc(f.id, &f.data))),
        ]);
        let dbc_pos = dbc_physical(&dbc, 0x181, "Position", &f.data);
        let step = c.position_m_per_bit();
        prop_assert!((dbc_pos - pos.clamp(-0.2, 0.2)).abs() <= 0.5 * step + 1e-15);
    }

    #[test]
    fn pressure_codec_agrees_with_dbc(pa in 0.0f64..4.0e7, pb in 0.0f64..4.0e7, ps in 0.0f64..4.0e7, counter in 0u8..16) {
        let dbc = load();
        let c = Codec::default();
        let s = PressureSample { p_a_pa: pa, p_b_pa: pb, p_s_pa: ps, counter };
        let f = c.encode_pressure(&s).frame;
        let q = c.quantise_pressure(&s);
        check_frame(&dbc, FrameKind::Pressure, &f, &[
            ("PressureA", q.p_a_pa),
            ("PressureB", q.p_b_pa),
            ("PressureS", q.p_s_pa),
            ("PressureCounter", f64::from(counter)),
            ("PressureCrc", f64::from(frame_crc(f.id, &f.data))),
        ]);
        for (name, p) in [("PressureA", pa), ("PressureB", pb), ("PressureS", ps)] {
            prop_assert!((dbc_physical(&dbc, 0x182, name, &f.data) - p).abs() <= 500.0 + 1e-6);
        }
    }

    #[test]
    fn valve_codec_agrees_with_dbc(cmd in -1612.0f64..1612.0, enable: bool, mode in 0u8..3, counter in 0u8..16) {
        let dbc = load();
        let c = Codec::default();
        // The controller's volts, converted by the codec, come out of the DBC as %.
        let s = ValveSetpoint { counter, ..c.setpoint_v(cmd, enable, ValveMode::from_bits(mode).unwrap()) };
        let f = c.encode_valve(&s).frame;
        let q = c.quantise_valve(&s);
        check_frame(&dbc, FrameKind::Valve, &f, &[
            ("ValveCommand", q.command_pct),
            ("ValveEnable", f64::from(u8::from(enable))),
            ("ValveMode", f64::from(mode)),
            ("ValveCounter", f64::from(counter)),
            ("ValveCrc", f64::from(frame_crc(f.id, &f.data))),
        ]);
        let pct = dbc_physical(&dbc, 0x201, "ValveCommand", &f.data);
        prop_assert!((pct - 100.0 * cmd / CanProtocol::default().valve_full_scale_v).abs() <= 0.5e-4 + 1e-12);
    }

    #[test]
    fn status_codec_agrees_with_dbc(state: u8, faults: u16, counter in 0u8..16) {
        let dbc = load();
        let c = Codec::default();
        let f = c.encode_status(&ControllerStatus { state, faults, counter });
        check_frame(&dbc, FrameKind::Status, &f, &[
            ("CtrlState", f64::from(state)),
            ("CtrlFaults", f64::from(faults)),
            ("CtrlCounter", f64::from(counter)),
            ("CtrlCrc", f64::from(frame_crc(f.id, &f.data))),
        ]);
    }
}
