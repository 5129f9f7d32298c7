//! State-machine and servo tests of the virtual GCS controller, without I/O.

use super::*;
use crate::bench::Bench;
use crate::plant::Plant;
use crate::plant::piezo::PiezoAxisSpec;

/// The controller on mirror `m` (0: Pzt1, 1: Pzt2) of the virgo-lab plant.
pub(super) fn rig(m: usize, seed: u64) -> (GcsController, Plant) {
    let bench = Bench::virgo_lab();
    let plant = Plant::new(&bench, seed).unwrap();
    let c = plant.config();
    let (x, y) = if m == 0 {
        (c.pzt1.x, c.pzt1.y)
    } else {
        (c.pzt2.x, c.pzt2.y)
    };
    let ctrl = GcsController::new(GcsControllerConfig::for_mirror(&x, &y, c.rate_hz)).unwrap();
    (ctrl, plant)
}

/// One plant sample in the contract's order; returns the true tilts of the mirror.
pub(super) fn sample(ctrl: &mut GcsController, plant: &mut Plant, m: usize) -> [f64; 2] {
    let v = ctrl.before_sample();
    let mut volts: [f64; 4] = std::array::from_fn(|i| plant.piezos().spec(i).v_zero);
    volts[2 * m] = v[0];
    volts[2 * m + 1] = v[1];
    let s = plant.step(volts);
    let t = [s.mirror_tilt_rad[2 * m], s.mirror_tilt_rad[2 * m + 1]];
    ctrl.after_sample(t);
    t
}

fn send(ctrl: &mut GcsController, line: &str) -> String {
    String::from_utf8(ctrl.receive(format!("{line}\n").as_bytes(), Duration::ZERO)).unwrap()
}

fn run(ctrl: &mut GcsController, plant: &mut Plant, m: usize, n: usize) -> [f64; 2] {
    let mut t = [0.0; 2];
    for _ in 0..n {
        t = sample(ctrl, plant, m);
    }
    t
}

#[test]
fn closed_loop_reaches_the_target_in_a_few_ms_on_both_mirrors() {
    for m in [0, 1] {
        let (mut ctrl, mut plant) = rig(m, 3);
        assert_eq!(send(&mut ctrl, "SVO 1 1 2 1"), "");
        run(&mut ctrl, &mut plant, m, 20);
        assert_eq!(send(&mut ctrl, "ONT? 1 2"), "1=1 \n2=1\n", "holding 0");
        assert_eq!(send(&mut ctrl, "MOV 1 500 2 -300"), "");
        assert_eq!(send(&mut ctrl, "ONT? 1 2"), "1=0 \n2=0\n");
        // 10 ms: within 1 µrad; 25 ms: within 0.1 µrad and on target.
        let t = run(&mut ctrl, &mut plant, m, 100);
        assert!(
            (t[0] - 500e-6).abs() < 1e-6 && (t[1] + 300e-6).abs() < 1e-6,
            "{m}: {t:?}"
        );
        let t = run(&mut ctrl, &mut plant, m, 150);
        assert!(
            (t[0] - 500e-6).abs() < 1e-7 && (t[1] + 300e-6).abs() < 1e-7,
            "{m}: {t:?}"
        );
        assert_eq!(send(&mut ctrl, "ONT?"), "1=1 \n2=1\n");
        assert_eq!(send(&mut ctrl, "MOV? 1"), "1=500\n");
        // The voltage is within the amplifier range and drives the axis up.
        let v = ctrl.output_v();
        assert!(v[0] > 50.0 && v[0] < 120.0 && v[1] < 50.0, "{v:?}");
    }
}

