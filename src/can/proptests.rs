//! Property tests of the codec and the receive checks.

use proptest::prelude::*;

use super::*;

/// One valid sample of any data-carrying kind, encoded with `c`.
fn any_frame() -> impl Strategy<Value = RawFrame> {
    let c = Codec::default();
    prop_oneof![
        (-0.2f64..0.2, any::<bool>(), any::<u8>()).prop_map(move |(p, fault, counter)| {
            c.encode_position(&PositionSample { position_m: p, sensor_fault: fault, counter }).frame
        }),
        (0.0f64..4e7, 0.0f64..4e7, 0.0f64..4e7, any::<u8>()).prop_map(move |(a, b, s, counter)| {
            c.encode_pressure(&PressureSample { p_a_pa: a, p_b_pa: b, p_s_pa: s, counter }).frame
        }),
        (-100.0f64..100.0, any::<bool>(), 0u8..3, any::<u8>()).prop_map(
            move |(v, en, m, counter)| {
                c.encode_valve(&ValveSetpoint {
                    command_pct: v,
                    enable: en,
                    mode: ValveMode::from_bits(m).unwrap(),
                    counter,
                })
                .frame
            }
        ),
        (any::<u8>(), any::<u16>(), any::<u8>()).prop_map(move |(state, faults, counter)| c
            .encode_status(&ControllerStatus { state, faults, counter })),
    ]
}

/// A frame with hand-made payload bytes 0..=6 and a correct CRC.
fn sealed(id: u32, mut data: [u8; 8]) -> RawFrame {
    data[7] = frame_crc(id, &data);
    RawFrame::new(id, 8, data)
}

