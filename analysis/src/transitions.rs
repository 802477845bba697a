//! Transition densities located from a grid's own points, without the formulas that
//! predict them: where a quantity measured on one side vanishes as a power law,
//! `v = A |n - n0|^p`.
//!
//! - The meandering density n*_m(R): from above, the diffusivity `D ~ eps^mu`; from
//!   below, the inverse square localisation length `1/l^2 ~ (-eps)^(2 nu - beta)`
//!   (the paper's Fig. 7 rectification, `l^(-2/(2nu-beta))` linear in n).
//! - The localisation density n*_c: from above, `1/l^2` of the pockets (same static
//!   exponent); from below, `D`, with its exponent fitted (the paper gives none).
//!
//! It must not use n*_c or n*_m(R): which points lie on which side is decided from the
//! points' states alone ([`split_sides`]), and the known values are only compared with
//! by the caller.
//!
//! # The fit ([`fit_vanishing`])
//! 1. The points of a side are taken nearest the transition first (from above:
//!    increasing density; from below: decreasing).
//! 2. A point is left out, with its reason, when its value is not positive or is
//!    within `min_significance` errors of 0 ("too close to the transition to tell":
//!    a power of a value consistent with 0 is not a measurement), and every point
//!    beyond the first significant decrease of `v` away from the transition (past a
//!    maximum of D, say, the critical form no longer holds).
//! 3. The fit starts with the `min_points` nearest usable points and takes the next
//!    one while the fit with it stays acceptable (chi-square p-value at least
//!    `p_accept`); the first point that spoils it and all beyond are left out.
//! 4. A fixed exponent `p` is fitted by rectification: `v^(1/p)` is a straight line in
//!    n, weighted by the propagated errors, whose zero is `n0`. A free exponent is
//!    fitted in logarithms, `ln v = ln A + p ln|n - n0|`, by profiling `n0` (a scan,
//!    then golden section) with the linear fit of `(ln A, p)` at each `n0`.
//! 5. Errors are the fit covariance's (delta method for the zero of the line; the
//!    inverse Gauss-Newton matrix of the three parameters for a free exponent), times
//!    the Birge ratio when it exceeds 1.
//!
//! # The states' cross-check
//! A side's density must lie where the points' states allow the transition: not
//! more than 3 of its errors below the highest point of the side below it (orbiting
//! for n*_m, diffusive for n*_c), nor above the lowest point of the side above, and
//! inside the grid (an extrapolation beyond every point is one no state can check).
//! A fit that fails is refused with the reason and its numbers. The two ends are
//! the `bracket` reported.
//!
//! Two sides (or several radii, for n*_c) are combined by [`stats::weighted_mean`],
//! whose chi-square and p-value are the consistency check.

use crate::stats::{self, WeightedMean};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The value at one density of a quantity that vanishes at the transition.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub density: f64,
    pub value: f64,
    /// Standard error of `value`.
    pub err: f64,
}

/// Which side of the transition the observations are on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Side {
    /// Densities above `n0`.
    Above,
    /// Densities below `n0`.
    Below,
}

/// The exponent `p` of `v = A |n - n0|^p`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Exponent {
    Fixed(f64),
    Fitted,
}

/// The rules of [`fit_vanishing`] (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VanishingOptions {
    /// The fewest points a fit may use.
    pub min_points: usize,
    /// A point further out joins while the fit's p-value stays at least this.
    pub p_accept: f64,
    /// A value within this many errors of 0 is too close to the transition to tell.
    pub min_significance: f64,
}

impl Default for VanishingOptions {
    /// At least 4 points (2 degrees of freedom for a line, 1 with a fitted exponent),
    /// extended while p >= 0.01, values at least 2 errors from 0.
    fn default() -> Self {
        Self { min_points: 4, p_accept: 0.01, min_significance: 2.0 }
    }
}

/// A point the fit did not use, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeftOut {
    pub density: f64,
    pub reason: String,
}

