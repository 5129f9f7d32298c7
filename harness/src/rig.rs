//! The bench as a commissioning run sees it: the drivers of every device,
//! opened on one CAN bus (plus the stage's serial link), and for the embedded
//! virtual bench the handle that starts, commands and stops it.
//!
//! Two benches:
//! - **embedded** ([`Rig::start_virtual`]): the virtual bench in-process on
//!   the caller's runtime, which for a deterministic run is a tokio runtime
//!   on a paused clock: calibrations use free-running streams on that clock
//!   (timed mode), the loop measurements and the acceptance runs switch the
//!   bench to lockstep (one plant sample per SYNC), so the loop has exactly
//!   one sample of delay. The same run is a pure function of the bench file,
//!   the seed and the procedure.
//! - **served** ([`Rig::connect`]): `bpc sim serve` in another process, on a
//!   CAN bus (kernel SocketCAN; the in-process bus in tests) and a
//!   pseudo-terminal for the stage, in real time. It runs in lockstep from
//!   the start, so during the calibrations a [`Pacer`] grants its samples as
//!   the free-running streams are read and lets its clock run while the
//!   stage moves ([`PacedStage`]); the loop then continues from the pacer's
//!   last SYNC. There is no truth tap.
//!
//! Both are set up by the same code (identify, ADC boards free-running at the
//! plant rate, mirrors parked at their zeros), and the rig hands the clock to
//! the loop the same way ([`Rig::lockstep_clock`]).

pub mod pacer;

use std::path::Path;
use std::time::Duration;

use bpc_drivers::adc::codec::AdcMode;
use bpc_drivers::adc::driver::AdcDriver;
use bpc_drivers::can::link::LinkConfig;
use bpc_drivers::can::node::NodeId;
use bpc_drivers::can::{AnyCanBus, LoopbackSocket, OpenOptions};
use bpc_drivers::dac::codec::DacAxis;
use bpc_drivers::dac::driver::{DacConfig, DacDriver};
use bpc_drivers::device::{AdcConfig, Identity, QuadrantAdc};
use bpc_drivers::selector::Selector;
use bpc_drivers::serial::{BoxedStream, OnceConnector, open_serial_with};
use bpc_drivers::shot::{ShotConfig, ShotDriver};
use bpc_sim::bench::Bench;
use bpc_sim::plant::PlantConfig;
use bpc_sim::virtual_bench::shell::{
    BenchCommand, ShellError, ShellOptions, ShellStats, run_controlled,
};
use bpc_sim::virtual_bench::{
    BenchOptions, ClockMode, PiezoDriver, SerialPort, VirtualBench, stage_driver_config,
};
use tokio::sync::{mpsc, oneshot};

use crate::calibration::{CalibrationError, CalibrationGeometry};
pub use pacer::{PacedStage, Pacer, PacerConfig, PacerStats};

const STEP: &str = "set-up";

/// Request deadline on a served bench: real sockets, and a bench process that
/// may share one CPU with the host.
pub const SERVED_REQUEST_TIMEOUT: Duration = Duration::from_secs(5);

/// Host link settings: the virtual bench's heartbeats follow its virtual
/// time, which stands still between SYNCs in lockstep, so heartbeat
/// supervision is relaxed; requests get a generous deadline.
pub fn link_config() -> LinkConfig {
    LinkConfig {
        request_timeout: Duration::from_millis(500),
        heartbeat_timeout: Duration::from_secs(3600),
        ..LinkConfig::default()
    }
}

/// The identities of the devices, as recorded in the run directory.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Identities {
    /// NF, FF, PSD boards and the DAC: `model serial firmware`.
    pub boards: Vec<(String, String)>,
}

/// The embedded virtual bench, running on the caller's runtime.
pub struct VirtualBenchHandle {
    stop: oneshot::Sender<()>,
    ctl: mpsc::Sender<BenchCommand>,
    shell: tokio::task::JoinHandle<Result<(Box<VirtualBench>, ShellStats), ShellError>>,
}

