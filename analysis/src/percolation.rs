//! Static continuum percolation of overlapping unit discs: the geometry behind the
//! transition lines of the state diagram.
//!
//! Obstacles are discs of radius 1 whose centres form a Poisson point process of
//! intensity `n` (MODEL.md). Two discs overlap when their centres are at most 2 apart.
//! In two dimensions the discs percolate exactly when their complement (the void) stops
//! percolating, so the disc threshold is also the void's localisation threshold
//! (Mertens & Moore 2012: `eta_c = pi n_c = 1.12808737`, `n_c = 0.3590814`). The halo
//! argument of the paper turns it into the meandering line
//! `n_m(R) = n_c / (1 + R)^2` ([`meandering_density`]).
//!
//! # Method
//! * **Samples.** A periodic square box of side `L`. Sample `k` of size `L` has its own
//!   `Pcg64`, seeded by a SplitMix64-style hash of `(seed, L, k)` ([`sample_seed`]), so
//!   every number here is a pure function of the configuration, whatever the number of
//!   rayon threads.
//! * **Newman-Ziff in the continuum.** Uniform disc centres are added one at a time (a
//!   sequence of i.i.d. uniform points is already in random order). Each new disc is
//!   joined to the earlier discs that overlap it, found with a cell list of cell side
//!   `>= 2`, in a union-find whose nodes carry their displacement vector to the root in
//!   the unwrapped plane. Joining two discs already in one cluster whose tree
//!   displacement differs from the direct (minimum-image) one by a non-zero lattice
//!   vector `(m_x L, m_y L)` means the cluster wraps around the torus; `m_x != 0` is a
//!   wrap in `x`. The number of discs `N_k` present when the first wrap appears gives
//!   the sample's critical density `n_k = N_k / L^2`.
//! * **Wrapping criterion** ([`Wrapping`]): by default a wrap along `x` (one fixed
//!   direction, Newman & Ziff's `R^(1)`), whose universal value at `n_c` (about 0.52 for
//!   a square torus) is close to 1/2, so the finite-size shift is small. `Either`
//!   (a wrap in `x` or `y`) is available too.
//! * **Estimate per size.** The grand-canonical wrapping probability `R_L(n)` at a
//!   fixed density (Poisson(n L^2) discs) is the exact Poisson average of the empirical
//!   distribution function of the `N_k`. `n_L` is where `R_L(n_L)` equals the
//!   criterion's universal value at the threshold on a square torus (`R^(1) =
//!   0.521058` for `x`, `R^(e) = 0.690474` for either), Newman & Ziff's choice, whose
//!   finite-size shift is of higher order than `L^(-1/nu)`. The naive `R_L = 1/2`
//!   (the median) and the mean first-wrap density are reported too: measured here they
//!   approach `n_c` non-monotonically (above it at `L = 16`, below it at `L >= 64`),
//!   so a single-power extrapolation of them is biased by about `1e-3`. The error of
//!   `n_L` is the delta-method error of a quantile, `sqrt(R (1 - R) / K) / R_L'(n_L)`.
//!   A few points of `R_L(n)` near `n_L` are kept as [`WrapPoint`]s.
//! * **Extrapolation.** A weighted least-squares fit `n_L = n_c + a L^(-1/nu)` with the
//!   2D percolation exponent `nu = 4/3`. Its standard errors are multiplied by
//!   `sqrt(chi2/dof)` when that exceeds 1 (Birge ratio), so a poor fit widens the error
//!   bar instead of hiding behind it.
//!
//! The module is pure: no I/O, no clock. Rayon parallelises over samples only.

use std::f64::consts::PI;

use crate::meandering_density;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use sim_core::math;
use thiserror::Error;

/// Correlation-length exponent of 2D percolation.
pub const NU_2D: f64 = 4.0 / 3.0;
/// Smallest accepted box side: the cell list needs at least 3 cells of side >= 2 per
/// direction, so that the 3x3 neighbourhood of a cell never repeats a cell.
pub const MIN_BOX_SIDE: f64 = 6.0;
/// Largest accepted box side: a sample's memory grows as L^2 (about 0.6 GB at
/// 1e4, the paper's box; 60 GB at 1e5).
pub const MAX_BOX_SIDE: f64 = 1e4;
/// A sample that has not wrapped at this density is reported as an error (at this
/// density the void fraction is `exp(-5 pi)`, so it does not happen for any sane size).
pub const MAX_DENSITY: f64 = 5.0;

