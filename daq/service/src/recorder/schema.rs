//! What the messages of a recording look like on disk: the `bpc.RawBlock`
//! protobuf message (a prost struct plus its hand-built `FileDescriptorSet`,
//! since no `protoc` is available), the JSON Schemas of the decimated topic and
//! of the `foxglove.Log` events, and the functions that encode each item.
//!
//! Everything a generic reader (Foxglove, Python `mcap` + `mcap-protobuf-support`)
//! needs to decode a file lives in the file itself; this module is the single
//! place that defines it, so the writer, `inspect` and the tests agree.

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldOptions};
use prost_types::{FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

use crate::stream::{DecimatedRow, Event, Level, RawBlock, Source};

/// Fully-qualified protobuf name of a raw block (the MCAP schema name).
pub const RAW_SCHEMA_NAME: &str = "bpc.RawBlock";
/// Name of the `.proto` file inside the descriptor set.
pub const RAW_PROTO_FILE: &str = "bpc/raw_block.proto";
/// Schema name of the decimated topic.
pub const DECIMATED_SCHEMA_NAME: &str = "bpc.DecimatedRow";
/// Schema name of the events topic (Foxglove's log panel knows it).
pub const LOG_SCHEMA_NAME: &str = "foxglove.Log";
/// Topic of the decimated rows.
pub const DECIMATED_TOPIC: &str = "/bpc/decimated";
/// Topic of the events.
pub const EVENTS_TOPIC: &str = "/bpc/events";
/// Channels per sample in every raw block.
pub const CHANNELS_PER_SAMPLE: u32 = 4;

/// Topic of one source's raw blocks (`/bpc/raw/nf`, ...).
pub fn raw_topic(source: Source) -> String {
    format!("/bpc/raw/{}", source.name())
}

/// The `.proto` text equivalent to [`raw_descriptor_set`] (documentation; RECORDING.md
/// quotes it, and a test checks the two agree field by field).
pub const RAW_PROTO_TEXT: &str = r#"syntax = "proto3";
package bpc;

// A run of consecutive raw samples of one board.
message RawBlock {
  string source = 1;                 // "nf", "ff", "psd" or "dac"
  uint64 sequence = 2;               // block number of this source since the service started
  uint64 first_index = 3;            // board sample index of the first sample
  uint64 first_time_ns = 4;          // time of the first sample, ns since the Unix epoch
  uint64 period_ns = 5;              // time between samples, ns
  uint64 index_stride = 6;           // board indices between samples
  uint64 gap_before = 7;             // samples missing just before this block (never interpolated)
  uint32 flags = 8;                  // board status flags
  double volts_per_count = 9;        // SI: V = count * volts_per_count
  repeated string channel_names = 10;
  uint32 channels = 11;              // channels per sample (4)
  repeated sint32 samples = 12;      // packed, row-major: sample0.ch0..ch3, sample1.ch0, ...
}
"#;

/// One raw block as encoded on `/bpc/raw/<source>` (prost struct of `bpc.RawBlock`).
#[derive(Clone, PartialEq, prost::Message)]
pub struct RawBlockProto {
    /// Source name (`nf`, `ff`, `psd`, `dac`).
    #[prost(string, tag = "1")]
    pub source: String,
    /// Block number of the source.
    #[prost(uint64, tag = "2")]
    pub sequence: u64,
    /// Board sample index of the first sample.
    #[prost(uint64, tag = "3")]
    pub first_index: u64,
    /// Time of the first sample, ns since the Unix epoch.
    #[prost(uint64, tag = "4")]
    pub first_time_ns: u64,
    /// Sample period, ns.
    #[prost(uint64, tag = "5")]
    pub period_ns: u64,
    /// Board indices between consecutive samples.
    #[prost(uint64, tag = "6")]
    pub index_stride: u64,
    /// Samples missing just before the block.
    #[prost(uint64, tag = "7")]
    pub gap_before: u64,
    /// Board status flags.
    #[prost(uint32, tag = "8")]
    pub flags: u32,
    /// SI volts per count.
    #[prost(double, tag = "9")]
    pub volts_per_count: f64,
    /// Channel names, in sample order.
    #[prost(string, repeated, tag = "10")]
    pub channel_names: Vec<String>,
    /// Channels per sample (4).
    #[prost(uint32, tag = "11")]
    pub channels: u32,
    /// Samples, row-major, `channels` values per sample.
    #[prost(sint32, repeated, packed = "true", tag = "12")]
    pub samples: Vec<i32>,
}

impl RawBlockProto {
    /// The message of a block.
    pub fn from_block(block: &RawBlock) -> RawBlockProto {
        RawBlockProto {
            source: block.source.name().to_string(),
            sequence: block.sequence,
            first_index: block.first_index,
            first_time_ns: block.first_time_ns,
            period_ns: block.period_ns,
            index_stride: block.index_stride,
            gap_before: block.gap_before,
            flags: u32::from(block.flags),
            volts_per_count: block.volts_per_count,
            channel_names: block
                .source
                .channel_names()
                .iter()
                .map(|s| s.to_string())
                .collect(),
            channels: CHANNELS_PER_SAMPLE,
            samples: block.samples.iter().flatten().copied().collect(),
        }
    }
}

/// The fields of `bpc.RawBlock`: `(name, number, type, repeated)`, the one
/// table both the descriptor and its test read.
pub const RAW_FIELDS: [(&str, i32, Type, bool); 12] = [
    ("source", 1, Type::String, false),
    ("sequence", 2, Type::Uint64, false),
    ("first_index", 3, Type::Uint64, false),
    ("first_time_ns", 4, Type::Uint64, false),
    ("period_ns", 5, Type::Uint64, false),
    ("index_stride", 6, Type::Uint64, false),
    ("gap_before", 7, Type::Uint64, false),
    ("flags", 8, Type::Uint32, false),
    ("volts_per_count", 9, Type::Double, false),
    ("channel_names", 10, Type::String, true),
    ("channels", 11, Type::Uint32, false),
    ("samples", 12, Type::Sint32, true),
];

/// The `FileDescriptorSet` of `bpc.RawBlock`: the MCAP schema data of the raw topics.
pub fn raw_descriptor_set() -> FileDescriptorSet {
    let field = |&(name, number, ty, repeated): &(&str, i32, Type, bool)| FieldDescriptorProto {
        name: Some(name.to_string()),
        number: Some(number),
        label: Some(if repeated {
            Label::Repeated
        } else {
            Label::Optional
        } as i32),
        r#type: Some(ty as i32),
        json_name: Some(json_name(name)),
        options: (repeated && ty != Type::String).then(|| FieldOptions {
            packed: Some(true),
            ..Default::default()
        }),
        ..Default::default()
    };
    FileDescriptorSet {
        file: vec![FileDescriptorProto {
            name: Some(RAW_PROTO_FILE.to_string()),
            package: Some("bpc".to_string()),
            syntax: Some("proto3".to_string()),
            message_type: vec![DescriptorProto {
                name: Some("RawBlock".to_string()),
                field: RAW_FIELDS.iter().map(field).collect(),
                ..Default::default()
            }],
            ..Default::default()
        }],
    }
}

/// protoc's JSON name of a field (`first_index` → `firstIndex`).
fn json_name(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    let mut upper = false;
    for c in name.chars() {
        if c == '_' {
            upper = true;
        } else if upper {
            out.extend(c.to_uppercase());
            upper = false;
        } else {
            out.push(c);
        }
    }
    out
}

/// Schema data of the raw topics: the encoded [`raw_descriptor_set`].
pub fn raw_schema_data() -> Vec<u8> {
    raw_descriptor_set().encode_to_vec()
}

/// A block as the bytes of one `/bpc/raw/<source>` message.
pub fn encode_raw(block: &RawBlock) -> Vec<u8> {
    let mut out = Vec::new();
    encode_raw_into(block, &mut out);
    out
}

/// A block as the bytes of one `/bpc/raw/<source>` message, written into
/// `out` (cleared first, its capacity reused).
///
/// The protobuf wire format written by hand, byte for byte what prost writes
/// for [`RawBlockProto::from_block`] (fields in number order, proto3 defaults
/// left out, the samples packed), without building the struct: no `String`
/// per channel name and no sample copy per block. A test compares the two on
/// varied blocks.
pub fn encode_raw_into(block: &RawBlock, out: &mut Vec<u8>) {
    out.clear();
    let samples = block.samples.as_flattened();
    let packed_len: usize = samples.iter().map(|&v| varint_len(zigzag(v).into())).sum();
    out.reserve(96 + packed_len);
    let source = block.source.name().as_bytes();
    if !source.is_empty() {
        put_bytes(out, 1, source);
    }
    for (field, value) in [
        (2, block.sequence),
        (3, block.first_index),
        (4, block.first_time_ns),
        (5, block.period_ns),
        (6, block.index_stride),
        (7, block.gap_before),
        (8, u64::from(block.flags)),
    ] {
        if value != 0 {
            out.push(field << 3);
            put_varint(out, value);
        }
    }
    if block.volts_per_count != 0.0 {
        out.push(9 << 3 | 1);
        out.extend_from_slice(&block.volts_per_count.to_le_bytes());
    }
    for name in block.source.channel_names() {
        put_bytes(out, 10, name.as_bytes());
    }
    out.push(11 << 3);
    put_varint(out, u64::from(CHANNELS_PER_SAMPLE));
    if !samples.is_empty() {
        out.push(12 << 3 | 2);
        put_varint(out, packed_len as u64);
        put_zigzag_varints(out, samples, packed_len);
    }
}

/// sint32's ZigZag mapping (`0, -1, 1, -2, ...` → `0, 1, 2, 3, ...`).
fn zigzag(v: i32) -> u32 {
    ((v << 1) ^ (v >> 31)) as u32
}

/// Bytes of `v` as a varint.
fn varint_len(v: u64) -> usize {
    // 1 byte per 7 bits, at least one.
    (64 - (v | 1).leading_zeros() as usize).div_ceil(7)
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push(v as u8 | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field (`field` < 16: a one-byte key).
fn put_bytes(out: &mut Vec<u8>, field: u8, bytes: &[u8]) {
    out.push(field << 3 | 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// The packed samples, `len` bytes in all, written into the spare capacity by index.
fn put_zigzag_varints(out: &mut Vec<u8>, samples: &[i32], len: usize) {
    let start = out.len();
    out.resize(start + len, 0);
    let buf = &mut out[start..];
    let mut at = 0;
    for &s in samples {
        let mut v = zigzag(s);
        while v >= 0x80 {
            buf[at] = v as u8 | 0x80;
            v >>= 7;
            at += 1;
        }
        buf[at] = v as u8;
        at += 1;
    }
    debug_assert_eq!(at, len);
}

fn nullable(ty: &str, description: &str) -> serde_json::Value {
    serde_json::json!({ "type": [ty, "null"], "description": description })
}

fn quadrant_schema(description: &str) -> serde_json::Value {
    serde_json::json!({
        "type": ["object", "null"],
        "description": description,
        "properties": {
            "horizontal": { "type": "number", "description": "normalised horizontal ((1+2)-(3+4))/sum" },
            "vertical": { "type": "number", "description": "normalised vertical ((1+4)-(2+3))/sum" },
            "sum_v": { "type": "number", "description": "sum of the four segments, V" }
        },
        "required": ["horizontal", "vertical", "sum_v"]
    })
}

/// JSON Schema of a [`DecimatedRow`] message (`null` where a quantity is missing).
pub fn decimated_json_schema() -> serde_json::Value {
    let states: Vec<serde_json::Value> = crate::stream::LoopState::ALL
        .iter()
        .map(|s| serde_json::Value::from(s.name()))
        .chain([serde_json::Value::Null])
        .collect();
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": DECIMATED_SCHEMA_NAME,
        "description": "Calibrated bench quantities over one decimation window, SI units; null where the source had no valid sample (never interpolated)",
        "type": "object",
        "properties": {
            "time_ns": { "type": "integer", "description": "window start, ns since the Unix epoch (also the message log time)" },
            "index": { "type": "integer", "description": "board sample index of the window start" },
            "samples": { "type": "array", "items": { "type": "integer" }, "minItems": 4, "maxItems": 4,
                         "description": "samples averaged per source [nf, ff, psd, dac]" },
            "x_m": nullable("number", "beam shift at the reference plane, horizontal, m"),
            "y_m": nullable("number", "beam shift at the reference plane, vertical, m"),
            "theta_y_rad": nullable("number", "beam yaw tilt at the reference plane, rad"),
            "theta_x_rad": nullable("number", "beam pitch tilt at the reference plane, rad"),
            "nf": quadrant_schema("near-field quadrant means"),
            "ff": quadrant_schema("far-field quadrant means"),
            "psd_x_m": nullable("number", "PSD spot position, horizontal, m"),
            "psd_y_m": nullable("number", "PSD spot position, vertical, m"),
            "piezo_v": { "type": ["array", "null"], "items": { "type": "number" }, "minItems": 4, "maxItems": 4,
                         "description": "piezo voltages [pzt1_x, pzt1_y, pzt2_x, pzt2_y], V" },
            "loop_state": { "enum": states, "description": "servo state, null when the service does not run the servo" }
        },
        "required": ["time_ns", "index", "samples"]
    })
}

/// JSON Schema of `foxglove.Log`.
pub fn log_json_schema() -> serde_json::Value {
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": LOG_SCHEMA_NAME,
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": { "type": "integer", "minimum": 0 },
                    "nsec": { "type": "integer", "minimum": 0, "maximum": 999999999 }
                },
                "description": "Timestamp of log message"
            },
            "level": {
                "title": "foxglove.LogLevel",
                "description": "Log level",
                "oneOf": [
                    { "title": "UNKNOWN", "const": 0 },
                    { "title": "DEBUG", "const": 1 },
                    { "title": "INFO", "const": 2 },
                    { "title": "WARNING", "const": 3 },
                    { "title": "ERROR", "const": 4 },
                    { "title": "FATAL", "const": 5 }
                ]
            },
            "message": { "type": "string", "description": "Log message" },
            "name": { "type": "string", "description": "Process or node name" },
            "file": { "type": "string", "description": "Filename" },
            "line": { "type": "integer", "minimum": 0, "description": "Line number in the file" }
        }
    })
}

