//! PLACEHOLDER (replaced by the requirements branch): requirement curves.
#![allow(missing_docs)]
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dof {
    X,
    Y,
    ThetaY,
    ThetaX,
}
impl Dof {
    pub fn name(self) -> &'static str {
        match self {
            Dof::X => "x",
            Dof::Y => "y",
            Dof::ThetaY => "theta_y",
            Dof::ThetaX => "theta_x",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RequirementCurve {
    pub dof: Dof,
    pub points: Vec<(f64, f64)>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct CurveError(pub String);

impl RequirementCurve {
    pub fn parse(text: &str, file: &str) -> Result<RequirementCurve, CurveError> {
        let mut dof = None;
        let mut points = Vec::new();
        for l in text.lines() {
            if let Some(d) = l.strip_prefix("# dof: ") {
                dof = Some(match d.trim() {
                    "x" => Dof::X,
                    "y" => Dof::Y,
                    "theta_y" => Dof::ThetaY,
                    _ => Dof::ThetaX,
                });
                continue;
            }
            if l.starts_with('#') || l.starts_with("frequency") || l.trim().is_empty() {
                continue;
            }
            let mut it = l.split(',');
            let f: f64 = it
                .next()
                .unwrap()
                .trim()
                .parse()
                .map_err(|_| CurveError(file.into()))?;
            let v: f64 = it
                .next()
                .unwrap()
                .trim()
                .parse()
                .map_err(|_| CurveError(file.into()))?;
            points.push((f, v));
        }
        Ok(RequirementCurve {
            dof: dof.ok_or_else(|| CurveError(file.into()))?,
            points,
        })
    }
    pub fn load(path: &Path) -> Result<RequirementCurve, CurveError> {
        let t = std::fs::read_to_string(path).map_err(|e| CurveError(e.to_string()))?;
        Self::parse(&t, &path.display().to_string())
    }
    pub fn ratio_worst(&self, freqs: &[f64], asd: &[f64]) -> Option<(f64, f64)> {
        let (lo, hi) = (self.points[0].0, self.points[self.points.len() - 1].0);
        let mut best: Option<(f64, f64)> = None;
        for (&f, &a) in freqs.iter().zip(asd) {
            if f < lo || f > hi {
                continue;
            }
            let i = self.points.iter().position(|p| p.0 >= f).unwrap().max(1);
            let (f0, v0) = self.points[i - 1];
            let (f1, v1) = self.points[i];
            let v =
                (v0.ln() + (v1.ln() - v0.ln()) * (f.ln() - f0.ln()) / (f1.ln() - f0.ln())).exp();
            let r = a / v;
            if best.is_none_or(|b| r > b.0) {
                best = Some((r, f));
            }
        }
        best
    }
}
