//! The real CAN drivers (`AdcDriver`, `DacDriver` / `DacMirror`) against the
//! virtual boards over the in-process bus, with the plant stepping in paused
//! tokio time (see `can_rig`): identify, streaming in every mode with the
//! counts checked against the plant's volts, the DAC moving the plant's
//! piezos, limits, the watchdog, and every injected fault with what the driver
//! reports and that no good sample is lost.

// Indexing the four channels / axes of parallel arrays reads best as a range.
#![allow(clippy::needless_range_loop)]

mod can_rig;

use std::time::Duration;

use bpc_drivers::adc::codec::{counts_to_volts, flags as adc_flags};
use bpc_drivers::adc::{AdcDriver, AdcMode};
use bpc_drivers::can::link::{LinkConfig, NodeClient, NodeError, Presence};
use bpc_drivers::can::node::{DeviceErrorCode, NodeId, emcy};
use bpc_drivers::can::{BusState, LoopbackSocket};
use bpc_drivers::dac::codec::{flags as dac_flags, state as dac_state};
use bpc_drivers::dac::driver::Watchdog;
use bpc_drivers::dac::{DacAxis, DacConfig, DacDriver, Mirror};
use bpc_drivers::device::{AdcConfig, Axis, QuadrantAdc, SampleBlock, TipTilt};
use bpc_drivers::error::{Error, ErrorKind};
use bpc_sim::bench::Bench;
use can_rig::{Rig, pass_virtual_time};

const CFG: AdcConfig = AdcConfig {
    rate_hz: 10_000.0,
    gain: 2,
    samples_per_frame: 4,
};

fn adc(rig: &Rig, node: NodeId) -> AdcDriver<LoopbackSocket> {
    AdcDriver::new(rig.socket(), node, LinkConfig::default()).unwrap()
}

/// Set the DAC's safe voltages to the piezos' mid-range (50 V, zero tilt), as
/// an operator does first: the protocol's power-up safe voltage, 0 V, tilts
/// every mirror by −0.7 mrad and pushes the spots off-centre. Then let the
/// mirrors settle (virtual time).
async fn centre_piezos(rig: &Rig) {
    let mut dac = DacDriver::new(rig.socket(), NodeId::DAC, DacConfig::default()).unwrap();
    for a in DacAxis::ALL {
        dac.set_safe_voltage(a, 50.0).await.unwrap();
    }
    pass_virtual_time(Duration::from_millis(50)).await;
}

fn lsb_v(gain: u8) -> f64 {
    counts_to_volts(1, gain)
}

/// Which plant channels a board carries.
#[derive(Clone, Copy)]
enum Channels {
    Nf,
    Ff,
}

/// Check every sample of `block` against the plant: board index `b` is plant
/// sample `b + 1` (boards created before the first plant step, ratio 1).
fn check_against_plant(rig: &Rig, block: &SampleBlock, which: Channels, gain: u8) {
    let b = rig.boards();
    for (k, s) in block.samples.iter().enumerate() {
        let n = block.first_index + k as u64 + 1;
        let p = b.sample(n);
        let v = match which {
            Channels::Nf => p.nf_v,
            Channels::Ff => p.ff_v,
        };
        for c in 0..4 {
            let got = counts_to_volts(s[c], gain);
            assert!(
                (got - v[c]).abs() <= lsb_v(gain),
                "plant sample {n} ch{c}: {got} V on the wire, {} V in the plant",
                v[c]
            );
        }
    }
}

/// Read blocks until `total` samples arrived; returns the blocks.
async fn collect(d: &mut AdcDriver<LoopbackSocket>, total: usize) -> Vec<SampleBlock> {
    let mut out = Vec::new();
    let mut n = 0;
    while n < total {
        let b = d.next_block().await.unwrap();
        n += b.samples.len();
        out.push(b);
    }
    out
}

/// Blocks are contiguous (index by index) and carry no gap.
fn assert_contiguous(blocks: &[SampleBlock], stride: u64) {
    for w in blocks.windows(2) {
        let end = w[0].first_index + w[0].samples.len() as u64 * stride;
        assert_eq!(w[1].first_index, end, "blocks not contiguous");
        assert_eq!(w[1].gap_before, 0);
    }
}

#[tokio::test(start_paused = true)]
async fn identify_every_board() {
    // Boards booting while the drivers listen: each sees the boot-up heartbeat.
    let rig = Rig::spawn("cd-identify", &Bench::virgo_lab(), 1, false);
    let mut nf = adc(&rig, NodeId::NF);
    let mut ff = adc(&rig, NodeId::FF);
    let mut psd = adc(&rig, NodeId::PSD);
    let mut dac = DacDriver::new(rig.socket(), NodeId::DAC, DacConfig::default()).unwrap();
    for (d, node) in [(&mut nf, 0x10u32), (&mut ff, 0x11), (&mut psd, 0x12)] {
        let id = d.identify().await.unwrap();
        assert_eq!(id.model, "quadrant-adc rev 1");
        assert_eq!(id.firmware, "1.0.0");
        assert_eq!(id.serial, (0x00AD_C000 | node).to_string());
    }
    let id = dac.identify().await.unwrap();
    assert_eq!(id.model, "piezo-dac rev 1");
    assert_eq!(id.serial, 0x00DA_C020.to_string());
    // The boot-up heartbeats arrived: every driver sees its board.
    nf.status().await.unwrap();
    assert_eq!(nf.presence(), Presence::Up);
    assert_eq!(dac.status().await.unwrap().state, dac_state::SAFE);
    assert_eq!(dac.presence(), Presence::Up);
}