impl VirtualBenchHandle {
    /// Run a closure on the bench between two events and get its result.
    pub async fn with<T: Send + 'static>(
        &self,
        f: impl FnOnce(&mut VirtualBench) -> T + Send + 'static,
    ) -> Option<T> {
        let (tx, rx) = oneshot::channel();
        let cmd: BenchCommand = Box::new(move |b: &mut VirtualBench| {
            let _ = tx.send(f(b));
            Vec::new()
        });
        self.ctl.send(cmd).await.ok()?;
        rx.await.ok()
    }

    /// Stop the bench; returns it (its plant holds the truth).
    pub async fn stop(self) -> Option<VirtualBench> {
        let _ = self.stop.send(());
        self.shell.await.ok()?.ok().map(|(b, _)| *b)
    }
}

/// Every device of the bench, through the drivers.
pub struct Rig {
    /// The bench definition (geometry, requirement inputs, the plant for the virtual bench).
    pub bench: Bench,
    /// NF quadrant board.
    pub nf: AdcDriver<AnyCanBus>,
    /// FF quadrant board.
    pub ff: AdcDriver<AnyCanBus>,
    /// PSD board.
    pub psd: AdcDriver<AnyCanBus>,
    /// Piezo DAC board.
    pub dac: DacDriver<AnyCanBus>,
    /// PSD translation stage.
    pub stage: ShotDriver<OnceConnector>,
    /// The embedded virtual bench, when it runs.
    pub virtual_bench: Option<VirtualBenchHandle>,
    /// The SYNC master of a served lockstep bench during the calibrations
    /// ([`Rig::connect`]); gone once the loop has the clock
    /// ([`Rig::lockstep_clock`]).
    pub pacer: Option<Pacer>,
    /// Device identities.
    pub identities: Identities,
    /// Where the devices are, for the run's record: the embedded virtual
    /// bench, or the CAN bus and stage device of a served one.
    pub location: String,
}

impl Rig {
    /// The plant data of the bench (piezo rails and zeros, PSD, stage, rate).
    pub fn plant(&self) -> Result<&PlantConfig, CalibrationError> {
        self.bench.plant.as_ref().ok_or_else(|| {
            CalibrationError::measurement(
                "set-up",
                format!(
                    "bench `{}` has no [plant] section: the piezo rails, the PSD path and the stage are needed",
                    self.bench.name
                ),
            )
        })
    }

    /// What the calibrations need to know of the bench geometry.
    pub fn geometry(&self) -> Result<CalibrationGeometry, CalibrationError> {
        let p = self.plant()?;
        Ok(CalibrationGeometry {
            psd_lens_focal_length_m: p.psd.lens_focal_length_m,
            deflection_per_tilt: p.actuators.deflection_per_tilt,
            pzt_separation_m: p.actuators.pzt_separation_m,
            rate_hz: p.rate_hz,
        })
    }

    /// The zero-tilt voltage of each axis.
    pub fn zero_v(&self) -> Result<[f64; 4], CalibrationError> {
        let p = self.plant()?;
        Ok([p.pzt1.x, p.pzt1.y, p.pzt2.x, p.pzt2.y].map(|a| a.v_zero))
    }

