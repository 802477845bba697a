//! `meander results`: a campaign's merged MSD per grid point as a table, CSV or JSON
//! ([`schemas::ResultsDoc`]), its displacement histograms as CSV, or each task's TA
//! MSD for `meander report --tasks`.

use crate::output::{csv_number, outln};
use anyhow::{Result, bail};
use coordinator::access::CampaignAccess;
use host::refuse;
use schemas::{HistDoc, ResultsDoc};
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResultsFormat {
    /// Merged EA and TA MSD per grid point, one aligned line per lag.
    Table,
    /// Merged EA and TA MSD per grid point, one row per lag.
    Csv,
    /// The `meander.results/2` document.
    Json,
    /// The displacement histograms, one row per grid point, kind (ea, ta), lag and
    /// bin: the bin's edges in |dr| (r_lo, r_hi; r_hi empty for the last bin, which
    /// has no upper edge), its count, the count's fraction of the lag's pairs, and
    /// the probability density per unit |dr| (count / (pairs x (r_hi - r_lo))).
    HistCsv,
    /// Each task's TA MSD and each point's never-collided fraction, as the
    /// `meander.task-curves/1` document `meander report --tasks` reads.
    TaskCurves,
}

#[derive(clap::Args, Debug)]
pub struct ResultsArgs {
    /// The campaign folder.
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    /// What to print [default: table on a terminal, else csv].
    #[arg(long, value_enum)]
    pub format: Option<ResultsFormat>,
}

pub fn run(a: ResultsArgs) -> Result<()> {
    use std::io::IsTerminal;
    let format =
        a.format.unwrap_or(if std::io::stdout().is_terminal() { ResultsFormat::Table } else { ResultsFormat::Csv });
    let points = match format {
        ResultsFormat::TaskCurves => {
            let mut input = crate::report::load_campaign_results(&a.dir)?;
            input.results.provenance = Some(crate::provenance::of_folder(&a.dir, &input.results.campaign));
            outln!("{}", serde_json::to_string(&report::input::task_curves_doc(&input))?);
            input.results.points.len()
        }
        ResultsFormat::Json => {
            let mut doc = CampaignAccess::for_folder(&a.dir)?.results_doc()?;
            // A serving coordinator gives it; from the database, the folder's spec does.
            if doc.provenance.is_none() {
                doc.provenance = Some(crate::provenance::of_folder(&a.dir, &doc.campaign));
            }
            outln!("{}", serde_json::to_string(&doc)?);
            doc.points.len()
        }
        ResultsFormat::HistCsv => {
            let doc = CampaignAccess::for_folder(&a.dir)?.results_doc()?;
            if !write_hist_csv(&doc, std::io::BufWriter::new(crate::output::Stdout))? && !doc.points.is_empty() {
                refuse!(
                    "no grid point has displacement histograms: the campaign keeps none (hist_bins_per_decade = 0) \
                     or has no results yet"
                );
            }
            doc.points.len()
        }
        ResultsFormat::Csv => {
            let doc = CampaignAccess::for_folder(&a.dir)?.results_doc()?;
            print_rows(&doc, false)?;
            doc.points.len()
        }
        ResultsFormat::Table => {
            let doc = CampaignAccess::for_folder(&a.dir)?.results_doc()?;
            print_rows(&doc, true)?;
            doc.points.len()
        }
    };
    if points == 0 {
        bail!("the campaign has no grid points");
    }
    Ok(())
}

/// Writes the `hist-csv` rows of every point with histograms, row by row (a large
/// campaign's table is far larger than its document); false when none has any.
fn write_hist_csv(doc: &ResultsDoc, mut out: impl Write) -> Result<bool> {
    let mut any = false;
    for p in &doc.points {
        let Some(HistDoc { r_edges, ea, ta }) = &p.hist else { continue };
        if !any {
            writeln!(out, "density,radius,kind,t,bin,r_lo,r_hi,count,fraction,probability_density")?;
            any = true;
        }
        for (kind, rows) in [("ea", ea), ("ta", ta)] {
            for row in rows {
                let total: u64 = row.counts.iter().sum();
                for (bin, &count) in row.counts.iter().enumerate() {
                    let lo = if bin == 0 { 0.0 } else { r_edges[bin - 1] };
                    let hi = r_edges.get(bin).copied();
                    let share = |width: f64| {
                        if total == 0 { String::new() } else { (count as f64 / (total as f64 * width)).to_string() }
                    };
                    writeln!(
                        out,
                        "{},{},{kind},{},{bin},{lo},{},{count},{},{}",
                        p.density,
                        p.radius,
                        row.t,
                        hi.map_or(String::new(), |h| h.to_string()),
                        share(1.0),
                        hi.map_or(String::new(), |h| share(h - lo)),
                    )?;
                }
            }
        }
    }
    out.flush()?;
    Ok(any)
}

/// One line per grid point, kind (ea, ta) and lag: CSV, or the same columns aligned.
fn print_rows(doc: &ResultsDoc, aligned: bool) -> Result<()> {
    let header = ["density", "radius", "kind", "t", "count", "msd", "msd_err", "alpha2", "tasks_done", "tracers"];
    let line = |cells: &[String]| {
        if aligned { cells.iter().map(|c| format!("{c:>12}")).collect::<Vec<_>>().join(" ") } else { cells.join(",") }
    };
    outln!("{}", line(&header.map(String::from)));
    for p in &doc.points {
        for (kind, rows) in [("ea", &p.ea), ("ta", &p.ta)] {
            for r in rows.iter() {
                let cells = [
                    p.density.to_string(),
                    p.radius.to_string(),
                    kind.to_string(),
                    r.t.to_string(),
                    r.count.to_string(),
                    csv_number(Some(r.msd)),
                    csv_number(r.msd_err),
                    csv_number(r.alpha2),
                    p.tasks_done.to_string(),
                    p.tracers.to_string(),
                ];
                outln!("{}", line(&cells));
            }
        }
    }
    Ok(())
}
