//! The plant: one physics model of the whole bench, stepped sample by sample.
//!
//! Every virtual device reads from (or writes to) one [`Plant`], so a calibration
//! done over the wire recovers the model's own parameters. Per sample, in order:
//! 1. the piezo commands (volts, held over the period: a DAC) drive the four
//!    mirror axes ([`piezo`]);
//! 2. the input jitter of the four DOFs advances ([`jitter`]): Gaussian floors,
//!    and shaped components driven by the white drive of [`random::Noise`];
//! 3. the beam at the reference plane is jitter + actuation: a mirror tilt `α`
//!    deflects the beam by `k·α` (`k` = 2), Pzt1 `l` before Pzt2, Pzt2 `z2` before
//!    the reference plane, so per plane `x = k(α1 (l + z2) + α2 z2)` and
//!    `θ = k(α1 + α2)`;
//! 4. the NF and FF spots follow the sensing paths as built (`x_qd = A x + B θ`),
//!    with the spot radii the optics core traces; the exact quadrant response
//!    with gap gives the four segment powers, the front end turns them into volts
//!    with shot and electronic noise ([`readout`]);
//! 5. the PSD path maps the beam tilt to `f·θ` minus the stage position
//!    ([`psd`], [`stage`]).
//!
//! Lockstep contract: [`Plant::step`] holds the commands given for the coming
//! period and returns the sensors sampled at its end. A setpoint computed from
//! sample `n` is applied over `[t_n, t_{n+1})` and first seen in sample `n+1`:
//! one sample of delay, as on a real synchronous DSP loop.
//!
//! Same configuration + same seed ⇒ bit-identical samples, on every machine:
//! the deviates depend only on the seed, and the arithmetic is plain IEEE
//! `+ − × ÷ √` (no fused multiply-add), with `libm` for the rest.
//!
//! Speed: `cargo bench -p bpc-sim --bench plant_throughput` (≥ 1000× real time at
//! 10 kHz on one core is the target). The banks of [`jitter::Jitter`] and
//! [`piezo::Piezos`], the in-place deviates and the quadrant fast paths exist for
//! it.

pub mod jitter;
pub mod lti;
pub mod piezo;
pub mod psd;
pub mod random;
pub mod readout;
pub mod stage;

use crate::bench::Bench;
use crate::optics::abcd::{PerPlane, Plane, RayMatrix};
use crate::optics::beam::{BeamParameter, trace};
use crate::optics::qpd::{Qpd, Spot};

use jitter::{DofJitterSpec, Jitter};
use piezo::{PiezoAxisSpec, Piezos};
use psd::PsdSpec;
use random::Noise;
use readout::{Adc, Channels, FrontEnd};
use stage::{Stage, StageSpec};

/// Geometry of the two steering mirrors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuators {
    /// Distance Pzt1 → Pzt2, m (paper §IV.B: 1.392 m).
    pub pzt_separation_m: f64,
    /// Distance Pzt2 → reference plane, m.
    pub pzt2_to_reference_m: f64,
    /// Beam deflection per mirror tilt (2 for a mirror).
    pub deflection_per_tilt: f64,
}

impl Actuators {
    /// Beam `(shift_m, tilt_rad)` at the reference plane for mirror tilts of Pzt1
    /// and Pzt2 in one plane.
    pub fn beam(&self, pzt1_rad: f64, pzt2_rad: f64) -> (f64, f64) {
        let k = self.deflection_per_tilt;
        let z2 = self.pzt2_to_reference_m;
        (
            k * (pzt1_rad * (self.pzt_separation_m + z2) + pzt2_rad * z2),
            k * (pzt1_rad + pzt2_rad),
        )
    }

    /// The actuation matrix of one plane: `[shift, tilt]ᵀ = M [α1, α2]ᵀ`.
    pub fn actuation_matrix(&self) -> RayMatrix {
        let k = self.deflection_per_tilt;
        let z2 = self.pzt2_to_reference_m;
        RayMatrix::new(k * (self.pzt_separation_m + z2), k * z2, k, k)
    }

