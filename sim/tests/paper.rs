//! The paper's reproducible numbers (with the paper's errata, ARCHITECTURE.md), each against the
//! paper's own closed form or printed value, never against the code's output.

use bpc_sim::bench::Bench;
use bpc_sim::optics::abcd::{Element, Plane};
use bpc_sim::optics::qpd::gapless_slope_per_m;
use bpc_sim::optics::requirements::{LfBudget, lf_requirement};
use bpc_sim::optics::sensing::SensingMatrix;
use bpc_sim::theory::Theory;

fn close(got: f64, want: f64, rel: f64) -> bool {
    ((got - want) / want).abs() <= rel
}

#[test]
fn near_field_gain_is_398_9_per_metre_for_the_800_micrometre_spot() {
    let t = Theory::derive(&Bench::virgo_lab());
    // E4: K_NF = -0.2 (paper's K_NF = f/(d+f) with f = 0.5 m, d = -3 m).
    assert!((t.k_nf - 0.5 / (-3.0 + 0.5)).abs() < 1e-12);
    // 800 µm spot on the NF quadrant: |K_NF| w0 (paper: w_NF = K_NF w0).
    assert!((t.w_nf_m.x - 800e-6).abs() < 1e-9 && (t.w_nf_m.y - 800e-6).abs() < 1e-9);
    // Paper eq. (sensNF): S_NF = 2√(2/π)/w0 = 398.9 1/m.
    let paper = 2.0 * (2.0 / std::f64::consts::PI).sqrt() / 4.0e-3;
    assert!((paper - 398.94).abs() < 0.01);
    assert!(close(t.s_nf_per_m.x.gapless, paper, 1e-9));
    assert!(close(t.s_nf_per_m.y.gapless, paper, 1e-9));
    // The image plane is 0.6 m after the lens (§III.A.2) and the θ-leak vanishes.
    assert!((t.nf_qpd_distance_m - 0.6).abs() < 1e-12);
    assert!(t.nf_theta_leak_m_per_rad.x.abs() < 1e-12);
}

#[test]
fn far_field_effective_focal_length_and_focal_plane() {
    let t = Theory::derive(&Bench::virgo_lab());
    let (f1, f2, d12): (f64, f64, f64) = (0.356, -0.0387, 0.319);
    // Paper: K_FF = f1 f2 / (f1 + f2 - d12) ≈ 8.10 m.
    let k_ff = f1 * f2 / (f1 + f2 - d12);
    assert!((k_ff - 8.104).abs() < 0.001);
    assert!(close(t.k_ff_m, k_ff, 1e-9));
    // Paper: d' = f2 (d12 - f1) / (d12 - f1 - f2) = 0.842 m (E5: 0.85 m quoted).
    let d = f2 * (d12 - f1) / (d12 - f1 - f2);
    assert!((d - 0.842).abs() < 0.0005);
    assert!(close(t.ff_qpd_distance_m, d, 1e-9));
    assert_eq!(t.ff_qpd_distance_as_built_m, 0.85);
    // The quoted 0.85 m is off the focal plane, so the FF quadrant sees some shift.
    assert!(t.ff_x_leak.x.abs() > 1e-4);
}

#[test]
fn far_field_gains_for_the_measured_spots_are_the_papers_16166_and_20626() {
    let t = Theory::derive(&Bench::virgo_lab());
    // §IV.B: theory 16166 1/rad for the 800 µm (vertical) spot, 20626 for 627 µm.
    let vertical = t.k_ff_m * gapless_slope_per_m(800e-6);
    let horizontal = t.k_ff_m * gapless_slope_per_m(627e-6);
    assert!((vertical - 16166.0).abs() < 1.0, "{vertical}");
    assert!((horizontal - 20626.0).abs() < 1.0, "{horizontal}");
    let s = t.s_ff_gapless_for_measured_spots_per_rad.unwrap();
    assert!((s.y - 16166.0).abs() < 1.0 && (s.x - 20626.0).abs() < 1.0);
}

