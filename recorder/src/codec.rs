//! The encoding of a recording: every IPC message as one JSON object (`json` message
//! encoding) described by a JSON Schema (`jsonschema` schema encoding), which Foxglove, the
//! `mcap` CLI and any JSON library read without custom code.
//!
//! A message's JSON object has exactly the fields of its `ipc-types` struct, with the same
//! names and units. Integers are JSON integers (u64 in full: the `cycle` and
//! `profile_start_cycle = u64::MAX` need all 64 bits, which Python and Rust readers keep).
//! Floats are written in their shortest round-trip form, so a reader parses back the very
//! bits that were sent; JSON has no NaN or infinity, so those three are written as the
//! strings `"NaN"`, `"Infinity"` and `"-Infinity"`. The fixed text field
//! `fault_detail` is a JSON string. `DurationStats` fields are nested objects.
//!
//! Every field list below destructures and rebuilds the whole struct, so a field added to
//! `ipc-types` fails the build here until it is encoded too.

use std::io::Write;

use ipc_types::{
    ActuatorCommand, DurationStats, EncoderSample, GainsRecord, GainsReply, ParamSet,
    SetpointSample, StatusSample, TraceSample,
};
use serde_json::{Map, Value, json};

/// A value that has a JSON form, a JSON Schema, and a way back from JSON.
pub trait Field: Sized {
    /// Appends the JSON form to `out`.
    fn write(&self, out: &mut Vec<u8>);
    /// The JSON Schema of the JSON form.
    fn schema() -> Value;
    /// Parses the JSON form; `None` if `v` is not one.
    fn read(v: &Value) -> Option<Self>;
}

macro_rules! integer_field {
    ($t:ty, $max:expr) => {
        impl Field for $t {
            fn write(&self, out: &mut Vec<u8>) {
                // Writing into a Vec cannot fail.
                let _ = write!(out, "{self}");
            }
            fn schema() -> Value {
                json!({"type": "integer", "minimum": 0, "maximum": $max})
            }
            fn read(v: &Value) -> Option<Self> {
                v.as_u64().and_then(|x| <$t>::try_from(x).ok())
            }
        }
    };
}
integer_field!(u64, u64::MAX);
integer_field!(u32, u32::MAX);

impl Field for f64 {
    fn write(&self, out: &mut Vec<u8>) {
        if self.is_finite() {
            // serde_json writes the shortest representation that parses back to these bits.
            let _ = serde_json::to_writer(&mut *out, self);
        } else if self.is_nan() {
            out.extend_from_slice(b"\"NaN\"");
        } else if *self > 0.0 {
            out.extend_from_slice(b"\"Infinity\"");
        } else {
            out.extend_from_slice(b"\"-Infinity\"");
        }
    }
    fn schema() -> Value {
        json!({
            "type": ["number", "string"],
            "description": "a number, or one of the strings NaN, Infinity, -Infinity"
        })
    }
    fn read(v: &Value) -> Option<Self> {
        match v {
            Value::Number(n) => n.as_f64(),
            Value::String(s) => match s.as_str() {
                "NaN" => Some(f64::NAN),
                "Infinity" => Some(f64::INFINITY),
                "-Infinity" => Some(f64::NEG_INFINITY),
                _ => None,
            },
            _ => None,
        }
    }
}

impl<const N: usize> Field for [u8; N] {
    fn write(&self, out: &mut Vec<u8>) {
        let _ = serde_json::to_writer(&mut *out, ipc_types::get_str(self));
    }
    fn schema() -> Value {
        json!({"type": "string", "maxLength": N})
    }
    fn read(v: &Value) -> Option<Self> {
        let mut field = [0u8; N];
        ipc_types::put_str(&mut field, v.as_str()?);
        Some(field)
    }
}

impl<const N: usize> Field for [f64; N] {
    fn write(&self, out: &mut Vec<u8>) {
        out.push(b'[');
        for (i, x) in self.iter().enumerate() {
            if i > 0 {
                out.push(b',');
            }
            x.write(out);
        }
        out.push(b']');
    }
    fn schema() -> Value {
        json!({"type": "array", "items": f64::schema(), "minItems": N, "maxItems": N})
    }
    fn read(v: &Value) -> Option<Self> {
        let a = v.as_array().filter(|a| a.len() == N)?;
        let mut out = [0.0; N];
        for (o, x) in out.iter_mut().zip(a) {
            *o = f64::read(x)?;
        }
        Some(out)
    }
}