#[tokio::test(start_paused = true)]
async fn board_errors_reach_the_driver_as_protocol_errors() {
    let rig = Rig::new("cd-errors", 1, false).await;
    let mut raw = NodeClient::new(rig.socket(), NodeId::NF, LinkConfig::default()).unwrap();
    let code = |r: Result<[u8; 6], NodeError>| match r {
        Err(NodeError::Device { code, .. }) => code,
        other => panic!("expected a device error, got {other:?}"),
    };
    // 3 kHz does not divide the 10 kHz plant rate; gain 8 and 5 samples per frame are out of range.
    for args in [
        [0xB8, 0x0B, 0, 0, 2, 4],
        [0x10, 0x27, 0, 0, 8, 4],
        [0x10, 0x27, 0, 0, 2, 5],
    ] {
        assert_eq!(
            code(raw.request(0x10, args).await),
            DeviceErrorCode::BadArgument
        );
    }
    assert_eq!(
        code(raw.request(0x11, [3, 1, 0, 0, 0, 0]).await),
        DeviceErrorCode::BadArgument
    );
    assert_eq!(
        code(raw.request(0x55, [0; 6]).await),
        DeviceErrorCode::UnknownCommand
    );
    // 2 kHz divides it.
    raw.request(0x10, [0xD0, 0x07, 0, 0, 2, 4]).await.unwrap();
    // The driver on a socket of its own, opened after the raw client's answers.
    let mut nf = adc(&rig, NodeId::NF);
    nf.configure(CFG).await.unwrap();
    nf.start().await.unwrap();
    let e = nf.configure(CFG).await.unwrap_err();
    assert!(
        matches!(
            e,
            NodeError::Device {
                code: DeviceErrorCode::WrongState,
                ..
            }
        ),
        "{e}"
    );
    let e = nf.set_mode(AdcMode::SyncTriggered).await.unwrap_err();
    assert!(
        matches!(
            e,
            NodeError::Device {
                code: DeviceErrorCode::WrongState,
                ..
            }
        ),
        "{e}"
    );
    assert!(nf.stats().device_errors >= 2);
}

#[tokio::test(start_paused = true)]
async fn nf_and_ff_stream_without_gaps_and_decode_to_the_plant_volts() {
    let rig = Rig::new("cd-stream", 7, false).await;
    centre_piezos(&rig).await;
    let mut nf = adc(&rig, NodeId::NF);
    let mut ff = adc(&rig, NodeId::FF);
    for d in [&mut nf, &mut ff] {
        d.configure(CFG).await.unwrap();
        d.start().await.unwrap();
    }
    // 0.25 s of both streams, read alternately.
    let mut blocks = (Vec::new(), Vec::new());
    for _ in 0..625 {
        blocks.0.push(nf.next_block().await.unwrap());
        blocks.1.push(ff.next_block().await.unwrap());
    }
    for (d, bl, which) in [
        (&nf, &blocks.0, Channels::Nf),
        (&ff, &blocks.1, Channels::Ff),
    ] {
        assert_contiguous(bl, 1);
        assert!(
            bl.iter()
                .all(|b| b.samples.len() == 4 && b.flags & adc_flags::STREAMING != 0)
        );
        let s = d.stats();
        assert_eq!(
            (s.gaps, s.duplicates, s.malformed, s.protocol_errors),
            (0, 0, 0, 0)
        );
        for b in bl {
            check_against_plant(&rig, b, which, CFG.gain);
        }
    }
}

#[tokio::test(start_paused = true)]
async fn a_slower_rate_decimates_the_plant_by_the_integer_ratio() {
    let rig = Rig::new("cd-slow", 3, false).await;
    centre_piezos(&rig).await;
    let mut nf = adc(&rig, NodeId::NF);
    nf.configure(AdcConfig {
        rate_hz: 2_000.0,
        ..CFG
    })
    .await
    .unwrap();
    // The board index counts ticks since reset (10 kHz until now): take the
    // reference between two plant samples, right after CONFIGURE.
    let (b_ref, n_ref) = {
        let b = rig.boards();
        (b.nf.next_index(), b.plant.index())
    };
    let first_tick = (n_ref / 5 + 1) * 5;
    nf.start().await.unwrap();
    let blocks = collect(&mut nf, 200).await;
    assert_contiguous(&blocks, 1);
    // Board sample b was taken at plant sample first_tick + 5·(b − b_ref).
    let b = rig.boards();
    for bl in &blocks {
        for (k, s) in bl.samples.iter().enumerate() {
            let n = first_tick + 5 * (bl.first_index + k as u64 - b_ref);
            for c in 0..4 {
                let v = b.sample(n).nf_v[c];
                assert!((counts_to_volts(s[c], CFG.gain) - v).abs() <= lsb_v(CFG.gain));
            }
        }
    }
}

