//! The physical and numerical parameters of a run, and their validation: every
//! impossible value is refused with a message that names the parameter, the value
//! and what would be accepted.
//!
//! It reads and prints nothing: a refusal is a typed error.

use serde::{Deserialize, Serialize};
use std::fmt;

/// What happens when the swimmer reaches a disc.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rule {
    /// The paper's rule: slide counter-clockwise along the wall, leave at a random angle.
    WallFollow,
    /// Magnetotransport: reflect in the normal.
    Specular,
}

impl Rule {
    pub fn name(self) -> &'static str {
        match self {
            Rule::WallFollow => "wall-follow",
            Rule::Specular => "specular",
        }
    }
    pub fn parse(s: &str) -> Result<Rule, ParamError> {
        match s {
            "wall-follow" => Ok(Rule::WallFollow),
            "specular" => Ok(Rule::Specular),
            other => Err(ParamError::new("rule", other, "use wall-follow or specular")),
        }
    }
}

/// The orbit radius: a positive number, or infinity (straight lines). In JSON it is
/// a number or the string "inf".
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Radius {
    Finite(f64),
    Infinite,
}

impl Radius {
    pub fn parse(s: &str) -> Result<Radius, ParamError> {
        match s.trim() {
            "inf" | "infinity" | "Inf" | "INF" => Ok(Radius::Infinite),
            t => t
                .parse::<f64>()
                .map_err(|_| ParamError::new("radius", s, "give a positive number or inf"))
                .map(Radius::from_f64),
        }
    }
    pub fn from_f64(r: f64) -> Radius {
        if r == f64::INFINITY { Radius::Infinite } else { Radius::Finite(r) }
    }
    pub fn value(self) -> f64 {
        match self {
            Radius::Finite(r) => r,
            Radius::Infinite => f64::INFINITY,
        }
    }
    /// `1/R`, zero for straight lines.
    pub fn curvature(self) -> f64 {
        match self {
            Radius::Finite(r) => 1.0 / r,
            Radius::Infinite => 0.0,
        }
    }
}

impl fmt::Display for Radius {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Radius::Finite(r) => write!(f, "{r}"),
            Radius::Infinite => write!(f, "inf"),
        }
    }
}

impl Serialize for Radius {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Radius::Finite(r) => s.serialize_f64(*r),
            Radius::Infinite => s.serialize_str("inf"),
        }
    }
}

/// A JSON/TOML value that is a number or a word ("inf", "infinite").
#[derive(Deserialize)]
#[serde(untagged)]
enum NumberOrWord {
    Number(f64),
    Word(String),
}

impl<'de> Deserialize<'de> for Radius {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Radius, D::Error> {
        match NumberOrWord::deserialize(d)? {
            NumberOrWord::Number(r) => Ok(Radius::from_f64(r)),
            NumberOrWord::Word(s) => Radius::parse(&s).map_err(serde::de::Error::custom),
        }
    }
}

/// Where the discs live.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Geometry {
    /// The infinite plane.
    Plane,
    /// A periodic square box of this side.
    Periodic { side: f64 },
}

impl Geometry {
    pub fn parse(s: &str) -> Result<Geometry, ParamError> {
        match s.trim() {
            "infinite" | "plane" => Ok(Geometry::Plane),
            t => t
                .parse::<f64>()
                .map(|side| Geometry::Periodic { side })
                .map_err(|_| ParamError::new("box", s, "give infinite or the side L of a periodic box")),
        }
    }
}

impl fmt::Display for Geometry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Geometry::Plane => write!(f, "infinite"),
            Geometry::Periodic { side } => write!(f, "{side}"),
        }
    }
}

impl Serialize for Geometry {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Geometry::Plane => s.serialize_str("infinite"),
            Geometry::Periodic { side } => s.serialize_f64(*side),
        }
    }
}

impl<'de> Deserialize<'de> for Geometry {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Geometry, D::Error> {
        match NumberOrWord::deserialize(d)? {
            NumberOrWord::Number(side) => Ok(Geometry::Periodic { side }),
            NumberOrWord::Word(s) => Geometry::parse(&s).map_err(serde::de::Error::custom),
        }
    }
}

/// Everything that defines one tracer's run, apart from its seeds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    pub rule: Rule,
    /// Reduced density n* (discs per unit area).
    pub density: f64,
    pub radius: Radius,
    /// Measured time T (after equilibration).
    pub time: f64,
    /// Time T0 run before measuring.
    pub equilibrate: f64,
    #[serde(rename = "box")]
    pub geometry: Geometry,
    /// Dmax as a fraction of pi/2.
    pub delta_max_frac: f64,
    /// Lags per decade of the MSD grid.
    pub lags_per_decade: u32,
    /// Bins per decade of the displacement histograms (0: none). A state written
    /// without the field (before histograms) has none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub hist_bins_per_decade: u32,
}

