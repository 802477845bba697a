//! # report
//!
//! From a campaign's merged results (and, when available, per-task curves) to the
//! numbers and figures of the paper: the analysis of each grid point ([`analyse`],
//! over the `analysis` crate), the figures ([`figures`], drawn with [`plot`]), the
//! tables ([`csv`]) and a self-contained `index.html`; the displacement
//! histograms' figures ([`van_hove`]); and the drawing of one swimmer's path
//! ([`trajectory`]).
//!
//! It may not reach a campaign itself (the CLI hands it a [`ReportInput`]) or
//! compute fits of its own (the `analysis` crate does).
//!
//! Output in OUT:
//! - `summary.json` (`meander.report/1`): constants, every figure (or why it was
//!   skipped), and per grid point the MSD, D(t), gamma(t), the fits of D and l^2 with
//!   their windows, the state with its evidence, and the per-task subsets;
//! - `points.csv`: one row per grid point; `curves.csv`: every curve, long format;
//!   `tasks.csv`: the per-task classification (when task curves are given);
//! - `fig*.svg` and `fig*.png`; `index.html`, self-contained (SVGs inlined, no script).

pub mod analyse;
pub mod csv;
pub mod figures;
mod html;
pub mod input;
pub mod plot;
pub mod trajectory;
pub mod van_hove;

use anyhow::{Context, Result};
use schemas::report::{Constants, Exponents, Figure, PointReport, Progress, ReportSummary};
use std::path::{Path, PathBuf};

pub use input::ReportInput;

/// What [`write_report`] produced.
#[derive(Debug)]
pub struct ReportOutput {
    pub points: Vec<PointReport>,
    pub figures: Vec<Figure>,
    pub progress: Progress,
    pub index: PathBuf,
}

/// Analyses `input` and writes everything into `out`.
pub fn write_report(input: &ReportInput, out: &Path, ex: &Exponents) -> Result<ReportOutput> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let points = analyse::analyse(input);
    let mut figures = figures::all_figures(out, &points, ex)?;
    figures.extend(van_hove::figures(out, input, &points)?);
    let provenance = input.results.provenance.clone();
    if let Some(p) = &provenance {
        for f in &mut figures {
            f.caption.push_str(&format!(" Source: {}.", p.line()));
        }
    }
    let progress = Progress::of(&points);
    let summary = ReportSummary {
        schema: ReportSummary::SCHEMA.into(),
        campaign: input.results.campaign.clone(),
        generator: format!("meander {}", env!("CARGO_PKG_VERSION")),
        constants: Constants {
            n_c: analyse::N_C,
            gamma_magnetotransport: analyse::GAMMA_MAGNETO,
            exponents: *ex,
            meandering_line: "n*_m(R) = n*_c / (1 + R)^2",
        },
        progress,
        figures,
        points,
        provenance,
    };
    write(out, "summary.json", &serde_json::to_string_pretty(&summary)?)?;
    let ReportSummary { points, figures, progress, provenance, .. } = summary;
    write(out, "points.csv", &csv::points_csv(&points))?;
    write(out, "curves.csv", &csv::curves_csv(&points))?;
    let has_tasks = points.iter().any(|p| p.subsets.is_some());
    if has_tasks {
        write(out, "tasks.csv", &csv::tasks_csv(&points))?;
    }
    let page = html::index_html(&input.results.campaign, &points, &figures, ex, has_tasks, &progress)?;
    let page = html::with_provenance(page, provenance.as_ref());
    write(out, "index.html", &page)?;
    Ok(ReportOutput { points, figures, progress, index: out.join("index.html") })
}

fn write(dir: &Path, name: &str, text: &str) -> Result<()> {
    let p = dir.join(name);
    std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))
}
