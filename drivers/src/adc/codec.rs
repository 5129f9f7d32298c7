//! Sans-IO codec of the quadrant ADC board (PROTOCOL.md §3): every frame type,
//! both directions, and one struct per command.
//!
//! The host driver decodes with it and the virtual board in `bpc-sim` encodes
//! with it, so the two cannot drift apart. [`decode`] takes any frame and never
//! panics; the fuzz target and the property tests call it directly.

use crate::can::node::{
    self, Command, DECIMATED_A_BASE, DECIMATED_B_BASE, DecodeError, Emergency, Function, Heartbeat,
    NodeId, Request, Response, STREAM_BASE, Sync, bad_payload, expect_shape, frame_classic,
    frame_fd, get_i24, get_u16, get_u32, get_u48, put_i24, put_u48, split_id,
};
use crate::can::{CanFrame, CanId};
use crate::device::{AdcConfig, AdcStatus};

/// Command codes of the ADC board (PROTOCOL.md §3.2).
pub mod cmd {
    pub use crate::can::node::cmd::{IDENTIFY, STATUS};
    /// CONFIGURE.
    pub const CONFIGURE: u8 = 0x10;
    /// SET_MODE.
    pub const SET_MODE: u8 = 0x11;
    /// START.
    pub const START: u8 = 0x12;
    /// STOP.
    pub const STOP: u8 = 0x13;
}

/// Heartbeat states of the ADC board (PROTOCOL.md §3.1).
pub mod state {
    /// Just reset.
    pub const BOOT_UP: u8 = 0x00;
    /// Not sampling, configurable.
    pub const STOPPED: u8 = 0x04;
    /// Streaming.
    pub const STREAMING: u8 = 0x05;
    /// Internal fault.
    pub const FAULT: u8 = 0x7F;
}

/// Status flag bits (PROTOCOL.md §3.3).
pub mod flags {
    /// Channel n clipped: `CLIP0 << n`.
    pub const CLIP0: u16 = 1 << 0;
    /// All four clip bits.
    pub const CLIP_MASK: u16 = 0x000F;
    /// Samples dropped before this frame.
    pub const OVERFLOW: u16 = 1 << 4;
    /// Sync-triggered: SYNC index jump or SYNC while busy.
    pub const SYNC_MISSED: u16 = 1 << 5;
    /// Sample clock PLL unlocked.
    pub const CLOCK_UNLOCKED: u16 = 1 << 6;
    /// Internal fault.
    pub const FAULT: u16 = 1 << 7;
    /// Streaming.
    pub const STREAMING: u16 = 1 << 8;
    /// Mode 1 active.
    pub const SYNC_MODE: u16 = 1 << 9;
    /// Mode 2 active.
    pub const DECIMATED_MODE: u16 = 1 << 10;
}

/// Samples an FD stream frame carries at most.
pub const MAX_SAMPLES_PER_FRAME: usize = 4;
/// Highest sample rate the board accepts, in hertz.
pub const MAX_RATE_HZ: u32 = 100_000;
/// Highest gain code.
pub const MAX_GAIN: u8 = 7;
/// Full-scale input at gain 0, in volts (1 count = 10 V / 2^gain / 2^23).
pub const FULL_SCALE_V: f64 = 10.0;
/// Header bytes of an FD stream frame.
pub const STREAM_HEADER_LEN: usize = 10;

/// Volts at the board input for `counts` at gain code `gain`.
pub fn counts_to_volts(counts: i32, gain: u8) -> f64 {
    f64::from(counts) * FULL_SCALE_V / f64::from(1u32 << gain.min(MAX_GAIN)) / f64::from(1u32 << 23)
}

/// One FD stream frame (PROTOCOL.md §3.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamFrame {
    /// Frame sequence counter.
    pub seq: u8,
    /// Status flags.
    pub flags: u16,
    /// Board index of the first sample (48 bits on the wire).
    pub first_index: u64,
    count: u8,
    samples: [[i32; 4]; MAX_SAMPLES_PER_FRAME],
}

impl StreamFrame {
    /// A frame of 1..=4 samples; `None` for 0 or more than 4. Counts are sent as
    /// 24-bit values (callers keep them within ±8 388 607).
    pub fn new(seq: u8, flags: u16, first_index: u64, samples: &[[i32; 4]]) -> Option<StreamFrame> {
        if samples.is_empty() || samples.len() > MAX_SAMPLES_PER_FRAME {
            return None;
        }
        let mut buf = [[0; 4]; MAX_SAMPLES_PER_FRAME];
        buf[..samples.len()].copy_from_slice(samples);
        Some(StreamFrame {
            seq,
            flags,
            first_index,
            count: samples.len() as u8,
            samples: buf,
        })
    }

