//! Every message as JSON, with its JSON Schema: what a recording holds (the viewers
//! roboticists use, Foxglove and PlotJuggler, decode JSON with a JSON Schema without generated
//! code) and what a replay reads back.
//!
//! The encoding is exact, so that a replay feeds the cores the very bits that were recorded:
//! a finite `f64` is written as the shortest decimal that parses back to the same bits (Rust's
//! `{:?}`; `-0.0` keeps its sign), a non-finite one as the string `"NaN"`, `"inf"` or
//! `"-inf"` (a NaN's payload is not kept: every NaN reads back as the quiet NaN); a
//! NUL-padded text field as its text when it is text (UTF-8 up to the first NUL, zeros after),
//! else as its bytes. Codes (safety state, controller, ...) stay the bytes that crossed.
//!
//! Writing appends to a `String` the caller keeps (no allocation once it has grown); reading
//! takes a parsed [`serde_json::Value`] and names the field that is wrong.

use std::fmt::Write as _;

use serde_json::{Map, Value, json};

use crate::{
    AdaptiveWeights, BusStatus, CanFrame, CycleTime, CycleTimes, DriverStatus, FaultRequest,
    Heartbeat, JointState, JournalBatch, JournalEntry, LengthSample, LinkStatus, LogLine,
    MAX_MUSCLES, Message, MocapFrame, MuscleCommand, MuscleReference, MuscleReferences,
    MuscleSensor, MuscleSensors, ProcessStart, ProcessStatus, RecorderProgress, Reference,
    RemoteRequest, RemoteResponse, SupervisorEvent, SupervisorStatus, Topic, Truth, text_field,
};

/// Why a JSON value is not the message it should be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: {reason}", if .field.is_empty() { "the message" } else { .field.as_str() })]
pub struct JsonError {
    /// Where in the message (`muscles[3].force_n`; empty: the message itself).
    pub field: String,
    pub reason: String,
}

impl JsonError {
    fn new(reason: impl Into<String>) -> Self {
        Self {
            field: String::new(),
            reason: reason.into(),
        }
    }

    fn within(mut self, field: &str) -> Self {
        self.field = if self.field.is_empty() {
            field.to_owned()
        } else if self.field.starts_with('[') {
            format!("{field}{}", self.field)
        } else {
            format!("{field}.{}", self.field)
        };
        self
    }
}

/// A value that has a JSON form and a JSON Schema.
pub trait Json: Sized {
    /// Appends the JSON of `self`.
    fn write_json(&self, out: &mut String);
    /// The value from its JSON.
    ///
    /// # Errors
    /// It is not the JSON of such a value.
    fn read_json(v: &Value) -> Result<Self, JsonError>;
    /// Its JSON Schema.
    fn schema() -> Value;
}

macro_rules! unsigned {
    ($($t:ty),*) => {$(
        impl Json for $t {
            fn write_json(&self, out: &mut String) {
                let _ = write!(out, "{self}");
            }
            fn read_json(v: &Value) -> Result<Self, JsonError> {
                v.as_u64()
                    .and_then(|n| <$t>::try_from(n).ok())
                    .ok_or_else(|| JsonError::new(format!("{v} is no {}", stringify!($t))))
            }
            fn schema() -> Value {
                json!({"type": "integer", "minimum": 0, "maximum": <$t>::MAX})
            }
        }
    )*};
}
unsigned!(u8, u16, u32, u64);

impl Json for bool {
    fn write_json(&self, out: &mut String) {
        out.push_str(if *self { "true" } else { "false" });
    }
    fn read_json(v: &Value) -> Result<Self, JsonError> {
        v.as_bool()
            .ok_or_else(|| JsonError::new(format!("{v} is no boolean")))
    }
    fn schema() -> Value {
        json!({"type": "boolean"})
    }
}

