//! The bodies of the fuzz targets, as plain functions: `drivers/fuzz` (cargo-fuzz, nightly) calls
//! them on what libFuzzer generates, and the stable test `drivers/tests/fuzz_bodies.rs` calls them
//! on the committed corpus (`drivers/fuzz/corpus/<target>/`), the regressions of crashes the
//! fuzzers found (`drivers/fuzz/regressions/<target>/`) and seeded random and mutated inputs, so
//! CI exercises every decoder on every run, nightly or not.
//!
//! Each body takes any bytes and panics only when a property fails: no decoder may panic, and
//! what decodes must survive a round trip — encoded again it decodes to the same value (the DAC
//! setpoints and readback, candump lines, every GCS reply parser with its device-side encoder and
//! every GCS request decoder with its encoder, every SHOT reply parser with its device-side
//! encoder and every SHOT request decoder with its encoder). They read no clock and keep no
//! state between calls. Each returns how many decoded values it checked (the fuzz targets ignore
//! it; the stable test asserts the seeds reach the decoders).

use std::fmt::Debug;

use crate::adc::codec::{AdcMessage, decode as adc_decode_frame};
use crate::adc::stream::{Chunk, DecimatedPairer, Reassembler};
use crate::can::candump::{format_line, parse_line};
use crate::can::fuzzing::frames_from_bytes;
use crate::dac::codec::{DacMessage, decode as dac_decode_frame};
use crate::gcs::command::{self as gcs_cmd, AxisId, Command, Query};
use crate::gcs::{GcsEvent, GcsFramer};
use crate::serial::line::{LineEvent, LineSplitter};
use crate::shot::codec::{self as shot_cmd, ShotCommand};
use crate::stats::LinkStats;

/// A fuzz body: any bytes in, a panic only when a property fails; returns how many decoded
/// values it checked a property on (a test's proof that the input reached the decoders).
pub type Body = fn(&[u8]) -> usize;

/// The five targets of `drivers/fuzz`, by name, with their bodies.
pub const TARGETS: [(&str, Body); 5] = [
    ("adc_decode", adc_decode),
    ("dac_decode", dac_decode),
    ("gcs_reply", gcs_reply),
    ("shot_reply", shot_reply),
    ("candump_line", candump_line),
];

/// ADC decoder and stream reassembly: arbitrary frames (`can::fuzzing` layout) must decode or
/// fail cleanly, and whatever decodes must go through reassembly and decimated pairing without
/// a panic.
pub fn adc_decode(data: &[u8]) -> usize {
    let mut checked = 0;
    let mut stats = LinkStats::default();
    let mut fd = Reassembler::new(1);
    let mut dec = Reassembler::new(7);
    let mut pairer = DecimatedPairer::new(7);
    for frame in frames_from_bytes(data) {
        match adc_decode_frame(&frame) {
            Ok(AdcMessage::Stream(_, f)) => {
                checked += 1;
                let _ = fd.push(Chunk::from(&f), &mut stats);
            }
            Ok(AdcMessage::Decimated(_, p)) => {
                checked += 1;
                let reference = dec.expected().unwrap_or(0);
                if let Some((first_index, s)) = pairer.push(p, reference, &mut stats) {
                    let chunk = Chunk {
                        seq: None,
                        flags: 0,
                        first_index,
                        samples: &[s],
                    };
                    let _ = dec.push(chunk, &mut stats);
                }
            }
            Ok(_) => checked += 1,
            Err(_) => {}
        }
    }
    checked
}

/// DAC decoder: arbitrary frames must decode or fail cleanly, and every decoded setpoint or
/// readback must re-encode to a frame that decodes to the same value.
pub fn dac_decode(data: &[u8]) -> usize {
    let mut checked = 0;
    for frame in frames_from_bytes(data) {
        match dac_decode_frame(&frame) {
            Ok(DacMessage::Setpoints(node, s)) => {
                checked += 1;
                assert_eq!(
                    dac_decode_frame(&s.encode(node)),
                    Ok(DacMessage::Setpoints(node, s))
                );
            }
            Ok(DacMessage::Readback(node, r)) => {
                checked += 1;
                assert_eq!(
                    dac_decode_frame(&r.encode(node)),
                    Ok(DacMessage::Readback(node, r))
                );
            }
            Ok(_) | Err(_) => {}
        }
    }
    checked
}

