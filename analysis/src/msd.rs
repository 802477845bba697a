//! Analysis of mean-square-displacement curves: time-dependent diffusivity, local
//! exponent, long-time diffusivity, localisation length, and the state of a grid point.
//!
//! Input is a curve of [`MsdPoint`]s on a (typically log-spaced) lag grid, with the
//! standard error of each MSD value. All functions are pure and return typed errors for
//! bad input (times not strictly increasing, non-finite or non-positive values, too few
//! points); none panics on any input.
//!
//! # Statistics
//! * Errors are propagated as if the MSD values at different lags were independent.
//!   MSD values of the same tracers at neighbouring lags are positively correlated, so
//!   for a real curve these errors are approximate; the most honest error of a derived
//!   number is then the spread of that number across independent tasks
//!   ([`mean_and_sem`]).
//! * A zero `msd_err` is legal (all free tracers share one exact ballistic MSD at short
//!   lags); for weights it is floored at [`REL_ERR_FLOOR`] times the MSD.
//! * Every least-squares error is multiplied by the Birge ratio `sqrt(chi2 / dof)` when
//!   that exceeds 1, so a model that does not describe the window (residual curvature,
//!   oscillations) widens the error instead of hiding behind it.
//!
//! # Conventions
//! * `D(t) = (1/4) dMSD/dt` ([`diffusivity_curve`]) is evaluated between consecutive
//!   lags at their geometric mean `t_m` as `D = MSD_m gamma_m / (4 t_m)`, with
//!   `MSD_m = sqrt(MSD_i MSD_{i+1})` and `gamma_m` the log-log secant slope. This is exact
//!   for any pure power law (ballistic, diffusive, subdiffusive) and second-order
//!   accurate in the log spacing otherwise.
//! * `gamma(t) = dlog MSD/dlog t` ([`local_exponent`]) is the weighted least-squares
//!   slope of `ln MSD` against `ln t` in windows of `window_decades` decades centred on a
//!   grid of `bins_per_decade` points per decade (windows overlap when
//!   `window_decades * bins_per_decade > 1`, so neighbouring values are correlated).
//! * Fit windows ([`FitWindow::Auto`]) are the longest tail of the curve, at least
//!   `min_decades` and at most `max_decades` long, over which the exponent (the
//!   weighted log-log slope of the whole tail) is consistent with the target (1 for
//!   diffusion, 0 for a plateau) within `max(sigmas * err, gamma_tolerance)`. The tail
//!   grows backwards one lag at a time and stops at the first inconsistency. One slope
//!   over the whole tail, rather than a run of short-window local exponents, keeps a
//!   single noisy end window from vetoing the fit; the price is the test's false
//!   rejection rate (about 0.3% at 3 sigma), which gives `NoFitWindow` on a perfect
//!   curve that rarely.
//!
//! # States
//! [`classify_state`] first decides from the growth of the MSD over its last two decades
//! whether it saturates, grows linearly or neither (then [`MotionState::Undetermined`]).
//! A saturated MSD is either *localised* (the void does not percolate, `n* > n*_c`, and
//! walls confine the swimmer to a pocket, whatever `R`) or *orbiting* (the void
//! percolates, but the swimmer circles an isolated obstacle cluster or a free circle,
//! confined by its own curvature). The MSD alone cannot tell these apart (both plateaus
//! can be of any size compared with `R^2`), so the decision uses, in order of
//! reliability:
//! 1. `R = infinity`: there is no orbiting state, so localised.
//! 2. The density, if supplied: localised iff `n* >= n*_c`. Below `n*_c` a saturated MSD
//!    can only come from orbiting.
//! 3. The never-collided fraction `p0`, if supplied: for a start uniform in the void and
//!    a Poisson obstacle field, `p0 = exp(-n* (A(R) - pi))` exactly, where `A(R)` is the
//!    area within distance 1 of the free circle (`pi (1+R)^2 - pi max(R-1, 0)^2`). Its
//!    inversion estimates the density, which is compared with `n*_c` as in 2. Useless
//!    for `R << 1`, where `p0` is near 1 at every density (reported as the evidence).
//! 4. Otherwise the plateau: orbiting if it is within a factor of 2 of the free-circle
//!    average `2 R^2`, localised otherwise. A weak heuristic, flagged as such.

use crate::N_C;
use crate::stats::fit_line;
use serde::{Deserialize, Serialize};
use sim_core::math;
use thiserror::Error;

/// Relative floor on `msd_err` used for weights.
pub const REL_ERR_FLOOR: f64 = 1e-9;

/// One point of an MSD curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MsdPoint {
    /// Lag time.
    pub t: f64,
    /// Mean-square displacement.
    pub msd: f64,
    /// Standard error of `msd`.
    pub msd_err: f64,
}

