//! The commissioning run's calibration phase through its rig: the embedded
//! virtual bench started in-process, every device opened through the drivers,
//! the default procedure's calibration steps — the PSD, the four piezo axes
//! and the four sensing gains recovered from the wire, within 1 % of the
//! bench's truth (the plant's parameters, and the optics core's exact
//! response for the sensing gains), every calibration verdict passing.

use bpc_harness::commission::{Quiet, Until, calibrate};
use bpc_harness::procedure::Procedure;
use bpc_harness::rig::Rig;
use bpc_harness::verdict::Outcome;
use bpc_sim::bench::Bench;
use bpc_sim::theory::Theory;

fn within(got: f64, truth: f64, rel: f64) -> bool {
    ((got - truth) / truth).abs() <= rel
}

#[tokio::test(start_paused = true)]
async fn the_rig_calibrates_the_virtual_bench_within_1_percent() {
    let bench = Bench::virgo_lab();
    let truth = bench.plant.clone().unwrap();
    let theory = Theory::derive(&bench);
    let mut rig = Rig::start_virtual(bench, 21, "commission-calibrate")
        .await
        .unwrap();
    assert_eq!(rig.identities.boards.len(), 4, "{:?}", rig.identities);
    let procedure = Procedure::default_procedure();
    let (cal, verdicts) = calibrate(&mut rig, &procedure, Until::Sensing, &mut Quiet)
        .await
        .unwrap();

    let (m, _) = cal.psd_m_per_unit;
    assert!(within(m, truth.psd.half_length_m, 0.01), "PSD {m}");
    let gains = [truth.pzt1.x, truth.pzt1.y, truth.pzt2.x, truth.pzt2.y].map(|a| a.gain_rad_per_v);
    for (i, want) in gains.iter().enumerate() {
        let (g, _) = cal.piezo_rad_per_v[i];
        assert!(within(g, *want, 0.01), "axis {i}: {g} vs {want}");
    }
    let s = theory.sensing_matrix.0;
    for (k, row) in s.iter().enumerate() {
        let (g, _) = cal.sensing_gain[k];
        assert!(within(g, row[k], 0.01), "DOF {k}: {g} vs {}", row[k]);
    }
    // The control matrix inverts the sensing matrix the loop uses.
    for r in 0..4 {
        for c in 0..4 {
            let v: f64 = (0..4)
                .map(|k| cal.control_matrix[r][k] * cal.sensing_matrix[k][c])
                .sum();
            let want = if r == c { 1.0 } else { 0.0 };
            assert!((v - want).abs() < 1e-9, "C·S[{r}][{c}] = {v}");
        }
    }
    // PSD; per axis the gain and the hysteresis; per DOF the gain; the matrix condition.
    assert_eq!(verdicts.len(), 1 + 4 + 4 + 4 + 1);
    for v in &verdicts {
        assert_eq!(v.outcome, Outcome::Pass, "{v:?}");
    }
    // The calibration is versioned and survives a JSON round trip exactly.
    let text = serde_json::to_string(&cal).unwrap();
    let back: bpc_harness::commission::Calibration = serde_json::from_str(&text).unwrap();
    assert_eq!(back, cal);
    rig.virtual_bench.take().unwrap().stop().await.unwrap();
}

#[test]
fn the_default_procedure_parses_and_a_bad_one_says_where() {
    let p = Procedure::default_procedure();
    assert_eq!(p.calibrate.psd.positions_m.len(), 5);
    let bad = bpc_harness::procedure::DEFAULT_TOML.replace("line_hz = 13.7", "line_hz = \"fast\"");
    let e = Procedure::parse(&bad, "p.toml").unwrap_err().to_string();
    let line = bpc_harness::procedure::DEFAULT_TOML
        .lines()
        .position(|l| l.starts_with("line_hz"))
        .unwrap()
        + 1;
    assert!(e.starts_with(&format!("p.toml:{line}:11: ")), "{e}");
    let bad =
        bpc_harness::procedure::DEFAULT_TOML.replace("approach_v = 10.0", "approach_v = 25.0");
    let e = Procedure::parse(&bad, "p.toml").unwrap_err().to_string();
    assert!(
        e.contains("`approach_v`: must be below the first step"),
        "{e}"
    );
    let bad = bpc_harness::procedure::DEFAULT_TOML
        .replace("[accept]", "[accept]\nclosed_loop_minutes = 3");
    let e = Procedure::parse(&bad, "p.toml").unwrap_err().to_string();
    assert!(e.contains("unknown field `closed_loop_minutes`"), "{e}");
}