/// candump log lines: any bytes, as text, must parse or give a located error, and what parses
/// must format back to a line that parses to the same frame.
pub fn candump_line(data: &[u8]) -> usize {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(line) = parse_line(text)
    {
        let again = parse_line(&format_line(&line)).expect("a formatted line parses");
        assert_eq!(again.frame, line.frame);
        return 1;
    }
    0
}

/// GCS: the reply framer and every reply parser on arbitrary bytes
/// ([`crate::gcs::exercise_reply_parsers`]), then the properties: a reply that parses, written
/// again by the device-side encoder and framed again, parses to the same value; every framed
/// line that a request decoder accepts, encoded again, decodes to the same request.
pub fn gcs_reply(data: &[u8]) -> usize {
    let _ = crate::gcs::exercise_reply_parsers(data);
    let mut checked = 0;
    let axis = AxisId::new("1").expect("literal axis id is valid");
    let mut framer = GcsFramer::new();
    framer.push(data);
    while let Some(event) = framer.next_event() {
        let GcsEvent::Reply(lines) = event else {
            continue;
        };
        checked += gcs_reply_round_trip(&gcs_cmd::PosQuery::one(axis.clone()), &lines);
        checked += gcs_reply_round_trip(&gcs_cmd::PosQuery { axes: vec![] }, &lines);
        checked += gcs_reply_round_trip(&gcs_cmd::OntQuery::one(axis.clone()), &lines);
        checked += gcs_reply_round_trip(&gcs_cmd::SvoQuery { axes: vec![] }, &lines);
        checked += gcs_reply_round_trip(&gcs_cmd::Idn, &lines);
        checked += gcs_reply_round_trip(&gcs_cmd::Sai::default(), &lines);
        checked += gcs_reply_round_trip(&gcs_cmd::ErrQuery, &lines);
        for line in &lines {
            checked += gcs_request_round_trip::<gcs_cmd::Mov>(line);
            checked += gcs_request_round_trip::<gcs_cmd::Mvr>(line);
            checked += gcs_request_round_trip::<gcs_cmd::Svo>(line);
            checked += gcs_request_round_trip::<gcs_cmd::Sva>(line);
            checked += gcs_request_round_trip::<gcs_cmd::Atz>(line);
            checked += gcs_request_round_trip::<gcs_cmd::PosQuery>(line);
            checked += gcs_request_round_trip::<gcs_cmd::SvoQuery>(line);
        }
    }
    checked
}

/// A reply `q` accepts, encoded by the device side and framed again, parses to the same value.
fn gcs_reply_round_trip<Q: Query>(q: &Q, lines: &[String]) -> usize
where
    Q::Response: PartialEq + Debug,
{
    let Ok(value) = q.parse_response(lines) else {
        return 0;
    };
    let mut wire = Vec::new();
    Q::encode_response(&value, &mut wire);
    let mut framer = GcsFramer::new();
    framer.push(&wire);
    let again = match framer.next_event() {
        Some(GcsEvent::Reply(again)) => again,
        other => panic!(
            "{}: reply {lines:?} parsed to {value:?}, encoded as {wire:?}, frames as {other:?}",
            Q::MNEMONIC
        ),
    };
    assert!(
        framer.next_event().is_none(),
        "{}: {value:?} encoded as {wire:?} frames as more than one reply",
        Q::MNEMONIC
    );
    let reparsed = q.parse_response(&again);
    assert!(
        reparsed.as_ref().is_ok_and(|v| *v == value),
        "{}: reply {lines:?} parsed to {value:?}, encoded as {wire:?}, parses to {reparsed:?}",
        Q::MNEMONIC
    );
    1
}

/// A request line `C` accepts, encoded again, decodes to the same request.
fn gcs_request_round_trip<C: Command + PartialEq + Debug>(line: &str) -> usize {
    let Ok(cmd) = C::decode(line) else {
        return 0;
    };
    let mut wire = Vec::new();
    if cmd.encode(&mut wire).is_err() {
        // The encoder refuses what the host must never send (a non-finite value, say) that a
        // lenient device-side decoder took: not a round-trip failure.
        return 0;
    }
    let text = String::from_utf8(wire).expect("GCS requests are ASCII");
    let again = C::decode(text.trim_end_matches('\n'));
    assert!(
        again.as_ref().is_ok_and(|c| *c == cmd),
        "{}: {line:?} decoded to {cmd:?}, encoded as {text:?}, decodes to {again:?}",
        C::MNEMONIC
    );
    1
}

