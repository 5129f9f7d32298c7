//! The bench as a commissioning run sees it: the drivers of every device,
//! opened on one CAN bus (plus the stage's serial link), and for the embedded
//! virtual bench the handle that starts, commands and stops it.
//!
//! The embedded bench runs in-process on the caller's runtime, which for a
//! deterministic run is a tokio runtime on a paused clock: calibrations use
//! free-running streams on that clock (timed mode), the loop measurements and
//! the acceptance runs switch the bench to lockstep (one plant sample per
//! SYNC), so the loop has exactly one sample of delay. The same run is a pure
//! function of the bench file, the seed and the procedure.

use std::time::Duration;

use bpc_drivers::adc::codec::AdcMode;
use bpc_drivers::adc::driver::AdcDriver;
use bpc_drivers::can::link::LinkConfig;
use bpc_drivers::can::node::NodeId;
use bpc_drivers::can::{AnyCanBus, LoopbackSocket, OpenOptions};
use bpc_drivers::dac::codec::DacAxis;
use bpc_drivers::dac::driver::{DacConfig, DacDriver};
use bpc_drivers::device::{AdcConfig, Identity, QuadrantAdc};
use bpc_drivers::serial::{BoxedStream, OnceConnector};
use bpc_drivers::shot::ShotDriver;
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
    shell: tokio::task::JoinHandle<Result<(VirtualBench, ShellStats), ShellError>>,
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
        self.shell.await.ok()?.ok().map(|(b, _)| b)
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
    /// Device identities.
    pub identities: Identities,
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
        const STEP: &str = "set-up";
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
        let open = || AnyCanBus::Loopback(LoopbackSocket::open(bus, &OpenOptions::fd()));
        let link = link_config();
        let adc = |node| {
            AdcDriver::new(open(), node, link)
                .map_err(|e| CalibrationError::device(STEP, "ADC board", e))
        };
        let (mut nf, mut ff, mut psd) = (adc(NodeId::NF)?, adc(NodeId::FF)?, adc(NodeId::PSD)?);
        let axes = [plant.pzt1.x, plant.pzt1.y, plant.pzt2.x, plant.pzt2.y];
        let mut dac = DacDriver::new(
            open(),
            NodeId::DAC,
            DacConfig {
                link,
                volt_limits_v: axes.map(|a| (a.v_min, a.v_max)),
                ..DacConfig::default()
            },
        )
        .map_err(|e| CalibrationError::device(STEP, "piezo DAC", e))?;
        let stage = ShotDriver::new(
            OnceConnector::new(Box::new(shot_host)),
            stage_driver_config(&plant.stage),
        )
        .map_err(|e| CalibrationError::device(STEP, "stage", e))?;
        let mut boards = Vec::new();
        for (name, b) in [("NF", &mut nf), ("FF", &mut ff), ("PSD", &mut psd)] {
            let id = b
                .identify()
                .await
                .map_err(|e| CalibrationError::device(STEP, "ADC board", e))?;
            boards.push((name.to_string(), describe(&id)));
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
            virtual_bench: Some(VirtualBenchHandle { stop, ctl, shell }),
            identities: Identities { boards },
        })
    }

    /// Switch the embedded bench's clock (no-op for a real bench).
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
}

fn describe(id: &Identity) -> String {
    format!("{} serial {} firmware {}", id.model, id.serial, id.firmware)
}
