//! The BPC loop closed over the in-process CAN bus in lockstep: the host grants
//! each sample with SYNC, reads NF and FF, runs the servo, writes the DAC. The
//! requirement is judged on the plant's true beam at the reference plane (the
//! bench's truth tap), with the in-loop error beside it.

mod bench_scenarios;

use bench_scenarios::{
    beam_loss_trips_the_servo_and_loses_no_data, boards_identify_stream_and_log,
    dropped_frames_cost_periods_not_the_loop, lockstep_loop,
};
use bpc_drivers::can::{AnyCanBus, LoopbackSocket, OpenOptions};

fn bus(name: &'static str) -> impl FnMut() -> AnyCanBus {
    move || AnyCanBus::Loopback(LoopbackSocket::open(name, &OpenOptions::fd()))
}

#[tokio::test(start_paused = true)]
async fn the_loop_locks_over_the_bus_and_the_true_beam_meets_the_requirement() {
    let mut open = bus("lockstep-loop");
    let closed = lockstep_loop(open(), open, 5, 80_000, 40_000, true).await;
    assert_eq!(closed.stats.samples, 80_000);
    assert_eq!(
        (closed.stats.missing_samples, closed.stats.misaligned),
        (0, 0)
    );
    assert_eq!(closed.state, bpc_daq::servo::ServoState::Locked);
    let (shift, tilt) = closed.requirement;
    let limit = [shift, shift, tilt, tilt];
    // The verdict: the plant's true beam at the reference plane, 10 Hz low-passed, over the
    // last 4 s; the in-loop error beside it (it is small by construction when locked).
    let (beam, e) = (closed.beam_lf_rms, closed.error_rms);
    for d in 0..4 {
        let name = bpc_daq::servo::DOF_NAMES[d];
        assert!(
            beam[d] < limit[d],
            "{name}: true beam LF RMS {:e} ≥ {:e} (in-loop error RMS {:e})",
            beam[d],
            limit[d],
            e[d]
        );
        assert!(
            e[d] < limit[d],
            "{name}: in-loop error RMS {:e} ≥ {:e}",
            e[d],
            limit[d]
        );
    }

    // Same seed, servo off: the same stream start, and a beam that wanders far more: the tilts
    // beyond the requirement (~3 times), the shifts ~3 times the closed loop's (over 4 s the
    // drift has not yet taken them past 4.2 µm; `daq/tests/servo_closed_loop.rs` shows that
    // over 30 s).
    let mut open = bus("lockstep-loop-open");
    let open_loop = lockstep_loop(open(), open, 5, 80_000, 40_000, false).await;
    for d in 0..4 {
        let (ol, name) = (open_loop.beam_lf_rms[d], bpc_daq::servo::DOF_NAMES[d]);
        assert!(
            ol > 2.0 * beam[d],
            "{name}: open loop {ol:e} vs closed {:e}",
            beam[d]
        );
        if d >= 2 {
            assert!(
                ol > limit[d],
                "{name}: open loop {ol:e} already meets {:e}",
                limit[d]
            );
        }
    }
    eprintln!(
        "true beam LF RMS closed {beam:?}, open {:?}; in-loop error closed {e:?}, open {:?}",
        open_loop.beam_lf_rms, open_loop.error_rms
    );
}

#[tokio::test(start_paused = true)]
async fn lockstep_streams_over_the_bus_are_bit_identical_for_a_seed() {
    let mut a = bus("lockstep-det-a");
    let mut b = bus("lockstep-det-b");
    let mut c = bus("lockstep-det-c");
    let ra = lockstep_loop(a(), a, 8, 3000, 1000, true).await;
    let rb = lockstep_loop(b(), b, 8, 3000, 1000, true).await;
    let rc = lockstep_loop(c(), c, 9, 3000, 1000, true).await;
    assert_eq!(ra.hash, rb.hash);
    assert_ne!(ra.hash, rc.hash);
}

#[tokio::test(start_paused = true)]
async fn boards_stream_over_the_bus_and_a_candump_log_replays() {
    // The same scenario the vcan suite runs on kernel SocketCAN.
    boards_identify_stream_and_log(bus("boards-over-the-bus"), "boards-over-the-bus").await;
}

#[tokio::test(start_paused = true)]
async fn a_beam_lost_at_run_time_trips_the_servo_and_loses_no_data() {
    beam_loss_trips_the_servo_and_loses_no_data(bus("beam-loss")).await;
}

#[tokio::test(start_paused = true)]
async fn dropped_frames_in_lockstep_cost_periods_not_the_loop() {
    dropped_frames_cost_periods_not_the_loop(bus("dropped-frames")).await;
}