/// Errors of the MSD analysis.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AnalysisError {
    /// Not enough points for the requested quantity.
    #[error("need at least {need} points, got {got}")]
    TooFewPoints { need: usize, got: usize },
    /// A point with a non-finite or out-of-range field.
    #[error("point {index}: {reason}")]
    InvalidPoint { index: usize, reason: &'static str },
    /// Lag times must be strictly increasing.
    #[error("lag times are not strictly increasing at point {index}")]
    NotIncreasing { index: usize },
    /// An option out of range.
    #[error("option {name}: {reason}")]
    InvalidOption { name: &'static str, reason: &'static str },
    /// No usable fit window.
    #[error("no fit window: {0}")]
    NoFitWindow(&'static str),
    /// Curves to average have different lag grids.
    #[error("curve {curve} has lag {t} where the first curve has {expected}")]
    LagMismatch { curve: usize, t: f64, expected: f64 },
    /// No curve to average.
    #[error("no curves to average")]
    Empty,
}

type Result<T> = std::result::Result<T, AnalysisError>;

/// Checks a curve; `positive` demands `msd > 0` (for logarithms), else `msd >= 0`.
fn validate_with(points: &[MsdPoint], need: usize, positive: bool) -> Result<()> {
    if points.len() < need {
        return Err(AnalysisError::TooFewPoints { need, got: points.len() });
    }
    for (index, p) in points.iter().enumerate() {
        let reason = if !(p.t.is_finite() && p.t > 0.0) {
            Some("t must be finite and positive")
        } else if !(p.msd.is_finite() && (p.msd > 0.0 || (!positive && p.msd == 0.0))) {
            Some(if positive { "msd must be finite and positive" } else { "msd must be finite and non-negative" })
        } else if !(p.msd_err.is_finite() && p.msd_err >= 0.0) {
            Some("msd_err must be finite and non-negative")
        } else {
            None
        };
        if let Some(reason) = reason {
            return Err(AnalysisError::InvalidPoint { index, reason });
        }
        if index > 0 && p.t <= points[index - 1].t {
            return Err(AnalysisError::NotIncreasing { index });
        }
    }
    Ok(())
}

fn validate(points: &[MsdPoint], need: usize) -> Result<()> {
    validate_with(points, need, true)
}

fn sigma(p: &MsdPoint) -> f64 {
    p.msd_err.max(REL_ERR_FLOOR * p.msd)
}

/// `D(t)` at one time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DiffusivityPoint {
    /// Geometric mean of the two lags.
    pub t: f64,
    /// `(1/4) dMSD/dt`.
    pub d: f64,
    /// Propagated standard error.
    pub d_err: f64,
}

/// `D(t) = (1/4) dMSD/dt` between consecutive lags (see the module docs); one point
/// fewer than the input.
pub fn diffusivity_curve(points: &[MsdPoint]) -> Result<Vec<DiffusivityPoint>> {
    validate(points, 2)?;
    Ok(points
        .windows(2)
        .map(|w| {
            let (p, q) = (&w[0], &w[1]);
            let h = math::ln(q.t / p.t);
            let tm = (p.t * q.t).sqrt();
            let lr = math::ln(q.msd / p.msd);
            let c = 1.0 / (4.0 * tm * h);
            let d = (p.msd * q.msd).sqrt() * lr * c;
            let da = (q.msd / p.msd).sqrt() * (0.5 * lr - 1.0) * c;
            let db = (p.msd / q.msd).sqrt() * (0.5 * lr + 1.0) * c;
            DiffusivityPoint { t: tm, d, d_err: ((da * p.msd_err).powi(2) + (db * q.msd_err).powi(2)).sqrt() }
        })
        .collect())
}

/// Options of [`local_exponent`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExponentOptions {
    /// Window centres per decade.
    pub bins_per_decade: f64,
    /// Width of each window in decades.
    pub window_decades: f64,
    /// Minimum points in a window (at least 2).
    pub min_points: usize,
}

impl Default for ExponentOptions {
    /// 4 values per decade, each from a half-decade window (5 points of a 10 per
    /// decade grid), at least 3 points.
    fn default() -> Self {
        Self { bins_per_decade: 4.0, window_decades: 0.5, min_points: 3 }
    }
}

impl ExponentOptions {
    fn check(&self) -> Result<()> {
        if !(self.bins_per_decade.is_finite() && self.bins_per_decade > 0.0) {
            return Err(AnalysisError::InvalidOption {
                name: "bins_per_decade",
                reason: "must be finite and positive",
            });
        }
        if !(self.window_decades.is_finite() && self.window_decades > 0.0) {
            return Err(AnalysisError::InvalidOption { name: "window_decades", reason: "must be finite and positive" });
        }
        if self.min_points < 2 {
            return Err(AnalysisError::InvalidOption { name: "min_points", reason: "must be at least 2" });
        }
        Ok(())
    }
}