impl Json for f64 {
    fn write_json(&self, out: &mut String) {
        if self.is_finite() {
            let _ = write!(out, "{self:?}");
        } else if self.is_nan() {
            out.push_str("\"NaN\"");
        } else if *self > 0.0 {
            out.push_str("\"inf\"");
        } else {
            out.push_str("\"-inf\"");
        }
    }
    fn read_json(v: &Value) -> Result<Self, JsonError> {
        match v {
            Value::Number(n) => n
                .as_f64()
                .ok_or_else(|| JsonError::new(format!("{n} is no number"))),
            Value::String(s) => match s.as_str() {
                "NaN" => Ok(f64::NAN),
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                _ => Err(JsonError::new(format!("\"{s}\" is no number"))),
            },
            _ => Err(JsonError::new(format!("{v} is no number"))),
        }
    }
    fn schema() -> Value {
        json!({"anyOf": [{"type": "number"}, {"enum": ["NaN", "inf", "-inf"]}]})
    }
}

impl<T: Json, const N: usize> Json for [T; N] {
    fn write_json(&self, out: &mut String) {
        out.push('[');
        for (i, x) in self.iter().enumerate() {
            if i > 0 {
                out.push(',');
            }
            x.write_json(out);
        }
        out.push(']');
    }
    fn read_json(v: &Value) -> Result<Self, JsonError> {
        let a = v
            .as_array()
            .ok_or_else(|| JsonError::new(format!("no array of {N}")))?;
        if a.len() != N {
            return Err(JsonError::new(format!("{} entries, not {N}", a.len())));
        }
        let mut items = Vec::with_capacity(N);
        for (i, x) in a.iter().enumerate() {
            items.push(T::read_json(x).map_err(|e| e.within(&format!("[{i}]")))?);
        }
        items
            .try_into()
            .map_err(|_| JsonError::new("the entries changed in number"))
    }
    fn schema() -> Value {
        json!({"type": "array", "items": T::schema(), "minItems": N, "maxItems": N})
    }
}

/// Appends `s` as a JSON string.
pub fn write_str(s: &str, out: &mut String) {
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if u32::from(c) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
}

/// A NUL-padded text field: its text when it is one, else its bytes.
fn write_text<const N: usize>(field: &[u8; N], out: &mut String) {
    let end = field.iter().position(|&b| b == 0).unwrap_or(N);
    match std::str::from_utf8(&field[..end]) {
        Ok(s) if end < N && field[end..].iter().all(|&b| b == 0) => write_str(s, out),
        _ => field.write_json(out),
    }
}

fn read_text<const N: usize>(v: &Value) -> Result<[u8; N], JsonError> {
    match v {
        Value::String(s) if s.len() < N && !s.contains('\0') => Ok(text_field(s)),
        Value::String(s) => Err(JsonError::new(format!(
            "{} bytes of text (or a NUL): more than the field's {}",
            s.len(),
            N - 1
        ))),
        _ => <[u8; N]>::read_json(v),
    }
}

fn text_schema<const N: usize>() -> Value {
    json!({"anyOf": [{"type": "string", "maxLength": N - 1}, <[u8; N]>::schema()]})
}

fn field<'a>(o: &'a Map<String, Value>, name: &str) -> Result<&'a Value, JsonError> {
    o.get(name).ok_or_else(|| JsonError::new("missing"))
}

