//! Bench definitions as data: parse and validate `fixtures/benches/*.toml`.
//!
//! A bench file describes one BPC bench: the input beam at the reference plane,
//! the quadrant photodiodes, the near- and far-field sensing paths as element
//! lists, the requirement inputs, and optionally the gains a calibration measured.
//! Any geometry works the same way; the paper's bench is
//! `fixtures/benches/virgo-lab.toml`, embedded as [`Bench::virgo_lab`].
//!
//! Errors point at the file, line and column and say what is wrong: TOML syntax,
//! unknown keys, missing values, wrong types (reported by the TOML reader), and
//! non-physical values such as a negative waist (reported by [`Bench::parse`]'s
//! validation, located by walking the document to the offending key).

use std::fmt;
use std::path::Path;

use serde::Deserialize;

use crate::optics::abcd::{Element, PerPlane, RayMatrix};
use crate::optics::qpd::{Normalisation, Qpd};
use crate::optics::requirements::{ImcFilter, LfBudget};
use crate::optics::sensing::{PathError, SensingPath};
use crate::plant::BoardsSpec;
use crate::plant::jitter::DofJitterSpec;
use crate::plant::piezo::PiezoAxisSpec;
use crate::plant::psd::PsdSpec;
use crate::plant::readout::{Adc, FrontEnd};
use crate::plant::stage::StageSpec;
use crate::plant::{Actuators, JitterSpecs, PlantConfig};

/// The paper's bench, as shipped in `fixtures/benches/virgo-lab.toml`.
pub const VIRGO_LAB_TOML: &str = include_str!("../../fixtures/benches/virgo-lab.toml");

/// A validated bench.
#[derive(Debug, Clone, PartialEq)]
pub struct Bench {
    /// Short name.
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Input beam at the reference plane.
    pub beam: InputBeam,
    /// Quadrant photodiode geometry (both quadrants are the same model).
    pub qpd: Qpd,
    /// Normalisation the readout uses.
    pub normalisation: Normalisation,
    /// Near-field path, reference plane to quadrant.
    pub nf: SensingPath,
    /// Far-field path, reference plane to quadrant.
    pub ff: SensingPath,
    /// Requirement inputs.
    pub requirements: Requirements,
    /// Gains and spots measured by a calibration, if the file records them.
    pub measured: Option<Measured>,
    /// The time-domain model of the bench (actuators, jitter, readout, PSD,
    /// stage), if the file describes one: needed by the virtual bench.
    pub plant: Option<PlantConfig>,
}

/// The input beam at the reference plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputBeam {
    /// Wavelength, m.
    pub wavelength_m: f64,
    /// Waist radius per plane, m.
    pub waist_m: PerPlane<f64>,
    /// Distance from the waist to the reference plane per plane, m.
    pub reference_after_waist_m: PerPlane<f64>,
}

/// Requirement inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Requirements {
    /// IMC filtering factors.
    pub imc: ImcFilter,
    /// Shaping-optics ABCD matrix, IMC to ITF input.
    pub shaping: RayMatrix,
    /// Low-frequency budget inputs.
    pub lf: LfBudget,
}

/// Calibration results recorded with the bench.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// NF gains: horizontal per m of `x`, vertical per m of `y`.
    pub s_nf_per_m: PerPlane<f64>,
    /// FF gains: horizontal per rad of `θy`, vertical per rad of `θx`.
    pub s_ff_per_rad: PerPlane<f64>,
    /// Measured FF spot radii, m.
    pub w_ff_m: Option<PerPlane<f64>>,
}

/// A bench file that could not be used: where, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct BenchError {
    /// File name as given (or `<embedded>`).
    pub file: String,
    /// 1-based line, 0 if unknown.
    pub line: usize,
    /// 1-based column (in characters), 0 if unknown.
    pub column: usize,
    /// Dotted key of the offending value, when known (`beam.waist_m.x`).
    pub key: Option<String>,
    /// What is wrong and what to do.
    pub message: String,
}

