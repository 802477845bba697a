//! `meander percolation`: the static continuum percolation of the obstacle discs
//! (wrapping probability in periodic boxes, finite-size extrapolation; see
//! `sim_core::percolation`), the void's localisation threshold n*_c and, from the halo
//! argument, the meandering line n*_m(R) = n*_c / (1 + R)^2.
//!
//! `--format json` prints `meander.percolation/1`:
//! `{ "schema", "n_c", "n_c_err", "eta_c", "eta_c_err", "reference_n_c", "sizes": [L..],
//!    "samples", "seed", "wrapping", "nu", "amplitude", "amplitude_err", "chi2", "dof",
//!    "per_size": [ { "l", "samples", "n_l", "n_l_err", "n_mean", "n_mean_err", "width",
//!    "n_median", "curve": [..] } ], "meandering": [ { "radius", "n_m", "n_m_err" } ],
//!    "wall_seconds" }`.

use crate::output::outln;
use crate::refusal::{refuse, refused};
use anyhow::Result;
use clap::Args;
use serde::Serialize;
use sim_core::percolation::{self, N_C_REFERENCE, PercolationConfig, SizeEstimate, Wrapping};
use std::time::Instant;

#[derive(Args, Debug, Clone)]
pub struct PercolationArgs {
    /// Box sides L (at least 3; default 16,32,64,128).
    #[arg(long, value_delimiter = ',')]
    pub sizes: Option<Vec<f64>>,
    /// Samples per size (default 4000).
    #[arg(long)]
    pub samples: Option<usize>,
    /// Master seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Orbit radii for the meandering line n*_m(R).
    #[arg(long, value_delimiter = ',', default_value = "0.5,2")]
    pub radii: Vec<f64>,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Wrapping criterion: horizontal (default) or either.
    #[arg(long, default_value = "horizontal", value_parser = ["horizontal", "either"])]
    pub wrapping: String,
    /// Output format.
    #[arg(long, default_value = "table", value_parser = ["json", "table"])]
    pub format: String,
}

#[derive(Serialize)]
struct MeanderJson {
    radius: f64,
    n_m: f64,
    n_m_err: f64,
}

#[derive(Serialize)]
struct PercolationJson<'a> {
    schema: &'static str,
    n_c: f64,
    n_c_err: f64,
    eta_c: f64,
    eta_c_err: f64,
    reference_n_c: f64,
    sizes: &'a [f64],
    samples: usize,
    seed: u64,
    wrapping: Wrapping,
    nu: f64,
    amplitude: f64,
    amplitude_err: f64,
    chi2: f64,
    dof: usize,
    per_size: &'a [SizeEstimate],
    meandering: Vec<MeanderJson>,
    wall_seconds: f64,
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
    let out = PercolationJson {
        schema: "meander.percolation/1",
        n_c: res.n_c,
        n_c_err: res.n_c_err,
        eta_c: res.eta_c,
        eta_c_err: res.eta_c_err,
        reference_n_c: N_C_REFERENCE,
        sizes: &cfg.sizes,
        samples: cfg.samples,
        seed: cfg.seed,
        wrapping: res.wrapping,
        nu: res.nu,
        amplitude: res.amplitude,
        amplitude_err: res.amplitude_err,
        chi2: res.chi2,
        dof: res.dof,
        per_size: &res.sizes,
        meandering: line.iter().map(|m| MeanderJson { radius: m.r, n_m: m.n_m, n_m_err: m.n_m_err }).collect(),
        wall_seconds: wall,
    };
    if args.format == "json" {
        outln!("{}", serde_json::to_string(&out)?);
        return Ok(());
    }
    outln!(
        "meander percolation: {} samples per size, seed {}, wrapping {:?}, {:.1} s",
        cfg.samples,
        cfg.seed,
        res.wrapping,
        wall
    );
    outln!("{:>8}  {:>10} {:>9}  {:>10}  {:>8}", "L", "n_L", "± err", "median", "width");
    for s in &res.sizes {
        outln!("{:>8}  {:>10.6} {:>9.6}  {:>10.6}  {:>8.5}", s.l, s.n_l, s.n_l_err, s.n_median, s.width);
    }
    outln!(
        "n*_c = {:.6} ± {:.6}  (eta_c = {:.6} ± {:.6}; reference {N_C_REFERENCE})  fit n_L = n_c + a L^(-1/nu), nu = {:.4}: a = {:.4} ± {:.4}, chi2 = {:.2} / {}",
        res.n_c,
        res.n_c_err,
        res.eta_c,
        res.eta_c_err,
        res.nu,
        res.amplitude,
        res.amplitude_err,
        res.chi2,
        res.dof
    );
    for m in &line {
        outln!("n*_m(R = {}) = {:.6} ± {:.6}", m.r, m.n_m, m.n_m_err);
    }
    Ok(())
}