#[test]
fn servo_switching_is_bumpless_and_open_loop_values_hold() {
    let (mut ctrl, mut plant) = rig(0, 1);
    send(&mut ctrl, "SVA 1 70");
    run(&mut ctrl, &mut plant, 0, 300);
    assert_eq!(ctrl.output_v()[0], 70.0);
    let before = ctrl.position_units()[0];
    send(&mut ctrl, "SVO 1 1");
    assert!((ctrl.before_sample()[0] - 70.0).abs() < 1e-9);
    // Target = where it was.
    let reply = send(&mut ctrl, "MOV? 1");
    let target: f64 = reply.trim().trim_start_matches("1=").parse().unwrap();
    assert_eq!(target, before);
    send(&mut ctrl, "MVR 1 -20");
    run(&mut ctrl, &mut plant, 0, 300);
    assert!((ctrl.position_units()[0] - (before - 20.0)).abs() < 0.1);
    // Servo off keeps the output as the open-loop value.
    let v = ctrl.output_v()[0];
    send(&mut ctrl, "SVO 1 0");
    assert_eq!(send(&mut ctrl, "SVA? 1"), format!("1={v}\n"));
    assert_eq!(send(&mut ctrl, "ONT? 1"), "1=0\n");
}

#[test]
fn every_refusal_latches_its_code_and_executes_nothing() {
    let (mut ctrl, _) = rig(0, 1);
    let err = |c: &mut GcsController| send(c, "ERR?");
    assert_eq!(err(&mut ctrl), "0\n");
    assert_eq!(send(&mut ctrl, "MOV 1 10"), "");
    assert_eq!(err(&mut ctrl), "5\n");
    assert_eq!(err(&mut ctrl), "0\n", "ERR? clears");
    send(&mut ctrl, "SVO 1 1 2 1");
    // Out of TMN..TMX on axis 2: axis 1 is not moved either.
    send(&mut ctrl, "MOV 1 10 2 5000");
    assert_eq!(err(&mut ctrl), "7\n");
    assert_eq!(send(&mut ctrl, "MOV? 1"), "1=0\n");
    send(&mut ctrl, "SVA 1 10");
    assert_eq!(err(&mut ctrl), "79\n");
    send(&mut ctrl, "SVO 1 0");
    send(&mut ctrl, "SVA 1 130");
    assert_eq!(err(&mut ctrl), "302\n");
    // A rejected query is silent.
    assert_eq!(send(&mut ctrl, "POS? 3"), "");
    assert_eq!(err(&mut ctrl), "15\n");
    assert_eq!(send(&mut ctrl, "VOL? 3"), "");
    assert_eq!(err(&mut ctrl), "15\n");
    send(&mut ctrl, "FOO 1");
    assert_eq!(err(&mut ctrl), "2\n");
    send(&mut ctrl, "MOV 1 abc");
    assert_eq!(err(&mut ctrl), "1\n");
    ctrl.receive(b"MO\x01V 1 2\n", Duration::ZERO);
    assert_eq!(err(&mut ctrl), "2\n");
    ctrl.receive(&[b'A'; 300], Duration::ZERO);
    ctrl.receive(b"\n", Duration::ZERO);
    assert_eq!(err(&mut ctrl), "3\n");
    // One stored code: the first since the last ERR? stays.
    send(&mut ctrl, "FOO");
    send(&mut ctrl, "SVA 1 500");
    assert_eq!(err(&mut ctrl), "2\n");
    assert_eq!(err(&mut ctrl), "0\n");
}

#[test]
fn the_last_error_policy_overwrites() {
    let (c, _) = rig(0, 1);
    let mut cfg = c.config().clone();
    cfg.error_latch = ErrorLatch::Last;
    let mut ctrl = GcsController::new(cfg).unwrap();
    send(&mut ctrl, "FOO");
    send(&mut ctrl, "SVA 1 500");
    assert_eq!(send(&mut ctrl, "ERR?"), "302\n");
}

