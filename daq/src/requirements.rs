//! Requirement curves as data: the jitter a degree of freedom may have, per frequency.
//!
//! A curve is a small CSV file with a metadata header (`fixtures/requirements/` ships the
//! interferometer-input stand-ins and the IMC-input curves derived from them):
//!
//! ```text
//! # bpc requirement curve
//! # dof: x
//! # quantity: ASD
//! # unit: m/√Hz
//! # plane: imc-input
//! # source: where the numbers come from
//! frequency_hz,value
//! 10,1.2e-11
//! 20,3.1e-11
//! ```
//!
//! - `dof` is one of `x`, `y` (shifts, m), `theta_y`, `theta_x` (tilts, rad), the servo's DOF
//!   names; `quantity` is `ASD` (an amplitude spectral density) or `RMS`; `unit` must be the SI
//!   unit of that DOF and quantity (`m/√Hz` — also accepted as `m/sqrt(Hz)` — `rad/√Hz`, `m`,
//!   `rad`); `plane` is where the curve applies (`imc-input` or `itf-input`); `source` is free
//!   text and may not be empty. Every key appears exactly once, in any order, each on a
//!   `# key: value` line after the first line `# bpc requirement curve`.
//! - Then the column header `frequency_hz,value` and at least two rows. Frequencies and values
//!   must be finite and positive (the curve is interpolated in log-log) and the frequencies
//!   strictly increasing. Blank lines are ignored.
//!
//! Between its points a curve is a power law ([`RequirementCurve::value_at`] interpolates
//! linearly in `ln f`, `ln value`); outside its frequency range it says nothing, and asking is
//! an error ([`OutOfRange`]) rather than an extrapolation. [`RequirementCurve::ratio_worst`]
//! compares a measured spectrum with the curve: the largest measured/allowed ratio over the
//! frequencies the curve covers (below 1 passes).
//!
//! A file that cannot be used is reported as `file:line:column: what is wrong`
//! ([`CurveError`]); lines and columns are 1-based, columns count characters.

use std::fmt;
use std::path::Path;

/// The degree of freedom a curve constrains, in the servo's order (`x`, `y`, `theta_y`, `theta_x`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dof {
    /// Horizontal shift, m.
    X,
    /// Vertical shift, m.
    Y,
    /// Yaw tilt (rotation about the vertical axis, moves the beam horizontally), rad.
    ThetaY,
    /// Pitch tilt (rotation about the horizontal axis, moves the beam vertically), rad.
    ThetaX,
}

/// A DOF is written by its file name (`"x"`, `"theta_y"`, ...).
impl serde::Serialize for Dof {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Dof {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Dof, D::Error> {
        let name = <std::borrow::Cow<'de, str>>::deserialize(d)?;
        Dof::from_name(&name).ok_or_else(|| {
            serde::de::Error::custom(format!(
                "unknown DOF `{name}`: want x, y, theta_y or theta_x"
            ))
        })
    }
}

impl Dof {
    /// The four DOFs in the servo's order.
    pub const ALL: [Dof; 4] = [Dof::X, Dof::Y, Dof::ThetaY, Dof::ThetaX];

    /// The name used in files (`x`, `y`, `theta_y`, `theta_x`).
    pub fn name(self) -> &'static str {
        match self {
            Dof::X => "x",
            Dof::Y => "y",
            Dof::ThetaY => "theta_y",
            Dof::ThetaX => "theta_x",
        }
    }

    /// The DOF of a file name, if it is one.
    pub fn from_name(name: &str) -> Option<Dof> {
        Dof::ALL.into_iter().find(|d| d.name() == name)
    }

    /// Whether this is a tilt (rad) rather than a shift (m).
    pub fn is_tilt(self) -> bool {
        matches!(self, Dof::ThetaY | Dof::ThetaX)
    }

    /// Position in the servo's order (0 for `x` … 3 for `theta_x`).
    pub fn index(self) -> usize {
        match self {
            Dof::X => 0,
            Dof::Y => 1,
            Dof::ThetaY => 2,
            Dof::ThetaX => 3,
        }
    }
}