/// The JSON Schema of field `f` of `S`, found through an accessor so the macro below needs
/// only the field names.
fn schema_of<S, T: Field>(_field: fn(&S) -> &T) -> Value {
    T::schema()
}

macro_rules! json_struct {
    ($ty:ident { $($f:ident),* $(,)? }) => {
        impl Field for $ty {
            fn write(&self, out: &mut Vec<u8>) {
                let $ty { $($f),* } = self;
                out.push(b'{');
                $(
                    out.extend_from_slice(concat!("\"", stringify!($f), "\":").as_bytes());
                    $f.write(out);
                    out.push(b',');
                )*
                // Replace the last comma.
                out.pop();
                out.push(b'}');
            }
            fn schema() -> Value {
                let mut props = Map::new();
                $( props.insert(stringify!($f).into(), schema_of(|s: &$ty| &s.$f)); )*
                json!({
                    "type": "object",
                    "properties": props,
                    "required": [$(stringify!($f)),*],
                })
            }
            fn read(v: &Value) -> Option<Self> {
                let o = v.as_object()?;
                Some($ty { $($f: Field::read(o.get(stringify!($f))?)?),* })
            }
        }
    };
}

json_struct!(EncoderSample {
    cycle,
    timestamp_ns,
    position_m,
    applied_force_n,
    flags,
    reserved,
});
json_struct!(ActuatorCommand {
    cycle,
    timestamp_ns,
    force_n,
    flags,
    reserved,
});
json_struct!(SetpointSample {
    cycle,
    timestamp_ns,
    position_m,
    velocity_mps,
    accel_mps2,
});
json_struct!(TraceSample {
    cycle,
    timestamp_ns,
    r_m,
    v_mps,
    a_mps2,
    y_m,
    e_m,
    sliding,
    u_ff_n,
    u_fb_n,
    u_sw_n,
    u_n,
    gains_version,
    profile_start_cycle,
    state,
    flags,
    wake_ns,
    command_delay_ns,
    u_exc_n,
});
json_struct!(ParamSet {
    law,
    count,
    values,
    names,
});
json_struct!(GainsReply {
    cycle,
    timestamp_ns,
    protocol,
    accepted,
    version,
    effective_cycle,
    params,
    committed_version,
    trial,
    entries,
    entry,
    message,
});
json_struct!(GainsRecord {
    version,
    params,
    cost,
    unix_time_ns,
    past_limit,
    reserved,
    tool,
});
json_struct!(DurationStats {
    count,
    min_ns,
    mean_ns,
    p50_ns,
    p99_ns,
    p999_ns,
    max_ns,
});
json_struct!(StatusSample {
    cycle,
    timestamp_ns,
    protocol,
    state,
    last_fault,
    fault_active,
    fault_cycle,
    rate_hz,
    gains_version,
    committed_version,
    reverts,
    revert_cycle,
    cycles,
    overruns,
    missed_samples,
    late_samples,
    out_of_sequence,
    non_finite,
    stale_setpoints,
    trace_dropped,
    loop_allocations,
    latency,
    compute,
    command_delay,
    late_commands,
    position_m,
    error_m,
    command_n,
    realtime_ok,
    clock,
    gains_past_limit,
    gains_trial,
    law,
    law_mode,
    last_revert,
    reserved,
    fault_detail,
});

/// The streams of an axis that a recording holds, one MCAP channel each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Stream {
    /// `servo/<axis>/trace`: [`TraceSample`], every cycle.
    Trace,
    /// `servo/<axis>/encoder`: [`EncoderSample`], every cycle.
    Encoder,
    /// `servo/<axis>/command`: [`ActuatorCommand`], sampled from the command blackboard.
    Command,
    /// `servo/<axis>/setpoint`: [`SetpointSample`], when a host streams setpoints.
    Setpoint,
    /// `servo/<axis>/status`: [`StatusSample`], about 10 Hz.
    Status,
    /// `servo/<axis>/gains`: the daemon's [`GainsReply`] to the recorder's own query, made
    /// at the start and whenever the gains version in the trace or status changes (the gains
    /// service is request-response: the recorder cannot overhear the tuner's requests).
    Gains,
    /// The recorder's own events: gaps, gains changes, state changes, faults.
    Events,
}