/// Errors of the percolation analysis.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PercolationError {
    /// A box side that is not finite or outside [`MIN_BOX_SIDE`, `MAX_BOX_SIDE`].
    #[error("box side {0:e} is invalid: it must be finite, at least {MIN_BOX_SIDE} and at most {MAX_BOX_SIDE:e}")]
    InvalidSize(f64),
    /// The same box side was asked for twice.
    #[error("box side {0} is listed twice")]
    DuplicateSize(f64),
    /// Too few sizes for the extrapolation (two parameters need at least three sizes).
    #[error("need at least {need} box sizes, got {got}")]
    TooFewSizes { need: usize, got: usize },
    /// Too few samples per size for an error bar.
    #[error("need at least {need} samples per size, got {got}")]
    TooFewSamples { need: usize, got: usize },
    /// A disc centre is not finite.
    #[error("disc {0} has a non-finite centre")]
    InvalidPosition(usize),
    /// A sample did not wrap below [`MAX_DENSITY`].
    #[error("a sample of side {0} did not wrap below density {MAX_DENSITY}")]
    NoWrap(f64),
    /// The weighted fit is singular (all sizes equal or zero error bars).
    #[error("the finite-size fit is singular")]
    SingularFit,
    /// A rayon pool could not be built.
    #[error("thread pool: {0}")]
    ThreadPool(String),
}

/// Which wrapping event defines a sample's critical density.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Wrapping {
    /// A cluster wraps around the torus along `x` (winding number `m_x != 0`).
    #[default]
    Horizontal,
    /// A cluster wraps along `x` or along `y`.
    Either,
}

/// Configuration of [`estimate_threshold`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PercolationConfig {
    /// Box sides `L` (at least three distinct values, each >= [`MIN_BOX_SIDE`]).
    pub sizes: Vec<f64>,
    /// Samples per size (at least 2).
    pub samples: usize,
    /// Master seed.
    pub seed: u64,
    /// Wrapping criterion.
    pub wrapping: Wrapping,
}

impl Default for PercolationConfig {
    /// Defaults measured in release mode on the shared 2-core machine: 10-15 s, and
    /// `n_c` = 0.35906(53), 0.35923(53), 0.35852(53) for seeds 1, 2, 3 (reference
    /// 0.3590814), i.e. within 0.2% and within 1.1 error bars.
    fn default() -> Self {
        Self { sizes: vec![16.0, 32.0, 64.0, 128.0], samples: 4000, seed: 1, wrapping: Wrapping::Horizontal }
    }
}

/// One point of the grand-canonical wrapping probability `R_L(n)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WrapPoint {
    /// Density.
    pub n: f64,
    /// Probability that Poisson(n L^2) discs wrap (per the chosen criterion).
    pub r: f64,
    /// Its standard error, `sqrt(r (1 - r) / samples)`.
    pub r_err: f64,
}

/// The threshold estimate for one box side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SizeEstimate {
    /// Box side.
    pub l: f64,
    /// Number of samples.
    pub samples: usize,
    /// Density where the grand-canonical `R_L(n)` equals the criterion's universal
    /// value at the threshold (the estimate used in the extrapolation).
    pub n_l: f64,
    /// Standard error of `n_l`.
    pub n_l_err: f64,
    /// Mean per-sample critical density (microcanonical first-wrap density).
    pub n_mean: f64,
    /// Standard error of `n_mean`.
    pub n_mean_err: f64,
    /// Standard deviation of the per-sample critical densities (the transition width).
    pub width: f64,
    /// Median per-sample critical density (where the empirical wrapping fraction is
    /// 1/2; its shift from `n_c` is of order `L^(-1/nu)`).
    pub n_median: f64,
    /// Grand-canonical wrapping probability at densities around `n_l`.
    pub curve: Vec<WrapPoint>,
}