/// A located zero `n0` of `v = A |n - n0|^p`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VanishingFit {
    /// `n0`.
    pub density: f64,
    /// Its standard error (fit covariance, Birge-inflated).
    pub err: f64,
    /// `p`, fixed or fitted.
    pub exponent: f64,
    /// Its standard error when fitted.
    pub exponent_err: Option<f64>,
    /// `A` of `v = A |n - n0|^p`.
    pub amplitude: f64,
    /// Densities of the points used, nearest the transition first.
    pub used: Vec<f64>,
    pub left_out: Vec<LeftOut>,
    pub chi2: f64,
    pub dof: usize,
    pub p_value: f64,
    pub birge: f64,
}

/// Why no zero was located.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum VanishingError {
    #[error("{usable} usable {noun}: need at least {need} to fit", noun = if *.usable == 1 { "point" } else { "points" })]
    TooFewPoints { usable: usize, need: usize },
    #[error("the values do not decrease toward the transition side (slope {slope:.3e} +- {err:.2e})")]
    NotVanishing { slope: f64, err: f64 },
    #[error(
        "the exponent and the transition density are not separately determined by these points ({0}); fix the exponent"
    )]
    Unconstrained(&'static str),
    #[error("invalid input: {0}")]
    Invalid(&'static str),
}

/// Fits `v = A |n - n0|^p` to the observations of one side (module docs).
pub fn fit_vanishing(
    obs: &[Observation],
    side: Side,
    exponent: Exponent,
    opts: &VanishingOptions,
) -> Result<VanishingFit, VanishingError> {
    if opts.min_points < 3
        || !(opts.p_accept.is_finite() && opts.p_accept >= 0.0 && opts.p_accept < 1.0)
        || !(opts.min_significance.is_finite() && opts.min_significance >= 0.0)
    {
        return Err(VanishingError::Invalid("options: min_points >= 3, 0 <= p_accept < 1, min_significance >= 0"));
    }
    if let Exponent::Fixed(p) = exponent
        && !(p.is_finite() && p > 0.0)
    {
        return Err(VanishingError::Invalid("a fixed exponent must be finite and positive"));
    }
    if obs.iter().any(|o| !(o.density.is_finite() && o.value.is_finite() && o.err.is_finite() && o.err >= 0.0)) {
        return Err(VanishingError::Invalid("densities, values and errors must be finite, errors >= 0"));
    }
    let (usable, mut left_out) = usable_points(obs, side, opts);
    let need = match exponent {
        Exponent::Fixed(_) => opts.min_points,
        Exponent::Fitted => opts.min_points.max(4),
    };
    if usable.len() < need {
        return Err(VanishingError::TooFewPoints { usable: usable.len(), need });
    }
    let fit = |k: usize| match exponent {
        Exponent::Fixed(p) => fit_fixed(&usable[..k], side, p),
        Exponent::Fitted => fit_free(&usable[..k], side),
    };
    let mut best = fit(need)?;
    let mut k = need;
    while k < usable.len() {
        match fit(k + 1) {
            Ok(f) if f.p_value >= opts.p_accept => {
                best = f;
                k += 1;
            }
            other => {
                let why = match other {
                    Ok(f) => format!("outside the critical region: with it the fit's p-value is {:.2e}", f.p_value),
                    Err(e) => format!("outside the critical region: with it {e}"),
                };
                left_out.push(LeftOut { density: usable[k].density, reason: why });
                for o in &usable[k + 1..] {
                    left_out.push(LeftOut {
                        density: o.density,
                        reason: "further from the transition than a point left out".into(),
                    });
                }
                break;
            }
        }
    }
    best.left_out = left_out;
    Ok(best)
}

/// The side's points nearest first, without those left out by rule 2 (returned with
/// their reasons).
fn usable_points(obs: &[Observation], side: Side, opts: &VanishingOptions) -> (Vec<Observation>, Vec<LeftOut>) {
    let mut sorted = obs.to_vec();
    sorted.sort_by(|a, b| a.density.total_cmp(&b.density));
    if side == Side::Below {
        sorted.reverse();
    }
    let mut usable: Vec<Observation> = Vec::new();
    let mut left_out = Vec::new();
    let mut past_maximum: Option<f64> = None;
    for o in sorted {
        if let Some(at) = past_maximum {
            left_out.push(LeftOut { density: o.density, reason: format!("beyond the maximum at n* = {at}") });
            continue;
        }
        if o.err <= 0.0 {
            left_out.push(LeftOut { density: o.density, reason: "no error (fewer than 2 tasks)".into() });
            continue;
        }
        if o.value <= 0.0 || o.value < opts.min_significance * o.err {
            let near = if usable.is_empty() { ": too close to the transition to tell" } else { "" };
            left_out.push(LeftOut {
                density: o.density,
                reason: format!(
                    "value {:.3e} +- {:.2e} is within {} errors of 0{near}",
                    o.value, o.err, opts.min_significance
                ),
            });
            continue;
        }
        if let Some(prev) = usable.last()
            && prev.value - o.value > 2.0 * (prev.err.powi(2) + o.err.powi(2)).sqrt()
        {
            past_maximum = Some(prev.density);
            left_out
                .push(LeftOut { density: o.density, reason: format!("beyond the maximum at n* = {}", prev.density) });
            continue;
        }
        usable.push(o);
    }
    (usable, left_out)
}

/// The fit's zero `(n0, err)`, exponent `(p, err if fitted)`, amplitude and
/// chi-square.
struct Found {
    zero: (f64, f64),
    exponent: (f64, Option<f64>),
    amplitude: f64,
    chi2: f64,
    dof: usize,
}

fn result(pts: &[Observation], f: Found) -> VanishingFit {
    let Found { zero: (density, err), exponent: (exponent, exponent_err), amplitude, chi2, dof } = f;
    VanishingFit {
        density,
        err,
        exponent,
        exponent_err,
        amplitude,
        used: pts.iter().map(|o| o.density).collect(),
        left_out: Vec::new(),
        chi2,
        dof,
        p_value: stats::chi2_p_value(chi2, dof).unwrap_or(0.0),
        birge: if dof > 0 { (chi2 / dof as f64).sqrt().max(1.0) } else { 1.0 },
    }
}

/// Rectification: `v^(1/p) = c (n - n0)`, a weighted line whose zero is `n0`.
fn fit_fixed(pts: &[Observation], side: Side, p: f64) -> Result<VanishingFit, VanishingError> {
    let x: Vec<f64> = pts.iter().map(|o| o.density).collect();
    let y: Vec<f64> = pts.iter().map(|o| o.value.powf(1.0 / p)).collect();
    let s: Vec<f64> = pts.iter().zip(&y).map(|(o, y)| (y * o.err / (p * o.value)).max(1e-300)).collect();
    let line = stats::fit_line(&x, &y, &s).ok_or(VanishingError::Invalid("singular fit"))?;
    let rising = line.b > 0.0;
    if rising != (side == Side::Above) || line.b.abs() < 2.0 * line.b_err {
        return Err(VanishingError::NotVanishing { slope: line.b, err: line.b_err });
    }
    // Zero of the centred line: n0 = x_m - y_m / b, with y_m and b uncorrelated.
    let q = line.y_mean / line.b;
    let n0 = line.x_mean - q;
    let err = (line.y_mean_err.powi(2) + (q * line.b_err).powi(2)).sqrt() / line.b.abs();
    let found =
        Found { zero: (n0, err), exponent: (p, None), amplitude: line.b.abs().powf(p), chi2: line.chi2, dof: line.dof };
    Ok(result(pts, found))
}

/// The best `(ln A, p)` at a given `n0` and its chi-square, in logarithms.
fn profile(pts: &[Observation], n0: f64) -> Option<(stats::Line, f64)> {
    let x: Vec<f64> = pts.iter().map(|o| (o.density - n0).abs().ln()).collect();
    let y: Vec<f64> = pts.iter().map(|o| o.value.ln()).collect();
    let s: Vec<f64> = pts.iter().map(|o| (o.err / o.value).max(1e-300)).collect();
    let line = stats::fit_line(&x, &y, &s)?;
    Some((line, line.chi2))
}

/// Free exponent: profile `n0` over distances from the nearest point, log-spaced from
/// 1e-4 to 100 times the span of the points, then refine by golden section.
fn fit_free(pts: &[Observation], side: Side) -> Result<VanishingFit, VanishingError> {
    let near = pts[0].density;
    let span = pts.iter().map(|o| (o.density - near).abs()).fold(0.0, f64::max);
    if span <= 0.0 || span.is_nan() {
        return Err(VanishingError::Invalid("all points at one density"));
    }
    let sign = if side == Side::Above { -1.0 } else { 1.0 };
    let n0_at = |ld: f64| near + sign * span * ld.exp();
    let chi2_at = |ld: f64| profile(pts, n0_at(ld)).map_or(f64::INFINITY, |(_, c)| c);
    let (lo, hi, steps) = ((1e-4f64).ln(), (100.0f64).ln(), 240);
    let grid: Vec<f64> = (0..=steps).map(|i| lo + (hi - lo) * i as f64 / steps as f64).collect();
    let values: Vec<f64> = grid.iter().map(|&g| chi2_at(g)).collect();
    let (imin, _) =
        values.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).ok_or(VanishingError::Invalid("no points"))?;
    if imin == 0 {
        return Err(VanishingError::Unconstrained("the best transition density touches the nearest point"));
    }
    if imin == steps {
        return Err(VanishingError::Unconstrained("the best transition density runs away from the points"));
    }
    // Golden section on [grid[imin-1], grid[imin+1]].
    let (mut a, mut b) = (grid[imin - 1], grid[imin + 1]);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..80 {
        let (c, d) = (b - g * (b - a), a + g * (b - a));
        if chi2_at(c) < chi2_at(d) {
            b = d;
        } else {
            a = c;
        }
    }
    let n0 = n0_at(0.5 * (a + b));
    let (line, chi2) = profile(pts, n0).ok_or(VanishingError::Invalid("singular fit"))?;
    let p = line.b;
    if p.is_nan() || p <= 0.0 {
        return Err(VanishingError::NotVanishing { slope: p, err: line.b_err });
    }
    // Gauss-Newton covariance of (ln A, p, n0): residual derivatives
    // (-1, -ln|n - n0|, p / (n - n0)) / s.
    let mut jtj = [[0.0f64; 3]; 3];
    for o in pts {
        let s = o.err / o.value;
        let dn = o.density - n0;
        let row = [-1.0 / s, -dn.abs().ln() / s, p / dn / s];
        for i in 0..3 {
            for j in 0..3 {
                jtj[i][j] += row[i] * row[j];
            }
        }
    }
    let cov = invert3(&jtj).ok_or(VanishingError::Unconstrained("the fit's curvature matrix is singular"))?;
    let dof = pts.len() - 3;
    let birge2 = if dof > 0 { (chi2 / dof as f64).max(1.0) } else { 1.0 };
    if !(cov[1][1] > 0.0 && cov[2][2] > 0.0) {
        return Err(VanishingError::Unconstrained("the fit's covariance is not positive"));
    }
    let err = (cov[2][2] * birge2).sqrt();
    let p_err = (cov[1][1] * birge2).sqrt();
    Ok(result(pts, Found { zero: (n0, err), exponent: (p, Some(p_err)), amplitude: line.a.exp(), chi2, dof }))
}

