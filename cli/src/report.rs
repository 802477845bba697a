//! `meander report`: the paper's figures, tables and HTML for a campaign's results
//! ([`report::write_report`]).
//!
//! It loads the input and hands it over: it fits and draws nothing itself.

use anyhow::{Context, Result};
use clap::Args;
use host::refuse;
use report::input::{self, PointTasks};
use report::{MeasureOptions, ReportInput};
use schemas::percolation::PercolationDoc;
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
    /// Conductivity exponent mu of the meandering transition: fixes it in the D fits
    /// that locate n*_m (without it, mu is fitted) and sets the D^(1/mu) of Fig. 7
    /// (without it, the paper's 4.0 for wall-follow; 1.82 for magnetotransport).
    #[arg(long)]
    pub mu: Option<f64>,
    /// A `meander percolation --format json` document: its n*_c (and error) is the
    /// static prediction the located transitions are compared with (default: the
    /// reference value 0.3590814 of Mertens & Moore 2012, error below 1e-7).
    #[arg(long)]
    pub percolation: Option<PathBuf>,
}

/// `meander report`.
pub fn run(args: ReportArgs) -> Result<()> {
    if let Some(mu) = args.mu
        && !(mu.is_finite() && mu > 0.0)
    {
        refuse!("--mu {mu}: must be finite and positive");
    }
    let measure = match &args.percolation {
        Some(f) => percolation_prediction(f, args.mu)?,
        None => MeasureOptions {
            mu: args.mu,
            n_c: analysis::N_C,
            n_c_err: 0.0,
            n_c_source: "reference value, Mertens & Moore 2012".into(),
        },
    };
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
    let ex = Exponents { mu: args.mu.unwrap_or(Exponents::default().mu), ..Exponents::default() };
    let out = report::write_report(&input, &args.out, &ex, &measure)?;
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

/// The static prediction from a `meander percolation --format json` file.
fn percolation_prediction(path: &Path, mu: Option<f64>) -> Result<MeasureOptions> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let doc: PercolationDoc = serde_json::from_str(&text).map_err(|e| {
        host::refused(format!("--percolation {}: not a meander.percolation/1 document: {e}", path.display()))
    })?;
    if doc.schema != PercolationDoc::SCHEMA {
        refuse!("--percolation {}: schema is {:?}, expected {:?}", path.display(), doc.schema, PercolationDoc::SCHEMA);
    }
    if !(doc.n_c.is_finite() && doc.n_c > 0.0 && doc.n_c_err.is_finite() && doc.n_c_err >= 0.0) {
        refuse!(
            "--percolation {}: n_c = {} +- {} is not a density with an error",
            path.display(),
            doc.n_c,
            doc.n_c_err
        );
    }
    Ok(MeasureOptions {
        mu,
        n_c: doc.n_c,
        n_c_err: doc.n_c_err,
        n_c_source: format!(
            "meander percolation, boxes {:?}, {} samples each, seed {}",
            doc.sizes, doc.samples, doc.seed
        ),
    })
}