#[tokio::test(start_paused = true)]
async fn sync_triggered_mode_takes_one_plant_sample_per_sync() {
    let rig = Rig::new("cd-sync", 5, true).await;
    centre_piezos(&rig).await;
    let mut nf = adc(&rig, NodeId::NF);
    nf.configure(AdcConfig {
        samples_per_frame: 1,
        ..CFG
    })
    .await
    .unwrap();
    nf.set_mode(AdcMode::SyncTriggered).await.unwrap();
    nf.start().await.unwrap();
    for n in 1..=50u64 {
        nf.send_sync(n).await.unwrap();
        let b = nf.next_block().await.unwrap();
        assert_eq!((b.first_index, b.samples.len(), b.gap_before), (n, 1, 0));
        assert!(b.flags & adc_flags::SYNC_MODE != 0);
        // SYNC n tags plant sample n: the plant stepped exactly once per SYNC.
        assert_eq!(rig.boards().plant.index(), n);
        check_against_plant(
            &rig,
            &SampleBlock {
                first_index: n - 1,
                ..b
            },
            Channels::Nf,
            CFG.gain,
        );
    }
    // A SYNC that skips an index: the host sees the jump as a gap, the board flags it.
    nf.send_sync(53).await.unwrap();
    let b = nf.next_block().await.unwrap();
    assert_eq!((b.first_index, b.gap_before), (53, 2));
    assert!(b.flags & adc_flags::SYNC_MISSED != 0);
    nf.status().await.unwrap();
    let e = nf.take_emergencies();
    assert!(
        e.iter()
            .any(|e| e.code == emcy::SYNC_MISSED && e.info == 51),
        "{e:?}"
    );
    assert_eq!(nf.stats().missing_samples, 2);
}

#[tokio::test(start_paused = true)]
async fn decimated_mode_sends_window_means() {
    let rig = Rig::new("cd-decimated", 11, false).await;
    centre_piezos(&rig).await;
    let mut psd = adc(&rig, NodeId::PSD);
    psd.configure(AdcConfig { gain: 1, ..CFG }).await.unwrap();
    psd.set_mode(AdcMode::Decimated { decimation: 10 })
        .await
        .unwrap();
    psd.start().await.unwrap();
    let blocks = collect(&mut psd, 100).await;
    assert_contiguous(&blocks, 10);
    assert_eq!(psd.stats().gaps, 0);
    let b = rig.boards();
    for bl in &blocks {
        assert_eq!(bl.first_index % 10, 0);
        let s = bl.samples[0];
        for c in 0..4 {
            // Window [first, first + 10) of board indices = plant samples
            // first+1 ..= first+10. Each sample is rounded (±½ LSB), the mean
            // of counts truncated toward zero (< 1 LSB): within 1.5 LSB.
            let mean: f64 = (1..=10)
                .map(|k| b.sample(bl.first_index + k).psd_v[c])
                .sum::<f64>()
                / 10.0;
            assert!(
                (counts_to_volts(s[c], 1) - mean).abs() <= 1.5 * lsb_v(1),
                "ch{c}"
            );
        }
    }
}

#[tokio::test(start_paused = true)]
async fn a_lost_decimated_part_is_a_gap_of_one_decimated_sample() {
    let rig = Rig::new("cd-decimated-drop", 11, false).await;
    centre_piezos(&rig).await;
    let mut psd = adc(&rig, NodeId::PSD);
    psd.configure(AdcConfig { gain: 1, ..CFG }).await.unwrap();
    psd.set_mode(AdcMode::Decimated { decimation: 10 })
        .await
        .unwrap();
    psd.start().await.unwrap();
    let mut blocks = collect(&mut psd, 20).await;
    // Part A of the next sample is lost: its part B has no partner.
    rig.boards().psd.drop_next_frames(1);
    blocks.extend(collect(&mut psd, 20).await);
    let s = psd.stats();
    assert_eq!((s.gaps, s.missing_samples, s.protocol_errors), (1, 1, 1));
    for w in blocks.windows(2) {
        assert_eq!(
            w[1].first_index,
            w[0].first_index + 10 * (1 + w[1].gap_before)
        );
    }
}

