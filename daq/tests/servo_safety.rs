//! Safety property: whatever the correctors compute (random values and adversarial ones — NaN,
//! ±∞, 1e300, alternating signs — injected at the control point, i.e. added to the corrector
//! outputs, and garbage at the error point and on the quadrant inputs), every piezo command
//! stays within its rails and within the slew limit of the previous command, and a non-finite
//! value never reaches the output (the last good command is held and flagged).

mod servo_common;

use bpc_daq::servo::output::OutputStage;
use std::sync::OnceLock;

use bpc_daq::servo::{
    AXIS_NAMES, CorrectorSet, DOF_NAMES, Excitation, Servo, ServoInput, ServoState,
};
use bpc_sim::bench::Bench;
use proptest::prelude::*;
use servo_common::servo_config;

/// One value: NaN, ±∞, huge, extreme, tiny, moderate, or any bit pattern at all. (Drawn by
/// index and mapped, rather than with `prop_oneof!`, whose generation is ~100× slower in debug
/// builds.)
fn adversarial() -> impl Strategy<Value = f64> {
    (0u8..12, -10.0..10.0f64, any::<u64>()).prop_map(|(k, x, bits)| match k {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => 1e300,
        4 => -1e300,
        5 => f64::MAX,
        6 => f64::MIN,
        7 => f64::MIN_POSITIVE,
        8 => 0.0,
        9 => x * 1e-4,
        10 => x,
        _ => f64::from_bits(bits),
    })
}

#[derive(Debug, Clone)]
struct Step {
    control: [f64; 4],
    error: [f64; 4],
    /// Replace the quadrant inputs with garbage on this sample.
    segments: Option<[f64; 8]>,
}

fn step() -> impl Strategy<Value = Step> {
    (
        prop::array::uniform4(adversarial()),
        prop::array::uniform4(adversarial()),
        prop::option::weighted(0.1, prop::array::uniform8(adversarial())),
    )
        .prop_map(|(control, error, segments)| Step {
            control,
            error,
            segments,
        })
}

fn new_servo() -> Servo {
    let mut s = Servo::new(
        servo_config(&Bench::virgo_lab()),
        &CorrectorSet::default_set(),
    )
    .unwrap();
    s.engage().unwrap();
    s
}

/// A servo that has finished its engage ramps on a centred beam (built once, cloned per case).
fn locked_servo() -> Servo {
    static LOCKED: OnceLock<Servo> = OnceLock::new();
    LOCKED
        .get_or_init(|| {
            let mut s = new_servo();
            let centred = ServoInput {
                nf_v: [1.0; 4],
                ff_v: [1.0; 4],
            };
            let mut n = 0;
            while s.state() != ServoState::Locked {
                n += 1;
                s.step(n, &centred, &Excitation::default());
            }
            s
        })
        .clone()
}