/// `record!(Type "what it is" { field: type, name: text[32], ... })`: the JSON, the reading
/// and the schema of a message struct, field by field in their order.
macro_rules! record {
    ($t:ident $what:literal { $($f:ident : $kind:tt $([$n:literal])?),* $(,)? }) => {
        impl Json for $t {
            fn write_json(&self, out: &mut String) {
                out.push('{');
                let mut _first = true;
                $(
                    if !_first {
                        out.push(',');
                    }
                    _first = false;
                    out.push_str(concat!("\"", stringify!($f), "\":"));
                    record!(@write $kind $([$n])?, &self.$f, out);
                )*
                out.push('}');
            }
            fn read_json(v: &Value) -> Result<Self, JsonError> {
                let o = v
                    .as_object()
                    .ok_or_else(|| JsonError::new(concat!("no object (", $what, ")")))?;
                Ok(Self {
                    $(
                        $f: field(o, stringify!($f))
                            .and_then(|v| record!(@read $kind $([$n])?, v))
                            .map_err(|e| e.within(stringify!($f)))?,
                    )*
                })
            }
            fn schema() -> Value {
                let mut properties = Map::new();
                $(
                    properties.insert(stringify!($f).to_owned(), record!(@schema $kind $([$n])?));
                )*
                json!({
                    "type": "object",
                    "description": $what,
                    "properties": properties,
                    "required": [$(stringify!($f)),*],
                })
            }
        }
    };
    (@write text [$n:literal], $v:expr, $out:expr) => { write_text::<$n>($v, $out) };
    (@write $t:ty, $v:expr, $out:expr) => { Json::write_json($v, $out) };
    (@read text [$n:literal], $v:expr) => { read_text::<$n>($v) };
    (@read $t:ty, $v:expr) => { <$t as Json>::read_json($v) };
    (@schema text [$n:literal]) => { text_schema::<$n>() };
    (@schema $t:ty) => { <$t as Json>::schema() };
}

type Neurons = [f64; crate::MAX_NEURONS];
type Processes = [ProcessStatus; crate::MAX_PROCESSES];
type Entries = [JournalEntry; crate::JOURNAL_BATCH];
type Cycles = [CycleTime; crate::CYCLE_TIMES_BATCH];
// the `text[2048]` of `ProcessStart::argv` below
const _: () = assert!(crate::MAX_ARGV_BYTES == 2048);