    /// Start the embedded virtual bench of `bench` (timed mode on the
    /// runtime's clock, DAC-driven piezos) on the in-process bus `bus`, and
    /// open every driver on it.
    pub async fn start_virtual(
        bench: Bench,
        seed: u64,
        bus: &str,
    ) -> Result<Rig, CalibrationError> {
        let vb = VirtualBench::new(
            &bench,
            BenchOptions {
                seed,
                clock: ClockMode::Timed,
                piezo_driver: PiezoDriver::Dac,
            },
        )
        .map_err(|e| CalibrationError::measurement(STEP, format!("virtual bench: {e}")))?;
        let plant = bench.plant.clone().ok_or_else(|| {
            CalibrationError::measurement(STEP, "the virtual bench needs a [plant] section")
        })?;
        let (shot_host, shot_dev) = tokio::io::duplex(4096);
        let streams: Vec<(SerialPort, BoxedStream)> = vec![(SerialPort::Stage, Box::new(shot_dev))];
        let (stop, stop_rx) = oneshot::channel();
        let (ctl, ctl_rx) = mpsc::channel::<BenchCommand>(8);
        let shell = tokio::spawn(run_controlled(
            vb,
            LoopbackSocket::open(bus, &OpenOptions::fd()),
            streams,
            ShellOptions::default(),
            stop_rx,
            ctl_rx,
        ));
        let mut open = || {
            Ok(AnyCanBus::Loopback(LoopbackSocket::open(
                bus,
                &OpenOptions::fd(),
            )))
        };
        let mut rig = Rig::open(
            bench,
            &plant,
            &mut open,
            link_config(),
            Box::new(shot_host),
            stage_driver_config(&plant.stage),
            false,
            format!("embedded virtual bench (in-process bus loopback:{bus})"),
        )
        .await?;
        rig.virtual_bench = Some(VirtualBenchHandle { stop, ctl, shell });
        Ok(rig)
    }

    /// Connect to a bench served in another process (`bpc sim serve --bus
    /// CAN --serial-dir DIR`): every board on the CAN bus `can`, the stage on
    /// its serial device `stage_device` (`DIR/stage-shot`), set up as
    /// [`start_virtual`](Rig::start_virtual) sets up the embedded bench
    /// (boards stopped first, in case an earlier session left them
    /// streaming). `bench` must be the file the bench was served from: the
    /// calibrations take its geometry and plant data. The served bench runs
    /// in lockstep, so a [`Pacer`] grants its time during the calibrations.
    /// Real sockets: the runtime's clock must not be paused.
    pub async fn connect(
        bench: Bench,
        can: &Selector,
        stage_device: &Path,
    ) -> Result<Rig, CalibrationError> {
        let plant = bench.plant.clone().ok_or_else(|| {
            CalibrationError::measurement(
                STEP,
                format!(
                    "bench `{}` has no [plant] section: the piezo rails, the PSD path and the stage are needed",
                    bench.name
                ),
            )
        })?;
        let mut open = || {
            can.open_can(&OpenOptions::fd()).map_err(|e| {
                CalibrationError::measurement(STEP, format!("opening the CAN bus {can}: {e}"))
            })
        };
        let path = stage_device.display().to_string();
        let stage_config = ShotConfig {
            request_timeout: SERVED_REQUEST_TIMEOUT,
            ..stage_driver_config(&plant.stage)
        };
        // The controller model's line (a SHOT-702: 38400 Bd, RTS/CTS).
        let stage = open_serial_with(&path, &stage_config.model.line_settings()).map_err(|e| {
            CalibrationError::measurement(STEP, format!("opening the stage's serial device: {e}"))
        })?;
        let link = LinkConfig {
            request_timeout: SERVED_REQUEST_TIMEOUT,
            ..link_config()
        };
        let location = format!("served bench: CAN bus {can}, stage {path}");
        let mut rig = Rig::open(
            bench,
            &plant,
            &mut open,
            link,
            stage,
            stage_config,
            true,
            location,
        )
        .await?;
        let reads = [
            rig.nf.watch_reads(),
            rig.ff.watch_reads(),
            rig.psd.watch_reads(),
        ];
        let pacer = Pacer::spawn(open()?, reads, 1, PacerConfig::for_rate(plant.rate_hz))
            .map_err(|e| CalibrationError::measurement(STEP, format!("the SYNC pacer: {e}")))?;
        rig.pacer = Some(pacer);
        Ok(rig)
    }