fn invert3(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let c = |i: usize, j: usize| {
        let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
        let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
        m[i1][j1] * m[i2][j2] - m[i1][j2] * m[i2][j1]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    if !(det.is_finite() && det.abs() > 0.0) {
        return None;
    }
    let mut inv = [[0.0; 3]; 3];
    for (i, row) in inv.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = c(j, i) / det;
        }
    }
    Some(inv)
}

/// What the analysis knows about one grid point of a radius.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GridValue {
    pub density: f64,
    pub state: PointState,
    /// Long-time D with its error (diffusive points).
    pub d: Option<(f64, f64)>,
    /// Plateau l^2 with its error (saturated points).
    pub l2: Option<(f64, f64)>,
    /// The MSD's growth exponent over its last two decades, with its error.
    pub final_growth: Option<(f64, f64)>,
}

/// The state of a point as far as the sides go: localised and orbiting are both
/// saturated here (which of the two is decided by position, not by n*_c).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PointState {
    Saturated,
    Diffusive,
    Undetermined,
}

/// The rules of [`locate_meandering`] and [`locate_localisation`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocateOptions {
    pub fit: VanishingOptions,
    /// A diffusive point whose final growth is below 1 by more than the larger of
    /// `crossover_sigmas` errors and `crossover_tolerance` has not finished its
    /// crossover: its D is still falling (biased high), so it is too close to tell.
    pub crossover_tolerance: f64,
    pub crossover_sigmas: f64,
}