record!(MuscleSensor "one muscle's sensors" {
    spindle_rad: f64, spindle_velocity_rad_s: f64, force_n: f64, status: u8, valid: bool,
});
record!(MuscleSensors "the gateway's sensors of a cycle" {
    cycle: u64, muscle_count: u8, has_elbow: bool, elbow_rad: f64,
    muscles: [MuscleSensor; MAX_MUSCLES],
});
record!(MocapFrame "a motion-capture frame of the shoulder" {
    cycle: u64, capture_time_s: f64, shoulder_wxyz: [f64; 4],
});
record!(JointState "the observer's estimate" {
    cycle: u64, valid: bool, shoulder_wxyz: [f64; 4], elbow_rad: f64, q_dot: [f64; 4],
    frame_age_s: f64,
});
record!(LengthSample "a sample of the muscle lengths for learning them on" {
    cycle: u64, reading_cycle: u64, shoulder_wxyz: [f64; 4], elbow_rad: f64, muscle_count: u8,
    lengths_m: [f64; MAX_MUSCLES],
});
record!(LinkStatus "a remote host's link to the robot" {
    time_ns: u64, state: u8, since_ns: u64, last_heard_ms: u32, losses: u32, host: text[32],
    mirrored: u64,
});
record!(RemoteRequest "a request to the robot's supervisor from a remote host" {
    id: u64, host: text[32], command: u8, controller: u8,
});
record!(RemoteResponse "the robot's tunnel's answer to a remote request" {
    id: u64, host: text[32], accepted: bool, safety_state: u8, text: text[96],
});
record!(Reference "the planner's reference of a cycle" {
    cycle: u64, shoulder_wxyz: [f64; 4], elbow_rad: f64, q_dot: [f64; 4],
    q_ddot: [f64; 4], phase: u8, pose: u8,
});
record!(MuscleReference "one muscle's reference from the high level" {
    force_n: f64, lr_m_s: f64, length_rate_m_s: f64, valid: bool,
});
record!(MuscleReferences "the high level's muscle references" {
    cycle: u64, muscle_count: u8, controller: u8, qp_outcome: u8, joint_error: [f64; 4],
    joint_weight_norm: f64, muscle_weight_norm: f64, torque_margin_nm: f64,
    muscles: [MuscleReference; MAX_MUSCLES],
});
record!(MuscleCommand "a muscle node's voltage of a cycle" {
    cycle: u64, muscle: u8, voltage_v: f64,
});
record!(CanFrame "a CAN FD frame on the emulated bus" {
    sender: u32, id: u16, len: u8, data: [u8; 64],
});
record!(Heartbeat "a process's heartbeat and cycle figures" {
    name: text[32], pid: u32, seq: u64, cycle: u64, cycles_run: u64, deadline_misses: u64,
    latency_p50_ns: u64, latency_p99_ns: u64, latency_max_ns: u64, latency_p999_ns: u64,
    late_inputs: u64, cpu_time_ns: u64, jitter_p50_ns: u64, jitter_p99_ns: u64,
    jitter_p999_ns: u64, jitter_max_ns: u64, rejected_inputs: u64, alarm: u8, law: u8,
});
record!(ProcessStatus "one process in the supervisor's status" {
    name: text[32], pid: u32, state: u8, restarts: u32, heartbeat_age_ms: u32,
});
record!(SupervisorStatus "the supervisor's view of the system" {
    time_ns: u64, cycle: u64, safety_state: u8, reason: text[96], controller: u8, events: u64,
    process_count: u8, processes: Processes,
});
record!(AdaptiveWeights "the high level's adaptive weights" {
    cycle: u64, pid: u32, controller: u8, muscle_count: u8, joint_neurons: u16,
    muscle_neurons: u16, joint: [Neurons; 4], muscle: [Neurons; MAX_MUSCLES],
});
record!(SupervisorEvent "an entry of the supervisor's event log" {
    seq: u64, time_ns: u64, kind: u8, safety_state: u8, process: u16, detail: text[116],
});
record!(BusStatus "the gateway's bus figures" {
    cycle: u64, time_ns: u64, frames_sent: u64, frames_received: u64, accepted: u64,
    rejected_length: u64, rejected_crc: u64, rejected_unknown: u64, rejected_repeated: u64,
    rejected_stale: u64, rejected_malformed: u64, rejected_future: u64,
    rejected_sequence: u64, rejected_mac: u64, lost: u64, foreign: u64, kernel_drops: u64,
    outages: u64, missing_commands: u64, bus_load_percent: f64,
});
record!(FaultRequest "a fault for the simulated robot" {
    kind: u8, muscle: u8, rate: f64, param: f64, duration_ms: u32, seed: u64,
});
record!(DriverStatus "what the simulated robot's motor drivers did" {
    time_ns: u64, steps: u64, steps_without_commands: u64, last_command_ns: u64,
    last_command_step: u64, all_cut_step: u64, cut: u8, muscle_count: u8, all_cut_ns: u64,
    max_abs_voltage_v: f64, active_faults: u32, frames_faulted: u64, rejected_frames: u64,
    rejected_corrupt: u64,
});
record!(RecorderProgress "how far a recorder has recorded" { cycle: u64, pid: u32 });
record!(LogLine "a process's log line" {
    time_ns: u64, level: u8, name: text[32], text: text[160],
});
record!(JournalEntry "what a shell did to its core" {
    time_ns: u64, key: u64, kind: u8, topic: u8, sender_pid: u32,
});
record!(JournalBatch "a process's journal, a batch of entries" {
    name: text[32], pid: u32, seq: u64, count: u16, entries: Entries,
});
record!(CycleTime "how one cycle went in time" {
    cycle: u64, tick_late_ns: u64, latency_ns: u64, complete: bool,
});
record!(CycleTimes "the gateway's cycle times, a batch of cycles" {
    pid: u32, seq: u64, count: u16, cycles: Cycles,
});
record!(ProcessStart "a process's start and command line" {
    time_ns: u64, pid: u32, name: text[32], status_timeout_ns: u64, supervisor_pid: u32,
    system_cycle: u64, argv: text[2048],
    argv_truncated: bool,
});
record!(Truth "the simulated robot's ground truth of a cycle" {
    cycle: u64, shoulder_wxyz: [f64; 4], elbow_rad: f64, q_dot: [f64; 4],
    muscle_count: u8, force_n: [f64; MAX_MUSCLES], applied_voltage_v: [f64; MAX_MUSCLES],
});