    /// The driving matrix of one plane, the inverse of the actuation matrix:
    /// `[α1, α2]ᵀ = D [shift, tilt]ᵀ`. `None` when the mirrors are not separated
    /// (a single plane cannot set shift and tilt independently).
    pub fn driving_matrix(&self) -> Option<RayMatrix> {
        self.actuation_matrix().inverse()
    }
}

/// The four DOFs of the beam at the reference plane.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct BeamState {
    /// Horizontal shift, m.
    pub x_m: f64,
    /// Vertical shift, m.
    pub y_m: f64,
    /// Yaw tilt, rad.
    pub theta_y_rad: f64,
    /// Pitch tilt, rad.
    pub theta_x_rad: f64,
}

impl BeamState {
    /// `(shift, tilt)` in a plane.
    pub fn plane(&self, plane: Plane) -> (f64, f64) {
        match plane {
            Plane::X => (self.x_m, self.theta_y_rad),
            Plane::Y => (self.y_m, self.theta_x_rad),
        }
    }
}

/// Jitter specifications of the four DOFs.
#[derive(Debug, Clone, PartialEq)]
pub struct JitterSpecs {
    /// Horizontal shift, m/√Hz.
    pub x: DofJitterSpec,
    /// Vertical shift, m/√Hz.
    pub y: DofJitterSpec,
    /// Yaw tilt, rad/√Hz.
    pub theta_y: DofJitterSpec,
    /// Pitch tilt, rad/√Hz.
    pub theta_x: DofJitterSpec,
}

impl JitterSpecs {
    /// The four DOFs in the plant's order `[x, y, θy, θx]`.
    pub fn dofs(&self) -> [&DofJitterSpec; 4] {
        [&self.x, &self.y, &self.theta_y, &self.theta_x]
    }

    /// Switch every jitter component of every DOF off: a quiet beam, for
    /// diagnostics and for tests that read a response to a known input.
    pub fn silence(&mut self) {
        for j in [
            &mut self.x,
            &mut self.y,
            &mut self.theta_y,
            &mut self.theta_x,
        ] {
            j.drift_asd = 0.0;
            j.air_asd = 0.0;
            j.floor_asd = 0.0;
            j.resonances.clear();
        }
    }
}

/// Everything the plant needs beyond the optics of the bench.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    /// Sample rate of the model (and of the ADC boards), Hz.
    pub rate_hz: f64,
    /// Steering-mirror geometry.
    pub actuators: Actuators,
    /// Pzt1 axes (X deflects horizontally, Y vertically).
    pub pzt1: PerPlane<PiezoAxisSpec>,
    /// Pzt2 axes.
    pub pzt2: PerPlane<PiezoAxisSpec>,
    /// Input jitter.
    pub jitter: JitterSpecs,
    /// Quadrant front end (each quadrant receives `power_w`).
    pub qpd_front_end: FrontEnd,
    /// PSD front end.
    pub psd_front_end: FrontEnd,
    /// ADC of the boards.
    pub adc: Adc,
    /// The CAN boards' transmit path (`[plant.boards]`, optional).
    pub boards: BoardsSpec,
    /// PSD path.
    pub psd: PsdSpec,
    /// Translation stage.
    pub stage: StageSpec,
}

/// What the virtual CAN boards' controllers are like (`[plant.boards]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct BoardsSpec {
    /// Depth of each ADC board's CAN transmit FIFO, frames. Bounds the boards
    /// only in real time (`bpc sim serve --realtime`): what does not fit when
    /// the bus is slower than the stream is dropped and reported as OVERFLOW.
    /// Default 32, the largest transmit FIFO of common CAN FD controllers
    /// (Microchip MCP2518FD, Bosch M_CAN).
    #[serde(default = "BoardsSpec::default_tx_fifo_frames")]
    pub tx_fifo_frames: usize,
}

impl BoardsSpec {
    /// The largest depth a bench file may give.
    pub const MAX_TX_FIFO_FRAMES: usize = 4096;

    fn default_tx_fifo_frames() -> usize {
        32
    }
}

impl Default for BoardsSpec {
    fn default() -> Self {
        BoardsSpec {
            tx_fifo_frames: BoardsSpec::default_tx_fifo_frames(),
        }
    }
}

