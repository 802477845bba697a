//! `meander trajectory`: the obstacles and the path of one swimmer (tracer 0 of
//! `meander simulate` with the same seed), as in the paper's Fig. 2
//! ([`report::trajectory`] draws it).

use anyhow::Result;
use clap::Args;
use host::{refuse, refused};
use report::plot::check_figure_path;
use report::trajectory::{self, Limits};
use sim_core::{Geometry, Params, Radius, Rule, simulation_seeds};
use std::path::PathBuf;

#[derive(Args, Debug, Clone)]
pub struct TrajectoryArgs {
    /// Interaction rule: wall-follow or specular.
    #[arg(long, value_parser = |s: &str| Rule::parse(s).map_err(|e| e.reason))]
    pub rule: Rule,
    /// Reduced obstacle density n*.
    #[arg(long)]
    pub density: f64,
    /// Orbit radius R, or "inf".
    #[arg(long, value_parser = |s: &str| Radius::parse(s).map_err(|e| e.reason))]
    pub radius: Radius,
    /// Simulated time of the path.
    #[arg(long)]
    pub time: f64,
    /// Master seed (the path is tracer `--tracer` of `meander simulate --seed S`).
    #[arg(long)]
    pub seed: u64,
    /// Which tracer of that seed.
    #[arg(long, default_value_t = 0)]
    pub tracer: u64,
    /// "infinite" or the side L of a periodic box (the path is drawn unwrapped).
    #[arg(long = "box", default_value = "infinite", value_parser = |s: &str| Geometry::parse(s).map_err(|e| e.reason))]
    pub geometry: Geometry,
    /// Exit-angle range Dmax as a fraction of pi/2 (must be < 1).
    #[arg(long, default_value_t = sim_core::params::DEFAULT_DELTA_MAX_FRAC)]
    pub delta_max_frac: f64,
    /// Whether `--delta-max-frac` was given on the command line (set by `main`).
    #[arg(skip)]
    pub delta_max_frac_given: bool,
    /// Most points of the drawn path.
    #[arg(long, default_value_t = 20_000)]
    pub max_points: usize,
    /// Most discs drawn.
    #[arg(long, default_value_t = 20_000)]
    pub max_discs: usize,
    /// Image side in pixels.
    #[arg(long, default_value_t = 900)]
    pub size: u32,
    /// Output file, .svg or .png.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: TrajectoryArgs) -> Result<()> {
    if args.max_points < 2 {
        refuse!("--max-points {}: must be at least 2", args.max_points);
    }
    if !(64..=8192).contains(&args.size) {
        refuse!("--size {}: must be between 64 and 8192 pixels", args.size);
    }
    // Checked before the path is simulated, not once it is to be drawn.
    check_figure_path(Some("--out"), &args.out)?;
    let params = Params {
        rule: args.rule,
        density: args.density,
        radius: args.radius,
        time: args.time,
        equilibrate: 0.0,
        geometry: args.geometry,
        delta_max_frac: args.delta_max_frac,
        lags_per_decade: 10,
        hist_bins_per_decade: 0,
    };
    params.validate().map_err(refused)?;
    crate::simulate::warn_if_ignored(params.rule, args.delta_max_frac_given);
    let title = |collisions: u64| {
        format!(
            "{} n* = {} R = {} T = {} seed {}: {collisions} collisions",
            args.rule.name(),
            args.density,
            args.radius,
            args.time,
            args.seed
        )
    };
    let limits = Limits { max_points: args.max_points, max_discs: args.max_discs, size: args.size };
    let d = trajectory::draw(params, simulation_seeds(args.seed, args.tracer), limits, title, &args.out)?;
    tracing::info!(
        "{} segments, {} points kept (tolerance {:.3e}), {} discs drawn{}, {} collisions, wrote {}",
        d.segments,
        d.points,
        d.tolerance,
        d.discs,
        if d.dropped > 0 {
            format!(" ({} more near the path not drawn: --max-discs)", d.dropped)
        } else {
            String::new()
        },
        d.collisions,
        args.out.display()
    );
    Ok(())
}
