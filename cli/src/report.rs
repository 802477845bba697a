//! `meander report`: the paper's figures, tables and HTML for a campaign's results
//! ([`report::write_report`]).

use anyhow::{Context, Result};
use clap::Args;
use host::refuse;
use report::ReportInput;
use report::input::{self, PointTasks};
use schemas::report::Exponents;
use std::path::{Path, PathBuf};

#[derive(Args, Debug, Clone)]
pub struct ReportArgs {
    /// Campaign folder: its results and per-task curves, read from its database
    /// read-only (also beside a running coordinator: run it on that host).
    #[arg(short, long, env = "MEANDER_DIR", required_unless_present = "results")]
    pub dir: Option<PathBuf>,
    /// A `meander.results/2` (or `/1`) JSON file instead of a campaign folder (it wins
    /// over `--dir` and MEANDER_DIR).
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// Optional `meander.task-curves/1` JSON: per-task TA curves and per-point
    /// never-collided fractions.
    #[arg(long)]
    pub tasks: Option<PathBuf>,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Conductivity exponent mu for the D^(1/mu) rectification (paper: 4.0 for
    /// wall-follow; 1.82 for magnetotransport).
    #[arg(long, default_value_t = 4.0)]
    pub mu: f64,
}

/// `meander report`.
pub fn run(args: ReportArgs) -> Result<()> {
    if !(args.mu.is_finite() && args.mu > 0.0) {
        refuse!("--mu {}: must be finite and positive", args.mu);
    }
    let mut input = match (&args.dir, &args.results) {
        (_, Some(f)) => ReportInput::new(input::load_results_file(f)?),
        (Some(d), None) => {
            let mut input = load_campaign_results(d)?;
            input.results.provenance = Some(crate::provenance::of_folder(d, &input.results.campaign));
            input
        }
        (None, None) => refuse!("give --dir D or --results FILE"),
    };
    if let Some(t) = &args.tasks {
        input = input.with_task_curves(input::load_task_curves_file(t)?)?;
    }
    let ex = Exponents { mu: args.mu, ..Exponents::default() };
    let out = report::write_report(&input, &args.out, &ex)?;
    let drawn = out.figures.iter().filter(|f| f.files.is_some()).count();
    if let Some(n) = out.progress.notice() {
        tracing::warn!("{n}");
    }
    tracing::info!(
        "{} grid points, {drawn} figures ({} skipped), {}",
        out.points.len(),
        out.figures.len() - drawn,
        out.index.display()
    );
    Ok(())
}

/// The merged results, per-task curves and never-collided fractions of a campaign
/// folder, read from its database (with or without a running coordinator), and how
/// many tasks each grid point has (for the report's "N of M tasks done").
pub fn load_campaign_results(dir: &Path) -> Result<ReportInput> {
    let data = coordinator::access::campaign_data(dir)
        .with_context(|| format!("cannot read the campaign in {} (is it a `meander init` folder?)", dir.display()))?;
    let mut input = ReportInput::new(data.results);
    input.tasks = data.curves;
    input.extras = data.never_collided;
    input.totals = data
        .status
        .points
        .iter()
        .map(|p| PointTasks { density: p.density, radius: p.radius, tasks: p.queued + p.running + p.done + p.failed })
        .collect();
    Ok(input)
}