/// Faults the plant itself can show (bus and device faults live in the devices).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantFaults {
    /// Extra beam offset at the reference plane (e.g. to push the spot off a quadrant).
    pub beam_offset: BeamState,
    /// Factor on the light reaching both quadrants (0 = beam lost).
    pub qpd_power_factor: f64,
}

impl Default for PlantFaults {
    fn default() -> Self {
        PlantFaults {
            beam_offset: BeamState::default(),
            qpd_power_factor: 1.0,
        }
    }
}

/// Piezo commands for one period, volts: `[pzt1.x, pzt1.y, pzt2.x, pzt2.y]`.
pub type PiezoVolts = [f64; 4];

/// What the plant produced at the end of one period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantSample {
    /// Sample index (the first sample after construction is 1).
    pub index: u64,
    /// True beam at the reference plane (jitter + actuation + faults).
    pub beam: BeamState,
    /// Input jitter alone.
    pub jitter: BeamState,
    /// Mirror tilts `[pzt1.x, pzt1.y, pzt2.x, pzt2.y]`, rad.
    pub mirror_tilt_rad: [f64; 4],
    /// NF quadrant segment voltages (paper numbering 1..4), V.
    pub nf_v: [f64; 4],
    /// FF quadrant segment voltages, V.
    pub ff_v: [f64; 4],
    /// PSD electrode voltages `[x−, x+, y−, y+]`, V.
    pub psd_v: [f64; 4],
}

/// Optics of one sensing path, reduced to what the plant needs per sample.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PathOptics {
    matrix: PerPlane<RayMatrix>,
    spot_w_m: PerPlane<f64>,
}

impl PathOptics {
    fn new(bench: &Bench, path: &crate::optics::sensing::SensingPath) -> Self {
        let w = PerPlane::from_fn(|p| {
            let start = BeamParameter::from_waist(
                *bench.beam.waist_m.get(p),
                *bench.beam.reference_after_waist_m.get(p),
                bench.beam.wavelength_m,
            );
            trace(start, path.elements(), p)
                .last()
                .expect("a sensing path is never empty")
                .beam
                .radius_m()
        });
        PathOptics {
            matrix: PerPlane::from_fn(|p| path.matrix(p)),
            spot_w_m: w,
        }
    }

    fn spot(&self, beam: &BeamState) -> Spot {
        let (x, ty) = beam.plane(Plane::X);
        let (y, tx) = beam.plane(Plane::Y);
        Spot {
            x_m: self.matrix.x.a * x + self.matrix.x.b * ty,
            y_m: self.matrix.y.a * y + self.matrix.y.b * tx,
            wx_m: self.spot_w_m.x,
            wy_m: self.spot_w_m.y,
        }
    }
}

/// The bench has no `[plant]` section.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "bench `{0}` has no [plant] section: the virtual bench needs actuators, piezos, jitter, readout, PSD and stage (see fixtures/benches/virgo-lab.toml)"
)]
pub struct NoPlant(pub String);

/// The running model.
#[derive(Debug, Clone)]
pub struct Plant {
    config: PlantConfig,
    qpd: Qpd,
    nf: PathOptics,
    ff: PathOptics,
    dt_s: f64,
    qpd_channels: Channels,
    psd_channels: Channels,
    noise: Noise,
    jitter: Jitter,
    piezos: Piezos,
    stage: Stage,
    faults: PlantFaults,
    index: u64,
    last: Option<PlantSample>,
}

impl Plant {
    /// A plant for a bench with a `[plant]` section, seeded.
    pub fn new(bench: &Bench, seed: u64) -> Result<Plant, NoPlant> {
        let config = bench
            .plant
            .clone()
            .ok_or_else(|| NoPlant(bench.name.clone()))?;
        let dt_s = 1.0 / config.rate_hz;
        let jitter = Jitter::new(&config.jitter, dt_s);
        Ok(Plant {
            qpd: bench.qpd,
            nf: PathOptics::new(bench, &bench.nf),
            ff: PathOptics::new(bench, &bench.ff),
            dt_s,
            qpd_channels: config.qpd_front_end.channels(config.rate_hz),
            psd_channels: config.psd_front_end.channels(config.rate_hz),
            noise: Noise::new(seed),
            jitter,
            piezos: Piezos::new(
                [config.pzt1.x, config.pzt1.y, config.pzt2.x, config.pzt2.y],
                dt_s,
            ),
            stage: Stage::new(config.stage),
            faults: PlantFaults::default(),
            index: 0,
            last: None,
            config,
        })
    }