/// The local exponent in one window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExponentPoint {
    /// Weighted geometric centre of the window's lags (where the slope is measured).
    pub t: f64,
    /// `dlog MSD / dlog t`.
    pub gamma: f64,
    /// Its standard error (Birge-inflated).
    pub gamma_err: f64,
    /// First lag of the window.
    pub t_min: f64,
    /// Last lag of the window.
    pub t_max: f64,
    /// Points in the window.
    pub n_points: usize,
}

/// Local exponent `gamma(t)` from log-binned windows (see the module docs).
pub fn local_exponent(points: &[MsdPoint], opts: &ExponentOptions) -> Result<Vec<ExponentPoint>> {
    opts.check()?;
    validate(points, 2)?;
    let lt: Vec<f64> = points.iter().map(|p| math::log10(p.t)).collect();
    let (first, last) = (lt[0], lt[lt.len() - 1]);
    let half = 0.5 * opts.window_decades;
    let k0 = ((first - half) * opts.bins_per_decade).floor() as i64;
    let k1 = ((last + half) * opts.bins_per_decade).ceil() as i64;
    let mut out = Vec::new();
    let mut prev: Option<(usize, usize)> = None;
    for k in k0..=k1 {
        let c = k as f64 / opts.bins_per_decade;
        let lo = lt.partition_point(|&v| v < c - half - 1e-12);
        let hi = lt.partition_point(|&v| v <= c + half + 1e-12);
        if hi - lo < opts.min_points || prev == Some((lo, hi)) {
            continue;
        }
        prev = Some((lo, hi));
        let w = &points[lo..hi];
        let x: Vec<f64> = w.iter().map(|p| math::ln(p.t)).collect();
        let y: Vec<f64> = w.iter().map(|p| math::ln(p.msd)).collect();
        let s: Vec<f64> = w.iter().map(|p| sigma(p) / p.msd).collect();
        if let Some(line) = fit_line(&x, &y, &s) {
            out.push(ExponentPoint {
                t: math::exp(line.x_mean),
                gamma: line.b,
                gamma_err: line.b_err,
                t_min: w[0].t,
                t_max: w[w.len() - 1].t,
                n_points: w.len(),
            });
        }
    }
    Ok(out)
}

/// Which part of the curve a fit uses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FitWindow {
    /// Chosen from the local exponent (see the module docs).
    Auto,
    /// The lags in `[t_min, t_max]`.
    Range { t_min: f64, t_max: f64 },
}

/// Options of [`fit_long_time_diffusivity`] and [`fit_localisation_length`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitOptions {
    /// Window choice.
    pub window: FitWindow,
    /// Consistency in standard errors of the local exponent.
    pub sigmas: f64,
    /// Absolute slack on the local exponent (see [`FitOptions::diffusive`]).
    pub gamma_tolerance: f64,
    /// Minimum span of an automatic window, in decades.
    pub min_decades: f64,
    /// Maximum span of an automatic window, in decades.
    pub max_decades: f64,
}

impl FitOptions {
    /// Defaults for `MSD = 4 D t + c`: `gamma` within `max(3 sigma, 0.1)` of 1. The slack
    /// admits an offset `c` of up to about 10% of the MSD (for example the localised
    /// tracers of a heterogeneous diffusive state, or the ballistic start), which the
    /// fitted intercept absorbs exactly; at least half a decade, at most two.
    pub fn diffusive() -> Self {
        Self { window: FitWindow::Auto, sigmas: 3.0, gamma_tolerance: 0.1, min_decades: 0.5, max_decades: 2.0 }
    }

    /// Defaults for a plateau: `gamma` consistent with 0 within 3 sigma and no slack,
    /// since the constant model has no term to absorb an approach to the plateau; a
    /// statistically flat window biases the plateau by no more than its error.
    pub fn plateau() -> Self {
        Self { gamma_tolerance: 0.0, ..Self::diffusive() }
    }

    fn check(&self) -> Result<()> {
        let bad = |name, reason| Err(AnalysisError::InvalidOption { name, reason });
        if !(self.sigmas.is_finite() && self.sigmas > 0.0) {
            return bad("sigmas", "must be finite and positive");
        }
        if !(self.gamma_tolerance.is_finite() && self.gamma_tolerance >= 0.0) {
            return bad("gamma_tolerance", "must be finite and non-negative");
        }
        if !(self.min_decades.is_finite()
            && self.min_decades >= 0.0
            && self.max_decades.is_finite()
            && self.max_decades >= self.min_decades)
        {
            return bad("min_decades/max_decades", "need 0 <= min_decades <= max_decades, finite");
        }
        if let FitWindow::Range { t_min, t_max } = self.window
            && !(t_min.is_finite() && t_max.is_finite() && t_min < t_max)
        {
            return bad("window", "need finite t_min < t_max");
        }
        Ok(())
    }
}