    /// Open every driver (sockets from `open`), identify the boards, set the
    /// ADC boards to free-running at the plant rate (stopped first when
    /// `stop_first`), and park the mirrors at their zeros.
    #[allow(clippy::too_many_arguments)]
    async fn open(
        bench: Bench,
        plant: &PlantConfig,
        open: &mut (dyn FnMut() -> Result<AnyCanBus, CalibrationError> + Send),
        link: LinkConfig,
        stage: BoxedStream,
        stage_config: ShotConfig,
        stop_first: bool,
        location: String,
    ) -> Result<Rig, CalibrationError> {
        let mut adc = |node| {
            AdcDriver::new(open()?, node, link)
                .map_err(|e| CalibrationError::device(STEP, "ADC board", e))
        };
        let (mut nf, mut ff, mut psd) = (adc(NodeId::NF)?, adc(NodeId::FF)?, adc(NodeId::PSD)?);
        let axes = [plant.pzt1.x, plant.pzt1.y, plant.pzt2.x, plant.pzt2.y];
        let mut dac = DacDriver::new(
            open()?,
            NodeId::DAC,
            DacConfig {
                link,
                volt_limits_v: axes.map(|a| (a.v_min, a.v_max)),
                ..DacConfig::default()
            },
        )
        .map_err(|e| CalibrationError::device(STEP, "piezo DAC", e))?;
        let stage = ShotDriver::new(OnceConnector::new(stage), stage_config)
            .map_err(|e| CalibrationError::device(STEP, "stage", e))?;
        let mut boards = Vec::new();
        for (name, b) in [("NF", &mut nf), ("FF", &mut ff), ("PSD", &mut psd)] {
            let id = b
                .identify()
                .await
                .map_err(|e| CalibrationError::device(STEP, "ADC board", e))?;
            boards.push((name.to_string(), describe(&id)));
            if stop_first {
                b.stop()
                    .await
                    .map_err(|e| CalibrationError::device(STEP, "ADC board", e))?;
            }
            b.configure(AdcConfig {
                rate_hz: plant.rate_hz,
                gain: 0,
                samples_per_frame: 4,
            })
            .await
            .map_err(|e| CalibrationError::device(STEP, "ADC board", e))?;
            b.set_mode(AdcMode::FreeRunning)
                .await
                .map_err(|e| CalibrationError::device(STEP, "ADC board", e))?;
        }
        let id = dac
            .identify()
            .await
            .map_err(|e| CalibrationError::device(STEP, "piezo DAC", e))?;
        boards.push(("DAC".to_string(), describe(&id)));
        // The DAC's power-up safe voltage is 0 V: park the mirrors at their zeros.
        for axis in DacAxis::ALL {
            dac.set_safe_voltage(axis, axes[axis.index()].v_zero)
                .await
                .map_err(|e| CalibrationError::device(STEP, "piezo DAC", e))?;
        }
        Ok(Rig {
            bench,
            nf,
            ff,
            psd,
            dac,
            stage,
            virtual_bench: None,
            pacer: None,
            identities: Identities { boards },
            location,
        })
    }

    /// Switch the embedded bench's clock (no-op for a served or real bench).
    pub async fn set_clock(&self, clock: ClockMode) {
        if let Some(vb) = &self.virtual_bench {
            vb.with(move |b| b.set_clock(clock)).await;
        }
    }

    /// The plant's next sample index on the embedded bench (lockstep SYNCs
    /// continue from it).
    pub async fn next_index(&self) -> Option<u64> {
        let vb = self.virtual_bench.as_ref()?;
        vb.with(|b| b.plant().index() + 1).await
    }

    /// Give the bench's clock to the lockstep loop: the embedded bench
    /// switched to lockstep, a served bench's pacer stopped. Returns the
    /// index of the loop's first SYNC: the embedded plant's next sample, or
    /// the index after the pacer's last SYNC (and above every setpoint index
    /// the DAC has taken).
    pub async fn lockstep_clock(&mut self) -> u64 {
        if self.virtual_bench.is_some() {
            self.set_clock(ClockMode::Lockstep).await;
            return self.next_index().await.unwrap_or(1);
        }
        let paced = match self.pacer.take() {
            Some(p) => p.stop().await.next_index,
            None => 1,
        };
        let dac = self.dac.last_setpoint_index().map_or(1, |i| i + 1);
        paced.max(dac)
    }
}

fn describe(id: &Identity) -> String {
    format!("{} serial {} firmware {}", id.model, id.serial, id.firmware)
}