/// SHOT: the line splitter and every reply parser on arbitrary bytes
/// ([`crate::shot::exercise_reply_parsers`]), then the properties: a `Q:` or `!:` reply that
/// parses, written again by the device-side encoder, parses to the same value; every line that a
/// request decoder accepts, encoded again, decodes to the same request.
pub fn shot_reply(data: &[u8]) -> usize {
    let _ = crate::shot::exercise_reply_parsers(data);
    let mut checked = 0;
    let mut splitter = LineSplitter::new(crate::shot::MAX_LINE);
    splitter.push(data);
    while let Some(event) = splitter.next_event() {
        let LineEvent::Line(line) = event else {
            continue;
        };
        if let Ok(status) = shot_cmd::QueryStatus.parse_reply(&line) {
            checked += 1;
            let mut wire = Vec::new();
            status.encode(&mut wire);
            let again = shot_reply_line(&wire).map(|l| {
                shot_cmd::QueryStatus
                    .parse_reply(&l)
                    .map_err(|e| e.to_string())
            });
            assert!(
                again.as_ref().is_some_and(|r| r.as_ref() == Ok(&status)),
                "Q: reply {line:?} parsed to {status:?}, encoded as {wire:?}, parses to {again:?}"
            );
        }
        if let Ok(motion) = shot_cmd::QueryReady.parse_reply(&line) {
            checked += 1;
            let mut wire = Vec::new();
            shot_cmd::QueryReady::encode_reply(motion, &mut wire);
            let again = shot_reply_line(&wire).map(|l| {
                shot_cmd::QueryReady
                    .parse_reply(&l)
                    .map_err(|e| e.to_string())
            });
            assert!(
                again.as_ref().is_some_and(|r| r.as_ref() == Ok(&motion)),
                "!: reply {line:?} parsed to {motion:?}, encoded as {wire:?}, parses to {again:?}"
            );
        }
        checked += shot_request_round_trip::<shot_cmd::Home>(&line);
        checked += shot_request_round_trip::<shot_cmd::SetOrigin>(&line);
        checked += shot_request_round_trip::<shot_cmd::MoveRelative>(&line);
        checked += shot_request_round_trip::<shot_cmd::MoveAbsolute>(&line);
        checked += shot_request_round_trip::<shot_cmd::Go>(&line);
        checked += shot_request_round_trip::<shot_cmd::Stop>(&line);
        checked += shot_request_round_trip::<shot_cmd::SetSpeed>(&line);
        checked += shot_request_round_trip::<shot_cmd::QueryStatus>(&line);
        checked += shot_request_round_trip::<shot_cmd::QueryReady>(&line);
        checked += shot_request_round_trip::<shot_cmd::QueryVersion>(&line);
    }
    checked
}

/// The one line a device-side reply `wire` (CR LF included) splits into, as the host reads it.
fn shot_reply_line(wire: &[u8]) -> Option<String> {
    let mut splitter = LineSplitter::new(crate::shot::MAX_LINE);
    splitter.push(wire);
    let line = match splitter.next_event()? {
        LineEvent::Line(line) => line,
        _ => return None,
    };
    splitter.next_event().is_none().then_some(line)
}

/// A request line `C` accepts, encoded again, decodes to the same request.
fn shot_request_round_trip<C: ShotCommand + PartialEq + Debug>(line: &str) -> usize {
    let Ok(cmd) = C::decode(line) else {
        return 0;
    };
    let mut wire = Vec::new();
    if cmd.encode(&mut wire).is_err() {
        // What the encoder refuses (an oversize count, say) is never sent by the host.
        return 0;
    }
    let text = String::from_utf8(wire).expect("SHOT requests are ASCII");
    let again = C::decode(&text);
    assert!(
        again.as_ref().is_ok_and(|c| *c == cmd),
        "{line:?} decoded to {cmd:?}, encoded as {text:?}, decodes to {again:?}"
    );
    1
}