/// Run `steps` and check every command against the previous one.
fn check(s: &mut Servo, steps: impl IntoIterator<Item = Step>) -> Result<usize, TestCaseError> {
    let limits = s.config().limits;
    let centred = ServoInput {
        nf_v: [1.0; 4],
        ff_v: [1.0; 4],
    };
    let mut prev = s.test_points().output_v;
    let mut moved = 0;
    for (n, st) in steps.into_iter().enumerate() {
        let input = match st.segments {
            Some(g) => ServoInput {
                nf_v: [g[0], g[1], g[2], g[3]],
                ff_v: [g[4], g[5], g[6], g[7]],
            },
            None => centred,
        };
        let exc = Excitation {
            error: st.error,
            control: st.control,
        };
        let v = s.step(n as u64 + 1, &input, &exc);
        let tp = s.test_points();
        prop_assert_eq!(v, tp.output_v);
        for i in 0..4 {
            let l = &limits[i];
            prop_assert!(v[i].is_finite(), "sample {}, axis {}: {}", n, i, v[i]);
            prop_assert!(v[i] >= l.v_min && v[i] <= l.v_max, "axis {}: {} V", i, v[i]);
            let d = (v[i] - prev[i]).abs();
            prop_assert!(d <= l.slew_v_per_sample, "axis {}: step {} V", i, d);
            if tp.output_flags.non_finite[i] {
                prop_assert_eq!(v[i], prev[i]);
            }
            if d > 0.0 {
                moved += 1;
            }
        }
        prev = v;
    }
    Ok(moved)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn commands_stay_within_rails_and_slew_whatever_the_correctors_compute(
        locked in any::<bool>(),
        steps in prop::collection::vec(step(), 1..300)
    ) {
        // Engaging (gains still small) or locked (full gains).
        let mut s = if locked { locked_servo() } else { new_servo() };
        check(&mut s, steps)?;
    }

    #[test]
    fn the_output_stage_alone_holds_any_target(
        targets in prop::collection::vec(prop::array::uniform4(adversarial()), 1..300)
    ) {
        let limits = servo_config(&Bench::virgo_lab()).limits;
        let mut stage = OutputStage::new(limits);
        let mut prev = stage.last_v();
        for t in targets {
            let (v, flags) = stage.apply(t);
            for i in 0..4 {
                prop_assert!(v[i] >= limits[i].v_min && v[i] <= limits[i].v_max);
                prop_assert!((v[i] - prev[i]).abs() <= limits[i].slew_v_per_sample);
                prop_assert_eq!(flags.non_finite[i], !t[i].is_finite());
                if !t[i].is_finite() {
                    prop_assert_eq!(v[i], prev[i]);
                }
            }
            prev = v;
        }
    }
}

#[test]
fn alternating_huge_corrections_slew_at_the_limit_and_never_beyond() {
    let mut s = new_servo();
    let steps = (0..1500).map(|n| {
        let sign = if n % 2 == 0 { 1.0 } else { -1.0 };
        // Alternate between huge values of either sign, and every 7th sample a NaN.
        let v = if n % 7 == 0 { f64::NAN } else { sign * 1e300 };
        Step {
            control: [v, -v, v, -v],
            error: [0.0; 4],
            segments: None,
        }
    });
    let moved = check(&mut s, steps).unwrap();
    // Not vacuous: the commands did move (at the slew limit) on every finite sample.
    let finite = (0..1500).filter(|n| n % 7 != 0).count();
    assert_eq!(moved, 4 * finite);

    // A sustained push on θy walks the axes that drive θy to the rail the driving matrix and
    // their gains point to, at the slew limit, and leaves the others where a servo without the
    // push leaves them.
    let push = |dof: usize, n: usize| {
        let mut s = new_servo();
        let steps = (0..n).map(move |_| {
            let mut control = [0.0; 4];
            control[dof] = 1e300;
            Step {
                control,
                error: [0.0; 4],
                segments: None,
            }
        });
        check(&mut s, steps).unwrap();
        s
    };
    let still = {
        let mut s = new_servo();
        let steps = (0..1500).map(|_| Step {
            control: [0.0; 4],
            error: [0.0; 4],
            segments: None,
        });
        check(&mut s, steps).unwrap();
        s.test_points().output_v
    };
    for (dof, dof_name) in DOF_NAMES.iter().enumerate() {
        let s = push(dof, 1500);
        let (cfg, v) = (s.config(), s.test_points().output_v);
        let mut pushed = 0;
        for a in 0..4 {
            let d = cfg.driving_matrix[a][dof];
            let l = &cfg.limits[a];
            // Mirror tilts = −D · (correction + control): volts move as −D/gain.
            let want = if d == 0.0 {
                still[a]
            } else if -d / cfg.axes[a].gain_rad_per_v > 0.0 {
                l.v_max
            } else {
                l.v_min
            };
            pushed += usize::from(d != 0.0);
            assert_eq!(
                v[a], want,
                "push on {dof_name}: axis {} (D = {d:e}) at {} V, want {want} V",
                AXIS_NAMES[a], v[a]
            );
        }
        // Each DOF is driven by the two mirrors' axes of its plane.
        assert_eq!(pushed, 2, "push on {dof_name}: {pushed} axes driven");
    }
}