/// The result of [`estimate_threshold`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PercolationResult {
    /// Extrapolated threshold density.
    pub n_c: f64,
    /// Its standard error (Birge-inflated when `chi2 / dof > 1`).
    pub n_c_err: f64,
    /// `pi n_c`.
    pub eta_c: f64,
    /// `pi n_c_err`.
    pub eta_c_err: f64,
    /// Finite-size amplitude `a` in `n_L = n_c + a L^(-1/nu)`.
    pub amplitude: f64,
    /// Its standard error.
    pub amplitude_err: f64,
    /// Exponent used in the extrapolation.
    pub nu: f64,
    /// Chi-square of the extrapolation.
    pub chi2: f64,
    /// Degrees of freedom of the extrapolation.
    pub dof: usize,
    /// Wrapping criterion.
    pub wrapping: Wrapping,
    /// Master seed.
    pub seed: u64,
    /// Per-size estimates, in the order of the configuration.
    pub sizes: Vec<SizeEstimate>,
}

/// One point of a meandering line `n_m(R)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanderPoint {
    /// Orbit radius.
    pub r: f64,
    /// `n_c / (1 + R)^2`.
    pub n_m: f64,
    /// `n_c_err / (1 + R)^2`.
    pub n_m_err: f64,
}

/// [`meandering_density`] for several radii, with the propagated error.
pub fn meandering_line(n_c: f64, n_c_err: f64, radii: &[f64]) -> Vec<MeanderPoint> {
    radii
        .iter()
        .map(|&r| MeanderPoint { r, n_m: meandering_density(n_c, r), n_m_err: meandering_density(n_c_err, r) })
        .collect()
}

/// SplitMix64 finaliser.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of sample `index` of box side `l`: a SplitMix64 chain over
/// `(seed, bits of l, index)`.
pub fn sample_seed(seed: u64, l: f64, index: u64) -> u64 {
    splitmix64(splitmix64(splitmix64(seed) ^ l.to_bits()) ^ index)
}

/// The first wrapping events of a sequence of discs added in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct WrapEvents {
    /// Number of discs present when a cluster first wraps along `x`.
    pub x: Option<usize>,
    /// Number of discs present when a cluster first wraps along `y`.
    pub y: Option<usize>,
}

impl WrapEvents {
    /// The first event of the given criterion.
    pub fn first(&self, wrapping: Wrapping) -> Option<usize> {
        match wrapping {
            Wrapping::Horizontal => self.x,
            Wrapping::Either => match (self.x, self.y) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            },
        }
    }
}

/// Union-find over discs with displacement to the parent in the unwrapped plane, and an
/// incremental cell list. Reused between samples to avoid reallocation.
#[derive(Debug, Default)]
struct Clusters {
    l: f64,
    ncell: usize,
    cell: f64,
    pos: Vec<[f64; 2]>,
    parent: Vec<u32>,
    /// `u(i) - u(parent(i))` in the unwrapped frame of the cluster.
    off: Vec<[f64; 2]>,
    size: Vec<u32>,
    cells: Vec<Vec<u32>>,
    events: WrapEvents,
}

impl Clusters {
    fn reset(&mut self, l: f64) {
        self.l = l;
        // l >= MIN_BOX_SIDE, so ncell >= 3 and the cell side is >= 2.
        self.ncell = ((l / 2.0).floor() as usize).max(3);
        self.cell = l / self.ncell as f64;
        self.pos.clear();
        self.parent.clear();
        self.off.clear();
        self.size.clear();
        let want = self.ncell * self.ncell;
        self.cells.truncate(want);
        for c in &mut self.cells {
            c.clear();
        }
        self.cells.resize_with(want, Vec::new);
        self.events = WrapEvents::default();
    }

    fn find(&mut self, i: usize) -> (usize, [f64; 2]) {
        let mut r = i;
        let mut acc = [0.0, 0.0];
        while self.parent[r] as usize != r {
            acc[0] += self.off[r][0];
            acc[1] += self.off[r][1];
            r = self.parent[r] as usize;
        }
        // Path compression: point every node on the path straight at the root.
        let mut cur = i;
        let mut rem = acc;
        while self.parent[cur] as usize != cur {
            let next = self.parent[cur] as usize;
            let o = self.off[cur];
            self.parent[cur] = r as u32;
            self.off[cur] = rem;
            rem = [rem[0] - o[0], rem[1] - o[1]];
            cur = next;
        }
        (r, acc)
    }

    fn min_image(&self, d: f64) -> f64 {
        d - self.l * (d / self.l).round()
    }

    fn cell_of(&self, x: f64) -> usize {
        ((x / self.cell).floor() as usize).min(self.ncell - 1)
    }