impl Stream {
    /// Every stream, in channel order.
    pub const ALL: [Stream; 7] = [
        Stream::Trace,
        Stream::Encoder,
        Stream::Command,
        Stream::Setpoint,
        Stream::Status,
        Stream::Gains,
        Stream::Events,
    ];

    /// The stream's short name (the last part of the service name).
    pub fn name(self) -> &'static str {
        match self {
            Stream::Trace => "trace",
            Stream::Encoder => "encoder",
            Stream::Command => "command",
            Stream::Setpoint => "setpoint",
            Stream::Status => "status",
            Stream::Gains => "gains",
            Stream::Events => "events",
        }
    }

    /// The MCAP schema name; readers find a stream by it, whatever the axis.
    pub fn schema_name(self) -> &'static str {
        match self {
            Stream::Trace => "servo.TraceSample",
            Stream::Encoder => "servo.EncoderSample",
            Stream::Command => "servo.ActuatorCommand",
            Stream::Setpoint => "servo.SetpointSample",
            Stream::Status => "servo.StatusSample",
            Stream::Gains => "servo.GainsReply",
            Stream::Events => "servo.RecorderEvent",
        }
    }

    /// From a schema name.
    pub fn from_schema_name(name: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.schema_name() == name)
    }

    /// The MCAP topic: the iceoryx2 service name with a leading slash, or
    /// `/recorder/<axis>/events`.
    pub fn topic(self, axis: &str) -> String {
        match self {
            Stream::Events => format!("/recorder/{axis}/events"),
            s => format!("/servo/{axis}/{}", s.name()),
        }
    }

    /// The JSON Schema of the stream's messages, with a title and a description.
    pub fn schema(self) -> Value {
        let (mut schema, what) = match self {
            Stream::Trace => (
                TraceSample::schema(),
                "every signal of one cycle of the servo loop (ipc_types::TraceSample)",
            ),
            Stream::Encoder => (
                EncoderSample::schema(),
                "a position sample of the plant (ipc_types::EncoderSample)",
            ),
            Stream::Command => (
                ActuatorCommand::schema(),
                "the actuator force of one cycle (ipc_types::ActuatorCommand)",
            ),
            Stream::Setpoint => (
                SetpointSample::schema(),
                "one sample of an external setpoint stream (ipc_types::SetpointSample)",
            ),
            Stream::Status => (
                StatusSample::schema(),
                "the servo daemon's status (ipc_types::StatusSample)",
            ),
            Stream::Gains => (
                GainsReply::schema(),
                "the gains in force, as the daemon reported them (ipc_types::GainsReply)",
            ),
            Stream::Events => (event_schema(), "an event the recorder saw in the streams"),
        };
        if let Some(o) = schema.as_object_mut() {
            o.insert("title".into(), self.schema_name().into());
            o.insert("description".into(), what.into());
        }
        schema
    }
}

/// One message of the five IPC streams.
#[derive(Debug, Clone, PartialEq)]
pub enum Sample {
    /// A trace sample.
    Trace(TraceSample),
    /// An encoder sample.
    Encoder(EncoderSample),
    /// An actuator command.
    Command(ActuatorCommand),
    /// A setpoint sample.
    Setpoint(SetpointSample),
    /// A status sample (boxed: four times the size of the others, and only 10 Hz).
    Status(Box<StatusSample>),
    /// The gains in force.
    Gains(Box<GainsReply>),
}

impl Sample {
    /// Its stream.
    pub fn stream(&self) -> Stream {
        match self {
            Sample::Trace(_) => Stream::Trace,
            Sample::Encoder(_) => Stream::Encoder,
            Sample::Command(_) => Stream::Command,
            Sample::Setpoint(_) => Stream::Setpoint,
            Sample::Status(_) => Stream::Status,
            Sample::Gains(_) => Stream::Gains,
        }
    }

    /// The message's own timestamp (CLOCK_MONOTONIC, ns): the MCAP log time.
    pub fn timestamp_ns(&self) -> u64 {
        match self {
            Sample::Trace(s) => s.timestamp_ns,
            Sample::Encoder(s) => s.timestamp_ns,
            Sample::Command(s) => s.timestamp_ns,
            Sample::Setpoint(s) => s.timestamp_ns,
            Sample::Status(s) => s.timestamp_ns,
            Sample::Gains(s) => s.timestamp_ns,
        }
    }