#[test]
fn control_matrix_is_the_inverse_of_the_measured_gains() {
    // §IV.B gains (FF_hor signed as in Table 2) → Table 2: 71.2 µrad, -55 µrad,
    // 2034 µm, 2319 µm per normalised unit (the table rounds the inverses).
    let s = SensingMatrix::diagonal([492.0, 431.0, -18182.0, 14045.0]);
    let c = s.control_matrix().unwrap().0;
    let table = [
        (3, 3, 71.2e-6),
        (2, 2, -55e-6),
        (0, 0, 2034e-6),
        (1, 1, 2319e-6),
    ];
    for (row, col, want) in table {
        assert!(
            close(c[row][col], want, 1.5e-3),
            "C[{row}][{col}] = {}",
            c[row][col]
        );
    }
    for (i, row) in c.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            if i != j {
                assert_eq!(*v, 0.0);
            }
        }
    }
    // And `bpc theory` reports the same from the bench file's [measured] section.
    let t = Theory::derive(&Bench::virgo_lab());
    assert_eq!(t.control_matrix_measured.unwrap().0, c);
}

#[test]
fn low_frequency_requirement_is_4_2_micrometres_and_0_35_microradians() {
    let t = Theory::derive(&Bench::virgo_lab());
    assert!((t.lf_requirement.shift_m - 4.2e-6).abs() < 0.05e-6);
    assert!((t.lf_requirement.tilt_rad - 0.35e-6).abs() < 0.005e-6);
    // E7 with L = 12 m exactly: x < 0.5e-4 / (14.36 - 0.2·12), θ < 0.5e-4 / |-171.05 + 2.46·12|.
    let b = LfBudget {
        input_mirror_budget_m: 1e-4,
        pr_to_input_mirror_m: 12.0,
        imc_mirror_distance_m: 0.0,
        shift_share: 0.5,
    };
    let r = lf_requirement(b, &Bench::virgo_lab().requirements.shaping);
    assert!(close(r.shift_m, 0.5e-4 / (14.36 - 2.4), 1e-12));
    assert!(close(r.tilt_rad, 0.5e-4 / (171.05 - 29.52), 1e-12));
    assert!((r.shift_m - 4.2e-6).abs() < 0.05e-6 && (r.tilt_rad - 0.35e-6).abs() < 0.005e-6);
}

#[test]
fn shaping_matrix_determinant_is_1_1156() {
    let t = Theory::derive(&Bench::virgo_lab());
    assert!((t.shaping_det - 1.1156).abs() < 1e-9);
    let [[a, b], [c, d]] = t.shaping_inverse.unwrap();
    // True inverse: [[D, -B], [-C, A]] / det.
    let det: f64 = 14.36 * 2.46 - 171.05 * 0.2;
    for (got, want) in [
        (a, 2.46 / det),
        (b, 171.05 / det),
        (c, 0.2 / det),
        (d, 14.36 / det),
    ] {
        assert!(close(got, want, 1e-12));
    }
}

#[test]
fn gouy_difference_is_90_degrees_with_the_reference_plane_at_the_waist() {
    // Put the FF quadrant exactly in the focal plane: NF images (Gouy 180°), FF
    // Fourier-transforms (90°), whatever the waist size.
    let mut bench = Bench::virgo_lab();
    let focal = bench.ff.focal_distance_m(Plane::X).unwrap();
    let mut elements = bench.ff.elements().to_vec();
    *elements.last_mut().unwrap() = Element::Space { length_m: focal };
    bench.ff = bpc_sim::optics::sensing::SensingPath::new(elements).unwrap();
    let t = Theory::derive(&bench);
    assert!((t.gouy_nf_deg - 180.0).abs() < 1e-9, "{}", t.gouy_nf_deg);
    assert!((t.gouy_ff_deg - 90.0).abs() < 1e-9, "{}", t.gouy_ff_deg);
    assert!((t.gouy_difference_deg - 90.0).abs() < 1e-9);

    // E9: away from the waist it no longer holds.
    bench.beam.reference_after_waist_m.x = 30.0;
    let off = Theory::derive(&bench);
    assert!((off.gouy_planes_deg.x[2] - 90.0).abs() > 5.0);
    assert!((off.gouy_planes_deg.y[2] - 90.0).abs() < 1e-9);

    // The bench as built (0.85 m) is close to, not at, 90°.
    let as_built = Theory::derive(&Bench::virgo_lab());
    assert!((as_built.gouy_difference_deg - 90.0).abs() < 1.0);
    assert!((as_built.gouy_difference_deg - 90.0).abs() > 1e-3);
}