    /// Adds a disc whose centre is already reduced into `[0, l)^2`; returns the events.
    fn add(&mut self, p: [f64; 2]) {
        let a = self.pos.len();
        self.pos.push(p);
        self.parent.push(a as u32);
        self.off.push([0.0, 0.0]);
        self.size.push(1);
        let n = self.ncell;
        let (cx, cy) = (self.cell_of(p[0]), self.cell_of(p[1]));
        for dy in [n - 1, 0, 1] {
            for dx in [n - 1, 0, 1] {
                let c = ((cy + dy) % n) * n + (cx + dx) % n;
                for k in 0..self.cells[c].len() {
                    let b = self.cells[c][k] as usize;
                    let q = self.pos[b];
                    let delta = [self.min_image(q[0] - p[0]), self.min_image(q[1] - p[1])];
                    if delta[0] * delta[0] + delta[1] * delta[1] <= 4.0 {
                        self.join(a, b, delta);
                    }
                }
            }
        }
        let c = cy * n + cx;
        self.cells[c].push(a as u32);
    }

    /// Joins discs `a` and `b` with `u(b) - u(a) = delta`.
    fn join(&mut self, a: usize, b: usize, delta: [f64; 2]) {
        let (ra, oa) = self.find(a);
        let (rb, ob) = self.find(b);
        if ra != rb {
            // u(rb) - u(ra) in the frame where u(b) = u(a) + delta.
            let d = [delta[0] - ob[0] + oa[0], delta[1] - ob[1] + oa[1]];
            if self.size[ra] >= self.size[rb] {
                self.parent[rb] = ra as u32;
                self.off[rb] = d;
                self.size[ra] += self.size[rb];
            } else {
                self.parent[ra] = rb as u32;
                self.off[ra] = [-d[0], -d[1]];
                self.size[rb] += self.size[ra];
            }
        } else {
            let mx = ((ob[0] - oa[0] - delta[0]) / self.l).round();
            let my = ((ob[1] - oa[1] - delta[1]) / self.l).round();
            let count = self.pos.len();
            if mx != 0.0 && self.events.x.is_none() {
                self.events.x = Some(count);
            }
            if my != 0.0 && self.events.y.is_none() {
                self.events.y = Some(count);
            }
        }
    }
}

fn check_size(l: f64) -> Result<(), PercolationError> {
    if l.is_finite() && (MIN_BOX_SIDE..=MAX_BOX_SIDE).contains(&l) {
        Ok(())
    } else {
        Err(PercolationError::InvalidSize(l))
    }
}

/// Adds the discs `centres` (any real coordinates; they are reduced modulo `l`) to an
/// empty periodic box of side `l` in the given order and reports the first wrapping
/// events. Useful for hand-made configurations.
pub fn wrap_events(centres: &[[f64; 2]], l: f64) -> Result<WrapEvents, PercolationError> {
    check_size(l)?;
    let mut cl = Clusters::default();
    cl.reset(l);
    for (i, c) in centres.iter().enumerate() {
        if !(c[0].is_finite() && c[1].is_finite()) {
            return Err(PercolationError::InvalidPosition(i));
        }
        cl.add([c[0].rem_euclid(l) % l, c[1].rem_euclid(l) % l]);
    }
    Ok(cl.events)
}

/// Critical disc count of one random sample: uniform discs are added until the first
/// wrap of the given criterion.
fn sample_critical_count(cl: &mut Clusters, l: f64, seed: u64, wrapping: Wrapping) -> Result<usize, PercolationError> {
    let mut rng = Pcg64::seed_from_u64(seed);
    cl.reset(l);
    let cap = (MAX_DENSITY * l * l).ceil() as usize;
    while cl.pos.len() < cap {
        let x: f64 = rng.random::<f64>() * l;
        let y: f64 = rng.random::<f64>() * l;
        // random() is in [0, 1); the product can round up to l.
        cl.add([if x < l { x } else { 0.0 }, if y < l { y } else { 0.0 }]);
        if let Some(k) = cl.events.first(wrapping) {
            return Ok(k);
        }
    }
    Err(PercolationError::NoWrap(l))
}

/// Per-sample critical disc counts of `samples` samples of side `l` (in sample order,
/// independent of the rayon pool it runs on).
pub fn critical_counts(l: f64, samples: usize, seed: u64, wrapping: Wrapping) -> Result<Vec<usize>, PercolationError> {
    check_size(l)?;
    (0..samples as u64)
        .into_par_iter()
        .map_init(Clusters::default, |cl, k| sample_critical_count(cl, l, sample_seed(seed, l, k), wrapping))
        .collect()
}

