//! `bpc commission`: the crew's whole run against the embedded virtual bench
//! (the default) or a bench served over SocketCAN (`--bus`, `--serial-dir`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use bpc_daq::servo::CorrectorSet;
use bpc_drivers::selector::Selector;
use bpc_harness::commission::{self, RunInputs, RunSummary, Until, document};
use bpc_harness::procedure::{DEFAULT_TOML, Procedure};
use bpc_harness::report::write_report;
use bpc_harness::requirements::{derive_imc, load_itf_dir, stand_in_itf};
use bpc_harness::rig::Rig;
use bpc_harness::run_dir::RunDir;
use bpc_harness::verdict::{Outcome, Verdict};
use bpc_sim::bench::{Bench, VIRGO_LAB_TOML};
use bpc_sim::virtual_bench::SerialPort;

use super::progress::Bar;
use super::{EXIT_ACCEPTANCE_FAILED, EXIT_ERROR};

/// Commission the bench: calibrate the PSD, the piezos and the sensors, close the loops one
/// at a time and measure them, record closed and open loop, and judge everything against the
/// limits of the procedure and the requirement curves; write the run directory and its report.
///
/// Without options it runs the paper's flow (fixtures/procedures/default.toml) against the
/// embedded virtual bench of the paper (fixtures/benches/virgo-lab.toml), in lockstep, in
/// process. With --bus and --serial-dir it runs the same flow against a bench served by
/// `bpc sim serve --bus BUS --serial-dir DIR` in another process (in lockstep: bpc grants its
/// samples with SYNC frames), in real time; there is no true beam to judge then, so the
/// low-frequency accuracy is judged on the worse of the PSD witness and the in-loop error. It
/// stops at the first failed prerequisite (a calibration or a loop). Exit code 0 when every
/// verdict passes (marginal ones included), 3 when one fails, 1 on an error.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    run: RunArgs,
    /// Directory with the ITF-input requirement curves itf-x.csv, itf-y.csv, itf-theta_y.csv,
    /// itf-theta_x.csv (the IMC-input curves are derived from them with the bench's shaping
    /// optics and IMC filtering). Default: the shipped stand-ins (fixtures/requirements/).
    #[arg(long)]
    requirements: Option<PathBuf>,
}

/// What every run-like subcommand (`commission`, `calibrate`, `loop tf`) takes.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Directory under which the run directory `<timestamp>/` is created.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Write the run into exactly this directory instead of `OUT/<timestamp>`.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Procedure file (TOML). Default: the embedded fixtures/procedures/default.toml.
    #[arg(long)]
    procedure: Option<PathBuf>,
    /// Bench definition (TOML) of the embedded virtual bench, or with --bus the file the
    /// served bench was started with (`bpc sim serve --bench`): its geometry and plant data
    /// are what the calibrations and the loop model take, so it must be the same file.
    /// Default: the paper's bench (fixtures/benches/virgo-lab.toml, also `sim serve`'s).
    #[arg(long)]
    bench: Option<PathBuf>,
    /// Seed of the embedded virtual bench (default: the procedure's). A served bench has the
    /// seed it was started with.
    #[arg(long, conflicts_with = "bus")]
    seed: Option<u64>,
    /// Run against a served bench on this CAN bus instead of the embedded one:
    /// socketcan:IFACE (vcan0, can0), the bus `bpc sim serve --bus` was given.
    #[arg(long, requires = "serial_dir")]
    bus: Option<Selector>,
    /// With --bus: the directory `bpc sim serve --serial-dir` links its serial devices in
    /// (the stage is DIR/stage-shot).
    #[arg(long, requires = "bus")]
    serial_dir: Option<PathBuf>,
    /// Corrector designs of the servo (TOML). Default: fixtures/servo/default-correctors.toml.
    #[arg(long)]
    correctors: Option<PathBuf>,
    /// Print nothing while running (the summary still goes to stdout).
    #[arg(long, short)]
    quiet: bool,
}

fn read(path: &Path, what: &str) -> anyhow::Result<String> {
    std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the {what} file {}", path.display()))
}

/// Run `bpc commission`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let done = run_until(args.run, args.requirements.as_deref(), Until::Accept)?;
    Ok(done.exit_code())
}

/// A finished run: its directory and summary.
pub struct Done {
    /// The run directory.
    pub dir: PathBuf,
    /// How it ended; `None` after an error (already reported).
    pub summary: Option<RunSummary>,
}