/// The name of the schema of a topic's messages.
#[must_use]
pub const fn schema_name(topic: Topic) -> &'static str {
    match topic {
        Topic::MuscleSensors => "anthrob.MuscleSensors",
        Topic::Mocap => "anthrob.MocapFrame",
        Topic::JointState => "anthrob.JointState",
        Topic::Reference => "anthrob.Reference",
        Topic::MuscleReferences => "anthrob.MuscleReferences",
        Topic::MuscleCommands => "anthrob.MuscleCommand",
        Topic::Heartbeat => "anthrob.Heartbeat",
        Topic::SupervisorStatus => "anthrob.SupervisorStatus",
        Topic::SupervisorEvents => "anthrob.SupervisorEvent",
        Topic::Faults => "anthrob.FaultRequest",
        Topic::DriverStatus => "anthrob.DriverStatus",
        Topic::AdaptiveWeights | Topic::WeightsCheckpoint => "anthrob.AdaptiveWeights",
        Topic::BusStatus => "anthrob.BusStatus",
        Topic::CanBus => "anthrob.CanFrame",
        Topic::Truth => "anthrob.Truth",
        Topic::RecorderProgress => "anthrob.RecorderProgress",
        Topic::Log => "anthrob.LogLine",
        Topic::Journal => "anthrob.JournalBatch",
        Topic::ProcessStarts => "anthrob.ProcessStart",
        Topic::CycleTimes => "anthrob.CycleTimes",
        Topic::LengthSamples => "anthrob.LengthSample",
        Topic::LinkStatus => "anthrob.LinkStatus",
        Topic::RemoteRequests => "anthrob.RemoteRequest",
        Topic::RemoteResponses => "anthrob.RemoteResponse",
    }
}

/// The JSON Schema (draft 2020-12) of a topic's messages.
#[must_use]
pub fn schema(topic: Topic) -> Value {
    let mut s = match topic {
        Topic::MuscleSensors => MuscleSensors::schema(),
        Topic::Mocap => MocapFrame::schema(),
        Topic::JointState => JointState::schema(),
        Topic::Reference => Reference::schema(),
        Topic::MuscleReferences => MuscleReferences::schema(),
        Topic::MuscleCommands => MuscleCommand::schema(),
        Topic::Heartbeat => Heartbeat::schema(),
        Topic::SupervisorStatus => SupervisorStatus::schema(),
        Topic::SupervisorEvents => SupervisorEvent::schema(),
        Topic::Faults => FaultRequest::schema(),
        Topic::DriverStatus => DriverStatus::schema(),
        Topic::AdaptiveWeights | Topic::WeightsCheckpoint => AdaptiveWeights::schema(),
        Topic::BusStatus => BusStatus::schema(),
        Topic::CanBus => CanFrame::schema(),
        Topic::Truth => Truth::schema(),
        Topic::RecorderProgress => RecorderProgress::schema(),
        Topic::Log => LogLine::schema(),
        Topic::Journal => JournalBatch::schema(),
        Topic::ProcessStarts => ProcessStart::schema(),
        Topic::CycleTimes => CycleTimes::schema(),
        Topic::LengthSamples => LengthSample::schema(),
        Topic::LinkStatus => LinkStatus::schema(),
        Topic::RemoteRequests => RemoteRequest::schema(),
        Topic::RemoteResponses => RemoteResponse::schema(),
    };
    if let Value::Object(o) = &mut s {
        o.insert(
            "$schema".to_owned(),
            json!("https://json-schema.org/draft/2020-12/schema"),
        );
        o.insert("title".to_owned(), json!(schema_name(topic)));
    }
    s
}