/// Any f64 including NaN, infinities and huge values.
fn wild_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        -1e9f64..1e9,
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    #[test]
    fn position_round_trip(p in -0.2f64..=0.2, counter: u8) {
        let c = Codec::default();
        let e = c.encode_position(&PositionSample { position_m: p, sensor_fault: false, counter });
        prop_assert!(!e.clamped);
        let Ok(Decoded::Position(q)) = c.decode(&e.frame) else { panic!("{:?}", c.decode(&e.frame)) };
        prop_assert!((q.position_m - p).abs() <= 0.5e-7 + 1e-15, "{} -> {}", p, q.position_m);
        prop_assert_eq!(q.counter, counter & 0x0F);
        prop_assert!(!q.sensor_fault);
    }

    #[test]
    fn faulty_sensor_is_rejected(p in -0.2f64..=0.2, counter: u8) {
        let c = Codec::default();
        let f = c.encode_position(&PositionSample { position_m: p, sensor_fault: true, counter }).frame;
        prop_assert_eq!(c.decode(&f), Err(Reject::SensorFault));
    }

    #[test]
    fn pressure_round_trip(a in 0.0f64..=4e7, b in 0.0f64..=4e7, s in 0.0f64..=4e7, counter: u8) {
        let c = Codec::default();
        let e = c.encode_pressure(&PressureSample { p_a_pa: a, p_b_pa: b, p_s_pa: s, counter });
        prop_assert!(!e.clamped);
        let Ok(Decoded::Pressure(q)) = c.decode(&e.frame) else { panic!() };
        for (x, y) in [(a, q.p_a_pa), (b, q.p_b_pa), (s, q.p_s_pa)] {
            prop_assert!((x - y).abs() <= 500.0 + 1e-6, "{} -> {}", x, y);
        }
        prop_assert_eq!(q.counter, counter & 0x0F);
    }

    #[test]
    fn valve_round_trip(v in -100.0f64..=100.0, enable: bool, mode in 0u8..3, counter: u8) {
        let c = Codec::default();
        let s = ValveSetpoint { command_pct: v, enable, mode: ValveMode::from_bits(mode).unwrap(), counter };
        let e = c.encode_valve(&s);
        prop_assert!(!e.clamped);
        let Ok(Decoded::Valve(q)) = c.decode(&e.frame) else { panic!() };
        prop_assert!((q.command_pct - v).abs() <= 0.5e-4 + 1e-12);
        prop_assert_eq!((q.enable, q.mode, q.counter), (enable, s.mode, counter & 0x0F));
    }

    #[test]
    fn status_round_trip(state: u8, faults: u16, counter: u8) {
        let c = Codec::default();
        let f = c.encode_status(&ControllerStatus { state, faults, counter });
        prop_assert_eq!(
            c.decode(&f),
            Ok(Decoded::Status(ControllerStatus { state, faults, counter: counter & 0x0F }))
        );
    }

    /// Whatever the controller computes, the frame on the bus is valid and in range, and
    /// `clamped` says whether the value had to be changed by more than rounding.
    #[test]
    fn encoding_saturates_any_value(p in wild_f64(), pr in wild_f64(), v in wild_f64()) {
        let c = Codec::default();
        let e = c.encode_position(&PositionSample { position_m: p, ..Default::default() });
        let Ok(Decoded::Position(q)) = c.decode(&e.frame) else { panic!() };
        prop_assert_eq!(e.clamped, p.is_nan() || p.abs() > 0.2 + 0.5e-7);
        if !p.is_nan() { prop_assert!((q.position_m - p.clamp(-0.2, 0.2)).abs() <= 0.5e-7 + 1e-15); }

        let e = c.encode_pressure(&PressureSample { p_a_pa: pr, p_b_pa: 1e5, p_s_pa: 2e7, counter: 0 });
        let Ok(Decoded::Pressure(q)) = c.decode(&e.frame) else { panic!() };
        prop_assert_eq!(e.clamped, !((-500.0..=4e7 + 500.0).contains(&pr)));
        if !pr.is_nan() { prop_assert!((q.p_a_pa - pr.clamp(0.0, 4e7)).abs() <= 500.0 + 1e-6); }

        let e = c.encode_valve(&c.setpoint_v(v, false, ValveMode::Off));
        let Ok(Decoded::Valve(q)) = c.decode(&e.frame) else { panic!() };
        let fs = crate::can::protocol::DEFAULT_VALVE_FULL_SCALE_V;
        let step = fs / 1.0e6;
        let q_v = c.v_from_pct(q.command_pct);
        prop_assert_eq!(e.clamped, v.is_nan() || v.abs() > fs + 0.5 * step);
        if v.is_nan() { prop_assert_eq!(q_v, 0.0); }
        else { prop_assert!((q_v - v.clamp(-fs, fs)).abs() <= 0.5 * step * (1.0 + 1e-9)); }
    }

    /// CRC-8 detects every single-byte error, so no corrupted byte yields a (different) valid
    /// frame: checked exhaustively over every byte and every nonzero xor.
    #[test]
    fn every_single_byte_corruption_is_bad_crc(f in any_frame()) {
        let c = Codec::default();
        for i in 0..8 {
            for x in 1..=255u8 {
                let mut g = f;
                g.data[i] ^= x;
                prop_assert_eq!(c.decode(&g), Err(Reject::BadCrc), "byte {} xor {:#x}", i, x);
            }
        }
    }

    /// A frame replayed on another of our ids fails (data id in the CRC).
    #[test]
    fn frame_on_wrong_id_is_rejected(f in any_frame(), other in 0usize..FrameKind::COUNT) {
        let c = Codec::default();
        let kind = FrameKind::ALL[other];
        prop_assume!(c.id(kind) != f.id);
        let g = RawFrame { id: c.id(kind), ..f };
        let want = if kind == FrameKind::Sync { Reject::WrongDlc } else { Reject::BadCrc };
        prop_assert_eq!(c.decode(&g), Err(want));
    }

    #[test]
    fn wrong_dlc_is_rejected(f in any_frame(), len in 0u8..=15) {
        let c = Codec::default();
        prop_assume!(len != 8);
        prop_assert_eq!(c.decode(&RawFrame { len, ..f }), Err(Reject::WrongDlc));
        let sync = RawFrame { len: len.max(1), ..c.encode_sync() };
        prop_assert_eq!(c.decode(&sync), Err(Reject::WrongDlc));
    }

    #[test]
    fn unknown_id_is_rejected(f in any_frame(), id in 0u32..0x800, flags in 0u32..8) {
        let c = Codec::default();
        let ours = FrameKind::ALL.iter().any(|k| c.id(*k) == id);
        let id = id | (flags << 29);
        prop_assume!(!ours || flags != 0);
        prop_assert_eq!(c.decode(&RawFrame { id, ..f }), Err(Reject::UnknownId));
    }

    #[test]
    fn out_of_range_is_rejected(pos_raw: i32, p_raw: u16, which in 0usize..3, v_raw: i32) {
        let c = Codec::default();
        let mut d = [0u8; 8];
        d[..4].copy_from_slice(&pos_raw.to_le_bytes());
        let r = c.decode(&sealed(0x181, d));
        prop_assert_eq!(r.is_err(), pos_raw.unsigned_abs() > 2_000_000);
        if let Err(e) = r { prop_assert_eq!(e, Reject::OutOfRange); }

        let mut d = [0u8; 8];
        d[2 * which..2 * which + 2].copy_from_slice(&p_raw.to_le_bytes());
        let r = c.decode(&sealed(0x182, d));
        prop_assert_eq!(r.is_err(), p_raw > 40_000);
        if let Err(e) = r { prop_assert_eq!(e, Reject::OutOfRange); }

        let mut d = [0u8; 8];
        d[..4].copy_from_slice(&v_raw.to_le_bytes());
        let r = c.decode(&sealed(0x201, d));
        prop_assert_eq!(r.is_err(), v_raw.unsigned_abs() > 1_000_000);
        if let Err(e) = r { prop_assert_eq!(e, Reject::OutOfRange); }
    }

    /// Counter classification against a model: +0 repeated and 1..7 behind (+9..+15) rejected,
    /// +1 in order, +2..+8 skipped (accepted, counted, `lost` = jump - 1); a frame following a
    /// rejected backward one resynchronises (accepted, a skip of 0 lost).
    #[test]
    fn counter_classification(start: u8, jumps in proptest::collection::vec(0u8..16, 1..40), f in any_frame()) {
        let c = Codec::default();
        let mut v = RxValidator::new(c);
        let with_counter = |n: u8| {
            let mut d = f.data;
            d[6] = (d[6] & 0xF0) | (n & 0x0F);
            sealed(f.id, d)
        };
        // Sensor-fault frames are rejected after the counter check; use the value verdict as is.
        let verdict = c.decode(&f).err();
        let first = v.accept(&with_counter(start));
        prop_assert_eq!(first.err(), verdict, "any counter is accepted first");
        let (mut n, mut lost, mut skips, mut stale) = (start & 0x0F, 0u64, 0u64, 0u64);
        let (mut last, mut behind) = (n, None::<u8>);
        for j in jumps {
            n = (n + j) & 0x0F;
            let r = v.accept(&with_counter(n));
            if behind.is_some_and(|b| n == (b + 1) & 0x0F) {
                skips += 1;
                prop_assert_eq!(r.err(), verdict, "resynchronised");
                (last, behind) = (n, None);
                continue;
            }
            match n.wrapping_sub(last) & 0x0F {
                0 => { stale += 1; prop_assert_eq!(r, Err(Reject::RepeatedCounter)); behind = None; }
                1 => { prop_assert_eq!(r.err(), verdict); (last, behind) = (n, None); }
                d @ 2..=8 => { skips += 1; lost += u64::from(d - 1); prop_assert_eq!(r.err(), verdict); (last, behind) = (n, None); }
                _ => { stale += 1; prop_assert_eq!(r, Err(Reject::RepeatedCounter)); behind = Some(n); }
            }
        }
        prop_assert_eq!(v.rejects().get(Reject::RepeatedCounter), stale);
        prop_assert_eq!(v.rejects().get(Reject::SkippedCounter), skips);
        prop_assert_eq!(v.lost(), lost);
    }

    /// A frame replayed into a live in-order stream (any older counter, 1..7 behind, or the
    /// same) is rejected and does not disturb the stream: every live frame is accepted in order.
    #[test]
    fn a_replay_in_a_live_stream_is_rejected(start: u8, len in 2usize..40, at in 0usize..38, back in 0u8..8, f in any_frame()) {
        let c = Codec::default();
        prop_assume!(c.decode(&f).is_ok());
        let mut v = RxValidator::new(c);
        let with_counter = |n: u8| {
            let mut d = f.data;
            d[6] = (d[6] & 0xF0) | (n & 0x0F);
            sealed(f.id, d)
        };
        let at = at.min(len - 1);
        for k in 0..len {
            let n = start.wrapping_add(k as u8) & 0x0F;
            prop_assert!(v.accept(&with_counter(n)).is_ok(), "live frame {k}");
            if k == at {
                prop_assert_eq!(v.accept(&with_counter(n.wrapping_sub(back) & 0x0F)), Err(Reject::RepeatedCounter));
            }
        }
        prop_assert_eq!(v.rejects().get(Reject::SkippedCounter), 0);
        prop_assert_eq!(v.rejects().get(Reject::RepeatedCounter), 1);
    }

    /// Overridden ids and scales are honoured and still round-trip within half a step.
    #[test]
    fn configured_protocol_round_trips(
        pos_step in 1e-8f64..1e-5, p_step in 10.0f64..1e4, fs in 1.0f64..30.0,
        base in 0x100u32..0x700, frac in 0.0f64..1.0,
    ) {
        let proto = CanProtocol {
            position_id: base, pressure_id: base + 1, valve_id: base + 2, status_id: base + 3,
            position_m_per_bit: pos_step, pressure_pa_per_bit: p_step, valve_full_scale_v: fs,
            ..Default::default()
        };
        let c = Codec::new(proto).unwrap();
        // Limits capped by the field width (i32 / u16 raw).
        let pos_lim = proto.position_limit_m.min(i32::MAX as f64 * pos_step);
        let p_lim = proto.pressure_limit_pa.min(u16::MAX as f64 * p_step);
        let x = (2.0 * frac - 1.0) * pos_lim * 0.999;
        let f = c.encode_position(&PositionSample { position_m: x, ..Default::default() }).frame;
        prop_assert_eq!(f.id, base);
        let Ok(Decoded::Position(q)) = c.decode(&f) else { panic!() };
        prop_assert!((q.position_m - x).abs() <= 0.5 * pos_step * (1.0 + 1e-9));
        let p = frac * p_lim * 0.999;
        let f = c.encode_pressure(&PressureSample { p_s_pa: p, ..Default::default() }).frame;
        let Ok(Decoded::Pressure(q)) = c.decode(&f) else { panic!() };
        prop_assert!((q.p_s_pa - p).abs() <= 0.5 * p_step * (1.0 + 1e-9));
        let v = (2.0 * frac - 1.0) * fs;
        let f = c.encode_valve(&c.setpoint_v(v, false, ValveMode::Off)).frame;
        prop_assert_eq!(f.id, base + 2);
        let Ok(Decoded::Valve(q)) = c.decode(&f) else { panic!() };
        prop_assert!((c.v_from_pct(q.command_pct) - v).abs() <= 0.5 * fs / 1.0e6 * (1.0 + 1e-9));
    }
}