    /// Appends the JSON form to `out`.
    pub fn write(&self, out: &mut Vec<u8>) {
        match self {
            Sample::Trace(s) => s.write(out),
            Sample::Encoder(s) => s.write(out),
            Sample::Command(s) => s.write(out),
            Sample::Setpoint(s) => s.write(out),
            Sample::Status(s) => s.write(out),
            Sample::Gains(s) => s.write(out),
        }
    }

    /// Decodes a message of `stream` (`None` for the events stream or a malformed message).
    pub fn read(stream: Stream, data: &[u8]) -> Option<Sample> {
        let v: Value = serde_json::from_slice(data).ok()?;
        Some(match stream {
            Stream::Trace => Sample::Trace(Field::read(&v)?),
            Stream::Encoder => Sample::Encoder(Field::read(&v)?),
            Stream::Command => Sample::Command(Field::read(&v)?),
            Stream::Setpoint => Sample::Setpoint(Field::read(&v)?),
            Stream::Status => Sample::Status(Box::new(Field::read(&v)?)),
            Stream::Gains => Sample::Gains(Box::new(Field::read(&v)?)),
            Stream::Events => return None,
        })
    }
}

/// Something the recorder saw in the streams, written on the events channel as it happens
/// (and counted in the summary metadata at the end).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Event {
    /// Cycle numbers of a stream jumped forward: `missing` samples between `after_cycle` and
    /// `next_cycle` never reached the recorder.
    Gap {
        /// The stream's name (`trace`, `encoder`, `command`, `setpoint`).
        stream: String,
        /// The last cycle before the gap.
        after_cycle: u64,
        /// The first cycle after it.
        next_cycle: u64,
        /// How many cycles are missing.
        missing: u64,
    },
    /// The gains version in the trace changed at `cycle`.
    GainsChange {
        /// First cycle with the new gains.
        cycle: u64,
        /// The version before.
        from_version: u64,
        /// The version after.
        to_version: u64,
    },
    /// The loop's state changed at `cycle` (from the trace).
    StateChange {
        /// First cycle in the new state.
        cycle: u64,
        /// The state before (`disabled`, `enabled`, `faulted`).
        from: String,
        /// The state after.
        to: String,
    },
    /// The daemon reported a fault (from the status).
    Fault {
        /// The cycle at which it tripped.
        cycle: u64,
        /// The cause's name.
        cause: String,
        /// The daemon's text.
        detail: String,
    },
}