impl Default for LocateOptions {
    fn default() -> Self {
        Self { fit: VanishingOptions::default(), crossover_tolerance: 0.1, crossover_sigmas: 2.0 }
    }
}

/// The points of one radius split by the data alone.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Sides {
    /// Saturated points below every point that is not saturated (orbiting).
    pub orbiting: Vec<GridValue>,
    /// Diffusive points past their crossover.
    pub diffusive: Vec<GridValue>,
    /// Saturated points above every point that is not saturated (localised).
    pub localised: Vec<GridValue>,
    /// The rest, each with why it is on neither side.
    pub other: Vec<(GridValue, String)>,
}

/// Splits a radius' points into sides by their states and densities only (module
/// docs, and [`LocateOptions`] for diffusive points still in their crossover).
pub fn split_sides(points: &[GridValue], opts: &LocateOptions) -> Sides {
    let growing = |p: &&GridValue| p.state != PointState::Saturated;
    let lo = points.iter().filter(growing).map(|p| p.density).fold(f64::INFINITY, f64::min);
    let hi = points.iter().filter(growing).map(|p| p.density).fold(f64::NEG_INFINITY, f64::max);
    let growth = |p: &GridValue| p.final_growth.map_or("unknown".to_string(), |(g, e)| format!("{g:.3} +- {e:.3}"));
    let mut s = Sides::default();
    for p in points {
        let in_crossover =
            p.final_growth.is_some_and(|(g, e)| 1.0 - g > (opts.crossover_sigmas * e).max(opts.crossover_tolerance));
        match p.state {
            PointState::Diffusive if in_crossover => s.other.push((
                *p,
                format!(
                    "final growth {} is below 1 by more than max({} errors, {}): D(t) is still falling, the \
                     crossover is not over: too close to the transition to tell",
                    growth(p),
                    opts.crossover_sigmas,
                    opts.crossover_tolerance
                ),
            )),
            PointState::Diffusive => s.diffusive.push(*p),
            PointState::Saturated if lo.is_finite() && p.density < lo => s.orbiting.push(*p),
            PointState::Saturated if hi.is_finite() && p.density > hi => s.localised.push(*p),
            PointState::Saturated if !lo.is_finite() => {
                s.other.push((*p, "no point at this radius grows: the sides cannot be told apart".into()))
            }
            PointState::Saturated => s.other.push((*p, "saturated between growing points: on neither side".into())),
            PointState::Undetermined => s.other.push((
                *p,
                format!(
                    "neither saturated nor diffusive within the run (final growth {}): too close to the transition \
                     to tell",
                    growth(p)
                ),
            )),
        }
    }
    s
}