impl Done {
    /// 0 pass (marginal included), 3 a verdict failed, 1 an error.
    pub fn exit_code(&self) -> ExitCode {
        match &self.summary {
            None => ExitCode::from(EXIT_ERROR),
            Some(s) if s.outcome == Outcome::Fail => ExitCode::from(EXIT_ACCEPTANCE_FAILED),
            Some(_) => ExitCode::SUCCESS,
        }
    }
}

/// Run the commissioning flow on the embedded virtual bench up to `until`,
/// write the run directory and its report, print the summary.
pub fn run_until(args: RunArgs, requirements: Option<&Path>, until: Until) -> anyhow::Result<Done> {
    let wall = std::time::Instant::now();
    let (procedure_text, procedure) = match &args.procedure {
        Some(p) => {
            let text = read(p, "procedure")?;
            let proc = Procedure::parse(&text, &p.display().to_string())?;
            (text, proc)
        }
        None => (DEFAULT_TOML.to_string(), Procedure::default_procedure()),
    };
    let (bench_text, bench) = match &args.bench {
        Some(p) => {
            let text = read(p, "bench")?;
            let bench = Bench::parse(&text, &p.display().to_string())?;
            (text, bench)
        }
        None => (VIRGO_LAB_TOML.to_string(), Bench::virgo_lab()),
    };
    let correctors = match &args.correctors {
        Some(p) => CorrectorSet::load(p)?,
        None => CorrectorSet::default_set(),
    };
    let (itf, curves_source) = match requirements {
        Some(dir) => (
            load_itf_dir(dir)?,
            format!("ITF-input curves of {}", dir.display()),
        ),
        None => (
            stand_in_itf(),
            "the shipped ITF-input stand-ins (fixtures/requirements/), not the official curves"
                .to_string(),
        ),
    };
    let curves = derive_imc([&itf[0], &itf[1], &itf[2], &itf[3]], &bench)?;
    // A served bench's seed is the server's.
    let seed = match &args.bus {
        Some(_) => None,
        None => Some(args.seed.unwrap_or(procedure.seed)),
    };
    let dir = match &args.run_dir {
        Some(d) => d.clone(),
        None => args.out.join(timestamp()),
    };
    let run_dir = RunDir::create(&dir)?;
    let inputs = RunInputs {
        procedure,
        procedure_text,
        bench_text,
        seed,
        correctors,
        curves: curves.to_vec(),
        curves_source,
        until,
    };
    let steps = match until {
        Until::Psd | Until::Actuators | Until::Sensing | Until::Loop => 2,
        Until::Accept => 3,
    };
    let mut bar = Bar::new(steps, args.quiet);
    let served = args.bus.clone().zip(args.serial_dir.clone());
    // The embedded bench runs on a paused clock (deterministic, as fast as the CPU
    // allows); real sockets need real time.
    let rt = match served {
        Some(_) => tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build(),
        None => tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .start_paused(true)
            .build(),
    }
    .context("cannot start the async runtime")?;
    // The job runs as a task, not as `block_on`'s own future: a task woken by the bench's
    // task is queued, where waking `block_on`'s future parks and unparks the runtime each time
    // (a third of a lockstep period).
    let job = rt.spawn(async move {
        let result = async {
            let mut rig = match &served {
                Some((bus, dir)) => {
                    Rig::connect(bench, bus, &dir.join(SerialPort::Stage.name())).await?
                }
                None => {
                    Rig::start_virtual(bench, seed.unwrap_or_default(), "bpc-commission").await?
                }
            };
            let summary = commission::run(&mut rig, &inputs, &run_dir, &mut bar).await;
            if let Some(vb) = rig.virtual_bench.take() {
                vb.stop().await;
            }
            if let Some(p) = rig.pacer.take() {
                p.stop().await;
            }
            anyhow::Ok(summary?)
        }
        .await;
        (bar, run_dir, result)
    });
    let (bar, run_dir, result) = match rt.block_on(job) {
        Ok(done) => done,
        Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
        Err(e) => return Err(anyhow::anyhow!("the commissioning task was cancelled: {e}")),
    };
    bar.finish();
    let summary = match result {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e:#}");
            eprintln!("what was measured so far is in {}", dir.display());
            return Ok(Done { dir, summary: None });
        }
    };
    let doc = document::build(&run_dir)?;
    let files = write_report(&doc, run_dir.path())?;
    print_summary(&summary.verdicts, summary.stopped_early.as_deref());
    println!();
    println!("run directory: {}", dir.display());
    println!("report:        {}", files.html.display());
    println!("summary:       {}", files.markdown.display());
    println!(
        "outcome: {} ({} verdicts) in {:.1} s of wall time",
        summary.outcome.name().to_uppercase(),
        summary.verdicts.len(),
        wall.elapsed().as_secs_f64()
    );
    Ok(Done {
        dir,
        summary: Some(summary),
    })
}

