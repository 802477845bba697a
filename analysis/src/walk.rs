//! The walk dimension d_w of the infinite cluster at a meandering transition, and the
//! exponents that follow from it: `delta r_inf^2(t) ~ t^(2/d_w)` for the MSD averaged
//! over the mobile tasks (the paper's infinite-cluster average), `z = 2 d_w /
//! (2 + d_f - d)` with `d_f = 91/48`, `d = 2`, and `mu = (z - 2)(nu - beta/2)`.
//!
//! # The window (a rule, not a choice by eye)
//! The exponent `gamma_inf = 2/d_w` is the least-squares slope of `ln MSD` against
//! `ln t` over the lags in `[t_lo, t_hi]`:
//! - `t_hi` = `end_fraction` (1/100) of the run's length `T` (the last lag): at lags
//!   near `T` a time average has few independent origins and the mobile selection
//!   favours the tracers that moved late, and `gamma_inf` rises (the paper's Fig. 6b);
//! - `t_lo` = the larger of `t_min` (100, a decade past the orbiting maximum at
//!   `t ~ 10`) and `t_hi / 10^max_decades` (3 decades at most), so that longer runs
//!   drop the early, pre-asymptotic lags;
//! - at least `min_decades` (1) between them, else the runs are too short.
//!
//! # Errors
//! The delete-one jackknife over tasks ([`stats::jackknife`]): it keeps the strong
//! correlation between the lags of one task, which a fit's covariance would not.
//! The drift check is the jackknifed difference of the slopes of the window's two
//! halves (log-midpoint): a plateau has none within its error.

use crate::msd::MsdPoint;
use crate::stats::{self, WeightedMean};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Fractal dimension of the 2D percolation cluster.
pub const D_F: f64 = 91.0 / 48.0;

/// The window and sample rules (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WalkOptions {
    pub t_min: f64,
    pub end_fraction: f64,
    pub max_decades: f64,
    pub min_decades: f64,
    /// The fewest mobile tasks a jackknife is run on.
    pub min_tasks: usize,
}

impl Default for WalkOptions {
    fn default() -> Self {
        Self { t_min: 100.0, end_fraction: 0.01, max_decades: 3.0, min_decades: 1.0, min_tasks: 8 }
    }
}

/// Why no d_w.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum WalkError {
    #[error("{got} mobile {noun}: need at least {need} for a jackknife", noun = if *.got == 1 { "task" } else { "tasks" })]
    TooFewTasks { got: usize, need: usize },
    #[error(
        "the runs are too short: T/{inv:.0} = {t_hi:.3e} leaves {decades:.2} decades above t = {t_lo:.3e}, need {need}",
        inv = 1.0 / .end_fraction
    )]
    TooShort { t_lo: f64, t_hi: f64, decades: f64, need: f64, end_fraction: f64 },
    #[error("the mobile tasks' curves have different lags or non-positive MSD values in the window")]
    BadCurves,
    #[error("the MSD does not grow over the window (slope {0:.3}): no walk dimension")]
    NotGrowing(f64),
    #[error("invalid options: {0}")]
    Invalid(&'static str),
}

/// The slopes of the window's two halves and their difference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Drift {
    pub gamma_early: f64,
    pub gamma_late: f64,
    /// `gamma_late - gamma_early`.
    pub diff: f64,
    /// Its jackknife error.
    pub diff_err: f64,
}

/// d_w of one grid point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WalkDimension {
    pub d_w: f64,
    /// Jackknife standard error.
    pub err: f64,
    /// `2 / d_w`.
    pub gamma: f64,
    pub gamma_err: f64,
    /// First and last lag of the window.
    pub t_window: (f64, f64),
    /// Lags in the window.
    pub lags: usize,
    /// Mobile tasks averaged.
    pub tasks: usize,
    pub drift: Drift,
}