#[test]
fn identification_and_limits_as_configured() {
    let (mut ctrl, _) = rig(0, 1);
    let idn = send(&mut ctrl, "*IDN?");
    assert!(idn.contains("E-727") && idn.ends_with('\n'), "{idn}");
    assert_eq!(send(&mut ctrl, "SAI?"), "1 \n2\n");
    let (lo, hi) = ctrl.config().axes[0].travel_units;
    assert_eq!(send(&mut ctrl, "TMN? 1"), format!("1={lo}\n"));
    assert_eq!(send(&mut ctrl, "TMX? 1"), format!("1={hi}\n"));
    // 90 % of 70 V × 14.2 µrad/V.
    assert!((hi - 0.9 * 70.0 * 14.2).abs() < 1e-9, "{hi}");
    assert_eq!(send(&mut ctrl, "VOL? 2"), "2=50\n");
}

#[test]
fn auto_zero_takes_virtual_time_and_sets_the_sensor_zero() {
    let (c, mut plant) = rig(0, 1);
    let mut cfg = c.config().clone();
    cfg.axes[0].sensor_offset_rad = 30e-6;
    let mut ctrl = GcsController::new(cfg).unwrap();
    run(&mut ctrl, &mut plant, 0, 10);
    // At the zero voltage the mirror is flat but the sensor reads -30 µrad.
    assert!((ctrl.position_units()[0] + 30.0).abs() < 1e-6);
    send(&mut ctrl, "ATZ 1 -20");
    assert_eq!(send(&mut ctrl, "ERR?"), "0\n");
    run(&mut ctrl, &mut plant, 0, 10);
    assert_eq!(ctrl.output_v()[0], -20.0, "held at the low voltage");
    run(&mut ctrl, &mut plant, 0, 489);
    assert_eq!(ctrl.output_v()[0], -20.0, "held for 500 samples");
    run(&mut ctrl, &mut plant, 0, 2);
    assert_eq!(ctrl.output_v()[0], 50.0, "handed back after 50 ms");
    run(&mut ctrl, &mut plant, 0, 2000);
    // The 30 µrad offset is gone up to the piezo's hysteresis, seen twice
    // (calibrated coming down to -20 V, read going up to 50 V): 2 × 0.3 × 1.5 V × 14.2 µrad/V.
    let pos = ctrl.position_units()[0];
    assert!(pos.abs() < 2.0 * 0.3 * 1.5 * 14.2 * 1.05, "{pos}");
    send(&mut ctrl, "ATZ 1 -50");
    assert_eq!(send(&mut ctrl, "ERR?"), "302\n");
}

#[test]
fn faults_silence_fail_and_garble() {
    let (mut ctrl, _) = rig(0, 1);
    ctrl.set_faults(GcsFaults {
        silent: true,
        ..GcsFaults::default()
    });
    assert_eq!(send(&mut ctrl, "SVO 1 1"), "");
    assert_eq!(send(&mut ctrl, "ERR?"), "");
    ctrl.set_faults(GcsFaults::default());
    assert_eq!(ctrl.servo_on(), [false, false], "swallowed, not executed");
    ctrl.set_faults(GcsFaults {
        fail_next: Some((GcsErrorCode::Other(555), 2)),
        ..GcsFaults::default()
    });
    send(&mut ctrl, "SVO 1 1");
    assert_eq!(send(&mut ctrl, "ERR?"), "555\n");
    assert_eq!(send(&mut ctrl, "POS? 1"), "");
    assert_eq!(send(&mut ctrl, "ERR?"), "555\n");
    assert_eq!(send(&mut ctrl, "POS? 1"), "1=0\n");
    assert_eq!(ctrl.servo_on(), [false, false]);
    ctrl.set_faults(GcsFaults {
        garbage: Some(vec![0xFF, 0x00]),
        ..GcsFaults::default()
    });
    let out = ctrl.receive(b"ERR?\n", Duration::ZERO);
    assert_eq!(out, b"\xFF\x000\n");
}