    /// The configuration (the model's truth).
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// Sample period, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Index of the last sample produced (0 before the first).
    pub fn index(&self) -> u64 {
        self.index
    }

    /// The last sample produced.
    pub fn last(&self) -> Option<&PlantSample> {
        self.last.as_ref()
    }

    /// The piezo axes `[pzt1.x, pzt1.y, pzt2.x, pzt2.y]`.
    pub fn piezos(&self) -> &Piezos {
        &self.piezos
    }

    /// The translation stage.
    pub fn stage(&self) -> &Stage {
        &self.stage
    }

    /// The translation stage, to command it.
    pub fn stage_mut(&mut self) -> &mut Stage {
        &mut self.stage
    }

    /// Set the plant faults.
    pub fn set_faults(&mut self, faults: PlantFaults) {
        self.faults = faults;
    }

    /// Hold `volts` over the next period and return the sensors at its end (also
    /// kept as [`Plant::last`]).
    pub fn step(&mut self, volts: PiezoVolts) -> &PlantSample {
        let tilt = self.piezos.step(volts);
        // One sample's deviates, read in place: the Gaussian ones (the four jitter
        // floors, then the NF, FF and PSD channels) and the jitter's white drive.
        let (gauss, drive) = self
            .noise
            .normals_and_whites(GAUSS_DEVIATES, self.jitter.drive_deviates());
        let z: &[f64; GAUSS_DEVIATES] = gauss
            .try_into()
            .expect("normals_and_whites returns as many as asked");
        let jit = self.jitter.step_with(first_four(z, 0), drive);
        self.stage.advance(self.dt_s);

        let jitter = BeamState {
            x_m: jit[0],
            y_m: jit[1],
            theta_y_rad: jit[2],
            theta_x_rad: jit[3],
        };
        let act = self.config.actuators;
        let (ax, aty) = act.beam(tilt[0], tilt[2]);
        let (ay, atx) = act.beam(tilt[1], tilt[3]);
        let off = self.faults.beam_offset;
        let beam = BeamState {
            x_m: jitter.x_m + ax + off.x_m,
            y_m: jitter.y_m + ay + off.y_m,
            theta_y_rad: jitter.theta_y_rad + aty + off.theta_y_rad,
            theta_x_rad: jitter.theta_x_rad + atx + off.theta_x_rad,
        };

        let pf = self.faults.qpd_power_factor;
        let [nf, ff] = self
            .qpd
            .signals_pair(self.nf.spot(&beam), self.ff.spot(&beam));
        let nf_v = self.qpd_channels.volts(nf.segments, pf, first_four(z, 4));
        let ff_v = self.qpd_channels.volts(ff.segments, pf, first_four(z, 8));
        let (u, v) =
            self.config
                .psd
                .spot_m(beam.theta_y_rad, beam.theta_x_rad, self.stage.position_m());
        let psd_v =
            self.psd_channels
                .volts(self.config.psd.fractions(u, v), 1.0, first_four(z, 12));

        self.index += 1;
        self.last.insert(PlantSample {
            index: self.index,
            beam,
            jitter,
            mirror_tilt_rad: tilt,
            nf_v,
            ff_v,
            psd_v,
        })
    }
}

/// Gaussian deviates per sample: four jitter floors, then four NF, four FF and
/// four PSD channels.
const GAUSS_DEVIATES: usize = 16;

/// The four deviates starting at `at`.
#[inline]
fn first_four(z: &[f64; GAUSS_DEVIATES], at: usize) -> &[f64; 4] {
    z[at..at + 4].try_into().expect("four deviates per readout")
}
