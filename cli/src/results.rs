//! `meander results`: a campaign's merged MSD per grid point as a table, CSV or JSON
//! ([`schemas::ResultsDoc`]), or each task's TA MSD for `meander report --tasks`.

use crate::output::{csv_number, outln};
use anyhow::{Result, bail};
use coordinator::access::CampaignAccess;
use schemas::ResultsDoc;
use std::path::PathBuf;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResultsFormat {
    /// Merged EA and TA MSD per grid point, one aligned line per lag.
    Table,
    /// Merged EA and TA MSD per grid point, one row per lag.
    Csv,
    /// The `meander.results/1` document.
    Json,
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