/// One side's contribution to a located transition: its fit, or why there is none.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SideFit {
    /// What was fitted, e.g. "D = A eps^mu, mu fitted".
    pub quantity: String,
    pub fit: Option<VanishingFit>,
    pub reason: Option<String>,
}

/// A transition density located from one radius' points (or combined over radii).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Located {
    /// The density, or None with `reason`.
    pub density: Option<f64>,
    pub err: Option<f64>,
    /// Which sides gave it, e.g. "D^(1/mu) and l^2 rectification".
    pub method: String,
    pub reason: Option<String>,
    /// Each side's fit or refusal.
    pub sides: Vec<SideFit>,
    /// The points on neither side, with why (too close to tell, say).
    pub not_used: Vec<LeftOut>,
    /// The two sides' (or the radii's) agreement, when more than one estimate.
    pub consistency: Option<WeightedMean>,
    /// The densities between which the states change, from the points' states: the
    /// highest saturated and the lowest diffusive point (meandering), or the highest
    /// diffusive and the lowest saturated (localisation). A cross-check.
    pub bracket: Option<(f64, f64)>,
}

/// The exponents the fits use.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CriticalExponents {
    /// 2D percolation, 4/3.
    pub nu: f64,
    /// 2D percolation, 5/36.
    pub beta: f64,
    /// The conductivity exponent at the meandering transition: fixed or fitted.
    pub mu: Exponent,
}