/// Grand-canonical wrapping probability at density `n` for box side `l` from sorted
/// per-sample critical counts: `sum_N Poisson(N; n l^2) F(N)` with `F` the empirical
/// distribution function of the counts.
pub fn wrapping_probability(sorted_counts: &[usize], l: f64, n: f64) -> f64 {
    if sorted_counts.is_empty() || !(n.is_finite() && n > 0.0) {
        return 0.0;
    }
    let lambda = n * l * l;
    let total = sorted_counts.len() as f64;
    let span = 12.0 * lambda.sqrt() + 12.0;
    let lo = (lambda - span).max(0.0).floor() as usize;
    let hi = (lambda + span).ceil() as usize;
    let ln_lambda = math::ln(lambda);
    let mut r = 0.0;
    // The Poisson mass outside [lo, hi] (12 standard deviations) is negligible.
    let mut idx = sorted_counts.partition_point(|&c| c < lo);
    for k in lo..=hi {
        while idx < sorted_counts.len() && sorted_counts[idx] <= k {
            idx += 1;
        }
        let f = idx as f64 / total;
        let kf = k as f64;
        let ln_p = kf * ln_lambda - lambda - libm::lgamma(kf + 1.0);
        r += math::exp(ln_p) * f;
    }
    r.min(1.0)
}

fn mean_sd(x: &[f64]) -> (f64, f64) {
    let m = x.len() as f64;
    let mean = x.iter().sum::<f64>() / m;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (m - 1.0);
    (mean, var.sqrt())
}

/// Universal wrapping probability at the threshold on a square torus (Pinson 1994;
/// Newman & Ziff 2001): `R^(1)` for a wrap along one given direction.
pub const R_STAR_HORIZONTAL: f64 = 0.521_058_290;
/// Universal wrapping probability at the threshold on a square torus for a wrap along
/// either direction, `R^(e)`.
pub const R_STAR_EITHER: f64 = 0.690_473_725;

impl Wrapping {
    /// The universal value of the wrapping probability at the threshold on a square
    /// torus for this criterion.
    pub fn universal_value(self) -> f64 {
        match self {
            Wrapping::Horizontal => R_STAR_HORIZONTAL,
            Wrapping::Either => R_STAR_EITHER,
        }
    }
}

