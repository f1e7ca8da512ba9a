use proptest::prelude::*;

use super::*;
use crate::{EventKind, MAX_NEURONS, MAX_PROCESSES, ProcessName, SafetyState};

/// The JSON Schema keywords the schemas use, checked as a validator does.
fn validate(schema: &Value, v: &Value, at: &str) -> Result<(), String> {
    let fail = |what: &str| Err(format!("{at}: {what} ({v})"));
    if let Some(any) = schema.get("anyOf").and_then(Value::as_array) {
        return if any.iter().any(|s| validate(s, v, at).is_ok()) {
            Ok(())
        } else {
            fail("none of anyOf")
        };
    }
    if let Some(e) = schema.get("enum").and_then(Value::as_array) {
        return if e.contains(v) {
            Ok(())
        } else {
            fail("not in enum")
        };
    }
    match schema.get("type").and_then(Value::as_str) {
        Some("object") => {
            let o = v.as_object().ok_or("no object")?;
            let props = schema["properties"].as_object().ok_or("no properties")?;
            for r in schema["required"].as_array().ok_or("no required")? {
                if !o.contains_key(r.as_str().unwrap()) {
                    return fail(&format!("{r} missing"));
                }
            }
            for (k, x) in o {
                let s = props
                    .get(k)
                    .ok_or_else(|| format!("{at}: {k} not in the schema"))?;
                validate(s, x, &format!("{at}.{k}"))?;
            }
            Ok(())
        }
        Some("array") => {
            let a = v.as_array().ok_or("no array")?;
            let n = a.len() as u64;
            if schema["minItems"].as_u64().is_some_and(|m| n < m)
                || schema["maxItems"].as_u64().is_some_and(|m| n > m)
            {
                return fail("length");
            }
            for (i, x) in a.iter().enumerate() {
                validate(&schema["items"], x, &format!("{at}[{i}]"))?;
            }
            Ok(())
        }
        Some("integer") => {
            let n = v.as_u64().ok_or(format!("{at}: no unsigned integer"))?;
            if schema["maximum"].as_u64().is_some_and(|m| n > m) {
                return fail("beyond maximum");
            }
            Ok(())
        }
        Some("number") if v.is_number() => Ok(()),
        Some("boolean") if v.is_boolean() => Ok(()),
        Some("string") => {
            let s = v.as_str().ok_or("no string")?;
            if schema["maxLength"]
                .as_u64()
                .is_some_and(|m| s.chars().count() as u64 > m)
            {
                return fail("too long");
            }
            Ok(())
        }
        t => fail(&format!("not of type {t:?}")),
    }
}

/// Writes, checks against the schema, reads back; the bits are the same (a NaN a NaN).
fn round_trip<T: Json + std::fmt::Debug>(x: &T, same: impl Fn(&T, &T) -> bool) -> String {
    let mut out = String::new();
    x.write_json(&mut out);
    let v: Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"));
    validate(&T::schema(), &v, "$").unwrap();
    let back = T::read_json(&v).unwrap();
    assert!(same(x, &back), "{x:?}\n{back:?}\n{out}");
    out
}

/// Bit-equal, every NaN taken as one.
fn same_f64(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

fn f64_any() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<f64>(),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(-0.0),
        Just(f64::MIN_POSITIVE / 3.0),
        -1e3..1e3f64,
    ]
}

fn sensor() -> impl Strategy<Value = MuscleSensor> {
    (f64_any(), f64_any(), f64_any(), any::<u8>(), any::<bool>()).prop_map(|(a, b, c, s, v)| {
        MuscleSensor {
            spindle_rad: a,
            spindle_velocity_rad_s: b,
            force_n: c,
            status: s,
            valid: v,
        }
    })
}

fn sensors() -> impl Strategy<Value = MuscleSensors> {
    (
        any::<u64>(),
        any::<u8>(),
        any::<bool>(),
        f64_any(),
        prop::collection::vec(sensor(), MAX_MUSCLES),
    )
        .prop_map(|(cycle, n, e, el, m)| MuscleSensors {
            cycle,
            muscle_count: n,
            has_elbow: e,
            elbow_rad: el,
            muscles: m.try_into().unwrap(),
        })
}

fn same_sensors(a: &MuscleSensors, b: &MuscleSensors) -> bool {
    a.cycle == b.cycle
        && a.muscle_count == b.muscle_count
        && a.has_elbow == b.has_elbow
        && same_f64(a.elbow_rad, b.elbow_rad)
        && a.muscles.iter().zip(&b.muscles).all(|(x, y)| {
            same_f64(x.spindle_rad, y.spindle_rad)
                && same_f64(x.spindle_velocity_rad_s, y.spindle_velocity_rad_s)
                && same_f64(x.force_n, y.force_n)
                && x.status == y.status
                && x.valid == y.valid
        })
}