impl CriticalExponents {
    /// `2 nu - beta`, the exponent of `1/l^2`.
    pub fn l2_exponent(&self) -> f64 {
        2.0 * self.nu - self.beta
    }
}

fn d_obs(v: &[GridValue]) -> Vec<Observation> {
    v.iter().filter_map(|p| p.d.map(|(d, e)| Observation { density: p.density, value: d, err: e })).collect()
}

/// `1/l^2` with its propagated error.
fn inverse_l2_obs(v: &[GridValue]) -> Vec<Observation> {
    v.iter()
        .filter_map(|p| {
            let (l2, e) = p.l2?;
            (l2 > 0.0).then(|| Observation { density: p.density, value: 1.0 / l2, err: e / (l2 * l2) })
        })
        .collect()
}

fn side_fit(quantity: String, obs: &[Observation], side: Side, exponent: Exponent, opts: &VanishingOptions) -> SideFit {
    match fit_vanishing(obs, side, exponent, opts) {
        Ok(f) => SideFit { quantity, fit: Some(f), reason: None },
        Err(e) => SideFit { quantity, fit: None, reason: Some(e.to_string()) },
    }
}

fn mu_label(mu: Exponent) -> String {
    match mu {
        Exponent::Fixed(m) => format!("D^(1/mu), mu = {m} given"),
        Exponent::Fitted => "D = A eps^mu, mu fitted".into(),
    }
}

/// Combines the sides that located a density; the reason lists those that did not.
fn combine(
    sides: Vec<SideFit>,
    names: &[&str],
    bracket: Option<(f64, f64)>,
    not_used: &[(GridValue, String)],
) -> Located {
    let ok: Vec<(usize, &VanishingFit)> =
        sides.iter().enumerate().filter_map(|(i, s)| s.fit.as_ref().map(|f| (i, f))).collect();
    let estimates: Vec<(f64, f64)> = ok.iter().map(|(_, f)| (f.density, f.err)).collect();
    let mean = stats::weighted_mean(&estimates);
    let method = ok.iter().map(|(i, _)| names[*i]).collect::<Vec<_>>().join(" and ");
    let reason = (mean.is_none()).then(|| {
        sides
            .iter()
            .zip(names)
            .filter_map(|(s, n)| s.reason.as_ref().map(|e| format!("{n}: {e}")))
            .collect::<Vec<_>>()
            .join("; ")
    });
    Located {
        density: mean.map(|m| m.value),
        err: mean.map(|m| m.err),
        method: if method.is_empty() { "none".into() } else { format!("{method} rectification") },
        reason,
        consistency: mean.filter(|m| m.dof > 0),
        sides,
        not_used: not_used.iter().map(|(p, why)| LeftOut { density: p.density, reason: why.clone() }).collect(),
        bracket,
    }
}

/// Where the states allow the transition: between the highest point of the side
/// below it and the lowest of the side above (each end the grid's when that side has
/// no point), and never outside the grid.
#[derive(Debug, Clone, Copy)]
struct Allowed {
    below: Option<f64>,
    above: Option<f64>,
    grid: (f64, f64),
}

impl Allowed {
    fn of(below: &[GridValue], above: &[GridValue], all: &[GridValue]) -> Allowed {
        let top = below.iter().map(|p| p.density).fold(f64::NEG_INFINITY, f64::max);
        let bottom = above.iter().map(|p| p.density).fold(f64::INFINITY, f64::min);
        let lo = all.iter().map(|p| p.density).fold(f64::INFINITY, f64::min);
        let hi = all.iter().map(|p| p.density).fold(f64::NEG_INFINITY, f64::max);
        Allowed { below: top.is_finite().then_some(top), above: bottom.is_finite().then_some(bottom), grid: (lo, hi) }
    }

    fn bracket(&self) -> Option<(f64, f64)> {
        Some((self.below?, self.above?))
    }