#[test]
fn sensor_noise_is_seeded() {
    let reading = |seed| {
        let (c, mut plant) = rig(0, 1);
        let mut cfg = c.config().clone();
        cfg.sensor_noise_rad = 1e-8;
        cfg.noise_seed = seed;
        let mut ctrl = GcsController::new(cfg).unwrap();
        run(&mut ctrl, &mut plant, 0, 5);
        ctrl.position_units()
    };
    assert_eq!(reading(7), reading(7));
    assert_ne!(reading(7), reading(8));
    assert!(reading(7)[0].abs() < 0.1);
}

/// The real-device presets on mirror 0 of the virgo-lab plant.
fn real_rig(
    preset: fn(&PiezoAxisSpec, &PiezoAxisSpec, f64) -> GcsControllerConfig,
    edit: impl FnOnce(&mut GcsControllerConfig),
) -> (GcsController, Plant) {
    let plant = Plant::new(&Bench::virgo_lab(), 1).unwrap();
    let c = plant.config();
    let mut cfg = preset(&c.pzt1.x, &c.pzt1.y, c.rate_hz);
    edit(&mut cfg);
    (GcsController::new(cfg).unwrap(), plant)
}

fn send_bytes(ctrl: &mut GcsController, line: &str) -> Vec<u8> {
    ctrl.receive(format!("{line}\n").as_bytes(), Duration::ZERO)
}

#[test]
fn e727_preset_lists_three_axes_and_answers_units_and_help_in_cp1252() {
    let (mut ctrl, _) = real_rig(GcsControllerConfig::e727_s335, |_| {});
    assert_eq!(send(&mut ctrl, "SAI?"), "1 \n2 \n3\n");
    assert_eq!(send_bytes(&mut ctrl, "PUN? 1 2"), b"1=mrad \n2=mrad\n");
    assert_eq!(send(&mut ctrl, "TMN? 1 2"), "1=-1.5 \n2=-1.5\n");
    assert_eq!(send(&mut ctrl, "TMX? 1"), "1=36.5\n");
    let help = send_bytes(&mut ctrl, "HLP?");
    assert!(help.starts_with(b"The following commands are available: \n"));
    assert!(help.ends_with(b" \nend of help\n"));
    assert!(
        help.windows(4).any(|w| w == b"\xb5rad"),
        "µ is the cp1252 byte 0xB5"
    );
    assert!(
        !String::from_utf8_lossy(&help).contains("ONL"),
        "no ONL on an E-727"
    );
    // ONL is an unknown command there: silence, error 2.
    assert_eq!(send(&mut ctrl, "ONL? 1"), "");
    assert_eq!(send(&mut ctrl, "ERR?"), "2\n");
    // The extra axis is listed, nothing more.
    assert_eq!(send(&mut ctrl, "POS? 3"), "");
    assert_eq!(send(&mut ctrl, "ERR?"), "15\n");
    // Targets are in mrad, inside the one-sided travel.
    send(&mut ctrl, "SVO 1 1");
    send(&mut ctrl, "MOV 1 0.15");
    assert_eq!(send(&mut ctrl, "ERR?"), "0\n");
    send(&mut ctrl, "MOV 1 150");
    assert_eq!(send(&mut ctrl, "ERR?"), "7\n");
}

#[test]
fn e517_preset_starts_offline_and_moves_only_once_online() {
    let (mut ctrl, mut plant) = real_rig(GcsControllerConfig::e517, |_| {});
    assert!(String::from_utf8_lossy(&send_bytes(&mut ctrl, "HLP?")).contains("\nONL "));
    assert_eq!(send(&mut ctrl, "ONL? 1 2"), "1=0 \n2=0\n");
    send(&mut ctrl, "SVO A 1");
    send(&mut ctrl, "MOV A 100");
    assert_eq!(send(&mut ctrl, "ERR?"), "0\n", "accepted while offline");
    let t = run(&mut ctrl, &mut plant, 0, 300);
    assert!(
        t[0].abs() < 1e-6,
        "offline: the mirror does not move ({t:?})"
    );
    send(&mut ctrl, "ONL 1 1 2 1");
    assert_eq!(send(&mut ctrl, "ERR?"), "0\n");
    assert_eq!(send(&mut ctrl, "ONL?"), "1=1 \n2=1\n");
    let t = run(&mut ctrl, &mut plant, 0, 300);
    assert!((t[0] - 100e-6).abs() < 1e-6, "online: it moves ({t:?})");
    send(&mut ctrl, "ONL 3 1");
    assert_eq!(send(&mut ctrl, "ERR?"), "15\n");
}

