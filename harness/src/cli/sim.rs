//! `bpc sim`: run the virtual bench as a process.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context as _, bail};
use bpc_drivers::can::OpenOptions;
use bpc_drivers::selector::Selector;
use bpc_drivers::serial::BoxedStream;
use bpc_sim::bench::Bench;
use bpc_sim::virtual_bench::shell::{ShellOptions, ShellStats, run_reporting};
use bpc_sim::virtual_bench::uart::DeviceUart;
use bpc_sim::virtual_bench::{
    BenchOptions, ClockMode, PiezoDriver, STAGE_CONTROLLER, SerialPort, VirtualBench,
};
use tokio_serial::SerialPort as _;

/// The virtual bench.
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: SimCommand,
}

#[derive(Debug, clap::Subcommand)]
enum SimCommand {
    Serve(ServeArgs),
}

/// Run the whole virtual bench (plant, ADC and DAC boards, PI controllers, stage)
/// until interrupted, and print where each device listens.
///
/// CAN devices answer on the bus given by --bus. Serial devices get
/// pseudo-terminals, linked as DIR/pzt1-gcs, DIR/pzt2-gcs and DIR/stage-shot
/// when --serial-dir is given (the stage is a SHOT-702: open it at 38400 Bd
/// with RTS/CTS; at another baud rate it hears only framing errors). Without --realtime the bench runs in lockstep: the
/// plant advances one sample per SYNC frame from the host and never on its own.
///
/// With --realtime the plant follows the wall clock and each ADC board sends
/// through a bounded transmit FIFO (the bench file's [plant.boards]
/// tx_fifo_frames, default 32): a stream the bus cannot carry overflows it, and
/// the board reports the lost samples as a real board does (OVERFLOW flag, EMCY
/// OVERFLOW, STATUS). A status line every --status-every seconds and at exit
/// gives the frames sent, the frames each board dropped and how far the plant
/// was behind the wall clock.
#[derive(Debug, clap::Args)]
struct ServeArgs {
    /// Bench definition (TOML). Default: the embedded fixtures/benches/virgo-lab.toml.
    #[arg(long)]
    bench: Option<PathBuf>,
    /// CAN bus: socketcan:IFACE (vcan0, can0) or loopback:NAME (in-process only).
    #[arg(long, default_value = "socketcan:vcan0")]
    bus: Selector,
    /// Directory for links to the serial devices' pseudo-terminals.
    #[arg(long)]
    serial_dir: Option<PathBuf>,
    /// Seed of the plant's random processes (same seed, same data).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Pace the plant by the wall clock instead of by SYNC frames.
    #[arg(long)]
    realtime: bool,
    /// What drives the piezos: the CAN DAC board or the PI controllers.
    #[arg(long, value_enum, default_value_t = Driver::Dac)]
    piezo_driver: Driver,
    /// Seconds between status lines (0: only at exit).
    #[arg(long, default_value_t = 10.0, value_parser = parse_status_every)]
    status_every: f64,
}

fn parse_status_every(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("`{s}` is not a number of seconds ≥ 0")),
    }
}

/// The plant this far behind the wall clock means the machine cannot run it
/// in real time (the bus being slow only fills the boards' FIFOs).
const BEHIND_WARNING: Duration = Duration::from_millis(250);

/// Print a line after `ready`, when nobody may be reading any more (a test
/// that stopped reading the pipe): a closed stdout is not the bench's failure.
fn say(line: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stdout(), "{line}");
}