/// The index range of the fit window and whether it was automatic.
fn fit_range(points: &[MsdPoint], opts: &FitOptions, target: f64, need: usize) -> Result<(usize, usize, bool)> {
    let (lo, hi, auto) = match opts.window {
        FitWindow::Range { t_min, t_max } => {
            let lo = points.partition_point(|p| p.t < t_min);
            let hi = points.partition_point(|p| p.t <= t_max);
            (lo, hi, false)
        }
        FitWindow::Auto => {
            let n = points.len();
            let t_last = points[n - 1].t;
            let earliest = points.partition_point(|p| p.t < t_last / math::pow10(opts.max_decades));
            // Latest start whose tail spans min_decades (and holds `need` points).
            let span_ok = |i: usize| math::log10(t_last / points[i].t) >= opts.min_decades - 1e-9;
            let Some(mut s) = (0..n).rev().find(|&i| span_ok(i) && n - i >= need.max(3)) else {
                return Err(AnalysisError::NoFitWindow("the curve is shorter than min_decades"));
            };
            if s < earliest {
                return Err(AnalysisError::NoFitWindow("max_decades is too short for min_decades"));
            }
            let consistent = |i: usize| {
                let w = &points[i..];
                let x: Vec<f64> = w.iter().map(|p| math::ln(p.t)).collect();
                let y: Vec<f64> = w.iter().map(|p| math::ln(p.msd)).collect();
                let e: Vec<f64> = w.iter().map(|p| sigma(p) / p.msd).collect();
                fit_line(&x, &y, &e)
                    .is_some_and(|l| (l.b - target).abs() <= (opts.sigmas * l.b_err).max(opts.gamma_tolerance))
            };
            if !consistent(s) {
                return Err(AnalysisError::NoFitWindow(
                    "the exponent of the last min_decades is not consistent with the target",
                ));
            }
            while s > earliest && consistent(s - 1) {
                s -= 1;
            }
            (s, n, true)
        }
    };
    if hi <= lo || hi - lo < need {
        return Err(AnalysisError::NoFitWindow("too few points in the window"));
    }
    Ok((lo, hi, auto))
}

/// Long-time diffusivity from `MSD = 4 D t + c`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DiffusivityFit {
    /// `D`.
    pub d: f64,
    /// Its standard error (Birge-inflated).
    pub d_err: f64,
    /// Intercept `c`.
    pub offset: f64,
    /// Its standard error.
    pub offset_err: f64,
    /// The window fitted and the quality of the fit.
    #[serde(flatten)]
    pub window: FitSpan,
}

/// The lags a fit used and how well the model fits there (shared by the D and l^2
/// fits; flattened into their JSON).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitSpan {
    /// First lag of the window.
    pub t_min: f64,
    /// Last lag of the window.
    pub t_max: f64,
    /// Points in the window.
    pub n_points: usize,
    /// Chi-square of the fit.
    pub chi2: f64,
    /// Degrees of freedom.
    pub dof: usize,
    /// Whether the window was chosen automatically.
    pub auto_window: bool,
}

impl FitSpan {
    fn of(w: &[MsdPoint], chi2: f64, dof: usize, auto_window: bool) -> FitSpan {
        FitSpan { t_min: w[0].t, t_max: w[w.len() - 1].t, n_points: w.len(), chi2, dof, auto_window }
    }
}

/// `D = lim MSD / (4 t)` by a weighted linear fit `MSD = 4 D t + c` over the window.
pub fn fit_long_time_diffusivity(points: &[MsdPoint], opts: &FitOptions) -> Result<DiffusivityFit> {
    opts.check()?;
    validate(points, 3)?;
    let (lo, hi, auto) = fit_range(points, opts, 1.0, 3)?;
    let w = &points[lo..hi];
    let x: Vec<f64> = w.iter().map(|p| p.t).collect();
    let y: Vec<f64> = w.iter().map(|p| p.msd).collect();
    let s: Vec<f64> = w.iter().map(sigma).collect();
    let line = fit_line(&x, &y, &s).ok_or(AnalysisError::NoFitWindow("singular fit"))?;
    Ok(DiffusivityFit {
        d: line.b / 4.0,
        d_err: line.b_err / 4.0,
        offset: line.a,
        offset_err: line.a_err,
        window: FitSpan::of(w, line.chi2, line.dof, auto),
    })
}

/// Localisation length from a plateau.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlateauFit {
    /// `l^2 = lim MSD`.
    pub l2: f64,
    /// Its standard error (Birge-inflated).
    pub l2_err: f64,
    /// The plateau window and the chi-square of the constant model there.
    #[serde(flatten)]
    pub window: FitSpan,
}