#[tokio::test(start_paused = true)]
async fn clipping_sets_the_clip_bits_and_sends_emcy() {
    let rig = Rig::new("cd-clip", 2, false).await;
    centre_piezos(&rig).await;
    let mut ff = adc(&rig, NodeId::FF);
    // Gain 3: ±1.25 V full scale, below the ~1.5 V per segment.
    ff.configure(AdcConfig { gain: 3, ..CFG }).await.unwrap();
    ff.start().await.unwrap();
    let b = ff.next_block().await.unwrap();
    // The channels above ±1.25 V in the plant are the clipped ones.
    let mut mask = 0u16;
    {
        let rig_b = rig.boards();
        for (k, s) in b.samples.iter().enumerate() {
            let v = rig_b.sample(b.first_index + k as u64 + 1).ff_v;
            for c in 0..4 {
                if v[c].abs() >= 1.25 {
                    mask |= 1 << c;
                    assert_eq!(s[c].abs(), 8_388_607, "ch{c} clipped at full scale");
                }
            }
        }
    }
    assert_ne!(mask, 0, "the test needs a clipping channel");
    assert_eq!(b.flags & adc_flags::CLIP_MASK, mask);
    ff.status().await.unwrap();
    let e = ff.take_emergencies();
    assert!(
        e.iter()
            .any(|e| e.code == emcy::CLIPPING && u16::try_from(e.info).unwrap() & mask == mask),
        "{e:?}"
    );
}

/// A DAC driver whose host-side limits are wide open, so the board's own
/// clamping is what the test sees.
fn wide_dac(rig: &Rig) -> DacDriver<LoopbackSocket> {
    let cfg = DacConfig {
        tilt_limits_rad: [(-5e-3, 5e-3); 4],
        volt_limits_v: [(-150.0, 150.0); 4],
        ..DacConfig::default()
    };
    DacDriver::new(rig.socket(), NodeId::DAC, cfg).unwrap()
}

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

#[tokio::test(start_paused = true)]
async fn dac_setpoints_move_the_plant_piezos_and_read_back() {
    let rig = Rig::new("cd-dac", 4, false).await;
    let mut dac = DacDriver::new(rig.socket(), NodeId::DAC, DacConfig::default()).unwrap();
    dac.set_readback(10).await.unwrap();
    dac.arm().await.unwrap();
    let volts = [60.0, 40.0, 55.0, 45.0];
    for k in 1..=50u64 {
        dac.write_setpoints(volts, k).await.unwrap();
        pass_virtual_time(ms(1)).await;
    }
    let tilt_now = {
        let b = rig.boards();
        for n in 0..4 {
            let v = b.plant.piezos().applied_v(n);
            assert!((v - volts[n]).abs() < 20e-6, "axis {n}: {v} V applied");
        }
        b.plant.last().unwrap().mirror_tilt_rad
    };
    dac.poll().await.unwrap();
    let rb = dac.readback().expect("a readback every 10 setpoints");
    assert_eq!(
        (rb.sample_index, rb.state, rb.clamped),
        (50, dac_state::OPERATIONAL, 0)
    );
    for n in 0..4 {
        assert!((rb.volts[n] - volts[n]).abs() < 20e-6);
        assert!((rb.tilt_rad[n] - tilt_now[n]).abs() < 5e-9, "axis {n}");
    }

    // Pzt1 X in closed loop: the board servoes the plant's mirror to the target.
    dac.mirror(Mirror::Pzt1)
        .set_servo(Axis::X, true)
        .await
        .unwrap();
    let target = 30e-6;
    for k in 51..=90u64 {
        dac.write_setpoints([target, 40.0, 55.0, 45.0], k)
            .await
            .unwrap();
        pass_virtual_time(ms(1)).await;
    }
    let t = rig.boards().plant.last().unwrap().mirror_tilt_rad[0];
    assert!((t - target).abs() < 0.1e-6, "{t}");
    let mut m = dac.mirror(Mirror::Pzt1);
    assert!((m.position(Axis::X).await.unwrap() - target).abs() < 0.1e-6);
    assert!(m.on_target(Axis::X).await.unwrap());
    let st = dac.status().await.unwrap();
    assert_eq!(st.flags & (dac_flags::SERVO0 * 0xF), dac_flags::SERVO0);
    assert_eq!(
        st.flags & (dac_flags::UNIT_MISMATCH | dac_flags::STALE_SETPOINT),
        0
    );
}