impl fmt::Display for Dof {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What the values of a curve are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Quantity {
    /// Amplitude spectral density (per √Hz).
    Asd,
    /// Root mean square (the DOF's own unit).
    Rms,
}

impl Quantity {
    /// The name used in files (`ASD`, `RMS`).
    pub fn name(self) -> &'static str {
        match self {
            Quantity::Asd => "ASD",
            Quantity::Rms => "RMS",
        }
    }
}

impl fmt::Display for Quantity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The SI unit of a curve's values; fixed by its DOF and quantity ([`Unit::of`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Unit {
    /// m/√Hz: a shift ASD.
    MetrePerRootHz,
    /// rad/√Hz: a tilt ASD.
    RadianPerRootHz,
    /// m: a shift RMS.
    Metre,
    /// rad: a tilt RMS.
    Radian,
}

impl Unit {
    /// The unit a curve of this DOF and quantity must have.
    pub fn of(dof: Dof, quantity: Quantity) -> Unit {
        match (dof.is_tilt(), quantity) {
            (false, Quantity::Asd) => Unit::MetrePerRootHz,
            (true, Quantity::Asd) => Unit::RadianPerRootHz,
            (false, Quantity::Rms) => Unit::Metre,
            (true, Quantity::Rms) => Unit::Radian,
        }
    }

    /// The spelling written to files (`m/√Hz`, `rad/√Hz`, `m`, `rad`).
    pub fn symbol(self) -> &'static str {
        match self {
            Unit::MetrePerRootHz => "m/√Hz",
            Unit::RadianPerRootHz => "rad/√Hz",
            Unit::Metre => "m",
            Unit::Radian => "rad",
        }
    }

    /// A unit as files spell it: the symbol, or `m/sqrt(Hz)`, `rad/sqrt(Hz)`.
    pub fn parse(text: &str) -> Option<Unit> {
        match text {
            "m/√Hz" | "m/sqrt(Hz)" => Some(Unit::MetrePerRootHz),
            "rad/√Hz" | "rad/sqrt(Hz)" => Some(Unit::RadianPerRootHz),
            "m" => Some(Unit::Metre),
            "rad" => Some(Unit::Radian),
            _ => None,
        }
    }
}

impl fmt::Display for Unit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.symbol())
    }
}

/// Where along the beam a curve applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Plane {
    /// The input of the input mode cleaner, where the BPC senses and steers the beam.
    ImcInput,
    /// The interferometer input (the power-recycling mirror), after the IMC and shaping optics.
    ItfInput,
}

impl Plane {
    /// The name used in files (`imc-input`, `itf-input`).
    pub fn name(self) -> &'static str {
        match self {
            Plane::ImcInput => "imc-input",
            Plane::ItfInput => "itf-input",
        }
    }
}

impl fmt::Display for Plane {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A curve file (or curve) that cannot be used: where, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct CurveError {
    /// File name as given.
    pub file: String,
    /// 1-based line, 0 when the problem is not on one line (unreadable file, a built curve).
    pub line: usize,
    /// 1-based column in characters, 0 when unknown.
    pub column: usize,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for CurveError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if self.line > 0 {
            write!(f, ":{}:{}", self.line, self.column)?;
        }
        write!(f, ": {}", self.message)
    }
}

/// A frequency outside the range a curve covers (or not a number).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "{frequency_hz} Hz is outside the requirement curve's range {low_hz} Hz … {high_hz} Hz ({file}); \
     a curve is not extrapolated"
)]
pub struct OutOfRange {
    /// The frequency asked for, Hz.
    pub frequency_hz: f64,
    /// The curve's lowest frequency, Hz.
    pub low_hz: f64,
    /// The curve's highest frequency, Hz.
    pub high_hz: f64,
    /// The curve's file.
    pub file: String,
}

/// A validated requirement curve: at least two points, frequencies and values finite and
/// positive, frequencies strictly increasing, unit matching DOF and quantity.
#[derive(Debug, Clone, PartialEq)]
pub struct RequirementCurve {
    dof: Dof,
    quantity: Quantity,
    unit: Unit,
    plane: Plane,
    source: String,
    points: Vec<(f64, f64)>,
    file: String,
}

/// The first line of every curve file.
pub const MAGIC: &str = "# bpc requirement curve";
/// The column header line.
pub const COLUMNS: &str = "frequency_hz,value";
const KEYS: [&str; 5] = ["dof", "quantity", "unit", "plane", "source"];