/// `l^2 = lim MSD` as the weighted mean of the MSD over the plateau window.
pub fn fit_localisation_length(points: &[MsdPoint], opts: &FitOptions) -> Result<PlateauFit> {
    opts.check()?;
    validate(points, 2)?;
    let (lo, hi, auto) = fit_range(points, opts, 0.0, 2)?;
    let w = &points[lo..hi];
    let (mut sw, mut swy) = (0.0, 0.0);
    for p in w {
        let v = 1.0 / sigma(p).powi(2);
        sw += v;
        swy += v * p.msd;
    }
    let l2 = swy / sw;
    let chi2: f64 = w.iter().map(|p| ((p.msd - l2) / sigma(p)).powi(2)).sum();
    let dof = w.len() - 1;
    let birge = (chi2 / dof as f64).sqrt().max(1.0);
    Ok(PlateauFit { l2, l2_err: birge / sw.sqrt(), window: FitSpan::of(w, chi2, dof, auto) })
}

/// Growth exponent over the last two decades: `log(M_1 / M_0) / log(t_1 / t_0)`, where
/// `M_1` is the mean MSD over the last decade of lags and `M_0` that over the decade
/// before, and `t_1`, `t_0` the geometric mean lags of the two sets. Averaging over a
/// decade makes it robust against noise and against the undamped oscillation of free
/// orbits (`2 R^2 (1 - cos(t / R))`), which ruins the local exponent of an orbiting
/// state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FinalGrowth {
    /// The exponent.
    pub gamma: f64,
    /// Its propagated standard error.
    pub gamma_err: f64,
    /// First lag used.
    pub t_min: f64,
    /// Last lag used.
    pub t_max: f64,
}

/// See [`FinalGrowth`]; `None` when the curve spans less than two decades or a decade
/// holds fewer than 2 lags.
pub fn final_growth(points: &[MsdPoint]) -> Result<Option<FinalGrowth>> {
    decade_growth(points, |w| {
        let m = w.len() as f64;
        let mean = w.iter().map(|p| p.msd).sum::<f64>() / m;
        (mean, w.iter().map(|p| p.msd_err * p.msd_err).sum::<f64>().sqrt() / m)
    })
}

/// The growth exponent between the last decade of lags and the decade before, of a
/// level of each decade (`level` gives it with its error), at their mean log lags.
fn decade_growth(points: &[MsdPoint], level: impl Fn(&[MsdPoint]) -> (f64, f64)) -> Result<Option<FinalGrowth>> {
    validate_with(points, 1, false)?;
    let t_last = points[points.len() - 1].t;
    let i1 = points.partition_point(|p| p.t <= t_last / 10.0);
    let i0 = points.partition_point(|p| p.t <= t_last / 100.0);
    if points[0].t > t_last / 100.0 * (1.0 + 1e-9) || i1 - i0 < 2 || points.len() - i1 < 2 {
        return Ok(None);
    }
    let (w0, w1) = (&points[i0..i1], &points[i1..]);
    let ((m0, e0), (m1, e1)) = (level(w0), level(w1));
    if m0 <= 0.0 || m1 <= 0.0 {
        return Ok(None);
    }
    let lt = |w: &[MsdPoint]| w.iter().map(|p| math::ln(p.t)).sum::<f64>() / w.len() as f64;
    let dl = lt(w1) - lt(w0);
    Ok(Some(FinalGrowth {
        gamma: math::ln(m1 / m0) / dl,
        gamma_err: ((e0 / m0).powi(2) + (e1 / m1).powi(2)).sqrt() / dl,
        t_min: points[i0].t,
        t_max: t_last,
    }))
}

/// State of a grid point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotionState {
    /// Saturated MSD, confined by walls (`n* > n*_c`).
    Localised,
    /// Saturated MSD, circling obstacle clusters or free circles (`n* < n*_m`).
    Orbiting,
    /// MSD linear at long times.
    Diffusive,
    /// None of these within the data (sub- or superdiffusive, too short, too noisy).
    Undetermined,
}

/// How a saturated MSD was split into localised or orbiting (module docs, steps 1-4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SaturationBasis {
    /// `R = infinity`: no orbiting state.
    StraightLines,
    /// The supplied density compared with `n*_c`.
    Density,
    /// The density inferred from the never-collided fraction compared with `n*_c`.
    NeverCollided,
    /// The plateau compared with the free-circle average `2 R^2` (heuristic).
    Plateau,
}

/// What the caller knows about the grid point besides its MSD.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StateContext {
    /// Orbit radius `R` (may be infinite).
    pub orbit_radius: f64,
    /// Fraction of tracers that never collided, if known.
    pub never_collided_fraction: Option<f64>,
    /// Obstacle density `n*`, if known.
    pub density: Option<f64>,
    /// Localisation threshold to compare with (default [`N_C`]).
    pub n_c: f64,
}

