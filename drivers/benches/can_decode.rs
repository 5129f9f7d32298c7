//! CAN FD decode of the ADC stream: frames per second through `adc::codec::decode` (the whole
//! dispatch a device task runs on every frame it reads: id → message kind → `StreamFrame`), on
//! one core, against the target of 10 M frames/s.
//!
//! The input is a recorded-like stream of FD frames of four samples each (the boards' format,
//! encoded by the same codec the virtual boards use) for the three ADC boards in turn; every
//! decoded frame is checked against what was encoded (sequence, index, samples), so a decode that
//! got faster by getting wrong fails.
//!
//! Run: `cargo bench -p bpc-drivers --bench can_decode` (or through `ci/bench.sh`;
//! `BPC_BENCH_QUICK=1` takes fewer frames). It prints one `ROW` line for the table (the format
//! of `daq/benches/peer/mod.rs`).

use std::hint::black_box;
use std::time::Instant;

use bpc_drivers::adc::codec::{AdcMessage, StreamFrame, decode};
use bpc_drivers::can::CanFrame;
use bpc_drivers::can::node::NodeId;

fn main() {
    let quick = std::env::var("BPC_BENCH_QUICK").is_ok_and(|v| v == "1");
    let frames_n = if quick { 100_000 } else { 1_000_000 };
    let repeats = if quick { 1 } else { 7 };
    let nodes = [NodeId::NF, NodeId::FF, NodeId::PSD];
    let mut state = 0x2545_F491_4F6C_DD1D_u64;
    let mut next_count = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        ((state >> 40) as i32 & 0x7F_FFFF) - 0x40_0000
    };
    let expected: Vec<StreamFrame> = (0..frames_n)
        .map(|k| {
            let samples: Vec<[i32; 4]> = (0..4)
                .map(|_| [next_count(), next_count(), next_count(), next_count()])
                .collect();
            StreamFrame::new(k as u8, 0x0100, 4 * (k / 3) as u64, &samples).expect("4 samples")
        })
        .collect();
    let wire: Vec<CanFrame> = expected
        .iter()
        .enumerate()
        .map(|(k, f)| f.encode(nodes[k % 3]))
        .collect();

    // Agreement: every frame decodes to what was encoded, from the node it was sent by.
    let mut wrong = 0usize;
    for (k, (frame, want)) in wire.iter().zip(&expected).enumerate() {
        match decode(frame) {
            Ok(AdcMessage::Stream(node, got)) if node == nodes[k % 3] && got == *want => {}
            _ => wrong += 1,
        }
    }

    let mut times = Vec::with_capacity(repeats);
    let mut checksum = 0i64;
    for _ in 0..repeats {
        let t0 = Instant::now();
        for frame in &wire {
            if let Ok(AdcMessage::Stream(_, f)) = decode(black_box(frame)) {
                checksum =
                    checksum.wrapping_add(i64::from(f.samples()[3][3]) + f.first_index as i64);
            }
        }
        times.push(t0.elapsed().as_secs_f64());
    }
    black_box(checksum);
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let rate = frames_n as f64 / median;
    let spread = format!(
        "{:.1}–{:.1} M/s, {repeats} runs",
        frames_n as f64 / times[times.len() - 1] / 1e6,
        frames_n as f64 / times[0] / 1e6
    );
    println!(
        "can_decode: {frames_n} FD stream frames (4 samples × 4 channels): {:.1} M frames/s median ({spread}), {:.1} ns/frame; {wrong} decoded wrong",
        rate / 1e6,
        median / frames_n as f64 * 1e9
    );
    let verdict = if rate >= 10e6 { "met" } else { "MISSED" };
    println!(
        "ROW\tCAN FD decode of the ADC stream (one core)\t{:.1} M frames/s ({spread}), {:.1} ns/frame\t-\t{:.2}× the 10 M frames/s target ({verdict})\t{}\tci/bench.sh --only can_decode",
        rate / 1e6,
        median / frames_n as f64 * 1e9,
        rate / 10e6,
        if wrong == 0 {
            format!("yes ({frames_n} of {frames_n} frames decode to what was encoded)")
        } else {
            format!("NO ({wrong} frames decoded wrong)")
        }
    );
    if wrong != 0 {
        std::process::exit(1);
    }
}