proptest! {
    #[test]
    fn any_sensors_come_back_with_their_bits(s in sensors()) {
        round_trip(&s, same_sensors);
    }

    #[test]
    fn any_float_comes_back_with_its_bits(x in f64_any()) {
        round_trip(&x, |a, b| same_f64(*a, *b));
    }

    #[test]
    fn any_text_field_comes_back_with_its_bytes(
        bytes in prop::collection::vec(any::<u8>(), 32),
        text in "\\PC{0,40}",
    ) {
        let mut h = Heartbeat::new(&text, 7);
        round_trip(&h, |a, b| a == b);
        h.name = bytes.try_into().unwrap();
        round_trip(&h, |a, b| a == b);
    }
}

#[test]
fn text_fields_read_as_text_and_other_bytes_as_bytes() {
    let h = Heartbeat::new("muscle-node-3", 12);
    let out = round_trip(&h, |a, b| a == b);
    assert!(
        out.starts_with(r#"{"name":"muscle-node-3","pid":12,"#),
        "{out}"
    );
    let mut e = SupervisorEvent::new(
        1,
        2,
        EventKind::Stalled,
        Some(ProcessName::muscle_node(10)),
        SafetyState::Running,
        "quote \" and \\ and \n\u{1}",
    );
    round_trip(&e, |a, b| a == b);
    // a byte after the NUL: not text, kept as bytes
    e.detail[115] = 1;
    let out = round_trip(&e, |a, b| a == b);
    assert!(out.contains(r#""detail":[113,"#), "{out}");
}

#[test]
fn every_topic_has_a_schema_its_messages_meet() {
    let status = SupervisorStatus {
        cycle: 0,
        time_ns: u64::MAX,
        safety_state: 2,
        reason: text_field("running"),
        controller: 4,
        events: 3,
        process_count: 2,
        processes: [ProcessStatus {
            name: text_field("planner"),
            pid: 9,
            state: 1,
            restarts: 0,
            heartbeat_age_ms: u32::MAX,
        }; MAX_PROCESSES],
    };
    let mut weights = AdaptiveWeights::empty();
    weights.joint[2][MAX_NEURONS - 1] = -1.5e-300;
    let messages = [
        Message::Mocap(MocapFrame {
            cycle: 1,
            capture_time_s: 0.001,
            shoulder_wxyz: [1.0, 0.0, -0.0, 0.0],
        }),
        Message::JointState(JointState::default()),
        Message::LengthSample(std::sync::Arc::new(crate::LengthSample {
            cycle: 17,
            reading_cycle: 9,
            shoulder_wxyz: [0.5, 0.5, -0.5, 0.5],
            elbow_rad: 1.25,
            muscle_count: 11,
            lengths_m: [0.123_456_789_012_345_6; MAX_MUSCLES],
        })),
        Message::Reference(Reference::default()),
        Message::LinkStatus(crate::LinkStatus {
            time_ns: 5,
            state: crate::LinkState::Lost.code(),
            since_ns: 3,
            last_heard_ms: u32::MAX,
            losses: 2,
            host: text_field("lab"),
            mirrored: 77,
        }),
        Message::RemoteRequest(crate::RemoteRequest {
            id: u64::MAX,
            host: text_field("lab-2"),
            command: 2,
            controller: 0,
        }),
        Message::RemoteResponse(Box::new(crate::RemoteResponse {
            id: 1,
            host: text_field("lab"),
            accepted: false,
            safety_state: u8::MAX,
            text: text_field("the robot's tunnel: \"switch\" is not allowed"),
        })),
        Message::MuscleReferences(std::sync::Arc::new(MuscleReferences {
            cycle: 5,
            muscle_count: 11,
            controller: 4,
            qp_outcome: 1,
            joint_error: [0.1, f64::NAN, 0.0, 1e-9],
            joint_weight_norm: 2.0,
            muscle_weight_norm: 3.0,
            torque_margin_nm: 0.75,
            muscles: [MuscleReference::default(); MAX_MUSCLES],
        })),
        Message::MuscleCommand(MuscleCommand {
            cycle: 3,
            muscle: 10,
            voltage_v: -24.0,
        }),
        Message::Heartbeat(Heartbeat::new("sim", 1)),
        Message::SupervisorStatus(std::sync::Arc::new(status)),
        Message::SupervisorEvent(SupervisorEvent::new(
            0,
            0,
            EventKind::State,
            None,
            SafetyState::Running,
            "started",
        )),
        Message::Fault(FaultRequest::default()),
        Message::DriverStatus(DriverStatus::default()),
        Message::AdaptiveWeights(Box::new(weights)),
        Message::WeightsCheckpoint(Box::new(weights)),
        Message::BusStatus(BusStatus::default()),
        Message::Truth(std::sync::Arc::new(Truth::default())),
        Message::RecorderProgress(RecorderProgress { cycle: 4, pid: 2 }),
        Message::Log(Box::new(LogLine {
            time_ns: 1,
            level: crate::LogLevel::Warn.code(),
            name: text_field("muscle-node-3"),
            text: text_field("inputs invalid: ü"),
        })),
        Message::Journal(Box::new({
            let mut b = crate::JournalBatch::new("observer", 9);
            b.count = 2;
            b.entries[0] = crate::JournalEntry {
                time_ns: 12,
                key: 4,
                kind: crate::JournalKind::Message.code(),
                topic: Topic::Reference.code(),
                sender_pid: 31,
            };
            b
        })),
        Message::ProcessStart(Box::new(crate::ProcessStart::new(
            "controller",
            77,
            5,
            Some(crate::StartedBy {
                status_timeout_ns: 250_000_000,
                supervisor_pid: 70,
                system_cycle: 4_000,
            }),
            &["--robot".to_owned(), "/a b/\"quoted\".toml".to_owned()],
        ))),
        Message::CycleTimes(std::sync::Arc::new({
            let mut t = crate::CycleTimes::new(3);
            t.push(crate::CycleTime {
                cycle: 7,
                tick_late_ns: 41_000,
                latency_ns: 123_456,
                complete: true,
            });
            t
        })),
        Message::CanFrame(crate::CanFrame {
            sender: 3,
            id: 0x081,
            len: 8,
            data: {
                let mut d = [0; 64];
                d[..8].copy_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8]);
                d
            },
        }),
    ];
    let mut covered: Vec<Topic> = vec![Topic::MuscleSensors];
    for m in &messages {
        let topic = m.topic();
        covered.push(topic);
        let mut out = String::new();
        write_message(m, &mut out);
        let v: Value = serde_json::from_str(&out).unwrap();
        let s = schema(topic);
        assert_eq!(s["title"], schema_name(topic));
        validate(&s, &v, schema_name(topic)).unwrap();
        let back = read_message(topic, &v).unwrap();
        let mut again = String::new();
        write_message(&back, &mut again);
        assert_eq!(out, again, "{topic:?} reads back as written");
    }
    covered.sort_unstable();
    covered.dedup();
    assert_eq!(covered, Topic::ALL.to_vec(), "every topic tried");
    let frame = CanFrame {
        sender: 1,
        id: 0x200,
        len: 12,
        data: [0xab; 64],
    };
    round_trip(&frame, |a, b| a == b);
}

#[test]
fn what_is_not_the_message_says_which_field() {
    let mut out = String::new();
    Truth::default().write_json(&mut out);
    let mut v: Value = serde_json::from_str(&out).unwrap();
    v["force_n"][3] = json!("many");
    let e = Truth::read_json(&v).unwrap_err();
    assert_eq!(e.to_string(), "force_n[3]: \"many\" is no number");
    v["force_n"] = json!([1.0]);
    assert_eq!(
        Truth::read_json(&v).unwrap_err().to_string(),
        format!("force_n: 1 entries, not {MAX_MUSCLES}")
    );
    v.as_object_mut().unwrap().remove("cycle");
    assert_eq!(
        Truth::read_json(&v).unwrap_err().to_string(),
        "cycle: missing"
    );
    let mut hb = String::new();
    Heartbeat::new("x", 1).write_json(&mut hb);
    let mut v: Value = serde_json::from_str(&hb).unwrap();
    v["alarm"] = json!(300);
    assert_eq!(
        Heartbeat::read_json(&v).unwrap_err().to_string(),
        "alarm: 300 is no u8"
    );
    v["name"] = json!("x".repeat(32));
    assert!(
        Heartbeat::read_json(&v)
            .unwrap_err()
            .to_string()
            .starts_with("name: 32 bytes of text")
    );
    assert_eq!(
        Heartbeat::read_json(&json!([1])).unwrap_err().to_string(),
        "the message: no object (a process's heartbeat and cycle figures)"
    );
    assert!(read_message(Topic::CanBus, &json!({})).is_err());
}

#[test]
fn a_process_start_keeps_its_command_line_or_says_it_did_not_fit() {
    let args = vec!["--gains".to_owned(), "/r/run-files/gains.toml".to_owned()];
    let s = crate::ProcessStart::new("observer", 3, 10, None, &args);
    assert_eq!(s.args(), Some(args));
    let long = vec!["x".repeat(crate::MAX_ARGV_BYTES)];
    let s = crate::ProcessStart::new("observer", 3, 10, None, &long);
    assert!(s.argv_truncated);
    assert_eq!(
        s.args(),
        None,
        "a cut command line is none, not a wrong one"
    );
}

#[test]
fn every_topic_has_a_code_that_reads_back() {
    for t in Topic::ALL {
        assert_eq!(Topic::from_code(t.code()), Some(t));
    }
    assert_eq!(Topic::from_code(200), None);
}