    /// The samples, four channels each, in ADC counts.
    pub fn samples(&self) -> &[[i32; 4]] {
        &self.samples[..usize::from(self.count)]
    }

    /// Encode for `node`: FD with BRS, padded to a valid FD length.
    pub fn encode(&self, node: NodeId) -> CanFrame {
        let mut b = [0u8; 64];
        b[0] = self.seq;
        b[1] = self.count;
        b[2..4].copy_from_slice(&self.flags.to_le_bytes());
        put_u48(&mut b, 4, self.first_index);
        for (k, s) in self.samples().iter().enumerate() {
            for (c, &v) in s.iter().enumerate() {
                put_i24(&mut b, STREAM_HEADER_LEN + 12 * k + 3 * c, v);
            }
        }
        let len = STREAM_HEADER_LEN + 12 * usize::from(self.count);
        frame_fd(node.cob_id(STREAM_BASE), &b[..len])
    }

    /// Decode a frame already known to carry a stream id.
    pub fn decode(frame: &CanFrame) -> Result<StreamFrame, DecodeError> {
        const WHAT: &str = "ADC stream";
        if !frame.is_fd() {
            return Err(DecodeError::FrameType {
                what: WHAT,
                id: frame.id(),
                expected: "CAN FD",
            });
        }
        let d = frame.data();
        if d.len() < STREAM_HEADER_LEN {
            return Err(DecodeError::Length {
                what: WHAT,
                id: frame.id(),
                got: d.len(),
                expected: "≥ 10",
            });
        }
        let count = d[1];
        if count == 0 || usize::from(count) > MAX_SAMPLES_PER_FRAME {
            return Err(DecodeError::Field {
                what: WHAT,
                id: frame.id(),
                field: "count",
                value: u64::from(count),
            });
        }
        if d.len() < STREAM_HEADER_LEN + 12 * usize::from(count) {
            return Err(DecodeError::Length {
                what: WHAT,
                id: frame.id(),
                got: d.len(),
                expected: "≥ 10 + 12·count",
            });
        }
        let mut samples = [[0; 4]; MAX_SAMPLES_PER_FRAME];
        // Fixed-size chunks: one length check above, none per byte (the decode runs per frame
        // of every board, ~7500 frames/s each at 10 kHz).
        let body = &d[STREAM_HEADER_LEN..STREAM_HEADER_LEN + 12 * usize::from(count)];
        for (s, sample) in samples.iter_mut().zip(body.chunks_exact(12)) {
            for (v, b) in s.iter_mut().zip(sample.chunks_exact(3)) {
                *v = get_i24(b, 0);
            }
        }
        Ok(StreamFrame {
            seq: d[0],
            flags: get_u16(d, 2),
            first_index: get_u48(d, 4),
            count,
            samples,
        })
    }
}

/// Which half of a decimated sample (PROTOCOL.md §3.5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Part {
    /// Channels 0 and 1 (`0x280 + node`).
    A,
    /// Channels 2 and 3 (`0x380 + node`).
    B,
}

/// One classic decimated frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecimatedPart {
    /// A or B.
    pub part: Part,
    /// Decimated index modulo 65 536.
    pub dseq: u16,
    /// The two channels, in ADC counts.
    pub channels: [i32; 2],
}

impl DecimatedPart {
    /// Encode for `node`.
    pub fn encode(&self, node: NodeId) -> CanFrame {
        let mut b = [0u8; 8];
        b[0..2].copy_from_slice(&self.dseq.to_le_bytes());
        put_i24(&mut b, 2, self.channels[0]);
        put_i24(&mut b, 5, self.channels[1]);
        let base = match self.part {
            Part::A => DECIMATED_A_BASE,
            Part::B => DECIMATED_B_BASE,
        };
        frame_classic(node.cob_id(base), &b)
    }

    /// Decode a frame already known to carry a decimated id of `part`.
    pub fn decode(frame: &CanFrame, part: Part) -> Result<DecimatedPart, DecodeError> {
        expect_shape(frame, "ADC decimated", false, 8, "8")?;
        let d = frame.data();
        Ok(DecimatedPart {
            part,
            dseq: get_u16(d, 0),
            channels: [get_i24(d, 2), get_i24(d, 5)],
        })
    }
}