#[tokio::test(start_paused = true)]
async fn the_slow_path_moves_a_mirror_in_closed_loop_without_setpoints() {
    // What a calibration does: TipTilt move_to, no FD setpoints, no watchdog.
    let rig = Rig::new("cd-dac-slow", 4, false).await;
    centre_piezos(&rig).await;
    let mut dac = DacDriver::new(rig.socket(), NodeId::DAC, DacConfig::default()).unwrap();
    dac.mirror(Mirror::Pzt2)
        .set_servo(Axis::Y, true)
        .await
        .unwrap();
    dac.arm().await.unwrap();
    let mut m = dac.mirror(Mirror::Pzt2);
    for target in [20e-6, -35e-6] {
        m.move_to(Axis::Y, target).await.unwrap();
        pass_virtual_time(ms(30)).await;
        assert!(m.on_target(Axis::Y).await.unwrap());
        let p = m.position(Axis::Y).await.unwrap();
        assert!((p - target).abs() < 20e-9, "{p}");
        let t = rig.boards().plant.last().unwrap().mirror_tilt_rad[3];
        assert!((t - target).abs() < 20e-9, "{t}");
    }
    // A voltage on a servoed axis is refused by the board.
    let e = m.set_voltage(Axis::Y, 10.0).await.unwrap_err();
    assert!(
        matches!(
            e,
            NodeError::Device {
                code: DeviceErrorCode::WrongState,
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(rig.boards().dac.state(), dac_state::OPERATIONAL);
}

#[tokio::test(start_paused = true)]
async fn dac_limits_are_reported_and_enforced() {
    let rig = Rig::new("cd-dac-limits", 4, false).await;
    let mut dac = wide_dac(&rig);
    let spec = rig.boards().plant.config().pzt1.x;
    let (vlo, vhi) = dac.board_volt_limits(DacAxis::ALL[0]).await.unwrap();
    assert!(
        (vlo + 20.0).abs() < 1e-9 && (vhi - 120.0).abs() < 1e-9,
        "{vlo} {vhi}"
    );
    let (lo, hi) = dac.board_tilt_limits(DacAxis::ALL[0]).await.unwrap();
    let (slo, shi) = spec.range_rad();
    assert!((lo - slo).abs() <= 1e-9 && (hi - shi).abs() <= 1e-9);
    // A safe voltage outside the limits is refused by the board.
    let e = dac
        .set_safe_voltage(DacAxis::ALL[1], 130.0)
        .await
        .unwrap_err();
    assert!(
        matches!(
            e,
            NodeError::Device {
                code: DeviceErrorCode::BadArgument,
                ..
            }
        ),
        "{e}"
    );

    dac.arm().await.unwrap();
    dac.write_setpoints([150.0, 50.0, 50.0, 50.0], 1)
        .await
        .unwrap();
    pass_virtual_time(ms(2)).await;
    assert_eq!(rig.boards().plant.piezos().applied_v(0), 120.0);
    let st = dac.status().await.unwrap();
    assert_eq!(st.flags & (dac_flags::CLAMPED0 * 0xF), dac_flags::CLAMPED0);
    let e = dac.take_emergencies();
    assert!(
        e.iter()
            .any(|e| e.code == emcy::SETPOINT_CLAMPED && e.info == 1),
        "{e:?}"
    );
    // Servo on, a target beyond the tilt range: clamped to it as well.
    dac.set_servo_axis(DacAxis::ALL[1], true).await.unwrap();
    dac.write_setpoints([100.0, 3e-3, 50.0, 50.0], 2)
        .await
        .unwrap();
    let st = dac.status().await.unwrap();
    assert_eq!(
        st.flags & (dac_flags::CLAMPED0 * 0xF),
        dac_flags::CLAMPED0 << 1
    );
    for k in 3..=40 {
        dac.write_setpoints([100.0, 3e-3, 50.0, 50.0], k)
            .await
            .unwrap();
        pass_virtual_time(ms(1)).await;
    }
    let b = rig.boards();
    let t = b.plant.last().unwrap().mirror_tilt_rad[1];
    let (_, max1) = b.plant.config().pzt1.y.range_rad();
    assert!(
        t <= max1 + 1e-7 && (b.plant.piezos().applied_v(1) - 120.0).abs() < 5.0,
        "{t}"
    );
    assert!(
        b.dac_out
            .iter()
            .flatten()
            .all(|v| (-20.0..=120.0).contains(v))
    );
}

#[tokio::test(start_paused = true)]
async fn dac_watchdog_trips_holds_and_ramps_to_safe_at_the_bounded_rate() {
    let rig = Rig::new("cd-dac-wd", 4, false).await;
    let mut dac = DacDriver::new(rig.socket(), NodeId::DAC, DacConfig::default()).unwrap();
    let ramp_v_per_s = 50.0;
    dac.set_watchdog(Watchdog {
        timeout_s: 0.02,
        hold_s: 0.1,
        ramp_v_per_s,
    })
    .await
    .unwrap();
    dac.arm().await.unwrap();
    for k in 1..=30u64 {
        dac.write_setpoints([30.0; 4], k).await.unwrap();
        pass_virtual_time(ms(1)).await;
    }
    let n_last = rig.boards().plant.index();
    // The host goes quiet for a second (virtual).
    pass_virtual_time(ms(1000)).await;
    dac.poll().await.unwrap();
    let e = dac.take_emergencies();
    assert!(
        e.iter()
            .any(|e| e.code == emcy::WATCHDOG_TRIP && e.info == 30),
        "{e:?}"
    );
    assert_eq!(dac.watchdog_trips(), 1);
    let st = dac.status().await.unwrap();
    assert_eq!(st.state, dac_state::SAFE);
    assert_ne!(st.flags & dac_flags::WATCHDOG_TRIPPED, 0);
    assert_eq!(st.watchdog_trips, 1);

    {
        let b = rig.boards();
        let states = &b.dac_state[n_last as usize..];
        let outs = &b.dac_out[n_last as usize..];
        let count = |s: u8| states.iter().filter(|&&x| x == s).count();
        // The last setpoint came ≤ 1 ms before n_last: the trip follows ~20 ms later.
        let trip = states
            .iter()
            .position(|&s| s != dac_state::OPERATIONAL)
            .unwrap();
        assert!(
            (185..=200).contains(&trip),
            "tripped {trip} samples after the last setpoint"
        );
        assert!(
            (999..=1001).contains(&count(dac_state::WD_HOLD)),
            "{}",
            count(dac_state::WD_HOLD)
        );
        // Held at 30 V through the hold, then never faster than the ramp.
        for (o, s) in outs.iter().zip(states) {
            if *s != dac_state::WD_RAMP && *s != dac_state::SAFE {
                assert!(o.iter().all(|v| (v - 30.0).abs() < 1e-9), "{o:?}");
            }
        }
        let max_step = ramp_v_per_s * b.plant.dt_s() * (1.0 + 1e-9);
        for w in outs.windows(2) {
            for n in 0..4 {
                assert!(
                    (w[1][n] - w[0][n]).abs() <= max_step,
                    "slew {}",
                    w[1][n] - w[0][n]
                );
            }
        }
        // 30 V at 50 V/s: 0.6 s of ramp, then SAFE at 0 V.
        assert!(
            (5999..=6001).contains(&count(dac_state::WD_RAMP)),
            "{}",
            count(dac_state::WD_RAMP)
        );
        assert_eq!(*outs.last().unwrap(), [0.0; 4]);
        assert_eq!(*states.last().unwrap(), dac_state::SAFE);
    }
    // Only ARM leaves SAFE; setpoints flow again.
    dac.arm().await.unwrap();
    dac.write_setpoints([10.0; 4], 1).await.unwrap();
    pass_virtual_time(ms(2)).await;
    let o = rig.boards().dac.outputs_v();
    assert!(o.iter().all(|v| (v - 10.0).abs() < 1e-9), "{o:?}");
}

/// NF streaming at 10 kHz, 4 samples per frame, 20 clean blocks read.
async fn streaming_nf(name: &str) -> (Rig, AdcDriver<LoopbackSocket>, Vec<SampleBlock>) {
    let rig = Rig::new(name, 9, false).await;
    centre_piezos(&rig).await;
    let mut nf = adc(&rig, NodeId::NF);
    nf.configure(CFG).await.unwrap();
    nf.start().await.unwrap();
    let blocks = collect(&mut nf, 80).await;
    (rig, nf, blocks)
}

/// Every sample received is the plant's (no corruption) and the indices
/// received plus the reported gaps cover the whole span (nothing unaccounted).
fn no_good_data_lost(rig: &Rig, blocks: &[SampleBlock]) -> u64 {
    let mut gaps = 0;
    for w in blocks.windows(2) {
        let end = w[0].first_index + w[0].samples.len() as u64;
        assert_eq!(w[1].first_index, end + w[1].gap_before, "unreported hole");
        gaps += w[1].gap_before;
    }
    for b in blocks {
        check_against_plant(rig, b, Channels::Nf, CFG.gain);
    }
    gaps
}

#[tokio::test(start_paused = true)]
async fn dropped_stream_frames_are_a_counted_gap_with_both_sides_kept() {
    let (rig, mut nf, mut blocks) = streaming_nf("cd-f-drop").await;
    rig.boards().nf.drop_next_frames(2);
    blocks.extend(collect(&mut nf, 80).await);
    assert_eq!(no_good_data_lost(&rig, &blocks), 8);
    assert_eq!(blocks.iter().filter(|b| b.gap_before == 8).count(), 1);
    let s = nf.stats();
    assert_eq!((s.gaps, s.missing_samples, s.duplicates), (1, 8, 0));
    assert_eq!(rig.boards().nf.injected().dropped, 2);
}

#[tokio::test(start_paused = true)]
async fn duplicated_stream_frames_are_dropped_and_counted() {
    let (rig, mut nf, mut blocks) = streaming_nf("cd-f-dup").await;
    rig.boards().nf.duplicate_next_frames(3);
    blocks.extend(collect(&mut nf, 80).await);
    assert_eq!(no_good_data_lost(&rig, &blocks), 0);
    let s = nf.stats();
    assert_eq!((s.duplicates, s.gaps), (3, 0));
}

#[tokio::test(start_paused = true)]
async fn garbage_frames_are_counted_as_malformed_and_lose_nothing() {
    let (rig, mut nf, mut blocks) = streaming_nf("cd-f-garbage").await;
    // Also periodic, configured at run time: after every 7th frame.
    rig.boards().nf.garbage_next_frames(2);
    blocks.extend(collect(&mut nf, 40).await);
    let mut f = rig.boards().nf.injected();
    assert_eq!(f.garbage, 2);
    {
        let mut b = rig.boards();
        let mut faults = bpc_sim::devices::adc::AdcFaults::default();
        faults.frames.garbage_every = 7;
        b.nf.set_faults(faults);
    }
    blocks.extend(collect(&mut nf, 200).await);
    assert_eq!(no_good_data_lost(&rig, &blocks), 0);
    f = rig.boards().nf.injected();
    assert!(f.garbage > 2);
    // The last garbage frame may still wait in the socket: at most one behind.
    let m = nf.stats().malformed;
    assert!(m == f.garbage || m + 1 == f.garbage, "{m} vs {}", f.garbage);
    assert_eq!(nf.stats().gaps, 0);
}

#[tokio::test(start_paused = true)]
async fn a_sequence_jump_is_a_gap_of_exactly_the_skipped_indices() {
    let (rig, mut nf, mut blocks) = streaming_nf("cd-f-skip").await;
    rig.boards().nf.skip_samples(5);
    blocks.extend(collect(&mut nf, 80).await);
    // Indices after the jump are 5 ahead of the plant: check each side apart.
    let cut = blocks.iter().position(|b| b.gap_before > 0).unwrap();
    assert_eq!(blocks[cut].gap_before, 5);
    for b in &blocks[..cut] {
        check_against_plant(&rig, b, Channels::Nf, CFG.gain);
    }
    for b in &blocks[cut..] {
        let shifted = SampleBlock {
            first_index: b.first_index - 5,
            ..b.clone()
        };
        check_against_plant(&rig, &shifted, Channels::Nf, CFG.gain);
    }
    let s = nf.stats();
    assert_eq!((s.gaps, s.missing_samples, s.protocol_errors), (1, 5, 0));
}

#[tokio::test(start_paused = true)]
async fn a_transmit_overflow_is_reported_by_flag_emcy_and_status() {
    let (rig, mut nf, mut blocks) = streaming_nf("cd-f-overflow").await;
    rig.boards().nf.overflow_next(6);
    blocks.extend(collect(&mut nf, 80).await);
    assert_eq!(no_good_data_lost(&rig, &blocks), 6);
    let after = blocks.iter().find(|b| b.gap_before > 0).unwrap();
    assert_ne!(after.flags & adc_flags::OVERFLOW, 0);
    let e = nf.take_emergencies();
    assert!(
        e.iter().any(|e| e.code == emcy::OVERFLOW && e.info == 6),
        "{e:?}"
    );
    assert_eq!(nf.status().await.unwrap().overflow_count, 6);
}

#[tokio::test(start_paused = true)]
async fn a_silent_board_is_a_disconnect_then_a_reconnect_with_the_gap_counted() {
    let (rig, mut nf, mut blocks) = streaming_nf("cd-f-silent").await;
    rig.boards().nf.set_silent(true);
    let t0 = tokio::time::Instant::now();
    let err = loop {
        match nf.next_block().await {
            Ok(b) => blocks.push(b), // frames sent before the silence
            Err(e) => break e,
        }
    };
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    // Noticed one supervision timeout after the last heartbeat.
    assert!(t0.elapsed() <= ms(350), "{:?}", t0.elapsed());
    assert_eq!(nf.presence(), Presence::Lost);
    pass_virtual_time(ms(200)).await;
    rig.boards().nf.set_silent(false);
    // Past the board's next heartbeat (≤ 100 ms), which marks the reconnect.
    blocks.extend(collect(&mut nf, 1200).await);
    let gap = no_good_data_lost(&rig, &blocks);
    let s = nf.stats();
    assert_eq!((s.disconnects, s.reconnects, s.gaps), (1, 1, 1));
    assert_eq!(s.missing_samples, gap);
    assert!(gap > 3_000, "{gap}");
    assert_eq!(nf.presence(), Presence::Up);
}

#[tokio::test(start_paused = true)]
async fn a_board_reset_mid_stream_is_restored_by_the_driver() {
    let (rig, mut nf, mut blocks) = streaming_nf("cd-f-reset").await;
    {
        let mut b = rig.boards();
        let now = b.now();
        b.nf.reset(now);
        assert_eq!(b.nf.gain(), 0);
    }
    let mut after = collect(&mut nf, 80).await;
    // The board restarted its index at 0; the driver re-sent CONFIGURE and START.
    let restart = after
        .iter()
        .position(|b| b.first_index < blocks[0].first_index)
        .unwrap();
    let tail = after.split_off(restart);
    assert!(tail[0].first_index < 100, "{}", tail[0].first_index);
    assert_eq!(rig.boards().nf.gain(), CFG.gain);
    blocks.extend(after);
    no_good_data_lost(&rig, &blocks);
    assert_contiguous(&tail, 1);
}

#[tokio::test(start_paused = true)]
async fn bus_off_is_reported_and_streaming_resumes_with_the_gap_counted() {
    let (rig, mut nf, mut blocks) = streaming_nf("cd-f-busoff").await;
    rig.bus.set_state(BusState::BusOff);
    let err = loop {
        match nf.next_block().await {
            Ok(b) => blocks.push(b),
            Err(e) => break e,
        }
    };
    assert_eq!(err.kind(), ErrorKind::BusOff, "{err}");
    pass_virtual_time(ms(50)).await;
    rig.bus.set_state(BusState::Up);
    blocks.extend(collect(&mut nf, 80).await);
    let gap = no_good_data_lost(&rig, &blocks);
    let s = nf.stats();
    assert!(gap >= 400, "{gap}");
    assert_eq!((s.gaps, s.missing_samples, s.duplicates), (1, gap, 0));
    assert!(s.bus_errors >= 1);
}

#[tokio::test(start_paused = true)]
async fn dac_readback_faults_are_counted_and_the_newest_good_readback_kept() {
    let rig = Rig::new("cd-f-dac-rb", 4, false).await;
    let mut dac = DacDriver::new(rig.socket(), NodeId::DAC, DacConfig::default()).unwrap();
    dac.set_readback(1).await.unwrap();
    dac.arm().await.unwrap();
    {
        let mut b = rig.boards();
        b.dac.garbage_next_frames(2);
        b.dac.duplicate_next_frames(1);
    }
    for k in 1..=5 {
        dac.write_setpoints([20.0; 4], k).await.unwrap();
        pass_virtual_time(ms(1)).await;
    }
    rig.boards().dac.drop_next_frames(1);
    dac.write_setpoints([20.0; 4], 6).await.unwrap();
    pass_virtual_time(ms(1)).await;
    dac.poll().await.unwrap();
    assert_eq!(dac.stats().malformed, 2);
    // Readback 6 was lost on the wire: the newest good one is kept.
    assert_eq!(dac.readback().unwrap().sample_index, 5);
    dac.write_setpoints([20.0; 4], 7).await.unwrap();
    pass_virtual_time(ms(1)).await;
    dac.poll().await.unwrap();
    assert_eq!(dac.readback().unwrap().sample_index, 7);
}

#[tokio::test(start_paused = true)]
async fn a_silent_dac_is_a_disconnect_its_watchdog_still_trips_and_it_must_be_rearmed() {
    let rig = Rig::new("cd-f-dac-silent", 4, false).await;
    let mut dac = DacDriver::new(rig.socket(), NodeId::DAC, DacConfig::default()).unwrap();
    dac.arm().await.unwrap();
    dac.write_setpoints([20.0; 4], 1).await.unwrap();
    // Let the board take it (that arms its watchdog), then cut it off.
    pass_virtual_time(ms(1)).await;
    rig.boards().dac.set_silent(true);
    // A request times out (the link is not judged lost yet).
    let e = dac.status().await.unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
    assert_eq!(dac.stats().timeouts, 1);
    let mut k = 2;
    let err = loop {
        pass_virtual_time(ms(1)).await;
        match dac.write_setpoints([20.0; 4], k).await {
            Ok(()) => k += 1,
            Err(e) => break e,
        }
    };
    assert_eq!(err.kind(), ErrorKind::Disconnected, "{err}");
    // The board heard nothing: its watchdog tripped (no EMCY reached the host).
    assert_ne!(rig.boards().dac.state(), dac_state::OPERATIONAL);
    assert_eq!(rig.boards().dac.watchdog_trips(), 1);
    rig.boards().dac.set_silent(false);
    pass_virtual_time(ms(150)).await;
    let st = dac.status().await.unwrap();
    assert_eq!(dac.presence(), Presence::Up);
    assert_eq!(dac.stats().reconnects, 1);
    assert_ne!(st.flags & dac_flags::WATCHDOG_TRIPPED, 0);
    // Setpoints are ignored until the host re-arms.
    let ignored = rig.boards().dac.ignored_setpoints();
    dac.write_setpoints([30.0; 4], 1).await.unwrap();
    pass_virtual_time(ms(2)).await;
    assert_eq!(rig.boards().dac.ignored_setpoints(), ignored + 1);
    while dac.status().await.unwrap().state != dac_state::SAFE {
        pass_virtual_time(ms(100)).await;
    }
    dac.arm().await.unwrap();
    dac.write_setpoints([30.0; 4], 1).await.unwrap();
    // 2 ms: past the pump's next tick whatever order the runtime wakes us in.
    pass_virtual_time(ms(2)).await;
    let (o, st, ign) = {
        let b = rig.boards();
        (b.dac.outputs_v(), b.dac.state(), b.dac.ignored_setpoints())
    };
    assert!(
        o.iter().all(|v| (v - 30.0).abs() < 1e-9),
        "{o:?} {st} {ign}"
    );
}