fn is_zero(n: &u32) -> bool {
    *n == 0
}

/// Densities above this are refused: the void is then a fraction exp(-pi n*) = 0.2 %
/// of the plane, in pockets far below the localisation transition at n*_c = 0.359, and
/// above it the start point search (at most 4 x 10^6 tries) could fail.
pub const MAX_DENSITY: f64 = 2.0;
/// Dmax as a fraction of pi/2 unless told otherwise.
pub const DEFAULT_DELTA_MAX_FRAC: f64 = 0.9;
/// The longest run (equilibration included).
pub const MAX_TIME: f64 = 1e15;
/// The smallest finite orbit radius.
pub const MIN_RADIUS: f64 = 1e-6;
/// The shortest lag of the MSD grid.
pub const SHORTEST_LAG: f64 = 0.01;

impl Params {
    /// The defaults of `meander simulate` around the given physics.
    pub fn new(rule: Rule, density: f64, radius: Radius, time: f64) -> Params {
        Params {
            rule,
            density,
            radius,
            time,
            equilibrate: 0.0,
            geometry: Geometry::Plane,
            delta_max_frac: DEFAULT_DELTA_MAX_FRAC,
            lags_per_decade: 10,
            hist_bins_per_decade: crate::histogram::DEFAULT_BINS_PER_DECADE,
        }
    }

    /// Dmax in radians.
    pub fn delta_max(&self) -> f64 {
        self.delta_max_frac * std::f64::consts::FRAC_PI_2
    }

    /// Checks every parameter; long on purpose: one flat list of field checks, in the struct's order.
    pub fn validate(&self) -> Result<(), ParamError> {
        let d = self.density;
        if !d.is_finite() || d < 0.0 {
            return Err(ParamError::number("density", d, "must be a number >= 0"));
        }
        if d > MAX_DENSITY {
            return Err(ParamError::number(
                "density",
                d,
                format!(
                    "must be at most {MAX_DENSITY}: the void is then 0.2 % of the plane, in pockets (it stops \
                     percolating at n*_c = 0.359, where every tracer is already localised)"
                ),
            ));
        }
        match self.radius {
            Radius::Finite(r) if !(r.is_finite() && r > 0.0) => {
                return Err(ParamError::number("radius", r, "must be a number > 0, or inf for straight lines"));
            }
            Radius::Finite(r) if r < MIN_RADIUS => {
                return Err(ParamError::number(
                    "radius",
                    r,
                    format!("must be at least {MIN_RADIUS:e} (a smaller orbit is below what positions resolve)"),
                ));
            }
            Radius::Finite(r) if r > 1e12 => {
                return Err(ParamError::number("radius", r, "must be at most 1e12; use inf for straight lines"));
            }
            _ => {}
        }
        if !(self.time.is_finite() && self.time >= SHORTEST_LAG) {
            return Err(ParamError::number(
                "time",
                self.time,
                format!("must be a number >= {SHORTEST_LAG} (the shortest lag)"),
            ));
        }
        if self.time > MAX_TIME {
            return Err(ParamError::number("time", self.time, format!("must be at most {MAX_TIME:e}")));
        }
        if !(self.equilibrate.is_finite() && self.equilibrate >= 0.0) {
            return Err(ParamError::number("equilibrate", self.equilibrate, "must be a number >= 0"));
        }
        if self.equilibrate + self.time > MAX_TIME {
            return Err(ParamError::number(
                "equilibrate",
                self.equilibrate,
                format!("equilibration plus measured time must be at most {MAX_TIME:e}"),
            ));
        }
        let f = self.delta_max_frac;
        if !(f.is_finite() && (0.0..1.0).contains(&f)) {
            return Err(ParamError::number(
                "delta-max-frac",
                f,
                "must be in [0, 1): Dmax = frac * pi/2 must stay below pi/2 so the swimmer leaves the wall",
            ));
        }
        if self.lags_per_decade == 0 || self.lags_per_decade > 1000 {
            return Err(ParamError::new("lags-per-decade", self.lags_per_decade, "must be between 1 and 1000"));
        }
        if self.hist_bins_per_decade > crate::histogram::MAX_BINS_PER_DECADE {
            return Err(ParamError::new(
                "hist-bins-per-decade",
                self.hist_bins_per_decade,
                format!("must be between 0 (no histograms) and {}", crate::histogram::MAX_BINS_PER_DECADE),
            ));
        }
        if let Geometry::Periodic { side } = self.geometry {
            let (orbit, what) = match self.radius {
                Radius::Finite(r) => (2.0 * r, "the orbit diameter 2R plus a disc diameter"),
                Radius::Infinite => (0.0, "a disc diameter"),
            };
            if side.is_infinite() {
                return Err(ParamError::number("box", side, "give `infinite` for the plane, or a side L"));
            }
            if !side.is_finite() || side <= orbit + 2.0 {
                return Err(ParamError::number(
                    "box",
                    side,
                    format!("the box side must exceed {what} ({})", orbit + 2.0),
                ));
            }
            if side > 1e9 {
                return Err(ParamError::number("box", side, "must be at most 1e9; use infinite for the plane"));
            }
        }
        Ok(())
    }
}