/// One status line.
fn status_line(s: &ShellStats, realtime: bool) -> String {
    let secs = s.elapsed.as_secs_f64();
    let rate = if secs > 0.0 {
        s.frames_out as f64 / secs
    } else {
        0.0
    };
    let [nf, ff, psd] = s.tx_dropped;
    let mut line = format!(
        "{secs:.1} s: {} frames out ({rate:.0}/s), {} in; dropped for a full transmit FIFO: NF {nf}, FF {ff}, PSD {psd}",
        s.frames_out, s.frames_in
    );
    if realtime {
        line += &format!(
            "; behind the wall clock {:.1} ms (worst {:.1} ms)",
            s.lag.as_secs_f64() * 1e3,
            s.worst_lag.as_secs_f64() * 1e3
        );
    }
    line
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum Driver {
    Dac,
    Gcs,
}

/// Run `bpc sim`.
pub fn run_command(args: Args) -> anyhow::Result<ExitCode> {
    match args.command {
        SimCommand::Serve(a) => serve(a),
    }
}

fn serve(args: ServeArgs) -> anyhow::Result<ExitCode> {
    let bench_def = match &args.bench {
        Some(p) => Bench::load(p)?,
        None => Bench::virgo_lab(),
    };
    let options = BenchOptions {
        seed: args.seed,
        clock: if args.realtime {
            ClockMode::Timed
        } else {
            ClockMode::Lockstep
        },
        piezo_driver: match args.piezo_driver {
            Driver::Dac => PiezoDriver::Dac,
            Driver::Gcs => PiezoDriver::Gcs,
        },
    };
    let mut bench = VirtualBench::new(&bench_def, options)?;
    bench.set_realtime_tx(args.realtime);
    let realtime = args.realtime;
    let status_every = Duration::from_secs_f64(args.status_every);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let can = args
            .bus
            .open_can(&OpenOptions::fd())
            .with_context(|| format!("opening the CAN bus {}", args.bus))?;
        println!(
            "bench `{}` (seed {}, {}): CAN devices on {}: NF ADC 0x10, FF ADC 0x11, PSD ADC 0x12, piezo DAC 0x20",
            bench_def.name,
            args.seed,
            if args.realtime { "real time" } else { "lockstep on SYNC" },
            args.bus
        );
        let mut streams: Vec<(SerialPort, BoxedStream)> = Vec::new();
        // The far ends stay open so the links work whether or not a client is attached.
        let mut far_ends = Vec::new();
        if let Some(dir) = &args.serial_dir {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("creating the serial directory {}", dir.display()))?;
            for port in SerialPort::ALL {
                let (near, far) = tokio_serial::SerialStream::pair()
                    .context("opening a pseudo-terminal pair")?;
                let Some(tty) = far.name() else {
                    bail!("the pseudo-terminal for {} has no name", port.name());
                };
                let link = dir.join(port.name());
                let _ = std::fs::remove_file(&link);
                std::os::unix::fs::symlink(&tty, &link)
                    .with_context(|| format!("linking {} to {tty}", link.display()))?;
                println!("serial device {}: {} -> {tty}", port.name(), link.display());
                let stream: BoxedStream = match port {
                    // The stage controller's UART: a host at another baud rate
                    // than the model's gets framing errors, as on the bench.
                    SerialPort::Stage => {
                        Box::new(DeviceUart::new(near, STAGE_CONTROLLER.line_settings()).0)
                    }
                    _ => Box::new(near),
                };
                streams.push((port, stream));
                far_ends.push(far);
            }
        }
        println!("ready");
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
        tokio::spawn(async move {
            let _ = tokio::signal::ctrl_c().await;
            let _ = stop_tx.send(());
        });
        let (status_tx, mut status_rx) = tokio::sync::watch::channel(ShellStats::default());
        let reporter = tokio::spawn(async move {
            let mut next_line = tokio::time::Instant::now() + status_every;
            let mut warned = false;
            while status_rx.changed().await.is_ok() {
                let s = *status_rx.borrow_and_update();
                if realtime && !warned && s.lag >= BEHIND_WARNING {
                    warned = true;
                    eprintln!(
                        "warning: the plant is {:.0} ms behind the wall clock: this machine cannot run the bench in real time (samples arrive late; a bus that is too slow would show as dropped frames instead)",
                        s.lag.as_secs_f64() * 1e3
                    );
                }
                if !status_every.is_zero() && tokio::time::Instant::now() >= next_line {
                    next_line += status_every;
                    say(&status_line(&s, realtime));
                }
            }
        });
        let (_commands_tx, commands_rx) = tokio::sync::mpsc::channel(1);
        let shell_options = ShellOptions::default();
        let (_bench, stats) = run_reporting(
            bench,
            can,
            streams,
            shell_options,
            stop_rx,
            commands_rx,
            status_tx,
        )
        .await?;
        let _ = reporter.await;
        drop(far_ends);
        say(&status_line(&stats, realtime));
        say(&format!(
            "stopped: {} frames in, {} out, {} bus errors, {} serial bytes in",
            stats.frames_in, stats.frames_out, stats.bus_errors, stats.serial_bytes_in
        ));
        Ok(ExitCode::SUCCESS)
    })
}