fn event_schema() -> Value {
    let int = u64::schema();
    let text = json!({"type": "string"});
    json!({
        "type": "object",
        "properties": {
            "kind": {"type": "string", "enum": ["gap", "gains_change", "state_change", "fault"]},
            "stream": text, "after_cycle": int, "next_cycle": int, "missing": int,
            "cycle": int, "from_version": int, "to_version": int,
            "from": text, "to": text, "cause": text, "detail": text,
        },
        "required": ["kind"],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace() -> TraceSample {
        TraceSample {
            cycle: 7,
            timestamp_ns: 123_456_789,
            r_m: 0.1 + 0.2,
            v_mps: -0.0,
            a_mps2: f64::NAN,
            y_m: f64::INFINITY,
            e_m: f64::NEG_INFINITY,
            sliding: 1e-300,
            u_ff_n: f64::MIN_POSITIVE / 3.0,
            u_fb_n: f64::MAX,
            u_sw_n: -1.5e-9,
            u_n: 40.0,
            gains_version: 3,
            profile_start_cycle: u64::MAX,
            state: 1,
            flags: 9,
            wake_ns: 0,
            command_delay_ns: 0,
            u_exc_n: -1.0 / 3.0,
        }
    }

    #[test]
    fn every_float_and_u64_round_trips_bit_for_bit_through_json() {
        let t = trace();
        let mut out = Vec::new();
        Sample::Trace(t).write(&mut out);
        let Some(Sample::Trace(back)) = Sample::read(Stream::Trace, &out) else {
            panic!("not decoded: {}", String::from_utf8_lossy(&out));
        };
        let bits = |s: &TraceSample| {
            [
                s.r_m, s.v_mps, s.a_mps2, s.y_m, s.e_m, s.sliding, s.u_ff_n, s.u_fb_n, s.u_sw_n,
                s.u_n, s.u_exc_n,
            ]
            .map(f64::to_bits)
        };
        assert_eq!(bits(&back), bits(&t));
        assert_eq!(back.profile_start_cycle, u64::MAX);
        assert_eq!((back.cycle, back.gains_version, back.flags), (7, 3, 9));
    }

    #[test]
    fn random_bit_patterns_round_trip_exactly() {
        let mut x: u64 = 0x2545_f491_4f6c_dd1d;
        let mut out = Vec::new();
        for i in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            // Every fourth one a small magnitude, where the shortest form has the most digits.
            let v = if i % 4 == 0 {
                f64::from_bits(x) * 1e-300
            } else {
                f64::from_bits(x)
            };
            if v.is_nan() {
                continue;
            }
            out.clear();
            v.write(&mut out);
            let back: Value = serde_json::from_slice(&out).unwrap();
            assert_eq!(
                f64::read(&back).map(f64::to_bits),
                Some(v.to_bits()),
                "{v:e}"
            );
        }
        // The value a parser without correct rounding got wrong by one bit.
        let v = -1.1737679628884353e-10_f64;
        out.clear();
        v.write(&mut out);
        let back: Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(f64::read(&back).map(f64::to_bits), Some(v.to_bits()));
    }

    #[test]
    fn the_json_is_plain_json_that_matches_its_schema_fields() {
        let mut out = Vec::new();
        Sample::Trace(trace()).write(&mut out);
        let v: Value = serde_json::from_slice(&out).unwrap();
        let fields: Vec<&String> = v.as_object().unwrap().keys().collect();
        let schema = Stream::Trace.schema();
        let props: Vec<&String> = schema["properties"].as_object().unwrap().keys().collect();
        assert_eq!(fields.len(), 19);
        let mut a = fields.clone();
        let mut b = props.clone();
        a.sort();
        b.sort();
        assert_eq!(a, b);
        assert_eq!(v["a_mps2"], "NaN");
    }

    #[test]
    fn status_text_and_nested_stats_round_trip() {
        let mut s = StatusSample {
            cycle: 1,
            timestamp_ns: 2,
            protocol: 1,
            state: 2,
            last_fault: 6,
            fault_active: 1,
            fault_cycle: 99,
            rate_hz: 5000.0,
            gains_version: 0,
            committed_version: 0,
            reverts: 2,
            revert_cycle: 50,
            cycles: 100,
            overruns: 0,
            missed_samples: 0,
            late_samples: 0,
            out_of_sequence: 0,
            non_finite: 0,
            stale_setpoints: 0,
            trace_dropped: 0,
            loop_allocations: 0,
            latency: DurationStats {
                count: 5,
                max_ns: 77,
                ..Default::default()
            },
            compute: DurationStats::default(),
            command_delay: DurationStats::default(),
            late_commands: 3,
            position_m: 0.0,
            error_m: 0.0,
            command_n: 0.0,
            realtime_ok: 1,
            clock: 0,
            gains_past_limit: 1,
            gains_trial: 0,
            law: ipc_types::LawKind::Ismc as u32,
            law_mode: ipc_types::LawMode::Smc as u32,
            last_revert: ipc_types::RevertCause::GuardChatter as u32,
            reserved: 0,
            fault_detail: [0; 96],
        };
        ipc_types::put_str(
            &mut s.fault_detail,
            "tracking error limit at cycle 99 (\"x\")",
        );
        let mut out = Vec::new();
        Sample::Status(Box::new(s)).write(&mut out);
        assert_eq!(
            Sample::read(Stream::Status, &out),
            Some(Sample::Status(Box::new(s))),
            "{}",
            String::from_utf8_lossy(&out)
        );
    }

    #[test]
    fn malformed_messages_decode_to_none() {
        assert_eq!(Sample::read(Stream::Trace, b"{\"cycle\": 1}"), None);
        assert_eq!(Sample::read(Stream::Encoder, b"\xff\xfe"), None);
        assert_eq!(Sample::read(Stream::Command, b"[1,2]"), None);
    }
}
