//! `meander percolation`: the static continuum percolation of the obstacle discs
//! (wrapping probability in periodic boxes, finite-size extrapolation; see
//! `analysis::percolation`), the void's localisation threshold n*_c and, from the halo
//! argument, the meandering line n*_m(R) = n*_c / (1 + R)^2.
//!
//! `--format json` prints `meander.percolation/1`:
//! `{ "schema", "n_c", "n_c_err", "eta_c", "eta_c_err", "reference_n_c", "sizes": [L..],
//!    "samples", "seed", "wrapping", "nu", "amplitude", "amplitude_err", "chi2", "dof",
//!    "per_size": [ { "l", "samples", "n_l", "n_l_err", "n_mean", "n_mean_err", "width",
//!    "n_median", "curve": [..] } ], "meandering": [ { "radius", "n_m", "n_m_err" } ],
//!    "wall_seconds", "provenance" }`. `--format csv` prints the per-size estimates.
//!
//! The estimation is `analysis::percolation`'s and the document `schemas`'; this
//! module parses the flags, calls and prints.

use crate::output::{Format, outln};
use analysis::N_C as N_C_REFERENCE;
use analysis::percolation::{self, PercolationConfig, Wrapping};
use anyhow::Result;
use clap::Args;
use host::{refuse, refused};
use schemas::percolation::{MeanderingPoint, PercolationDoc};
use std::time::Instant;

#[derive(Args, Debug, Clone)]
pub struct PercolationArgs {
    /// Sides L of the periodic square boxes, in disc radii, comma-separated: at least
    /// 3 different ones, each from 6 to 1e4 (memory grows as L^2) [default:
    /// 16,32,64,128].
    #[arg(long, value_delimiter = ',')]
    pub sizes: Option<Vec<f64>>,
    /// Samples (independent disc configurations) per box side, at least 2 [default:
    /// 4000].
    #[arg(long)]
    pub samples: Option<usize>,
    /// Master seed: sample k of side L has its own seed, derived from (seed, L, k).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Orbit radii R, in disc radii, comma-separated, at which to give the meandering
    /// line n*_m(R) = n*_c / (1 + R)^2.
    #[arg(long, value_delimiter = ',', default_value = "0.5,2")]
    pub radii: Vec<f64>,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// What makes a sample critical, as discs are added: its first cluster that wraps
    /// around the box along x (horizontal), or along x or y (either).
    #[arg(long, default_value = "horizontal", value_parser = ["horizontal", "either"])]
    pub wrapping: String,
    /// `table` (the default), `json` (`meander.percolation/1`) or `csv` (one row per
    /// box side).
    #[arg(long, value_enum)]
    pub format: Option<Format>,
}

pub fn run(args: PercolationArgs) -> Result<()> {
    let defaults = PercolationConfig::default();
    for &r in &args.radii {
        if !(r.is_finite() && r > 0.0) {
            refuse!("--radii: {r} is not a finite positive radius");
        }
    }
    let cfg = PercolationConfig {
        sizes: args.sizes.clone().unwrap_or(defaults.sizes),
        samples: args.samples.unwrap_or(defaults.samples),
        seed: args.seed,
        wrapping: if args.wrapping == "either" { Wrapping::Either } else { Wrapping::Horizontal },
    };
    if let Some(n) = args.threads {
        schemas::check_threads("--threads", n).map_err(refused)?;
    }
    let started = Instant::now();
    let res = percolation::estimate_threshold_with_threads(&cfg, args.threads.unwrap_or(0)).map_err(|e| {
        use percolation::PercolationError as E;
        match e {
            E::InvalidSize(_) | E::DuplicateSize(_) | E::TooFewSizes { .. } => refused(format!("--sizes: {e}")),
            E::TooFewSamples { .. } => refused(format!("--samples: {e}")),
            other => other.into(),
        }
    })?;
    let wall = started.elapsed().as_secs_f64();
    let line = percolation::meandering_line(res.n_c, res.n_c_err, &args.radii);
    let out = PercolationDoc {
        schema: PercolationDoc::SCHEMA.into(),
        n_c: res.n_c,
        n_c_err: res.n_c_err,
        eta_c: res.eta_c,
        eta_c_err: res.eta_c_err,
        reference_n_c: N_C_REFERENCE,
        sizes: cfg.sizes.clone(),
        samples: cfg.samples,
        seed: cfg.seed,
        wrapping: res.wrapping,
        nu: res.nu,
        amplitude: res.amplitude,
        amplitude_err: res.amplitude_err,
        chi2: res.chi2,
        dof: res.dof,
        per_size: res.sizes.clone(),
        meandering: line.iter().map(|m| MeanderingPoint { radius: m.r, n_m: m.n_m, n_m_err: m.n_m_err }).collect(),
        wall_seconds: wall,
        provenance: Some(schemas::Provenance {
            seed: Some(cfg.seed),
            ..schemas::Provenance::of_build(crate::provenance::BUILD)
        }),
    };
    match Format::resolve(args.format, Format::Table) {
        Format::Json => outln!("{}", serde_json::to_string(&out)?),
        Format::Csv => {
            outln!("l,samples,n_l,n_l_err,n_mean,n_mean_err,width,n_median");
            for s in &res.sizes {
                outln!(
                    "{},{},{},{},{},{},{},{}",
                    s.l,
                    s.samples,
                    s.n_l,
                    s.n_l_err,
                    s.n_mean,
                    s.n_mean_err,
                    s.width,
                    s.n_median
                );
            }
        }
        Format::Table => print_table(&cfg, &res, &line, wall)?,
    }
    Ok(())
}

