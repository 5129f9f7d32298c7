//! The rig against a served lockstep bench, on the host: the virtual bench
//! served on an in-process bus by a task of its own, in lockstep from the
//! start as `bpc sim serve` runs it, its stage on a pseudo-terminal; the rig
//! connected to it as to a bench in another process (`Rig::connect`: sockets
//! of its own, the stage's device path, the SYNC pacer), in real time. First
//! the pacing itself (no further than a window ahead of the reader; the clock
//! runs while the stage moves, and only then), then the whole commissioning
//! run with the vcan suite's short procedure. The vcan suite runs the same
//! run over kernel SocketCAN against `bpc sim serve` in a second process
//! (`vcan_commission`).

mod bench_scenarios;

use std::path::{Path, PathBuf};

use bench_scenarios::{RunningBench, serve_lockstep};
use bpc_drivers::can::{AnyCanBus, LoopbackSocket, OpenOptions};
use bpc_drivers::device::{QuadrantAdc, TranslationStage};
use bpc_drivers::selector::Selector;
use bpc_harness::commission::{self, RunInputs, Until};
use bpc_harness::procedure::Procedure;
use bpc_harness::requirements::{derive_imc, stand_in_itf};
use bpc_harness::rig::{PacedStage, PacerConfig, Rig};
use bpc_harness::run_dir::RunDir;
use bpc_harness::verdict::Outcome;
use bpc_sim::bench::{Bench, VIRGO_LAB_TOML};
use bpc_sim::virtual_bench::{SerialPort, VirtualBench};
use tokio_serial::SerialPort as _;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The paper's bench served on `loopback:BUS` in lockstep, and the rig
/// connected to it. The pseudo-terminal's far end is kept open, as
/// `bpc sim serve` keeps it.
async fn served(bus: &str, seed: u64) -> (RunningBench, Rig, tokio_serial::SerialStream) {
    let (near, far) = tokio_serial::SerialStream::pair().expect("a pseudo-terminal pair");
    let device = far.name().expect("the pseudo-terminal's name");
    let bench = serve_lockstep(
        AnyCanBus::Loopback(LoopbackSocket::open(bus, &OpenOptions::fd())),
        seed,
        vec![(SerialPort::Stage, Box::new(near))],
    );
    let selector: Selector = format!("loopback:{bus}").parse().unwrap();
    let rig = Rig::connect(Bench::virgo_lab(), &selector, Path::new(&device))
        .await
        .unwrap();
    assert!(rig.virtual_bench.is_none());
    assert!(rig.pacer.is_some());
    assert_eq!(rig.identities.boards.len(), 4, "{:?}", rig.identities);
    (bench, rig, far)
}

/// Progress on stderr with the wall time (shown when the test fails).
struct Log(std::time::Instant);

impl commission::Progress for Log {
    fn step(&mut self, index: usize, total: usize, name: &str) {
        eprintln!(
            "{:7.2} s  step {index}/{total}: {name}",
            self.0.elapsed().as_secs_f64()
        );
    }
    fn doing(&mut self, what: &str) {
        eprintln!("{:7.2} s    {what}", self.0.elapsed().as_secs_f64());
    }
}

/// The served plant's sample index.
async fn plant_index(bench: &RunningBench) -> u64 {
    let (tx, rx) = tokio::sync::oneshot::channel();
    bench
        .ctl
        .send(Box::new(move |b: &mut VirtualBench| {
            let _ = tx.send(b.plant().index());
            Vec::new()
        }))
        .await
        .unwrap();
    rx.await.unwrap()
}