impl StateContext {
    /// A context with only the orbit radius.
    pub fn new(orbit_radius: f64) -> Self {
        Self { orbit_radius, never_collided_fraction: None, density: None, n_c: N_C }
    }
}

/// Thresholds of [`classify_state`] and [`classify_task`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClassifyOptions {
    /// Consistency in standard errors of the final growth exponent.
    pub sigmas: f64,
    /// Absolute slack of "saturated": `|gamma| <= max(sigmas err, this)`.
    pub saturated_tolerance: f64,
    /// Absolute slack of "diffusive": `|gamma - 1| <= max(sigmas err, this)`.
    pub diffusive_tolerance: f64,
    /// Options of the D fit.
    pub diffusive_fit: FitOptions,
    /// Options of the plateau fit.
    pub plateau_fit: FitOptions,
}

impl Default for ClassifyOptions {
    /// 3 sigma; slack 0.15 on both, which covers the decade-averaged residue of free
    /// orbit oscillations and offsets of the order of the MSD's rise.
    fn default() -> Self {
        Self {
            sigmas: 3.0,
            saturated_tolerance: 0.15,
            diffusive_tolerance: 0.15,
            diffusive_fit: FitOptions::diffusive(),
            plateau_fit: FitOptions::plateau(),
        }
    }
}

impl ClassifyOptions {
    fn check(&self) -> Result<()> {
        let bad = |name, reason| Err(AnalysisError::InvalidOption { name, reason });
        if !(self.sigmas.is_finite() && self.sigmas > 0.0) {
            return bad("sigmas", "must be finite and positive");
        }
        if !(self.saturated_tolerance.is_finite()
            && self.saturated_tolerance >= 0.0
            && self.diffusive_tolerance.is_finite()
            && self.diffusive_tolerance >= 0.0)
        {
            return bad("tolerances", "must be finite and non-negative");
        }
        self.diffusive_fit.check()?;
        self.plateau_fit.check()
    }
    fn saturated(&self, g: &FinalGrowth) -> bool {
        g.gamma.abs() <= (self.sigmas * g.gamma_err).max(self.saturated_tolerance)
    }
    fn diffusive(&self, g: &FinalGrowth) -> bool {
        (g.gamma - 1.0).abs() <= (self.sigmas * g.gamma_err).max(self.diffusive_tolerance)
    }
}

/// The numbers behind a state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateEvidence {
    /// Growth exponent over the last two decades (None if the curve is too short).
    pub final_growth: Option<FinalGrowth>,
    /// Last value of the local exponent, if any.
    pub last_gamma: Option<ExponentPoint>,
    /// Plateau fit (saturated states).
    pub plateau: Option<PlateauFit>,
    /// D fit (diffusive state).
    pub diffusivity: Option<DiffusivityFit>,
    /// Free-circle average `2 R^2` (finite `R`).
    pub free_orbit_msd: Option<f64>,
    /// `l^2 / (2 R^2)`.
    pub plateau_over_free_orbit: Option<f64>,
    /// As supplied.
    pub never_collided_fraction: Option<f64>,
    /// Density from the never-collided fraction (module docs, step 3).
    pub density_from_never_collided: Option<f64>,
    /// How a saturated state was split.
    pub basis: Option<SaturationBasis>,
    /// One line for a human.
    pub reason: String,
}

/// A state with its evidence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Classification {
    /// The state.
    pub state: MotionState,
    /// Why.
    pub evidence: StateEvidence,
}

/// Area within distance 1 of a circle of radius `r` (finite).
fn swept_area(r: f64) -> f64 {
    let outer = (1.0 + r) * (1.0 + r);
    let inner = (r - 1.0).max(0.0).powi(2);
    std::f64::consts::PI * (outer - inner)
}

/// The density implied by a never-collided fraction `p0` for orbit radius `r`:
/// `-ln(p0) / (A(r) - pi)` (module docs, step 3). `None` for `p0` outside `[0, 1]` or
/// a radius that is not finite and positive.
pub fn density_from_never_collided(p0: f64, r: f64) -> Option<f64> {
    if !((0.0..=1.0).contains(&p0) && r.is_finite() && r > 0.0) {
        return None;
    }
    Some(-math::ln(p0) / (swept_area(r) - std::f64::consts::PI))
}

