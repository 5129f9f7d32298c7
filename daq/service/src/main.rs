//! `bpc-daqd`: the DAQ service of the BPC bench. A thin shell over the
//! `bpc_daqd` library: arguments, logging, signals, exit codes (0 success,
//! 1 error such as a bad configuration, 2 usage).

use std::io::Write as _;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context as _;
use bpc_daqd::config::Config;
use bpc_daqd::service::{Options, start};
use clap::Parser;

const EXIT_ERROR: u8 = 1;
const EXIT_USAGE: u8 = 2;

/// The BPC DAQ service: acquires every board of the bench, records MCAP files,
/// serves Prometheus metrics and a status API.
///
/// Without --config it runs the embedded virtual bench in real time, in-process
/// (the configuration of fixtures/daq/virtual.toml), so metrics are live at once:
/// open http://127.0.0.1:9187/metrics. Stop it with Ctrl-C (or SIGTERM): the
/// current file is finished with its summary and index.
#[derive(Debug, Parser)]
#[command(name = "bpc-daqd", version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Configuration file (TOML; see fixtures/daq/virtual.toml and vcan.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// HTTP address (default 127.0.0.1:9187, or the configuration's).
    #[arg(long)]
    listen: Option<SocketAddr>,
    /// Directory of the recordings (default ./recordings, or the configuration's).
    #[arg(long)]
    record_dir: Option<PathBuf>,
    /// Stop by itself after this many seconds (scripts, soak runs).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Print a status line every this many seconds (0: never).
    #[arg(long, default_value_t = 10.0)]
    status_every_s: f64,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Rewrite a recording that was cut short (a killed service) into a file with
    /// a summary and index, keeping every complete message.
    Recover {
        /// The damaged file.
        file: PathBuf,
        /// Where to write the recovered file (default: FILE with `.recovered.mcap`).
        #[arg(long, short)]
        output: Option<PathBuf>,
    },
    /// Print what a recording holds (topics, samples per board, gaps) as JSON.
    Inspect {
        /// The recording.
        file: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_USAGE } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Some(Command::Recover { file, output }) => recover(file, output),
        Some(Command::Inspect { file }) => inspect(file),
        None => run(cli.run),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(EXIT_ERROR)
        }
    }
}

fn recover(file: PathBuf, output: Option<PathBuf>) -> anyhow::Result<()> {
    let out = output.unwrap_or_else(|| file.with_extension("recovered.mcap"));
    let summary = bpc_daqd::recorder::recover(&file, &out)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    println!("recovered into {}", out.display());
    Ok(())
}

fn inspect(file: PathBuf) -> anyhow::Result<()> {
    let inspection = bpc_daqd::recorder::inspect(&file)?;
    let json = serde_json::to_string_pretty(&inspection)?;
    // `println!` panics when the reader went away (`inspect F | head`); a closed
    // pipe is the reader's choice, not an error.
    match writeln!(std::io::stdout().lock(), "{json}") {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(e).context("writing the inspection to stdout")
        }
        _ => Ok(()),
    }
}

fn run(args: RunArgs) -> anyhow::Result<()> {
    let config = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::virtual_default(),
    };
    // One worker: the service's async work (device tasks, core, DAC task, HTTP) is a few % of a
    // core, and on one thread a frame's chain (device task → core → DAC task) wakes no other
    // thread (daq/SOAK.md: 9.7 % of a core against 11.2 % with two workers). The recorder and
    // the virtual bench have their own threads.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("bpc-daqd")
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let running = start(
            config.clone(),
            Options {
                listen: args.listen,
                record_dir: args.record_dir.clone(),
                ..Options::default()
            },
            bpc_daqd::acquire::system_clock(),
        )
        .await?;
        if let Some(addr) = running.addr {
            println!(
                "bpc-daqd: bench `{}` ({}), listening on http://{addr} (/metrics, /status, /healthz)",
                config.bench.bench.name,
                if config.bench.virtual_bench { "embedded virtual bench, real time" } else { "devices" },
            );
        }
        let mut status = (args.status_every_s > 0.0)
            .then(|| tokio::time::interval(Duration::from_secs_f64(args.status_every_s)));
        let until = args
            .duration_s
            .map(|s| tokio::time::Instant::now() + Duration::from_secs_f64(s));
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .context("installing the SIGTERM handler")?;
        loop {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => break,
                _ = term.recv() => break,
                _ = async { match until { Some(t) => tokio::time::sleep_until(t).await, None => std::future::pending().await } } => break,
                _ = async { match status.as_mut() { Some(i) => { i.tick().await; } None => std::future::pending().await } } => {
                    print_status(&running.snapshot());
                }
            }
        }
        let snap = running.snapshot();
        let files = running.shutdown().await?;
        print_status(&snap);
        for f in files {
            println!("recorded {}", f.display());
        }
        anyhow::Ok(())
    })
}

fn print_status(s: &bpc_daqd::status::Snapshot) {
    let devices: Vec<String> = s
        .devices
        .iter()
        .map(|d| {
            format!(
                "{} {} {} samples {} gaps {} missing",
                d.source,
                if d.up { "up" } else { "DOWN" },
                d.samples_total,
                d.gaps_total,
                d.missing_samples_total
            )
        })
        .collect();
    println!(
        "t={:.0}s loop {} | {} | recorder {} messages {} bytes {} dropped {} errors{}",
        s.uptime_s,
        s.loop_status.state.name(),
        devices.join(", "),
        s.recorder.messages_total,
        s.recorder.bytes_written_total,
        s.recorder.dropped_total,
        s.recorder.write_errors_total,
        s.recorder
            .file
            .as_ref()
            .map(|f| format!(" file {f}"))
            .unwrap_or_default()
    );
}
