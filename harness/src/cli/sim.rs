//! `bpc sim`: run the virtual bench as a process.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use bpc_drivers::can::OpenOptions;
use bpc_drivers::selector::Selector;
use bpc_drivers::serial::BoxedStream;
use bpc_sim::bench::Bench;
use bpc_sim::virtual_bench::shell::{ShellOptions, run};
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
    let bench = VirtualBench::new(&bench_def, options)?;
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
        let (_bench, stats) = run(bench, can, streams, ShellOptions::default(), stop_rx).await?;
        drop(far_ends);
        println!(
            "stopped: {} frames in, {} out, {} bus errors, {} serial bytes in",
            stats.frames_in, stats.frames_out, stats.bus_errors, stats.serial_bytes_in
        );
        Ok(ExitCode::SUCCESS)
    })
}