/// Appends the JSON of a message.
pub fn write_message(m: &Message, out: &mut String) {
    match m {
        Message::MuscleSensors(x) => x.write_json(out),
        Message::Mocap(x) => x.write_json(out),
        Message::JointState(x) => x.write_json(out),
        Message::Reference(x) => x.write_json(out),
        Message::MuscleReferences(x) => x.write_json(out),
        Message::MuscleCommand(x) => x.write_json(out),
        Message::Heartbeat(x) => x.write_json(out),
        Message::SupervisorStatus(x) => x.write_json(out),
        Message::SupervisorEvent(x) => x.write_json(out),
        Message::Fault(x) => x.write_json(out),
        Message::DriverStatus(x) => x.write_json(out),
        Message::AdaptiveWeights(x) | Message::WeightsCheckpoint(x) => x.write_json(out),
        Message::BusStatus(x) => x.write_json(out),
        Message::Truth(x) => x.write_json(out),
        Message::RecorderProgress(x) => x.write_json(out),
        Message::Log(x) => x.write_json(out),
        Message::Journal(x) => x.write_json(out),
        Message::ProcessStart(x) => x.write_json(out),
        Message::CycleTimes(x) => x.write_json(out),
        Message::LengthSample(x) => x.write_json(out),
        Message::LinkStatus(x) => x.write_json(out),
        Message::RemoteRequest(x) => x.write_json(out),
        Message::RemoteResponse(x) => x.write_json(out),
        Message::CanFrame(x) => x.write_json(out),
    }
}

/// A message of `topic` from its JSON.
///
/// # Errors
/// It is not the JSON of that topic's message.
pub fn read_message(topic: Topic, v: &Value) -> Result<Message, JsonError> {
    use std::sync::Arc;
    Ok(match topic {
        Topic::MuscleSensors => Message::MuscleSensors(Arc::new(MuscleSensors::read_json(v)?)),
        Topic::Mocap => Message::Mocap(MocapFrame::read_json(v)?),
        Topic::JointState => Message::JointState(JointState::read_json(v)?),
        Topic::Reference => Message::Reference(Reference::read_json(v)?),
        Topic::MuscleReferences => {
            Message::MuscleReferences(Arc::new(MuscleReferences::read_json(v)?))
        }
        Topic::MuscleCommands => Message::MuscleCommand(MuscleCommand::read_json(v)?),
        Topic::Heartbeat => Message::Heartbeat(Heartbeat::read_json(v)?),
        Topic::SupervisorStatus => {
            Message::SupervisorStatus(std::sync::Arc::new(SupervisorStatus::read_json(v)?))
        }
        Topic::SupervisorEvents => Message::SupervisorEvent(SupervisorEvent::read_json(v)?),
        Topic::Faults => Message::Fault(FaultRequest::read_json(v)?),
        Topic::DriverStatus => Message::DriverStatus(DriverStatus::read_json(v)?),
        Topic::AdaptiveWeights => {
            Message::AdaptiveWeights(Box::new(AdaptiveWeights::read_json(v)?))
        }
        Topic::WeightsCheckpoint => {
            Message::WeightsCheckpoint(Box::new(AdaptiveWeights::read_json(v)?))
        }
        Topic::BusStatus => Message::BusStatus(BusStatus::read_json(v)?),
        Topic::Truth => Message::Truth(Arc::new(Truth::read_json(v)?)),
        Topic::RecorderProgress => Message::RecorderProgress(RecorderProgress::read_json(v)?),
        Topic::Log => Message::Log(Box::new(LogLine::read_json(v)?)),
        Topic::Journal => Message::Journal(Box::new(JournalBatch::read_json(v)?)),
        Topic::ProcessStarts => Message::ProcessStart(Box::new(ProcessStart::read_json(v)?)),
        Topic::CycleTimes => Message::CycleTimes(Arc::new(CycleTimes::read_json(v)?)),
        Topic::LengthSamples => Message::LengthSample(Arc::new(LengthSample::read_json(v)?)),
        Topic::LinkStatus => Message::LinkStatus(LinkStatus::read_json(v)?),
        Topic::RemoteRequests => Message::RemoteRequest(RemoteRequest::read_json(v)?),
        Topic::RemoteResponses => Message::RemoteResponse(Box::new(RemoteResponse::read_json(v)?)),
        Topic::CanBus => Message::CanFrame(CanFrame::read_json(v)?),
    })
}

#[cfg(test)]
mod tests;