impl fmt::Display for BenchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if self.line > 0 {
            write!(f, ":{}:{}", self.line, self.column)?;
        }
        write!(f, ": ")?;
        if let Some(key) = &self.key {
            write!(f, "`{key}`: ")?;
        }
        write!(f, "{}", self.message)
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBench {
    name: String,
    #[serde(default)]
    description: String,
    beam: RawBeam,
    qpd: RawQpd,
    nf: RawPath,
    ff: RawPath,
    requirements: RawRequirements,
    measured: Option<RawMeasured>,
    plant: Option<RawPlant>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlant {
    rate_hz: f64,
    actuators: RawActuators,
    pzt1: RawPiezo,
    pzt2: RawPiezo,
    jitter: RawJitter,
    qpd_front_end: FrontEnd,
    psd_front_end: FrontEnd,
    adc: Adc,
    psd: PsdSpec,
    stage: RawStage,
    #[serde(default)]
    boards: BoardsSpec,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawActuators {
    pzt_separation_m: f64,
    pzt2_to_reference_m: f64,
    deflection_per_tilt: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPiezo {
    gain_rad_per_v: RawPlanes,
    v_min: f64,
    v_max: f64,
    v_zero: f64,
    resonance_hz: f64,
    damping: f64,
    hysteresis_v: f64,
    hysteresis_weight: f64,
    creep_fraction: f64,
    creep_time_s: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJitter {
    x: DofJitterSpec,
    y: DofJitterSpec,
    theta_y: DofJitterSpec,
    theta_x: DofJitterSpec,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStage {
    pulses_per_m: f64,
    travel_min_m: f64,
    travel_max_m: f64,
    speed_m_per_s: f64,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
struct RawPlanes {
    x: f64,
    y: f64,
}

impl From<RawPlanes> for PerPlane<f64> {
    fn from(r: RawPlanes) -> Self {
        PerPlane { x: r.x, y: r.y }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBeam {
    wavelength_m: f64,
    waist_m: RawPlanes,
    reference_after_waist_m: RawPlanes,
}

#[derive(Deserialize, Clone, Copy)]
#[serde(rename_all = "lowercase")]
enum RawNormalisation {
    Sum,
    Power,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawQpd {
    half_size_m: f64,
    half_gap_m: f64,
    normalisation: RawNormalisation,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPath {
    elements: Vec<RawElement>,
}

/// An element as written: a `kind` and the parameters that kind takes. (A plain
/// struct rather than a tagged enum keeps the reader's error spans exact.)
#[derive(Deserialize, Clone, Copy)]
#[serde(deny_unknown_fields)]
struct RawElement {
    kind: RawKind,
    length_m: Option<f64>,
    focal_length_m: Option<f64>,
    radius_m: Option<f64>,
    incidence_rad: Option<f64>,
}

#[derive(Deserialize, Clone, Copy, PartialEq)]
#[serde(rename_all = "snake_case")]
enum RawKind {
    Space,
    Lens,
    FlatMirror,
    CurvedMirror,
}

impl RawKind {
    fn name(self) -> &'static str {
        match self {
            RawKind::Space => "space",
            RawKind::Lens => "lens",
            RawKind::FlatMirror => "flat_mirror",
            RawKind::CurvedMirror => "curved_mirror",
        }
    }

    /// The parameters this kind takes.
    fn parameters(self) -> &'static [&'static str] {
        match self {
            RawKind::Space => &["length_m"],
            RawKind::Lens => &["focal_length_m"],
            RawKind::FlatMirror => &[],
            RawKind::CurvedMirror => &["radius_m", "incidence_rad"],
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRequirements {
    imc_gamma_h: f64,
    imc_gamma_v: f64,
    shaping_abcd: [[f64; 2]; 2],
    input_mirror_budget_m: f64,
    pr_to_input_mirror_m: f64,
    imc_mirror_distance_m: f64,
    shift_share: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMeasured {
    s_nf_per_m: RawPlanes,
    s_ff_per_rad: RawPlanes,
    w_ff_m: Option<RawPlanes>,
}

/// One step of a key path inside the document.
#[derive(Debug, Clone, Copy)]
enum Step {
    Key(&'static str),
    Index(usize),
}

/// A value that failed validation: where it is and why.
struct Invalid {
    path: Vec<Step>,
    message: String,
}

fn dotted(path: &[Step]) -> String {
    let mut s = String::new();
    for step in path {
        match step {
            Step::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// 1-based line and column (in characters) of a byte offset.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = text[line_start..offset].chars().count() + 1;
    (line, column)
}

/// Byte offset of the value at `path`, walking the parsed document.
fn locate(text: &str, path: &[Step]) -> Option<usize> {
    let root = toml::de::DeTable::parse(text).ok()?;
    let mut value: Option<&toml::Spanned<toml::de::DeValue<'_>>> = None;
    let mut span = root.span();
    for (i, step) in path.iter().enumerate() {
        let next = match (i, step, value) {
            (0, Step::Key(k), _) => root.get_ref().get(*k),
            (_, Step::Key(k), Some(v)) => v.get_ref().get(*k),
            (_, Step::Index(n), Some(v)) => v.get_ref().get(*n),
            _ => None,
        };
        match next {
            Some(v) => {
                span = v.span();
                value = Some(v);
            }
            None => break,
        }
    }
    Some(span.start)
}

/// Check helpers that record the key path of a failing value.
struct Checker {
    errors: Vec<Invalid>,
}

impl Checker {
    fn fail(&mut self, path: &[Step], message: String) {
        self.errors.push(Invalid {
            path: path.to_vec(),
            message,
        });
    }

    fn finite(&mut self, path: &[Step], v: f64) -> bool {
        if v.is_finite() {
            true
        } else {
            self.fail(path, format!("must be a finite number, found {v}"));
            false
        }
    }

    fn positive(&mut self, path: &[Step], v: f64, what: &str) {
        if self.finite(path, v) && v <= 0.0 {
            self.fail(path, format!("{what} must be positive, found {v}"));
        }
    }

    fn non_negative(&mut self, path: &[Step], v: f64, what: &str) {
        if self.finite(path, v) && v < 0.0 {
            self.fail(path, format!("{what} must not be negative, found {v}"));
        }
    }

    fn unit_interval(&mut self, path: &[Step], v: f64) {
        if self.finite(path, v) && !(0.0..=1.0).contains(&v) {
            self.fail(path, format!("must lie between 0 and 1, found {v}"));
        }
    }

    fn planes(&mut self, path: &[Step], v: RawPlanes, check: impl Fn(&mut Self, &[Step], f64)) {
        for (name, value) in [("x", v.x), ("y", v.y)] {
            let mut p = path.to_vec();
            p.push(Step::Key(name));
            check(self, &p, value);
        }
    }
}

fn build_path(raw: &RawPath, section: &'static str, c: &mut Checker) -> Option<SensingPath> {
    let base = [Step::Key(section), Step::Key("elements")];
    let mut elements = Vec::with_capacity(raw.elements.len());
    for (i, e) in raw.elements.iter().enumerate() {
        let here = vec![base[0], base[1], Step::Index(i)];
        let at = |key: &'static str| vec![base[0], base[1], Step::Index(i), Step::Key(key)];
        let given = [
            ("length_m", e.length_m),
            ("focal_length_m", e.focal_length_m),
            ("radius_m", e.radius_m),
            ("incidence_rad", e.incidence_rad),
        ];
        let takes = e.kind.parameters();
        let mut complete = true;
        for (key, value) in given {
            match (takes.contains(&key), value) {
                (true, None) => {
                    c.fail(&here, format!("a `{}` needs `{key}`", e.kind.name()));
                    complete = false;
                }
                (false, Some(_)) => c.fail(
                    &at(key),
                    format!(
                        "`{key}` does not apply to a `{}` (it takes {})",
                        e.kind.name(),
                        if takes.is_empty() {
                            "no parameters".to_string()
                        } else {
                            takes
                                .iter()
                                .map(|k| format!("`{k}`"))
                                .collect::<Vec<_>>()
                                .join(", ")
                        }
                    ),
                ),
                _ => {}
            }
        }
        if !complete {
            continue;
        }
        let v = |o: Option<f64>| o.unwrap_or(f64::NAN);
        elements.push(match e.kind {
            RawKind::Space => {
                let length_m = v(e.length_m);
                c.finite(&at("length_m"), length_m);
                Element::Space { length_m }
            }
            RawKind::Lens => {
                let focal_length_m = v(e.focal_length_m);
                if c.finite(&at("focal_length_m"), focal_length_m) && focal_length_m == 0.0 {
                    c.fail(
                        &at("focal_length_m"),
                        "a lens needs a non-zero focal length".into(),
                    );
                }
                Element::Lens { focal_length_m }
            }
            RawKind::FlatMirror => Element::FlatMirror,
            RawKind::CurvedMirror => {
                let (radius_m, incidence_rad) = (v(e.radius_m), v(e.incidence_rad));
                if c.finite(&at("radius_m"), radius_m) && radius_m == 0.0 {
                    c.fail(
                        &at("radius_m"),
                        "use kind = \"flat_mirror\" for a flat mirror".into(),
                    );
                }
                if c.finite(&at("incidence_rad"), incidence_rad)
                    && incidence_rad.abs() >= std::f64::consts::FRAC_PI_2
                {
                    c.fail(
                        &at("incidence_rad"),
                        format!("angle of incidence must be below π/2 rad, found {incidence_rad}"),
                    );
                }
                Element::CurvedMirror {
                    radius_m,
                    incidence_rad,
                }
            }
        });
    }
    if elements.len() != raw.elements.len() {
        return None;
    }
    match SensingPath::new(elements) {
        Ok(p) => {
            let last = vec![
                base[0],
                base[1],
                Step::Index(raw.elements.len() - 1),
                Step::Key("length_m"),
            ];
            c.positive(
                &last,
                p.detector_distance_m(),
                "the distance to the detector",
            );
            Some(p)
        }
        Err(PathError::Empty) => {
            c.fail(
                &base,
                "the path is empty: list the elements from the reference plane to the quadrant"
                    .into(),
            );
            None
        }
        Err(PathError::NoDetectorDistance) => {
            c.fail(
                &[base[0], base[1], Step::Index(raw.elements.len() - 1)],
                "the last element must be the `space` in front of the quadrant".into(),
            );
            None
        }
    }
}

fn build_piezo(raw: &RawPiezo, name: &'static str, c: &mut Checker) -> PerPlane<PiezoAxisSpec> {
    let k = |key| [Step::Key("plant"), Step::Key(name), Step::Key(key)];
    c.planes(&k("gain_rad_per_v"), raw.gain_rad_per_v, |c, p, v| {
        if c.finite(p, v) && v == 0.0 {
            c.fail(p, "a piezo gain of zero moves nothing".into());
        }
    });
    for (key, v) in [
        ("v_min", raw.v_min),
        ("v_max", raw.v_max),
        ("v_zero", raw.v_zero),
    ] {
        c.finite(&k(key), v);
    }
    if !(raw.v_min < raw.v_zero && raw.v_zero < raw.v_max) {
        c.fail(
            &k("v_zero"),
            format!(
                "the zero-tilt voltage must lie strictly between the rails v_min = {} V and v_max = {} V, found {} V",
                raw.v_min, raw.v_max, raw.v_zero
            ),
        );
    }
    c.positive(
        &k("resonance_hz"),
        raw.resonance_hz,
        "the resonance frequency",
    );
    c.positive(&k("damping"), raw.damping, "the damping ratio");
    c.non_negative(
        &k("hysteresis_v"),
        raw.hysteresis_v,
        "the hysteresis half width",
    );
    c.unit_interval(&k("hysteresis_weight"), raw.hysteresis_weight);
    c.non_negative(
        &k("creep_fraction"),
        raw.creep_fraction,
        "the creep fraction",
    );
    c.positive(
        &k("creep_time_s"),
        raw.creep_time_s,
        "the creep time constant",
    );
    PerPlane::from_fn(|p| PiezoAxisSpec {
        gain_rad_per_v: *PerPlane::<f64>::from(raw.gain_rad_per_v).get(p),
        v_min: raw.v_min,
        v_max: raw.v_max,
        v_zero: raw.v_zero,
        resonance_hz: raw.resonance_hz,
        damping: raw.damping,
        hysteresis_v: raw.hysteresis_v,
        hysteresis_weight: raw.hysteresis_weight,
        creep_fraction: raw.creep_fraction,
        creep_time_s: raw.creep_time_s,
    })
}

fn check_jitter(spec: &DofJitterSpec, dof: &'static str, rate_hz: f64, c: &mut Checker) {
    let k = |key| {
        vec![
            Step::Key("plant"),
            Step::Key("jitter"),
            Step::Key(dof),
            Step::Key(key),
        ]
    };
    for (key, v) in [
        ("drift_asd", spec.drift_asd),
        ("air_asd", spec.air_asd),
        ("floor_asd", spec.floor_asd),
    ] {
        c.non_negative(&k(key), v, "a noise level");
    }
    for (key, v) in [
        ("drift_ref_hz", spec.drift_ref_hz),
        ("drift_corner_hz", spec.drift_corner_hz),
        ("air_corner_hz", spec.air_corner_hz),
    ] {
        c.positive(&k(key), v, "a frequency");
    }
    if let Some(f) = spec.drift_rolloff_hz {
        c.positive(&k("drift_rolloff_hz"), f, "a frequency");
    }
    for (i, r) in spec.resonances.iter().enumerate() {
        let at = |key| {
            let mut p = k("resonances");
            p.push(Step::Index(i));
            p.push(Step::Key(key));
            p
        };
        c.positive(&at("f_hz"), r.f_hz, "a resonance frequency");
        if r.f_hz >= 0.5 * rate_hz {
            c.fail(
                &at("f_hz"),
                format!(
                    "a resonance at {} Hz cannot be represented at {rate_hz} Hz sampling (Nyquist {} Hz)",
                    r.f_hz,
                    0.5 * rate_hz
                ),
            );
        }
        c.positive(&at("q"), r.q, "a quality factor");
        c.non_negative(&at("peak_asd"), r.peak_asd, "a noise level");
    }
}

fn check_front_end(fe: &FrontEnd, name: &'static str, c: &mut Checker) {
    let k = |key| [Step::Key("plant"), Step::Key(name), Step::Key(key)];
    c.non_negative(&k("power_w"), fe.power_w, "the optical power");
    c.positive(
        &k("responsivity_a_per_w"),
        fe.responsivity_a_per_w,
        "the responsivity",
    );
    c.positive(
        &k("transimpedance_v_per_a"),
        fe.transimpedance_v_per_a,
        "the transimpedance",
    );
    c.non_negative(
        &k("electronic_noise_v_per_rthz"),
        fe.electronic_noise_v_per_rthz,
        "the electronic noise",
    );
}

fn build_plant(raw: &RawPlant, c: &mut Checker) -> PlantConfig {
    let p = Step::Key("plant");
    let k = Step::Key;
    c.positive(&[p, k("rate_hz")], raw.rate_hz, "the sample rate");
    let a = &raw.actuators;
    let ak = |key| [p, k("actuators"), k(key)];
    c.non_negative(
        &ak("pzt_separation_m"),
        a.pzt_separation_m,
        "the mirror separation",
    );
    c.non_negative(
        &ak("pzt2_to_reference_m"),
        a.pzt2_to_reference_m,
        "the distance",
    );
    c.positive(
        &ak("deflection_per_tilt"),
        a.deflection_per_tilt,
        "the deflection factor",
    );
    let pzt1 = build_piezo(&raw.pzt1, "pzt1", c);
    let pzt2 = build_piezo(&raw.pzt2, "pzt2", c);
    let j = &raw.jitter;
    for (spec, dof) in [
        (&j.x, "x"),
        (&j.y, "y"),
        (&j.theta_y, "theta_y"),
        (&j.theta_x, "theta_x"),
    ] {
        check_jitter(spec, dof, raw.rate_hz, c);
    }
    check_front_end(&raw.qpd_front_end, "qpd_front_end", c);
    check_front_end(&raw.psd_front_end, "psd_front_end", c);
    if !(8..=31).contains(&raw.adc.bits) {
        c.fail(
            &[p, k("adc"), k("bits")],
            format!(
                "ADC resolution must be 8 to 31 bits, found {}",
                raw.adc.bits
            ),
        );
    }
    c.positive(
        &[p, k("adc"), k("full_scale_v")],
        raw.adc.full_scale_v,
        "the ADC full scale",
    );
    c.positive(
        &[p, k("psd"), k("lens_focal_length_m")],
        raw.psd.lens_focal_length_m,
        "the PSD lens focal length",
    );
    c.positive(
        &[p, k("psd"), k("half_length_m")],
        raw.psd.half_length_m,
        "the PSD half length",
    );
    let fifo = raw.boards.tx_fifo_frames;
    if !(1..=BoardsSpec::MAX_TX_FIFO_FRAMES).contains(&fifo) {
        c.fail(
            &[p, k("boards"), k("tx_fifo_frames")],
            format!(
                "the boards' transmit FIFO must hold 1 to {} frames, found {fifo}",
                BoardsSpec::MAX_TX_FIFO_FRAMES
            ),
        );
    }
    let s = &raw.stage;
    let sk = |key| [p, k("stage"), k(key)];
    c.positive(&sk("pulses_per_m"), s.pulses_per_m, "the pulses per metre");
    c.positive(&sk("speed_m_per_s"), s.speed_m_per_s, "the stage speed");
    if c.finite(&sk("travel_min_m"), s.travel_min_m)
        && c.finite(&sk("travel_max_m"), s.travel_max_m)
        && !(s.travel_min_m <= 0.0 && 0.0 <= s.travel_max_m && s.travel_min_m < s.travel_max_m)
    {
        c.fail(
            &sk("travel_max_m"),
            "the travel must contain the origin: travel_min_m ≤ 0 ≤ travel_max_m, min < max".into(),
        );
    }
    PlantConfig {
        rate_hz: raw.rate_hz,
        actuators: Actuators {
            pzt_separation_m: a.pzt_separation_m,
            pzt2_to_reference_m: a.pzt2_to_reference_m,
            deflection_per_tilt: a.deflection_per_tilt,
        },
        pzt1,
        pzt2,
        jitter: JitterSpecs {
            x: j.x.clone(),
            y: j.y.clone(),
            theta_y: j.theta_y.clone(),
            theta_x: j.theta_x.clone(),
        },
        qpd_front_end: raw.qpd_front_end,
        psd_front_end: raw.psd_front_end,
        adc: raw.adc,
        boards: raw.boards,
        psd: raw.psd,
        stage: StageSpec {
            pulses_per_m: s.pulses_per_m,
            travel_pulses: (
                (s.travel_min_m * s.pulses_per_m).round() as i64,
                (s.travel_max_m * s.pulses_per_m).round() as i64,
            ),
            speed_pulses_per_s: s.speed_m_per_s * s.pulses_per_m,
        },
    }
}

impl Bench {
    /// The paper's bench (`fixtures/benches/virgo-lab.toml`, embedded).
    pub fn virgo_lab() -> Bench {
        Bench::parse(VIRGO_LAB_TOML, "<embedded virgo-lab.toml>")
            .expect("the embedded virgo-lab bench is valid (checked by tests)")
    }

    /// Read and validate a bench file.
    pub fn load(path: &Path) -> Result<Bench, BenchError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| BenchError {
            file: file.clone(),
            line: 0,
            column: 0,
            key: None,
            message: format!("cannot read the bench file: {e}"),
        })?;
        Bench::parse(&text, &file)
    }

    /// Parse and validate bench text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Bench, BenchError> {
        let raw: RawBench = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map_or((0, 0), |s| line_column(text, s.start));
            BenchError {
                file: file.to_string(),
                line,
                column,
                key: None,
                message: e.message().trim().to_string(),
            }
        })?;
        let mut c = Checker { errors: Vec::new() };
        let k = Step::Key;

        c.positive(
            &[k("beam"), k("wavelength_m")],
            raw.beam.wavelength_m,
            "the wavelength",
        );
        c.planes(&[k("beam"), k("waist_m")], raw.beam.waist_m, |c, p, v| {
            c.positive(p, v, "a waist radius")
        });
        c.planes(
            &[k("beam"), k("reference_after_waist_m")],
            raw.beam.reference_after_waist_m,
            |c, p, v| {
                c.finite(p, v);
            },
        );

        c.positive(
            &[k("qpd"), k("half_size_m")],
            raw.qpd.half_size_m,
            "the half size `a`",
        );
        c.non_negative(
            &[k("qpd"), k("half_gap_m")],
            raw.qpd.half_gap_m,
            "the half gap `b`",
        );
        if raw.qpd.half_gap_m >= raw.qpd.half_size_m {
            c.fail(
                &[k("qpd"), k("half_gap_m")],
                format!(
                    "the half gap b = {} m leaves no active area: it must be below the half size a = {} m",
                    raw.qpd.half_gap_m, raw.qpd.half_size_m
                ),
            );
        }

        let nf = build_path(&raw.nf, "nf", &mut c);
        let ff = build_path(&raw.ff, "ff", &mut c);

        let r = &raw.requirements;
        let rk = |key| [k("requirements"), k(key)];
        c.positive(&rk("imc_gamma_h"), r.imc_gamma_h, "an IMC filtering factor");
        c.positive(&rk("imc_gamma_v"), r.imc_gamma_v, "an IMC filtering factor");
        let [[a, b], [cc, d]] = r.shaping_abcd;
        let shaping = RayMatrix::new(a, b, cc, d);
        if [a, b, cc, d].iter().all(|v| v.is_finite()) {
            if shaping.inverse().is_none() {
                c.fail(
                    &rk("shaping_abcd"),
                    "the shaping-optics matrix is singular (determinant 0)".into(),
                );
            }
        } else {
            c.fail(
                &rk("shaping_abcd"),
                "all four entries must be finite numbers".into(),
            );
        }
        c.positive(
            &rk("input_mirror_budget_m"),
            r.input_mirror_budget_m,
            "the input-mirror budget",
        );
        c.non_negative(
            &rk("pr_to_input_mirror_m"),
            r.pr_to_input_mirror_m,
            "the distance L",
        );
        c.non_negative(
            &rk("imc_mirror_distance_m"),
            r.imc_mirror_distance_m,
            "the distance d",
        );
        if c.finite(&rk("shift_share"), r.shift_share)
            && !(r.shift_share > 0.0 && r.shift_share < 1.0)
        {
            c.fail(
                &rk("shift_share"),
                format!(
                    "the share of the budget given to shift must lie strictly between 0 and 1, found {}",
                    r.shift_share
                ),
            );
        }

        if let Some(m) = &raw.measured {
            let mk = |key| [k("measured"), k(key)];
            let nonzero = |c: &mut Checker, p: &[Step], v: f64| {
                if c.finite(p, v) && v == 0.0 {
                    c.fail(p, "a measured gain of zero cannot be inverted".into());
                }
            };
            c.planes(&mk("s_nf_per_m"), m.s_nf_per_m, nonzero);
            c.planes(&mk("s_ff_per_rad"), m.s_ff_per_rad, nonzero);
            if let Some(w) = m.w_ff_m {
                c.planes(&mk("w_ff_m"), w, |c, p, v| {
                    c.positive(p, v, "a spot radius")
                });
            }
        }

        let plant = raw.plant.as_ref().map(|p| build_plant(p, &mut c));

        if let Some(first) = c.errors.first() {
            let (line, column) = locate(text, &first.path).map_or((0, 0), |o| line_column(text, o));
            let more = match c.errors.len() {
                1 => String::new(),
                n => format!(
                    " (and {} more problem{})",
                    n - 1,
                    if n > 2 { "s" } else { "" }
                ),
            };
            return Err(BenchError {
                file: file.to_string(),
                line,
                column,
                key: Some(dotted(&first.path)),
                message: format!("{}{more}", first.message),
            });
        }

        Ok(Bench {
            name: raw.name,
            description: raw.description,
            beam: InputBeam {
                wavelength_m: raw.beam.wavelength_m,
                waist_m: raw.beam.waist_m.into(),
                reference_after_waist_m: raw.beam.reference_after_waist_m.into(),
            },
            qpd: Qpd {
                half_size_m: raw.qpd.half_size_m,
                half_gap_m: raw.qpd.half_gap_m,
            },
            normalisation: match raw.qpd.normalisation {
                RawNormalisation::Sum => Normalisation::MeasuredSum,
                RawNormalisation::Power => Normalisation::IncidentPower,
            },
            nf: nf.expect("validated above"),
            ff: ff.expect("validated above"),
            requirements: Requirements {
                imc: ImcFilter {
                    gamma_h: r.imc_gamma_h,
                    gamma_v: r.imc_gamma_v,
                },
                shaping,
                lf: LfBudget {
                    input_mirror_budget_m: r.input_mirror_budget_m,
                    pr_to_input_mirror_m: r.pr_to_input_mirror_m,
                    imc_mirror_distance_m: r.imc_mirror_distance_m,
                    shift_share: r.shift_share,
                },
            },
            measured: raw.measured.map(|m| Measured {
                s_nf_per_m: m.s_nf_per_m.into(),
                s_ff_per_rad: m.s_ff_per_rad.into(),
                w_ff_m: m.w_ff_m.map(Into::into),
            }),
            plant,
        })
    }
}