    /// The states' cross-check of a side's fit: a density more than 3 errors below
    /// the highest point of the lower side (or above the lowest of the upper side)
    /// contradicts those points' states, and one outside the grid is an
    /// extrapolation no state can check; either refuses the side, saying so.
    fn check(&self, side: SideFit) -> SideFit {
        let Some(f) = &side.fit else { return side };
        let (n, e) = (f.density, f.err);
        let why = if let Some(b) = self.below.filter(|b| n + 3.0 * e < *b) {
            Some(format!("more than 3 errors below the point at n* = {b}, whose state puts the transition above it"))
        } else if let Some(a) = self.above.filter(|a| n - 3.0 * e > *a) {
            Some(format!("more than 3 errors above the point at n* = {a}, whose state puts the transition below it"))
        } else if n < self.grid.0 || n > self.grid.1 {
            Some(format!(
                "outside the grid's densities [{}, {}]: an extrapolation no point's state can check",
                self.grid.0, self.grid.1
            ))
        } else {
            None
        };
        match why {
            Some(w) => SideFit {
                reason: Some(format!("the fit gives {n:.5} +- {e:.5}, {w}")),
                fit: None,
                quantity: side.quantity,
            },
            None => side,
        }
    }
}

/// The meandering density of one radius: `D` of the diffusive points from above and
/// `1/l^2` of the orbiting points from below (module docs), each checked against the
/// states ([`Allowed::check`]).
pub fn locate_meandering(points: &[GridValue], ex: &CriticalExponents, opts: &LocateOptions) -> Located {
    let s = split_sides(points, opts);
    let allowed = Allowed::of(&s.orbiting, &s.diffusive, points);
    let opts = &opts.fit;
    let below = side_fit(
        format!("l^(-2/(2nu-beta)) of the orbiting points, 2nu-beta = {:.4}", ex.l2_exponent()),
        &inverse_l2_obs(&s.orbiting),
        Side::Below,
        Exponent::Fixed(ex.l2_exponent()),
        opts,
    );
    let above = side_fit(mu_label(ex.mu), &d_obs(&s.diffusive), Side::Above, ex.mu, opts);
    let sides = vec![allowed.check(above), allowed.check(below)];
    combine(sides, &["D^(1/mu)", "l^2"], allowed.bracket(), &s.other)
}

/// The localisation density of one radius: `1/l^2` of the localised points from
/// above and `D` of the diffusive points from below, its exponent fitted; each
/// checked against the states.
pub fn locate_localisation(points: &[GridValue], ex: &CriticalExponents, opts: &LocateOptions) -> Located {
    let s = split_sides(points, opts);
    let allowed = Allowed::of(&s.diffusive, &s.localised, points);
    let opts = &opts.fit;
    let above = side_fit(
        format!("l^(-2/(2nu-beta)) of the localised points, 2nu-beta = {:.4}", ex.l2_exponent()),
        &inverse_l2_obs(&s.localised),
        Side::Above,
        Exponent::Fixed(ex.l2_exponent()),
        opts,
    );
    let below =
        side_fit("D = A (-eps)^mu_c, mu_c fitted".into(), &d_obs(&s.diffusive), Side::Below, Exponent::Fitted, opts);
    let sides = vec![allowed.check(above), allowed.check(below)];
    combine(sides, &["l^2", "D"], allowed.bracket(), &s.other)
}

/// Several radii's estimates of one density (n*_c is the same at every radius),
/// combined by weighted mean; the reason when none located it.
pub fn combine_radii(per_radius: &[(f64, &Located)]) -> Located {
    let estimates: Vec<(f64, f64)> = per_radius.iter().filter_map(|(_, l)| Some((l.density?, l.err?))).collect();
    let mean = stats::weighted_mean(&estimates);
    let used: Vec<String> =
        per_radius.iter().filter(|(_, l)| l.density.is_some()).map(|(r, _)| format!("R = {r}")).collect();
    Located {
        density: mean.map(|m| m.value),
        err: mean.map(|m| m.err),
        method: if used.is_empty() { "none".into() } else { format!("weighted mean over {}", used.join(", ")) },
        reason: mean.is_none().then(|| {
            if per_radius.is_empty() {
                "no radius in the grid".to_string()
            } else {
                per_radius
                    .iter()
                    .map(|(r, l)| format!("R = {r}: {}", l.reason.as_deref().unwrap_or("not located")))
                    .collect::<Vec<_>>()
                    .join("; ")
            }
        }),
        sides: Vec::new(),
        not_used: Vec::new(),
        consistency: mean.filter(|m| m.dof > 0),
        bracket: None,
    }
}

#[cfg(test)]
mod tests;