/// Any frame of an ADC board's traffic, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdcMessage {
    /// SYNC from the host.
    Sync(Sync),
    /// FD stream frame.
    Stream(NodeId, StreamFrame),
    /// Classic decimated part.
    Decimated(NodeId, DecimatedPart),
    /// Heartbeat.
    Heartbeat(NodeId, Heartbeat),
    /// Emergency.
    Emergency(NodeId, Emergency),
    /// Command request (host to board).
    Request(NodeId, Request),
    /// Command response (board to host).
    Response(NodeId, Response),
    /// An identifier outside the ADC protocol.
    Foreign(CanId),
}

/// Decode any frame as ADC-board traffic. Never panics.
pub fn decode(frame: &CanFrame) -> Result<AdcMessage, DecodeError> {
    let Some((function, node)) = split_id(frame.id()) else {
        return Ok(AdcMessage::Foreign(frame.id()));
    };
    let Some(node) = node else {
        return match function {
            Function::Sync => Sync::decode(frame).map(AdcMessage::Sync),
            _ => Ok(AdcMessage::Foreign(frame.id())),
        };
    };
    Ok(match function {
        Function::Sync | Function::Setpoint => AdcMessage::Foreign(frame.id()),
        Function::Stream => AdcMessage::Stream(node, StreamFrame::decode(frame)?),
        Function::DecimatedA => AdcMessage::Decimated(node, DecimatedPart::decode(frame, Part::A)?),
        Function::DecimatedB => AdcMessage::Decimated(node, DecimatedPart::decode(frame, Part::B)?),
        Function::Heartbeat => AdcMessage::Heartbeat(node, Heartbeat::decode(frame)?),
        Function::Emergency => AdcMessage::Emergency(node, Emergency::decode(frame)?),
        Function::Request => AdcMessage::Request(node, Request::decode(frame)?),
        Function::Response => AdcMessage::Response(node, Response::decode(frame)?),
    })
}

/// Streaming mode (SET_MODE).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AdcMode {
    /// Mode 0: sample at the configured rate, FD stream.
    FreeRunning,
    /// Mode 1: one sample per SYNC, FD stream.
    SyncTriggered,
    /// Mode 2: classic decimated stream, mean of `decimation` samples.
    Decimated {
        /// Samples averaged per output, ≥ 1.
        decimation: u16,
    },
}

/// STATUS.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Status;

impl Command for Status {
    const CODE: u8 = cmd::STATUS;
    type Output = AdcStatus;
    fn args(&self) -> [u8; 6] {
        [0; 6]
    }
    fn parse_response(&self, p: &[u8; 6]) -> Result<AdcStatus, DecodeError> {
        let flags = get_u16(p, 0);
        Ok(AdcStatus {
            streaming: flags & flags::STREAMING != 0,
            flags,
            overflow_count: get_u32(p, 2),
        })
    }
}

/// CONFIGURE.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Configure {
    /// Sample rate, in hertz (1..=100 000).
    pub rate_hz: u32,
    /// Gain code (0..=7).
    pub gain: u8,
    /// Samples per FD frame (1..=4).
    pub samples_per_frame: u8,
}

impl Configure {
    /// Check an [`AdcConfig`] against the protocol's limits; the message says
    /// which field is wrong and what is accepted.
    pub fn from_config(c: &AdcConfig) -> Result<Configure, String> {
        let ok_rate = c.rate_hz.is_finite()
            && c.rate_hz.fract() == 0.0
            && c.rate_hz >= 1.0
            && c.rate_hz <= f64::from(MAX_RATE_HZ);
        if !ok_rate {
            return Err(format!(
                "ADC rate {} Hz is not an integer in 1..={MAX_RATE_HZ} Hz",
                c.rate_hz
            ));
        }
        if c.gain > MAX_GAIN {
            return Err(format!("ADC gain code {} is not in 0..={MAX_GAIN}", c.gain));
        }
        if c.samples_per_frame == 0 || usize::from(c.samples_per_frame) > MAX_SAMPLES_PER_FRAME {
            return Err(format!(
                "ADC samples per frame {} is not in 1..={MAX_SAMPLES_PER_FRAME}",
                c.samples_per_frame
            ));
        }
        Ok(Configure {
            rate_hz: c.rate_hz as u32,
            gain: c.gain,
            samples_per_frame: c.samples_per_frame,
        })
    }

    /// Decode the arguments (device side).
    pub fn from_args(a: &[u8; 6]) -> Configure {
        Configure {
            rate_hz: get_u32(a, 0),
            gain: a[4],
            samples_per_frame: a[5],
        }
    }
}

impl Command for Configure {
    const CODE: u8 = cmd::CONFIGURE;
    type Output = ();
    fn args(&self) -> [u8; 6] {
        let r = self.rate_hz.to_le_bytes();
        [r[0], r[1], r[2], r[3], self.gain, self.samples_per_frame]
    }
    fn parse_response(&self, _p: &[u8; 6]) -> Result<(), DecodeError> {
        Ok(())
    }
}