fn err(file: &str, line: usize, column: usize, message: impl Into<String>) -> CurveError {
    CurveError {
        file: file.to_string(),
        line,
        column,
        message: message.into(),
    }
}

/// A value in short form for messages: `1e-12` rather than `0.000000000001`.
fn short(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Checks of a point list shared by [`RequirementCurve::new`] and the parser: `Err` carries the
/// index of the offending point (the point count for too few points), which of its two numbers
/// (0 frequency, 1 value) and the message.
fn check_points(points: &[(f64, f64)]) -> Result<(), (usize, usize, String)> {
    for (i, &(f, v)) in points.iter().enumerate() {
        if !f.is_finite() || f <= 0.0 {
            return Err((
                i,
                0,
                format!(
                    "a frequency must be finite and positive (the curve is interpolated in \
                     log-log), found {f}"
                ),
            ));
        }
        if !v.is_finite() || v <= 0.0 {
            return Err((
                i,
                1,
                format!(
                    "a value must be finite and positive (the curve is interpolated in \
                     log-log), found {}",
                    short(v)
                ),
            ));
        }
        if i > 0 && f <= points[i - 1].0 {
            return Err((
                i,
                0,
                format!(
                    "frequencies must be strictly increasing: {f} Hz follows {} Hz",
                    points[i - 1].0
                ),
            ));
        }
    }
    if points.len() < 2 {
        return Err((
            points.len(),
            0,
            format!("a curve needs at least 2 points, found {}", points.len()),
        ));
    }
    Ok(())
}

/// 1-based character column of `part`, a subslice of `line`.
fn column_of(line: &str, part: &str) -> usize {
    let offset = part.as_ptr() as usize - line.as_ptr() as usize;
    line[..offset].chars().count() + 1
}

impl RequirementCurve {
    /// A curve from its parts (the unit follows from `dof` and `quantity`); `file` names it in
    /// errors and is not written by [`RequirementCurve::to_csv`].
    pub fn new(
        dof: Dof,
        quantity: Quantity,
        plane: Plane,
        source: &str,
        points: Vec<(f64, f64)>,
        file: &str,
    ) -> Result<RequirementCurve, CurveError> {
        if source.trim().is_empty() || source.contains(['\n', '\r']) {
            return Err(err(
                file,
                0,
                0,
                "the source must be one non-empty line saying where the numbers come from",
            ));
        }
        if let Err((i, _, message)) = check_points(&points) {
            let message = if i < points.len() {
                format!("point {}: {message}", i + 1)
            } else {
                message
            };
            return Err(err(file, 0, 0, message));
        }
        Ok(RequirementCurve {
            dof,
            quantity,
            unit: Unit::of(dof, quantity),
            plane,
            source: source.trim().to_string(),
            points,
            file: file.to_string(),
        })
    }

    /// Read and parse a curve file.
    pub fn load(path: &Path) -> Result<RequirementCurve, CurveError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| {
            err(
                &file,
                0,
                0,
                format!("cannot read the requirement curve: {e}"),
            )
        })?;
        RequirementCurve::parse(&text, &file)
    }

    /// Parse curve text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<RequirementCurve, CurveError> {
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let mut lines = text
            .split('\n')
            .map(|l| l.strip_suffix('\r').unwrap_or(l))
            .enumerate()
            .map(|(i, l)| (i + 1, l));

        match lines.next() {
            Some((_, l)) if l.trim_end() == MAGIC => {}
            _ => {
                return Err(err(
                    file,
                    1,
                    1,
                    format!("expected the first line `{MAGIC}` (is this a requirement curve?)"),
                ));
            }
        }

        // Header: `# key: value` lines up to the column header.
        // Per key: (line, column of the value, value).
        let mut header: [Option<(usize, usize, &str)>; 5] = [None; 5];
        let mut columns_line = None;
        let mut last_line = 1;
        for (n, line) in lines.by_ref() {
            last_line = n;
            if line.trim().is_empty() {
                continue;
            }
            let Some(rest) = line.strip_prefix('#') else {
                if line.trim() == COLUMNS {
                    columns_line = Some(n);
                    break;
                }
                return Err(err(
                    file,
                    n,
                    1,
                    format!(
                        "expected a `# key: value` header line or the column header `{COLUMNS}`, \
                         found `{}`",
                        line.trim()
                    ),
                ));
            };
            let Some((key, value)) = rest.split_once(':') else {
                return Err(err(
                    file,
                    n,
                    1,
                    "a header line is `# key: value` (keys: dof, quantity, unit, plane, source)",
                ));
            };
            let key = key.trim();
            let key_column = column_of(line, key);
            let Some(slot) = KEYS.iter().position(|k| *k == key) else {
                return Err(err(
                    file,
                    n,
                    key_column,
                    format!(
                        "unknown header key `{key}` (keys: dof, quantity, unit, plane, source)"
                    ),
                ));
            };
            if let Some((first, _, _)) = header[slot] {
                return Err(err(
                    file,
                    n,
                    key_column,
                    format!("header key `{key}` given twice (first on line {first})"),
                ));
            }
            let value = value.trim();
            let value_column = if value.is_empty() {
                line.chars().count() + 1
            } else {
                column_of(line, value)
            };
            header[slot] = Some((n, value_column, value));
        }
        let Some(columns_line) = columns_line else {
            return Err(err(
                file,
                last_line,
                1,
                format!("the file ends before the column header `{COLUMNS}`"),
            ));
        };
        for (slot, key) in KEYS.iter().enumerate() {
            if header[slot].is_none() {
                return Err(err(
                    file,
                    columns_line,
                    1,
                    format!(
                        "missing header key `{key}` before the columns (the header needs dof, \
                         quantity, unit, plane, source)"
                    ),
                ));
            }
        }
        let [dof_h, quantity_h, unit_h, plane_h, source_h] = header.map(|h| h.expect("checked"));

        let dof = Dof::from_name(dof_h.2).ok_or_else(|| {
            err(
                file,
                dof_h.0,
                dof_h.1,
                format!("unknown dof `{}` (one of x, y, theta_y, theta_x)", dof_h.2),
            )
        })?;
        let quantity = match quantity_h.2 {
            "ASD" => Quantity::Asd,
            "RMS" => Quantity::Rms,
            other => {
                return Err(err(
                    file,
                    quantity_h.0,
                    quantity_h.1,
                    format!("unknown quantity `{other}` (ASD or RMS)"),
                ));
            }
        };
        let plane = match plane_h.2 {
            "imc-input" => Plane::ImcInput,
            "itf-input" => Plane::ItfInput,
            other => {
                return Err(err(
                    file,
                    plane_h.0,
                    plane_h.1,
                    format!("unknown plane `{other}` (imc-input or itf-input)"),
                ));
            }
        };
        let expected = Unit::of(dof, quantity);
        if Unit::parse(unit_h.2) != Some(expected) {
            return Err(err(
                file,
                unit_h.0,
                unit_h.1,
                format!(
                    "unit `{}` does not fit dof {dof} and quantity {quantity} (expected {expected})",
                    unit_h.2
                ),
            ));
        }
        if source_h.2.is_empty() {
            return Err(err(
                file,
                source_h.0,
                source_h.1,
                "the source is empty: say where the numbers come from",
            ));
        }

        // Rows: (line, column of frequency, column of value) per point for error positions.
        let mut points = Vec::new();
        let mut at = Vec::new();
        let mut end_line = columns_line;
        for (n, line) in lines {
            if line.trim().is_empty() {
                continue;
            }
            end_line = n;
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != 2 {
                return Err(err(
                    file,
                    n,
                    1,
                    format!("expected 2 columns ({COLUMNS}), found {}", fields.len()),
                ));
            }
            let mut pair = [0.0; 2];
            let mut cols = [0; 2];
            for (k, field) in fields.iter().enumerate() {
                let t = field.trim();
                cols[k] = if t.is_empty() {
                    column_of(line, field)
                } else {
                    column_of(line, t)
                };
                pair[k] = t.parse::<f64>().map_err(|_| {
                    let what = if k == 0 { "frequency" } else { "value" };
                    err(
                        file,
                        n,
                        cols[k],
                        format!("the {what} `{t}` is not a number"),
                    )
                })?;
            }
            points.push((pair[0], pair[1]));
            at.push((n, cols));
        }
        if let Err((i, k, message)) = check_points(&points) {
            let (line, column) = match at.get(i) {
                Some(&(n, cols)) => (n, cols[k]),
                None => (end_line, 1),
            };
            return Err(err(file, line, column, message));
        }
        Ok(RequirementCurve {
            dof,
            quantity,
            unit: expected,
            plane,
            source: source_h.2.to_string(),
            points,
            file: file.to_string(),
        })
    }

    /// The file text: header and rows, numbers in their shortest exact form, so that
    /// [`RequirementCurve::parse`] gives this curve back.
    pub fn to_csv(&self) -> String {
        let mut out = format!(
            "{MAGIC}\n# dof: {}\n# quantity: {}\n# unit: {}\n# plane: {}\n# source: {}\n{COLUMNS}\n",
            self.dof, self.quantity, self.unit, self.plane, self.source
        );
        for &(f, v) in &self.points {
            out.push_str(&format!("{f},{v:e}\n"));
        }
        out
    }

    /// Write [`RequirementCurve::to_csv`] to `path`.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        std::fs::write(path, self.to_csv())
    }

    /// The allowed value at `f_hz`: a node's value exactly, log-log interpolation between
    /// nodes; an error outside [`RequirementCurve::frequency_range`].
    pub fn value_at(&self, f_hz: f64) -> Result<f64, OutOfRange> {
        let (low_hz, high_hz) = self.frequency_range();
        if !(f_hz >= low_hz && f_hz <= high_hz) {
            return Err(OutOfRange {
                frequency_hz: f_hz,
                low_hz,
                high_hz,
                file: self.file.clone(),
            });
        }
        // First node with frequency >= f_hz; exists because f_hz <= high_hz.
        let i = self.points.partition_point(|&(f, _)| f < f_hz);
        let (f1, v1) = self.points[i];
        if f1 == f_hz {
            return Ok(v1);
        }
        let (f0, v0) = self.points[i - 1];
        let t = (f_hz / f0).ln() / (f1 / f0).ln();
        Ok(v0 * (v1 / v0).powf(t))
    }

    /// The lowest and highest frequency of the curve, Hz.
    pub fn frequency_range(&self) -> (f64, f64) {
        (self.points[0].0, self.points[self.points.len() - 1].0)
    }

    /// The worst measured/allowed ratio of a spectrum and the frequency where it occurs:
    /// `max asd[i] / value_at(freqs[i])` over the `freqs` inside the curve's range (others, and
    /// non-finite measurements, are skipped; the first of equal ratios wins). `None` when no
    /// frequency falls inside. The spectrum must be the curve's quantity in its unit.
    ///
    /// # Panics
    /// If `freqs` and `asd` differ in length.
    pub fn ratio_worst(&self, freqs: &[f64], asd: &[f64]) -> Option<(f64, f64)> {
        assert_eq!(
            freqs.len(),
            asd.len(),
            "ratio_worst: {} frequencies but {} values",
            freqs.len(),
            asd.len()
        );
        let mut worst: Option<(f64, f64)> = None;
        for (&f, &a) in freqs.iter().zip(asd) {
            let Ok(allowed) = self.value_at(f) else {
                continue;
            };
            if !a.is_finite() {
                continue;
            }
            let ratio = a / allowed;
            if worst.is_none_or(|(r, _)| ratio > r) {
                worst = Some((ratio, f));
            }
        }
        worst
    }

    /// The constrained DOF.
    pub fn dof(&self) -> Dof {
        self.dof
    }

    /// ASD or RMS.
    pub fn quantity(&self) -> Quantity {
        self.quantity
    }

    /// The unit of the values (fixed by DOF and quantity).
    pub fn unit(&self) -> Unit {
        self.unit
    }

    /// Where the curve applies.
    pub fn plane(&self) -> Plane {
        self.plane
    }

    /// Where the numbers come from (one line of free text).
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The points, `(frequency_hz, value)` in the curve's unit, frequencies strictly increasing.
    pub fn points(&self) -> &[(f64, f64)] {
        &self.points
    }

    /// The file the curve was read from, as given (or the name it was built with).
    pub fn file(&self) -> &str {
        &self.file
    }
}