#[test]
fn atz_query_reports_completion_after_the_configured_time() {
    let (mut ctrl, mut plant) = real_rig(GcsControllerConfig::e727_s335, |c| {
        c.auto_zero_time_s = 0.1;
    });
    assert_eq!(send(&mut ctrl, "ATZ? 1"), "1=0\n", "never ran");
    send(&mut ctrl, "ATZ 1 0");
    assert_eq!(send(&mut ctrl, "ERR?"), "0\n");
    run(&mut ctrl, &mut plant, 0, 999);
    assert_eq!(send(&mut ctrl, "ATZ? 1 2"), "1=0 \n2=0\n", "still running");
    run(&mut ctrl, &mut plant, 0, 1);
    assert_eq!(send(&mut ctrl, "ATZ? 1"), "1=1\n");
    assert_eq!(
        GcsControllerConfig::e727_s335(
            &plant.config().pzt1.x,
            &plant.config().pzt1.y,
            plant.config().rate_hz
        )
        .auto_zero_time_s,
        60.0,
        "a real ATZ takes about a minute"
    );
}

#[test]
fn a_query_can_be_answered_and_still_latch_an_error() {
    let (mut ctrl, _) = rig(0, 1);
    ctrl.set_faults(GcsFaults {
        latch_after_next_reply: Some(GcsErrorCode::Other(555)),
        ..GcsFaults::default()
    });
    send(&mut ctrl, "SVO 1 1");
    assert_eq!(send(&mut ctrl, "POS? 1"), "1=0\n");
    assert_eq!(send(&mut ctrl, "ERR?"), "555\n");
    assert_eq!(send(&mut ctrl, "POS? 1"), "1=0\n");
    assert_eq!(send(&mut ctrl, "ERR?"), "0\n", "once");
}

mod properties {
    use super::*;
    use proptest::prelude::*;

    const SCRIPT: &[u8] =
        b"SVO 1 1\nMOV 1 10 2 5\nMOV? 1 2\nSVA 2 60\nERR?\nPOS?\nFOO\nSAI?\nERR?\n*IDN?\n";

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn any_chunking_of_the_requests_gives_the_same_replies(
            cuts in proptest::collection::vec(1usize..12, 1..40),
        ) {
            let (mut whole, _) = rig(0, 1);
            let want = whole.receive(SCRIPT, Duration::ZERO);
            let (mut ctrl, _) = rig(0, 1);
            let mut got = Vec::new();
            let mut rest = SCRIPT;
            for n in cuts.iter().cycle() {
                if rest.is_empty() {
                    break;
                }
                let n = (*n).min(rest.len());
                got.extend(ctrl.receive(&rest[..n], Duration::ZERO));
                rest = &rest[n..];
            }
            prop_assert_eq!(got, want);
        }

        #[test]
        fn arbitrary_input_never_panics_and_errors_stay_readable(
            bytes in proptest::collection::vec(any::<u8>(), 0..400),
        ) {
            let (mut ctrl, mut plant) = rig(0, 1);
            ctrl.receive(&bytes, Duration::ZERO);
            run(&mut ctrl, &mut plant, 0, 3);
            // Whatever came before, a fresh line is understood.
            let out = ctrl.receive(b"\nERR?\nERR?\n", Duration::ZERO);
            let text = String::from_utf8(out).unwrap();
            prop_assert!(text.ends_with("0\n"), "{}", text);
            let v = ctrl.output_v();
            prop_assert!(v.iter().all(|v| v.is_finite() && (-20.0..=120.0).contains(v)));
        }
    }
}