/// One line per step with its counts; every failed and marginal verdict with
/// where it was worst.
pub fn print_summary(verdicts: &[Verdict], stopped_early: Option<&str>) {
    let mut steps: Vec<&str> = Vec::new();
    for v in verdicts {
        if !steps.contains(&v.step.as_str()) {
            steps.push(&v.step);
        }
    }
    println!(
        "{:<22} {:>5} {:>9} {:>5}",
        "step", "pass", "marginal", "fail"
    );
    for s in &steps {
        let n = |o| {
            verdicts
                .iter()
                .filter(|v| v.step == *s && v.outcome == o)
                .count()
        };
        println!(
            "{:<22} {:>5} {:>9} {:>5}",
            s,
            n(Outcome::Pass),
            n(Outcome::Marginal),
            n(Outcome::Fail)
        );
    }
    for v in verdicts.iter().filter(|v| v.outcome != Outcome::Pass) {
        println!(
            "{:<8} {}: {} (limit {}) at {}",
            v.outcome.name().to_uppercase(),
            v.id,
            bpc_harness::report::format_measured(v),
            bpc_harness::report::format_limit(&v.limit, &v.unit),
            bpc_harness::report::format_location(&v.worst_at),
        );
    }
    if let Some(why) = stopped_early {
        println!("stopped before acceptance: {why}");
    }
    print_highlights(verdicts);
}

/// The numbers a crew looks at first, per DOF, where the run measured them
/// (µm and µrad for display only).
fn print_highlights(verdicts: &[Verdict]) {
    let find = |id: String| verdicts.iter().find(|v| v.id == id);
    let dofs = ["x", "y", "theta_y", "theta_x"];
    if !dofs
        .iter()
        .any(|d| find(format!("loop.tf.{d}.ugf")).is_some())
    {
        return;
    }
    println!();
    println!(
        "{:<8} {:>9} {:>8} {:>8} {:>24} {:>22} {:>16}",
        "DOF", "UGF", "PM", "GM", "RMS < 10 Hz (budget)", "95 % ASD / requirement", "sensing noise"
    );
    for d in dofs {
        let tilt = d.starts_with("theta");
        let (scale, unit) = if tilt { (1e6, "µrad") } else { (1e6, "µm") };
        let show = |id: String, f: &dyn Fn(&Verdict) -> String| find(id).map_or("-".to_string(), f);
        let ugf = show(format!("loop.tf.{d}.ugf"), &|v| {
            format!("{:.3} Hz", v.measured)
        });
        let pm = show(format!("loop.tf.{d}.phase_margin"), &|v| {
            format!("{:.0}°", v.measured)
        });
        let gm = show(format!("loop.tf.{d}.gain_margin"), &|v| {
            format!("{:.0} dB", v.measured)
        });
        let lf = show(format!("accept.lf.{d}"), &|v| {
            let budget = match v.limit {
                bpc_harness::verdict::Limit::Below { max } => max,
                _ => f64::NAN,
            };
            format!("{:.3} {unit} ({:.2})", v.measured * scale, budget * scale)
        });
        let jitter = show(format!("accept.jitter.{d}"), &|v| {
            format!(
                "{:.2} at {} Hz",
                v.measured,
                v.worst_at
                    .frequency_hz
                    .map_or("-".into(), |f| format!("{f:.0}"))
            )
        });
        let sensing = show(format!("accept.sensing.{d}"), &|v| {
            format!("{:.2} prad/√Hz", v.measured * 1e12)
        });
        println!("{d:<8} {ugf:>9} {pm:>8} {gm:>8} {lf:>24} {jitter:>22} {sensing:>16}");
    }
}

/// `YYYYMMDDTHHMMSSZ` of now (UTC).
fn timestamp() -> String {
    let s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = (s / 86_400, s % 86_400);
    // Civil from days (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}