/// A row as the bytes of one `/bpc/decimated` message.
pub fn encode_decimated(row: &DecimatedRow) -> Result<Vec<u8>, serde_json::Error> {
    serde_json::to_vec(row)
}

/// The `foxglove.Log` level of an event.
pub fn log_level(level: Level) -> u8 {
    match level {
        Level::Debug => 1,
        Level::Info => 2,
        Level::Warning => 3,
        Level::Error => 4,
    }
}

/// An event as the bytes of one `/bpc/events` message (`foxglove.Log`).
pub fn encode_event(event: &Event) -> Result<Vec<u8>, serde_json::Error> {
    serde_json::to_vec(&serde_json::json!({
        "timestamp": {
            "sec": event.time_ns / 1_000_000_000,
            "nsec": event.time_ns % 1_000_000_000,
        },
        "level": log_level(event.level),
        "message": event.message,
        "name": event.name,
        "file": "",
        "line": 0,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reads one varint at `buf[*at..]`.
    fn varint(buf: &[u8], at: &mut usize) -> u64 {
        let mut v = 0u64;
        let mut shift = 0;
        loop {
            let b = buf[*at];
            *at += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return v;
            }
            shift += 7;
        }
    }

    fn block() -> RawBlock {
        RawBlock {
            source: Source::Psd,
            sequence: 7,
            first_index: 1000,
            first_time_ns: 1_700_000_000_000_000_000,
            period_ns: 100_000,
            index_stride: 1,
            gap_before: 3,
            flags: 0x8001,
            volts_per_count: 1.25e-6,
            samples: vec![[1, -2, 3, -4], [i32::MAX, i32::MIN, 0, 5]],
        }
    }

    /// Walks the encoded message with a generic decoder driven by the descriptor:
    /// every field the prost struct writes must exist in the descriptor under the
    /// same number with a wire type its declared type allows, and decode to the
    /// value the struct holds.
    #[test]
    fn descriptor_matches_the_prost_struct() {
        let set = raw_descriptor_set();
        let message = &set.file[0].message_type[0];
        assert_eq!(
            format!("{}.{}", set.file[0].package(), message.name()),
            RAW_SCHEMA_NAME
        );
        let bytes = encode_raw(&block());
        let mut at = 0;
        let mut seen = Vec::new();
        let mut samples = Vec::new();
        let mut names = Vec::new();
        while at < bytes.len() {
            let key = varint(&bytes, &mut at);
            let (number, wire) = ((key >> 3) as i32, key & 7);
            let field = message
                .field
                .iter()
                .find(|f| f.number() == number)
                .unwrap_or_else(|| panic!("field {number} is not in the descriptor"));
            seen.push(field.name().to_string());
            let value = match (field.r#type(), wire) {
                (Type::Uint64 | Type::Uint32, 0) => varint(&bytes, &mut at).to_string(),
                (Type::Double, 1) => {
                    let v = f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
                    at += 8;
                    v.to_string()
                }
                (Type::String, 2) => {
                    let len = varint(&bytes, &mut at) as usize;
                    let s = String::from_utf8(bytes[at..at + len].to_vec()).unwrap();
                    at += len;
                    s
                }
                (Type::Sint32, 2) => {
                    assert!(field.options.as_ref().is_some_and(|o| o.packed()));
                    let len = varint(&bytes, &mut at) as usize;
                    let end = at + len;
                    while at < end {
                        let z = varint(&bytes, &mut at);
                        samples.push(((z >> 1) as i64 ^ -((z & 1) as i64)) as i32);
                    }
                    continue;
                }
                (ty, wire) => panic!(
                    "field {} of type {ty:?} sent with wire type {wire}",
                    field.name()
                ),
            };
            match field.name() {
                "source" => assert_eq!(value, "psd"),
                "sequence" => assert_eq!(value, "7"),
                "first_index" => assert_eq!(value, "1000"),
                "first_time_ns" => assert_eq!(value, "1700000000000000000"),
                "period_ns" => assert_eq!(value, "100000"),
                "index_stride" => assert_eq!(value, "1"),
                "gap_before" => assert_eq!(value, "3"),
                "flags" => assert_eq!(value, "32769"),
                "volts_per_count" => assert_eq!(value, "0.00000125"),
                "channel_names" => names.push(value),
                "channels" => assert_eq!(value, "4"),
                other => panic!("unexpected field {other}"),
            }
        }
        assert_eq!(samples, vec![1, -2, 3, -4, i32::MAX, i32::MIN, 0, 5]);
        assert_eq!(names, ["x1", "x2", "y1", "y2"]);
        seen.dedup();
        let all: Vec<&str> = RAW_FIELDS.iter().map(|f| f.0).collect();
        assert_eq!(seen, all, "every field is written, in number order");
        // The descriptor also round-trips through its own encoding.
        let decoded = FileDescriptorSet::decode(raw_schema_data().as_slice()).unwrap();
        assert_eq!(decoded, set);
    }

    /// The hand-written encoder against prost's, on blocks with every field at
    /// zero, at its extremes and in between, every source, and no samples.
    #[test]
    fn hand_encoding_is_prost_byte_for_byte() {
        let mut state = 0x2545_F491_4F6C_DD1D_u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let extremes_u64 = [
            0,
            1,
            127,
            128,
            16_383,
            16_384,
            u64::from(u32::MAX),
            u64::MAX,
        ];
        let extremes_i32 = [0, 1, -1, 63, -64, 64, -65, 8191, -8192, i32::MAX, i32::MIN];
        let vpc = [
            0.0,
            -0.0,
            1.25e-6,
            -3.5,
            f64::MAX,
            f64::MIN_POSITIVE,
            f64::INFINITY,
        ];
        let mut buf = Vec::new();
        let mut cases = 0;
        for case in 0..400 {
            let pick = |n: u64, i: usize| extremes_u64[(n as usize + i) % extremes_u64.len()];
            let r = next();
            let len = match case % 5 {
                0 => 0,
                1 => 1,
                _ => (r % 130) as usize,
            };
            let samples = (0..len)
                .map(|_| {
                    std::array::from_fn(|_| {
                        let r = next();
                        if r % 3 == 0 {
                            extremes_i32[(r >> 8) as usize % extremes_i32.len()]
                        } else {
                            (r >> 16) as i32 >> (r % 31)
                        }
                    })
                })
                .collect();
            let random = case % 2 == 1;
            let mut value = |i: usize| {
                if random {
                    next() >> (next() % 64)
                } else {
                    pick(r, i)
                }
            };
            let b = RawBlock {
                source: Source::ALL[case % 4],
                sequence: value(0),
                first_index: value(1),
                first_time_ns: value(2),
                period_ns: value(3),
                index_stride: value(4),
                gap_before: value(5),
                flags: value(6) as u16,
                volts_per_count: vpc[case % vpc.len()],
                samples,
            };
            encode_raw_into(&b, &mut buf);
            assert_eq!(buf, RawBlockProto::from_block(&b).encode_to_vec(), "{b:?}");
            assert_eq!(encode_raw(&b), buf);
            cases += 1;
        }
        assert_eq!(cases, 400);
        // NaN is not zero: written, as prost writes it.
        let mut b = block();
        b.volts_per_count = f64::NAN;
        b.samples.clear();
        encode_raw_into(&b, &mut buf);
        assert_eq!(buf, RawBlockProto::from_block(&b).encode_to_vec());
    }

    #[test]
    fn proto_text_lists_the_descriptor_fields() {
        let kind = |t: Type| match t {
            Type::String => "string",
            Type::Uint64 => "uint64",
            Type::Uint32 => "uint32",
            Type::Double => "double",
            Type::Sint32 => "sint32",
            _ => unreachable!(),
        };
        for (name, number, ty, repeated) in RAW_FIELDS {
            let line = format!(
                "{}{} {name} = {number};",
                if repeated { "repeated " } else { "" },
                kind(ty)
            );
            assert!(RAW_PROTO_TEXT.contains(&line), "missing `{line}`");
        }
        let field_lines = RAW_PROTO_TEXT
            .lines()
            .map(|l| l.split("//").next().unwrap_or("").trim())
            .filter(|l| l.contains(" = ") && !l.starts_with("syntax"))
            .count();
        assert_eq!(field_lines, RAW_FIELDS.len());
    }

    #[test]
    fn events_are_foxglove_logs() {
        let e = Event {
            time_ns: 1_500_000_000_123,
            level: Level::Warning,
            name: "acquire.nf".into(),
            message: "gap".into(),
        };
        let v: serde_json::Value = serde_json::from_slice(&encode_event(&e).unwrap()).unwrap();
        assert_eq!(v["timestamp"]["sec"], 1500);
        assert_eq!(v["timestamp"]["nsec"], 123);
        assert_eq!(v["level"], 3);
        assert_eq!(v["name"], "acquire.nf");
    }

    #[test]
    fn decimated_nulls_are_allowed_by_the_schema() {
        let row = DecimatedRow::default();
        let v: serde_json::Value =
            serde_json::from_slice(&encode_decimated(&row).unwrap()).unwrap();
        let schema = decimated_json_schema();
        let props = schema["properties"].as_object().unwrap();
        for (key, value) in v.as_object().unwrap() {
            let prop = props
                .get(key)
                .unwrap_or_else(|| panic!("{key} not in schema"));
            if value.is_null() {
                let allows = prop["type"]
                    .as_array()
                    .is_some_and(|t| t.contains(&"null".into()))
                    || prop["enum"]
                        .as_array()
                        .is_some_and(|e| e.contains(&serde_json::Value::Null));
                assert!(allows, "{key} is null but the schema does not allow it");
            }
        }
        assert_eq!(v.as_object().unwrap().len(), props.len());
    }
}