/// d_w from the mobile tasks' TA curves (module docs). The curves must share their
/// lag grid (the common prefix is used); the run's length is the last common lag.
/// Long on purpose: the recipe's steps in order (window, fit, jackknife, drift), each commented.
pub fn walk_dimension(curves: &[&[MsdPoint]], opts: &WalkOptions) -> Result<WalkDimension, WalkError> {
    if !(opts.t_min > 0.0
        && opts.end_fraction > 0.0
        && opts.end_fraction <= 1.0
        && opts.min_decades > 0.0
        && opts.max_decades >= opts.min_decades
        && opts.min_tasks >= 2)
    {
        return Err(WalkError::Invalid(
            "need t_min > 0, 0 < end_fraction <= 1, 0 < min_decades <= max_decades, min_tasks >= 2",
        ));
    }
    let m = curves.len();
    if m < opts.min_tasks {
        return Err(WalkError::TooFewTasks { got: m, need: opts.min_tasks });
    }
    let len = curves.iter().map(|c| c.len()).min().unwrap_or(0);
    if len < 2 {
        return Err(WalkError::BadCurves);
    }
    let lags: Vec<f64> = curves[0][..len].iter().map(|p| p.t).collect();
    if curves.iter().any(|c| c[..len].iter().zip(&lags).any(|(p, t)| (p.t - t).abs() > 1e-9 * t)) {
        return Err(WalkError::BadCurves);
    }
    let t_run = lags[len - 1];
    let t_hi = opts.end_fraction * t_run;
    let t_lo = opts.t_min.max(t_hi / 10f64.powf(opts.max_decades));
    let i0 = lags.partition_point(|&t| t < t_lo * (1.0 - 1e-9));
    let i1 = lags.partition_point(|&t| t <= t_hi * (1.0 + 1e-9));
    let decades = if i1 > i0 + 1 { (lags[i1 - 1] / lags[i0]).log10() } else { 0.0 };
    if decades < opts.min_decades - 1e-9 {
        return Err(WalkError::TooShort {
            t_lo,
            t_hi,
            decades,
            need: opts.min_decades,
            end_fraction: opts.end_fraction,
        });
    }
    // Per lag of the window: the sum over tasks, so that a leave-one-out mean is one
    // subtraction.
    let window: Vec<Vec<f64>> = curves.iter().map(|c| c[i0..i1].iter().map(|p| p.msd).collect()).collect();
    if window.iter().flatten().any(|v| !(v.is_finite() && *v >= 0.0)) {
        return Err(WalkError::BadCurves);
    }
    let sums: Vec<f64> = (0..i1 - i0).map(|j| window.iter().map(|w| w[j]).sum()).collect();
    let x: Vec<f64> = lags[i0..i1].iter().map(|t| t.ln()).collect();
    let mid = 0.5 * (x[0] + x[x.len() - 1]);
    let split = x.partition_point(|&v| v < mid);
    let mean_without = |skip: Option<usize>| -> Option<Vec<f64>> {
        let (k, sub): (f64, Option<&Vec<f64>>) = match skip {
            None => (m as f64, None),
            Some(i) => ((m - 1) as f64, Some(&window[i])),
        };
        let y: Vec<f64> = sums.iter().enumerate().map(|(j, s)| (s - sub.map_or(0.0, |w| w[j])) / k).collect();
        y.iter().all(|v| *v > 0.0).then(|| y.iter().map(|v| v.ln()).collect())
    };
    let slope = |x: &[f64], y: &[f64]| stats::fit_line(x, y, &vec![1.0; x.len()]).map(|l| l.b);
    let gamma_of = |skip| mean_without(skip).and_then(|y| slope(&x, &y));
    let (gamma, gamma_err) = stats::jackknife(m, gamma_of).ok_or(WalkError::BadCurves)?;
    if gamma.is_nan() || gamma <= 0.0 {
        return Err(WalkError::NotGrowing(gamma));
    }
    let (d_w, err) = stats::jackknife(m, |skip| gamma_of(skip).filter(|g| *g > 0.0).map(|g| 2.0 / g))
        .ok_or(WalkError::NotGrowing(gamma))?;
    let halves = |skip| {
        let y = mean_without(skip)?;
        let early = if split >= 2 { slope(&x[..split], &y[..split])? } else { f64::NAN };
        let late = if x.len() - split >= 2 { slope(&x[split..], &y[split..])? } else { f64::NAN };
        Some((early, late))
    };
    let (gamma_early, gamma_late) = halves(None).unwrap_or((f64::NAN, f64::NAN));
    let (diff, diff_err) = stats::jackknife(m, |skip| halves(skip).map(|(e, l)| l - e)).unwrap_or((f64::NAN, f64::NAN));
    Ok(WalkDimension {
        d_w,
        err,
        gamma,
        gamma_err,
        t_window: (lags[i0], lags[i1 - 1]),
        lags: i1 - i0,
        tasks: m,
        drift: Drift { gamma_early, gamma_late, diff, diff_err },
    })
}

/// Several radii's d_w (universality: one value), by weighted mean with its
/// consistency check; `None` for no estimate.
pub fn combine(estimates: &[(f64, f64)]) -> Option<WeightedMean> {
    stats::weighted_mean(estimates)
}

/// `z = 2 d_w / (2 + d_f - d)` in `d = 2` and its error.
pub fn dynamic_exponent(d_w: f64, err: f64) -> (f64, f64) {
    let k = 2.0 / (2.0 + D_F - 2.0);
    (k * d_w, k * err)
}

/// `mu = (z - 2)(nu - beta/2)` and its error.
pub fn conductivity_exponent(z: f64, err: f64, nu: f64, beta: f64) -> (f64, f64) {
    let k = nu - beta / 2.0;
    ((z - 2.0) * k, err * k)
}

#[cfg(test)]
mod tests;