/// SET_MODE.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SetMode(pub AdcMode);

impl SetMode {
    /// Decode the arguments (device side).
    pub fn from_args(a: &[u8; 6]) -> Result<SetMode, DecodeError> {
        let decimation = get_u16(a, 1);
        Ok(SetMode(match a[0] {
            0 => AdcMode::FreeRunning,
            1 => AdcMode::SyncTriggered,
            2 if decimation >= 1 => AdcMode::Decimated { decimation },
            2 => return Err(bad_payload(cmd::SET_MODE, "decimation", 0)),
            m => return Err(bad_payload(cmd::SET_MODE, "mode", u64::from(m))),
        }))
    }
}

impl Command for SetMode {
    const CODE: u8 = cmd::SET_MODE;
    type Output = ();
    fn args(&self) -> [u8; 6] {
        let (mode, d) = match self.0 {
            AdcMode::FreeRunning => (0, 1),
            AdcMode::SyncTriggered => (1, 1),
            AdcMode::Decimated { decimation } => (2, decimation),
        };
        let d = d.to_le_bytes();
        [mode, d[0], d[1], 0, 0, 0]
    }
    fn parse_response(&self, _p: &[u8; 6]) -> Result<(), DecodeError> {
        Ok(())
    }
}

/// START.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Start;

impl Command for Start {
    const CODE: u8 = cmd::START;
    type Output = ();
    fn args(&self) -> [u8; 6] {
        [0; 6]
    }
    fn parse_response(&self, _p: &[u8; 6]) -> Result<(), DecodeError> {
        Ok(())
    }
}

/// STOP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stop;

impl Command for Stop {
    const CODE: u8 = cmd::STOP;
    type Output = ();
    fn args(&self) -> [u8; 6] {
        [0; 6]
    }
    fn parse_response(&self, _p: &[u8; 6]) -> Result<(), DecodeError> {
        Ok(())
    }
}