/// Decimal places that give `err` two significant digits (after rounding, so 0.0996
/// gives 2: 0.10); 4 for an error that is zero or not finite.
fn decimals(err: f64) -> usize {
    if !(err.is_finite() && err > 0.0) {
        return 4;
    }
    let sci = format!("{err:.1e}");
    let exponent: i64 = sci.split_once('e').and_then(|(_, e)| e.parse().ok()).unwrap_or(0);
    usize::try_from(1 - exponent).unwrap_or(0)
}

/// `x ± err`, the error to two significant digits and the value to the same place.
fn pm(x: f64, err: f64) -> String {
    let d = decimals(err);
    format!("{x:.d$} ± {err:.d$}")
}

/// The table: per box side, the threshold estimates and the spread of the samples'
/// critical densities; the extrapolated n*_c, its fit, and the meandering line. Every
/// value is given to the place of its error's second significant digit.
fn print_table(
    cfg: &PercolationConfig,
    res: &percolation::PercolationResult,
    line: &[percolation::MeanderPoint],
    wall: f64,
) -> Result<()> {
    let (criterion, axes) = match res.wrapping {
        Wrapping::Horizontal => ("horizontal", "along x"),
        Wrapping::Either => ("either", "along x or y"),
    };
    outln!(
        "meander percolation: overlapping discs of radius 1 in periodic square boxes of side L (in disc radii); \
         {} samples per side, seed {}; {wall:.1} s",
        cfg.samples,
        cfg.seed
    );
    outln!(
        "a sample's critical density: discs per unit area when its first cluster wraps around the box {axes} \
         (--wrapping {criterion})"
    );
    outln!();
    outln!("{:>8}  {:>21}  {:>9}  {:>8}", "L", "n*_L", "median", "width");
    for s in &res.sizes {
        let d = decimals(s.n_l_err);
        outln!(
            "{:>8}  {:>21}  {:>9.d$}  {:>8.w$}",
            s.l,
            pm(s.n_l, s.n_l_err),
            s.n_median,
            s.width,
            w = decimals(s.width)
        );
    }
    outln!(
        "n*_L: where the probability R_L(n*) that the discs wrap is {:.4}, its universal value at n*_c on a square \
         torus (Newman & Ziff), with its standard error; median: where half the samples have wrapped; width: the \
         standard deviation of the samples' critical densities",
        res.wrapping.universal_value()
    );
    outln!();
    let birge = (res.chi2 / res.dof as f64).sqrt();
    let scaled = if birge > 1.0 { format!(" (errors scaled by sqrt(chi2/dof) = {birge:.2})") } else { String::new() };
    outln!(
        "n*_c = {} discs per unit area (eta_c = pi n*_c = {}): fit n*_L = n*_c + a L^(-1/nu) with nu = 4/3 (2D \
         percolation), a = {}, chi2 = {:.2} for {} dof{scaled}",
        pm(res.n_c, res.n_c_err),
        pm(res.eta_c, res.eta_c_err),
        pm(res.amplitude, res.amplitude_err),
        res.chi2,
        res.dof
    );
    if res.n_c_err > 0.0 {
        outln!(
            "reference n*_c = {N_C_REFERENCE} (Mertens & Moore 2012): {:+.1} standard errors away",
            (res.n_c - N_C_REFERENCE) / res.n_c_err
        );
    }
    outln!("meandering line n*_m(R) = n*_c / (1 + R)^2, R in disc radii:");
    for m in line {
        outln!("  R = {}: n*_m = {}", m.r, pm(m.n_m, m.n_m_err));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_given_to_their_errors_second_significant_digit() {
        assert_eq!(pm(0.355381, 0.004853), "0.3554 ± 0.0049");
        assert_eq!(pm(1.116463, 0.015246), "1.116 ± 0.015");
        assert_eq!(pm(0.0394868, 0.000539), "0.03949 ± 0.00054");
        // Rounding that carries into a new digit keeps two.
        assert_eq!(pm(0.36, 0.0996), "0.36 ± 0.10");
        assert_eq!(pm(123.4, 5.6), "123.4 ± 5.6");
        assert_eq!(pm(1234.0, 56.0), "1234 ± 56");
        assert_eq!(pm(0.3, 0.0), "0.3000 ± 0.0000");
    }
}