/// The density where the grand-canonical `R_L(n)` equals `target`, by bisection.
fn crossing(sorted_counts: &[usize], l: f64, target: f64) -> f64 {
    let area = l * l;
    let first = sorted_counts[0] as f64 / area;
    let last = sorted_counts[sorted_counts.len() - 1] as f64 / area;
    let (mut lo, mut hi) = (0.5 * first, 2.0 * last + 1.0 / area);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if wrapping_probability(sorted_counts, l, mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-13 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// Estimate for one box side from `samples` random samples.
///
/// `n_l` is the density where the grand-canonical wrapping probability equals the
/// criterion's universal value at the threshold ([`Wrapping::universal_value`]); by
/// construction its finite-size shift is of higher order than `L^(-1/nu)` (Newman &
/// Ziff 2001), so the extrapolation has little to do. Its error is the delta-method
/// error of a quantile, `sqrt(R (1 - R) / samples) / R'(n_l)`.
pub fn estimate_size(l: f64, samples: usize, seed: u64, wrapping: Wrapping) -> Result<SizeEstimate, PercolationError> {
    if samples < 2 {
        return Err(PercolationError::TooFewSamples { need: 2, got: samples });
    }
    let mut counts = critical_counts(l, samples, seed, wrapping)?;
    let area = l * l;
    let dens: Vec<f64> = counts.iter().map(|&c| c as f64 / area).collect();
    let (n_mean, width) = mean_sd(&dens);
    counts.sort_unstable();
    let mid = samples / 2;
    let n_median =
        if samples % 2 == 1 { counts[mid] as f64 / area } else { 0.5 * (counts[mid - 1] + counts[mid]) as f64 / area };
    let target = wrapping.universal_value();
    let n_l = crossing(&counts, l, target);
    // Slope of R_L at the crossing over a step of a quarter of the transition width
    // (at least the Poisson smoothing width sqrt(n) / L and one count).
    let h = (0.25 * width).max(n_l.sqrt() / l).max(1.0 / area);
    let slope = (wrapping_probability(&counts, l, n_l + h) - wrapping_probability(&counts, l, n_l - h)) / (2.0 * h);
    let n_l_err = if slope > 0.0 {
        (target * (1.0 - target) / samples as f64).sqrt() / slope
    } else {
        // A degenerate staircase (all samples alike): fall back to the spread.
        width / (samples as f64).sqrt()
    };
    let curve = (-6..=6)
        .map(|j| {
            let n = n_l + 0.5 * f64::from(j) * width;
            let r = wrapping_probability(&counts, l, n);
            WrapPoint { n, r, r_err: (r * (1.0 - r) / samples as f64).sqrt() }
        })
        .filter(|p| p.n > 0.0)
        .collect();
    Ok(SizeEstimate {
        l,
        samples,
        n_l,
        n_l_err,
        n_mean,
        n_mean_err: width / (samples as f64).sqrt(),
        width,
        n_median,
        curve,
    })
}

/// Weighted least-squares fit `y = c + a x`; returns `(c, c_err, a, a_err, chi2)` with
/// plain (not inflated) errors.
fn weighted_line(x: &[f64], y: &[f64], s: &[f64]) -> Option<(f64, f64, f64, f64, f64)> {
    let (mut sw, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..x.len() {
        let w = 1.0 / (s[i] * s[i]);
        if !w.is_finite() {
            return None;
        }
        sw += w;
        sx += w * x[i];
        sy += w * y[i];
        sxx += w * x[i] * x[i];
        sxy += w * x[i] * y[i];
    }
    let det = sw * sxx - sx * sx;
    if !(det.is_finite() && det > 0.0) || det <= 1e-12 * sw * sxx {
        return None;
    }
    let a = (sw * sxy - sx * sy) / det;
    let c = (sxx * sy - sx * sxy) / det;
    let chi2 = (0..x.len()).map(|i| ((y[i] - c - a * x[i]) / s[i]).powi(2)).sum();
    Some((c, (sxx / det).sqrt(), a, (sw / det).sqrt(), chi2))
}

/// Fits `n_L = n_c + a L^(-1/nu)` to per-size estimates (weights `1 / n_l_err^2`).
pub fn extrapolate(
    sizes: Vec<SizeEstimate>,
    nu: f64,
    wrapping: Wrapping,
    seed: u64,
) -> Result<PercolationResult, PercolationError> {
    if sizes.len() < 3 {
        return Err(PercolationError::TooFewSizes { need: 3, got: sizes.len() });
    }
    let x: Vec<f64> = sizes.iter().map(|s| math::pow(s.l, -1.0 / nu)).collect();
    let y: Vec<f64> = sizes.iter().map(|s| s.n_l).collect();
    let e: Vec<f64> = sizes.iter().map(|s| s.n_l_err).collect();
    let (c, c_err, a, a_err, chi2) = weighted_line(&x, &y, &e).ok_or(PercolationError::SingularFit)?;
    let dof = sizes.len() - 2;
    let birge = (chi2 / dof as f64).sqrt().max(1.0);
    Ok(PercolationResult {
        n_c: c,
        n_c_err: c_err * birge,
        eta_c: PI * c,
        eta_c_err: PI * c_err * birge,
        amplitude: a,
        amplitude_err: a_err * birge,
        nu,
        chi2,
        dof,
        wrapping,
        seed,
        sizes,
    })
}

/// The full analysis: per-size estimates and the finite-size extrapolation, on the
/// current rayon pool.
pub fn estimate_threshold(cfg: &PercolationConfig) -> Result<PercolationResult, PercolationError> {
    if cfg.sizes.len() < 3 {
        return Err(PercolationError::TooFewSizes { need: 3, got: cfg.sizes.len() });
    }
    if cfg.samples < 2 {
        return Err(PercolationError::TooFewSamples { need: 2, got: cfg.samples });
    }
    for (i, &l) in cfg.sizes.iter().enumerate() {
        check_size(l)?;
        if cfg.sizes[..i].contains(&l) {
            return Err(PercolationError::DuplicateSize(l));
        }
    }
    let sizes = cfg
        .sizes
        .iter()
        .map(|&l| estimate_size(l, cfg.samples, cfg.seed, cfg.wrapping))
        .collect::<Result<Vec<_>, _>>()?;
    extrapolate(sizes, NU_2D, cfg.wrapping, cfg.seed)
}

/// [`estimate_threshold`] on a private rayon pool of `threads` threads (0 = rayon's
/// default). The result does not depend on `threads`.
pub fn estimate_threshold_with_threads(
    cfg: &PercolationConfig,
    threads: usize,
) -> Result<PercolationResult, PercolationError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| PercolationError::ThreadPool(e.to_string()))?;
    pool.install(|| estimate_threshold(cfg))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::N_C;

    #[test]
    fn chain_wraps_in_x_only() {
        // Discs 1.5 apart along y = 3 in a box of side 6: the 4th disc closes the loop
        // (distance from x = 4.5 to x = 6 = 0 is 1.5 <= 2).
        let chain = [[0.0, 3.0], [1.5, 3.0], [3.0, 3.0], [4.5, 3.0]];
        let ev = wrap_events(&chain, 6.0).unwrap();
        assert_eq!(ev.x, Some(4));
        assert_eq!(ev.y, None);
        assert_eq!(ev.first(Wrapping::Horizontal), Some(4));
        assert_eq!(ev.first(Wrapping::Either), Some(4));
        // The same chain along y, added in scrambled order.
        let vchain = [[2.0, 4.5], [2.0, 0.0], [2.0, 3.0], [2.0, 1.5]];
        let ev = wrap_events(&vchain, 6.0).unwrap();
        assert_eq!(ev.x, None);
        assert_eq!(ev.y, Some(4));
        assert_eq!(ev.first(Wrapping::Horizontal), None);
        assert_eq!(ev.first(Wrapping::Either), Some(4));
    }

    #[test]
    fn open_cluster_and_loop_do_not_wrap() {
        // A connected cluster with a gap of 3 > 2 across the boundary.
        let open = [[0.0, 3.0], [1.5, 3.0], [3.0, 3.0]];
        assert_eq!(wrap_events(&open, 6.0).unwrap(), WrapEvents::default());
        // A closed ring of discs (a loop that does not wind around the torus) in a big
        // box: joining the ring's ends must not be mistaken for a wrap.
        let ring: Vec<[f64; 2]> = (0..12)
            .map(|k| {
                let a = f64::from(k) * 2.0 * PI / 12.0;
                [10.0 + 3.5 * a.cos(), 10.0 + 3.5 * a.sin()]
            })
            .collect();
        assert_eq!(wrap_events(&ring, 20.0).unwrap(), WrapEvents::default());
        // The same ring straddling the periodic boundary (centre at the corner).
        let shifted: Vec<[f64; 2]> = ring.iter().map(|p| [p[0] - 10.0, p[1] - 10.0]).collect();
        assert_eq!(wrap_events(&shifted, 20.0).unwrap(), WrapEvents::default());
    }

    #[test]
    fn diagonal_chain_wraps_both_ways() {
        // Discs along the diagonal, 1.2 * sqrt(2) ~ 1.70 apart: winding (1, 1).
        let diag: Vec<[f64; 2]> = (0..10).map(|k| [1.2 * f64::from(k), 1.2 * f64::from(k)]).collect();
        let ev = wrap_events(&diag, 12.0).unwrap();
        assert_eq!(ev.x, Some(10));
        assert_eq!(ev.y, Some(10));
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert_eq!(wrap_events(&[], 5.0), Err(PercolationError::InvalidSize(5.0)));
        assert_eq!(wrap_events(&[[f64::NAN, 0.0]], 6.0), Err(PercolationError::InvalidPosition(0)));
        let mut cfg = PercolationConfig { sizes: vec![8.0, 16.0], samples: 10, ..PercolationConfig::default() };
        assert!(matches!(estimate_threshold(&cfg), Err(PercolationError::TooFewSizes { .. })));
        cfg.sizes = vec![8.0, 16.0, 8.0];
        assert_eq!(estimate_threshold(&cfg), Err(PercolationError::DuplicateSize(8.0)));
        cfg.sizes = vec![8.0, 16.0, f64::INFINITY];
        assert!(matches!(estimate_threshold(&cfg), Err(PercolationError::InvalidSize(_))));
        // Refused before any work: 1e5 would need 60 GB, 1e300 overflowed an index.
        for huge in [1e5, 1e300] {
            cfg.sizes = vec![8.0, 16.0, huge];
            assert_eq!(estimate_threshold(&cfg), Err(PercolationError::InvalidSize(huge)));
        }
        cfg.sizes = vec![8.0, 12.0, 16.0];
        cfg.samples = 1;
        assert!(matches!(estimate_threshold(&cfg), Err(PercolationError::TooFewSamples { .. })));
    }

    #[test]
    fn meandering_line_matches_paper() {
        assert!((meandering_density(N_C, 0.5) - 0.159_592).abs() < 1e-6);
        assert!((meandering_density(N_C, 2.0) - 0.039_898).abs() < 1e-6);
        assert_eq!(meandering_density(N_C, f64::INFINITY), 0.0);
        let line = meandering_line(0.36, 0.004, &[0.0, 1.0]);
        assert_eq!(line[1].n_m, 0.09);
        assert_eq!(line[1].n_m_err, 0.001);
    }

    #[test]
    fn same_seed_same_result_on_one_and_two_threads() {
        let cfg =
            PercolationConfig { sizes: vec![8.0, 12.0, 16.0], samples: 64, seed: 7, wrapping: Wrapping::Horizontal };
        let one = estimate_threshold_with_threads(&cfg, 1).unwrap();
        let two = estimate_threshold_with_threads(&cfg, 2).unwrap();
        assert_eq!(one, two);
        let again = estimate_threshold_with_threads(&cfg, 2).unwrap();
        assert_eq!(two, again);
        let other = estimate_threshold_with_threads(&PercolationConfig { seed: 8, ..cfg }, 2);
        assert_ne!(one, other.unwrap());
    }

    #[test]
    fn wrapping_probability_is_a_distribution_function() {
        let mut counts = critical_counts(10.0, 200, 3, Wrapping::Either).unwrap();
        counts.sort_unstable();
        let mut last = 0.0;
        for j in 1..40 {
            let r = wrapping_probability(&counts, 10.0, 0.02 * f64::from(j));
            assert!((0.0..=1.0).contains(&r) && r >= last - 1e-12);
            last = r;
        }
        assert!(wrapping_probability(&counts, 10.0, 0.05) < 1e-3);
        assert!(wrapping_probability(&counts, 10.0, 0.78) > 0.999);
    }

    #[test]
    fn small_box_threshold_is_sane() {
        // 400 samples at L = 12: the per-sample thresholds have a spread w ~ 0.04, so the
        // mean is known to ~0.002. Finite-size shifts at this size are a few per cent
        // of n_c, so demand agreement within 0.03 (several times the error, and far
        // from the thresholds of e.g. bond or site models), and a transition width
        // that is neither zero nor huge.
        let est = estimate_size(12.0, 400, 11, Wrapping::Horizontal).unwrap();
        assert!((est.n_l - N_C).abs() < 0.03, "n_L = {} +- {}", est.n_l, est.n_l_err);
        assert!(est.width > 0.01 && est.width < 0.15, "width {}", est.width);
        assert!((est.n_mean_err - est.width / 20.0).abs() < 1e-12);
        assert!(est.n_l_err > 0.0 && est.n_l_err < 2.0 * est.n_mean_err);
        // The grand-canonical R_L crosses 1/2 near the median.
        let below = wrapping_probability(
            &{
                let mut c = critical_counts(12.0, 400, 11, Wrapping::Horizontal).unwrap();
                c.sort_unstable();
                c
            },
            12.0,
            est.n_median - est.width,
        );
        assert!(below < 0.5);
        // Wrapping in either direction happens earlier than along x alone.
        let either = estimate_size(12.0, 400, 11, Wrapping::Either).unwrap();
        assert!(either.n_l < est.n_l);
    }

    /// Release-mode check of the defaults: `cargo test --release -p sim-core
    /// percolation_defaults -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn percolation_defaults() {
        let cfg = PercolationConfig::default();
        let res = estimate_threshold(&cfg).unwrap();
        for s in &res.sizes {
            eprintln!(
                "L = {:5}  n_L = {:.6} +- {:.6}  width {:.5}  median {:.6}",
                s.l, s.n_l, s.n_l_err, s.width, s.n_median
            );
        }
        eprintln!(
            "n_c = {:.6} +- {:.6}  (ref {N_C})  chi2 = {:.2} / {}  a = {:.4}",
            res.n_c, res.n_c_err, res.chi2, res.dof, res.amplitude
        );
        assert!((res.n_c - N_C).abs() < 0.01 * N_C);
        assert!((res.n_c - N_C).abs() < 3.0 * res.n_c_err);
    }
}