/// Classifies a grid point's MSD curve (see the module docs).
/// Long on purpose: one decision ladder (the module docs' order), each rung a few lines.
pub fn classify_state(points: &[MsdPoint], ctx: &StateContext, opts: &ClassifyOptions) -> Result<Classification> {
    opts.check()?;
    validate_with(points, 1, false)?;
    if ctx.orbit_radius.is_nan() || ctx.orbit_radius <= 0.0 {
        return Err(AnalysisError::InvalidOption {
            name: "orbit_radius",
            reason: "must be positive (infinity allowed)",
        });
    }
    if let Some(p0) = ctx.never_collided_fraction
        && !(0.0..=1.0).contains(&p0)
    {
        return Err(AnalysisError::InvalidOption { name: "never_collided_fraction", reason: "must be in [0, 1]" });
    }
    if let Some(n) = ctx.density
        && !(n.is_finite() && n >= 0.0)
    {
        return Err(AnalysisError::InvalidOption { name: "density", reason: "must be finite and non-negative" });
    }
    let r = ctx.orbit_radius;
    let free = r.is_finite().then_some(2.0 * r * r);
    let growth = final_growth(points)?;
    let mut ev = StateEvidence {
        final_growth: growth,
        last_gamma: local_exponent(points, &ExponentOptions::default()).ok().and_then(|g| g.last().copied()),
        plateau: None,
        diffusivity: None,
        free_orbit_msd: free,
        plateau_over_free_orbit: None,
        never_collided_fraction: ctx.never_collided_fraction,
        density_from_never_collided: ctx.never_collided_fraction.and_then(|p0| density_from_never_collided(p0, r)),
        basis: None,
        reason: String::new(),
    };
    let Some(g) = growth else {
        ev.reason = "the curve spans less than two decades".into();
        return Ok(Classification { state: MotionState::Undetermined, evidence: ev });
    };
    let last_decade = FitWindow::Range { t_min: points[points.len() - 1].t / 10.0, t_max: points[points.len() - 1].t };
    let (sat, dif) = (opts.saturated(&g), opts.diffusive(&g));
    let state = if sat && dif {
        ev.reason = format!("final growth {:.3} +- {:.3} is consistent with both 0 and 1", g.gamma, g.gamma_err);
        MotionState::Undetermined
    } else if dif {
        ev.diffusivity = fit_long_time_diffusivity(points, &opts.diffusive_fit)
            .or_else(|_| {
                let o = FitOptions { window: last_decade, ..opts.diffusive_fit };
                fit_long_time_diffusivity(points, &o)
            })
            .ok();
        ev.reason = format!("MSD grows linearly: final growth {:.3} +- {:.3}", g.gamma, g.gamma_err);
        MotionState::Diffusive
    } else if sat {
        ev.plateau = fit_localisation_length(points, &opts.plateau_fit)
            .or_else(|_| {
                let o = FitOptions { window: last_decade, ..opts.plateau_fit };
                fit_localisation_length(points, &o)
            })
            .ok();
        ev.plateau_over_free_orbit = match (ev.plateau, free) {
            (Some(p), Some(f)) => Some(p.l2 / f),
            _ => None,
        };
        let head = format!("MSD saturates: final growth {:.3} +- {:.3}", g.gamma, g.gamma_err);
        let (state, basis, why) = if !r.is_finite() {
            (MotionState::Localised, SaturationBasis::StraightLines, "R = infinity has no orbiting state".to_string())
        } else if let Some(n) = ctx.density {
            let s = if n >= ctx.n_c { MotionState::Localised } else { MotionState::Orbiting };
            (s, SaturationBasis::Density, format!("density {n} vs n_c = {}", ctx.n_c))
        } else if let Some(n) = ev.density_from_never_collided {
            let s = if n >= ctx.n_c { MotionState::Localised } else { MotionState::Orbiting };
            (
                s,
                SaturationBasis::NeverCollided,
                format!("density {n:.4} implied by the never-collided fraction vs n_c = {}", ctx.n_c),
            )
        } else {
            let ratio = ev.plateau_over_free_orbit;
            let s = match ratio {
                Some(q) if (0.5..=2.0).contains(&q) => MotionState::Orbiting,
                _ => MotionState::Localised,
            };
            (s, SaturationBasis::Plateau, format!("plateau / 2R^2 = {ratio:?} (heuristic)"))
        };
        ev.basis = Some(basis);
        ev.reason = format!("{head}; {why}");
        state
    } else {
        ev.reason = format!(
            "final growth {:.3} +- {:.3} is neither 0 nor 1 ({})",
            g.gamma,
            g.gamma_err,
            if g.gamma > 1.0 { "superdiffusive" } else { "subdiffusive: run longer" }
        );
        MotionState::Undetermined
    };
    Ok(Classification { state, evidence: ev })
}

/// Whether one task's tracers are trapped (their MSD saturates) or mobile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mobility {
    /// The task's own MSD saturates.
    Trapped,
    /// It does not (it is still growing at the end).
    Mobile,
    /// The curve is too short to tell.
    Undetermined,
}

/// A task's mobility with its evidence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TaskClass {
    /// Trapped or mobile.
    pub mobility: Mobility,
    /// Growth over the last two decades.
    pub final_growth: Option<FinalGrowth>,
}