#[tokio::test]
async fn the_pacer_grants_no_further_than_a_window_ahead_of_the_reader() {
    let (bench, mut rig, _far) = served("served-pacing", 3).await;
    let config = PacerConfig::for_rate(rig.plant().unwrap().rate_hz);
    // Nothing streams and nothing moves: the bench's time stands still.
    rig.psd.status().await.unwrap();
    assert_eq!(plant_index(&bench).await, 0);

    // A stage move: the clock runs until the stage has arrived.
    let target = 0.2e-3;
    PacedStage::new(&mut rig.stage, rig.pacer.as_ref())
        .move_absolute(target)
        .await
        .unwrap();
    assert!((rig.stage.position().await.unwrap() - target).abs() < 1e-9);
    rig.psd.status().await.unwrap();
    let moved = plant_index(&bench).await;
    let stage = rig.plant().unwrap().stage;
    let speed_m_per_s = stage.speed_pulses_per_s / stage.pulses_per_m;
    let travel = (target / speed_m_per_s * rig.plant().unwrap().rate_hz) as u64;
    assert!(moved >= travel, "{moved} samples for a move of {travel}");
    // The free run ends with the move (once the driver has seen the stage
    // arrive): the clock stands still again.
    rig.psd.status().await.unwrap();
    assert_eq!(plant_index(&bench).await, moved);

    // A stream: read 100 blocks, then stop reading.
    rig.psd.start().await.unwrap();
    let (mut read, mut end) = (0u64, 0u64);
    for _ in 0..100 {
        let b = rig.psd.next_block().await.unwrap();
        read += b.samples.len() as u64;
        end = b.first_index + b.samples.len() as u64;
    }
    let stats = rig.pacer.take().unwrap().stop().await;
    // A request answered after the last SYNC: every SYNC has been taken.
    rig.psd.status().await.unwrap();
    let now = plant_index(&bench).await;
    assert_eq!(stats.syncs, now, "{stats:?}");
    assert!(stats.free_run_syncs >= travel, "{stats:?}");
    let streamed = now - moved;
    assert!(streamed >= read, "{streamed} samples for {read} read");
    assert!(
        streamed <= read + config.window,
        "{streamed} samples granted for {read} read: more than a window ahead"
    );
    // The next SYNC's index is above the plant index of every sample read
    // (board index + 1), so the loop's setpoints continue above the calibration's.
    assert!(stats.next_index > end, "{stats:?}, last read {end}");
    assert_eq!(rig.psd.stats().rx_dropped, 0);
    bench.stop().await;
}

#[tokio::test]
async fn a_served_lockstep_bench_is_commissioned_with_the_short_procedure() {
    let (bench, mut rig, _far) = served("served-commission", 5).await;
    let path = repo().join("fixtures/procedures/vcan-short.toml");
    let procedure_text = std::fs::read_to_string(&path).unwrap();
    let procedure = Procedure::parse(&procedure_text, "vcan-short.toml").unwrap();
    let itf = stand_in_itf();
    let curves = derive_imc([&itf[0], &itf[1], &itf[2], &itf[3]], &rig.bench).unwrap();
    let inputs = RunInputs {
        until: Until::Accept,
        procedure,
        procedure_text,
        bench_text: VIRGO_LAB_TOML.to_string(),
        seed: None,
        correctors: bpc_daq::servo::CorrectorSet::default_set(),
        curves: curves.to_vec(),
        curves_source: "stand-ins".into(),
    };
    let dir = std::env::temp_dir().join(format!("bpc-served-rig-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run_dir = RunDir::create(&dir).unwrap();
    let summary = commission::run(
        &mut rig,
        &inputs,
        &run_dir,
        &mut Log(std::time::Instant::now()),
    )
    .await
    .unwrap();
    for v in &summary.verdicts {
        assert_ne!(v.outcome, Outcome::Fail, "{v:?}");
    }
    assert_eq!(summary.stopped_early, None);
    assert_eq!(summary.outcome, Outcome::Pass);
    let cal: commission::Calibration = run_dir.read_json("calibration.json").unwrap();
    let plant = rig.bench.plant.clone().unwrap();
    let truth = [plant.pzt1.x, plant.pzt1.y, plant.pzt2.x, plant.pzt2.y].map(|a| a.gain_rad_per_v);
    for (i, want) in truth.iter().enumerate() {
        let got = cal.piezo_rad_per_v[i].0;
        assert!(
            ((got - want) / want).abs() <= 0.01,
            "piezo {i}: {got} vs {want}"
        );
    }
    let l: commission::loop_step::LoopResults = run_dir.read_json("loop.json").unwrap();
    for tf in &l.swept_sine {
        let design = if tf.dof.starts_with("theta") {
            20.0
        } else {
            1.0
        };
        let ugf = tf.measured_margins.unwrap().ugf_hz;
        assert!(
            ((ugf - design) / design).abs() <= 0.10,
            "{}: UGF {ugf}",
            tf.dof
        );
    }
    // No truth tap on a served bench: the low-frequency verdicts judge the
    // witness and the in-loop error.
    assert!(!dir.join("raw/closed-loop-truth.f64le").exists());
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap();
    assert!(run["seed"].is_null(), "{run}");
    assert!(
        run["rig"]
            .as_str()
            .unwrap()
            .contains("loopback:served-commission"),
        "{run}"
    );
    bench.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
}