/// A refused parameter: which one, the value given, and what is accepted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("invalid {name} = {value}: {reason}")]
pub struct ParamError {
    pub name: &'static str,
    pub value: String,
    pub reason: String,
}

impl ParamError {
    pub fn new(name: &'static str, value: impl fmt::Display, reason: impl Into<String>) -> ParamError {
        ParamError { name, value: value.to_string(), reason: reason.into() }
    }

    /// A refused number, shown short: Rust prints floats in full decimal, so 1e300
    /// would take 300 digits and 4e-320 as many.
    fn number(name: &'static str, value: f64, reason: impl Into<String>) -> ParamError {
        let plain = value.to_string();
        let value = if plain.len() > 16 { format!("{value:e}") } else { plain };
        ParamError { name, value, reason: reason.into() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> Params {
        Params::new(Rule::WallFollow, 0.3, Radius::Finite(1.0), 100.0)
    }

    #[test]
    fn impossible_parameters_are_refused_with_the_parameter_named() {
        let cases: Vec<(Params, &str)> = vec![
            (Params { density: -0.1, ..base() }, "density"),
            (Params { density: f64::NAN, ..base() }, "density"),
            (Params { radius: Radius::Finite(0.0), ..base() }, "radius"),
            (Params { radius: Radius::Finite(-2.0), ..base() }, "radius"),
            (Params { time: 0.0, ..base() }, "time"),
            (Params { time: -5.0, ..base() }, "time"),
            (Params { delta_max_frac: 1.0, ..base() }, "delta-max-frac"),
            (Params { delta_max_frac: 1.2, ..base() }, "delta-max-frac"),
            (Params { radius: Radius::Finite(4e-320), ..base() }, "radius"),
            (Params { radius: Radius::Finite(1e13), ..base() }, "radius"),
            (Params { equilibrate: 1e300, ..base() }, "equilibrate"),
            (Params { equilibrate: 1e15, ..base() }, "equilibrate"),
            (Params { time: 2e15, ..base() }, "time"),
            (Params { geometry: Geometry::Periodic { side: 3.9 }, ..base() }, "box"),
            (Params { geometry: Geometry::Periodic { side: 10.0 }, radius: Radius::Finite(5.0), ..base() }, "box"),
            (Params { hist_bins_per_decade: 65, ..base() }, "hist-bins-per-decade"),
        ];
        for (p, name) in cases {
            let e = p.validate().expect_err("must be refused");
            assert_eq!(e.name, name, "{e}");
            // One short line, whatever the value.
            assert!(!e.to_string().is_empty() && e.to_string().len() < 200, "{e}");
        }
        assert!(base().validate().is_ok());
        assert!(Params { hist_bins_per_decade: 0, ..base() }.validate().is_ok());
        assert!(Params { hist_bins_per_decade: 64, ..base() }.validate().is_ok());
        assert!(
            Params { radius: Radius::Infinite, geometry: Geometry::Periodic { side: 5.0 }, ..base() }
                .validate()
                .is_ok()
        );
    }

    #[test]
    fn radius_and_box_round_trip_through_json() {
        let p = Params { radius: Radius::Infinite, geometry: Geometry::Periodic { side: 50.0 }, ..base() };
        let s = serde_json::to_string(&p).unwrap_or_default();
        assert!(s.contains("\"radius\":\"inf\"") && s.contains("\"box\":50.0"), "{s}");
        let back: Params = serde_json::from_str(&s).unwrap_or(base());
        assert_eq!(back, p);
    }
}