/// Re-exported so device-side code needs only this module.
pub use node::{IdentifySerial, IdentifyVersion};

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn std_frame(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::classic(CanId::Standard(id), data).unwrap()
    }

    #[test]
    fn stream_example_from_protocol() {
        // PROTOCOL.md §3.4
        let expected: [u8; 24] = [
            0x02, 0x01, 0x00, 0x01, 0x00, 0x01, 0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0xFF,
            0xFF, 0xFF, 0xFF, 0xFF, 0x7F, 0x01, 0x00, 0x80, 0x00, 0x00,
        ];
        let f = StreamFrame::new(2, 0x0100, 256, &[[1, -1, 8_388_607, -8_388_607]]).unwrap();
        let frame = f.encode(NodeId::NF);
        assert_eq!(frame.id(), CanId::Standard(0x190));
        assert!(frame.is_fd() && frame.is_brs());
        assert_eq!(frame.data(), &expected);
        assert_eq!(decode(&frame), Ok(AdcMessage::Stream(NodeId::NF, f)));
    }

    #[test]
    fn stream_lengths_follow_the_table() {
        for (n, len) in [(1, 24), (2, 48), (3, 48), (4, 64)] {
            let s = vec![[0; 4]; n];
            let f = StreamFrame::new(0, 0, 0, &s).unwrap().encode(NodeId::FF);
            assert_eq!(f.len(), len, "n = {n}");
        }
        assert!(StreamFrame::new(0, 0, 0, &[]).is_none());
        assert!(StreamFrame::new(0, 0, 0, &[[0; 4]; 5]).is_none());
    }

    #[test]
    fn bad_stream_frames_are_rejected() {
        let id = CanId::Standard(0x190);
        // count 3 in a 24-byte frame: too short.
        let mut d = [0u8; 24];
        d[1] = 3;
        let f = CanFrame::fd(id, &d, true).unwrap();
        assert!(matches!(
            StreamFrame::decode(&f),
            Err(DecodeError::Length { got: 24, .. })
        ));
        d[1] = 0;
        let f = CanFrame::fd(id, &d, true).unwrap();
        assert!(matches!(
            StreamFrame::decode(&f),
            Err(DecodeError::Field { field: "count", .. })
        ));
        let classic = std_frame(0x190, &[0; 8]);
        assert!(matches!(
            decode(&classic),
            Err(DecodeError::FrameType { .. })
        ));
    }

    #[test]
    fn decimated_example_from_protocol() {
        // PROTOCOL.md §3.5
        let a = DecimatedPart {
            part: Part::A,
            dseq: 123,
            channels: [16, -2],
        };
        let b = DecimatedPart {
            part: Part::B,
            dseq: 123,
            channels: [3, 4],
        };
        let fa = a.encode(NodeId::NF);
        let fb = b.encode(NodeId::NF);
        assert_eq!(fa.id(), CanId::Standard(0x290));
        assert_eq!(fb.id(), CanId::Standard(0x390));
        assert_eq!(fa.data(), &[0x7B, 0x00, 0x10, 0x00, 0x00, 0xFE, 0xFF, 0xFF]);
        assert_eq!(fb.data(), &[0x7B, 0x00, 0x03, 0x00, 0x00, 0x04, 0x00, 0x00]);
        assert_eq!(decode(&fa), Ok(AdcMessage::Decimated(NodeId::NF, a)));
        assert_eq!(decode(&fb), Ok(AdcMessage::Decimated(NodeId::NF, b)));
    }

    #[test]
    fn configure_example_from_protocol() {
        // PROTOCOL.md §3.2: `611 [8] 10 03 10 27 00 00 02 04`
        let c = Configure::from_config(&AdcConfig {
            rate_hz: 10_000.0,
            gain: 2,
            samples_per_frame: 4,
        })
        .unwrap();
        let f = c.encode(NodeId::FF, 3);
        assert_eq!(f.id(), CanId::Standard(0x611));
        assert_eq!(f.data(), &[0x10, 0x03, 0x10, 0x27, 0x00, 0x00, 0x02, 0x04]);
        assert_eq!(Configure::from_args(&c.args()), c);
    }

    #[test]
    fn configure_rejects_out_of_protocol_values() {
        let base = AdcConfig {
            rate_hz: 10_000.0,
            gain: 0,
            samples_per_frame: 1,
        };
        for bad in [
            AdcConfig {
                rate_hz: 10_000.5,
                ..base
            },
            AdcConfig {
                rate_hz: 0.0,
                ..base
            },
            AdcConfig {
                rate_hz: 200_000.0,
                ..base
            },
            AdcConfig {
                rate_hz: f64::NAN,
                ..base
            },
            AdcConfig { gain: 8, ..base },
            AdcConfig {
                samples_per_frame: 0,
                ..base
            },
            AdcConfig {
                samples_per_frame: 5,
                ..base
            },
        ] {
            assert!(Configure::from_config(&bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn status_and_mode_payloads() {
        let s = Status
            .parse_response(&[0x10, 0x01, 0x0C, 0x00, 0x00, 0x00])
            .unwrap();
        assert_eq!(
            s,
            AdcStatus {
                streaming: true,
                flags: 0x0110,
                overflow_count: 12
            }
        );
        let m = SetMode(AdcMode::Decimated { decimation: 10 });
        assert_eq!(m.args(), [2, 10, 0, 0, 0, 0]);
        assert_eq!(SetMode::from_args(&m.args()), Ok(m));
        assert!(SetMode::from_args(&[3, 1, 0, 0, 0, 0]).is_err());
        assert!(SetMode::from_args(&[2, 0, 0, 0, 0, 0]).is_err());
    }

    #[test]
    fn counts_scale_with_gain() {
        assert_eq!(counts_to_volts(1 << 22, 0), 5.0);
        assert_eq!(counts_to_volts(1 << 22, 1), 2.5);
    }

    fn i24() -> impl Strategy<Value = i32> {
        -8_388_607i32..=8_388_607
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn stream_round_trips(
            seq: u8, flags: u16, first in 0u64..(1 << 48),
            samples in proptest::collection::vec([i24(), i24(), i24(), i24()], 1..=4),
            node in 1u8..=0x7F,
        ) {
            let node = NodeId::new(node).unwrap();
            let f = StreamFrame::new(seq, flags, first, &samples).unwrap();
            prop_assert_eq!(decode(&f.encode(node)), Ok(AdcMessage::Stream(node, f)));
        }

        #[test]
        fn decimated_round_trips(dseq: u16, a in i24(), b in i24(), is_a: bool) {
            let p = DecimatedPart { part: if is_a { Part::A } else { Part::B }, dseq, channels: [a, b] };
            prop_assert_eq!(decode(&p.encode(NodeId::PSD)), Ok(AdcMessage::Decimated(NodeId::PSD, p)));
        }

        #[test]
        fn decode_never_panics(data in proptest::collection::vec(any::<u8>(), 0..600)) {
            for frame in crate::can::fuzzing::frames_from_bytes(&data) {
                let _ = decode(&frame);
            }
        }
    }
}