/// Trapped if the task's MSD saturates (its [`envelope_growth`] is consistent with 0
/// in the sense of [`classify_state`]), mobile otherwise: the paper's selection of
/// tracers on the infinite cluster ("the individual MSD does not saturate in the
/// simulation time").
pub fn classify_task(points: &[MsdPoint], opts: &ClassifyOptions) -> Result<TaskClass> {
    opts.check()?;
    let g = envelope_growth(points)?;
    let mobility = match &g {
        None => Mobility::Undetermined,
        Some(g) if opts.saturated(g) => Mobility::Trapped,
        Some(_) => Mobility::Mobile,
    };
    Ok(TaskClass { mobility, final_growth: g })
}

/// Growth of the envelope over the last two decades: [`final_growth`] with each
/// decade's largest MSD in place of its mean (the error is that of the two maxima).
///
/// One task's curve is a few tracers' own: a bounded oscillation (a free orbit,
/// `2 R^2 (1 - cos(t / R))`, or an orbit around a small cluster) does not average out
/// across tracers, and sampled at ten log-spaced lags a decade it aliases: the
/// decade means of a free orbit at R = 1 differ by 20-60% from decade to decade,
/// a growth of up to +-0.2, beyond the slack of "saturated". The largest value of a
/// decade is the envelope, which for a bounded curve does not grow.
pub fn envelope_growth(points: &[MsdPoint]) -> Result<Option<FinalGrowth>> {
    decade_growth(points, |w| {
        let top = w.iter().fold(w[0], |a, &b| if b.msd > a.msd { b } else { a });
        (top.msd, top.msd_err)
    })
}

/// Mean of the curves of several tasks, each task weighing the same, over the lags
/// they share (the common prefix; the lag grids must agree to a relative 1e-9). The
/// error is the standard error from the spread across tasks, `sd / sqrt(m)`; with one
/// task its own error is kept.
pub fn average_msd(curves: &[&[MsdPoint]]) -> Result<Vec<MsdPoint>> {
    let first = curves.first().ok_or(AnalysisError::Empty)?;
    for c in curves {
        validate_with(c, 1, false)?;
    }
    let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
    for (ci, c) in curves.iter().enumerate() {
        for i in 0..len {
            if (c[i].t - first[i].t).abs() > 1e-9 * first[i].t {
                return Err(AnalysisError::LagMismatch { curve: ci, t: c[i].t, expected: first[i].t });
            }
        }
    }
    if curves.len() == 1 {
        return Ok(first[..len].to_vec());
    }
    Ok((0..len)
        .map(|i| {
            let v: Vec<f64> = curves.iter().map(|c| c[i].msd).collect();
            let (msd, sem) = mean_and_sem(&v).unwrap_or((v[0], 0.0));
            MsdPoint { t: first[i].t, msd, msd_err: sem }
        })
        .collect())
}

/// Mean and standard error of the mean (`sd / sqrt(m)`, `m >= 2`) of independent
/// estimates, e.g. one D per task. `None` for fewer than 2 values or non-finite ones.
pub fn mean_and_sem(values: &[f64]) -> Option<(f64, f64)> {
    if values.len() < 2 || values.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let m = values.len() as f64;
    let mean = values.iter().sum::<f64>() / m;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (m - 1.0);
    Some((mean, (var / m).sqrt()))
}

/// The MSD averaged over the mobile tasks only (the paper's infinite-cluster average).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubsetAverage {
    /// Averaged curve (empty when no task is mobile).
    pub msd: Vec<MsdPoint>,
    /// Indices of the mobile tasks.
    pub mobile: Vec<usize>,
    /// Indices of the trapped tasks.
    pub trapped: Vec<usize>,
    /// Indices of tasks too short to classify.
    pub undetermined: Vec<usize>,
}

/// Classifies every task with [`classify_task`] and averages the mobile ones with
/// [`average_msd`].
pub fn mobile_average(curves: &[&[MsdPoint]], opts: &ClassifyOptions) -> Result<SubsetAverage> {
    let mut out = SubsetAverage { msd: Vec::new(), mobile: Vec::new(), trapped: Vec::new(), undetermined: Vec::new() };
    for (i, c) in curves.iter().enumerate() {
        match classify_task(c, opts)?.mobility {
            Mobility::Mobile => out.mobile.push(i),
            Mobility::Trapped => out.trapped.push(i),
            Mobility::Undetermined => out.undetermined.push(i),
        }
    }
    if !out.mobile.is_empty() {
        let sel: Vec<&[MsdPoint]> = out.mobile.iter().map(|&i| curves[i]).collect();
        out.msd = average_msd(&sel)?;
    }
    Ok(out)
}

#[cfg(test)]
mod tests;
