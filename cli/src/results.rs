//! `meander results`: a campaign's merged MSD per grid point as a table, CSV or JSON
//! ([`schemas::ResultsDoc`]) or its displacement histograms as CSV, printed a grid
//! point at a time as it is read; or each task's TA MSD for `meander report --tasks`.
//!
//! It prints what `coordinator::merge` merged, through `coordinator::access`: it merges
//! nothing itself.

use crate::output::{Stdout, csv_number, outln};
use anyhow::{Result, bail};
use coordinator::access::CampaignAccess;
use host::refuse;
use schemas::{HistDoc, ResultPoint, ResultsJsonWriter};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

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
        ResultsFormat::Json => print_json(&a.dir)?,
        ResultsFormat::HistCsv => print_hist_csv(&a.dir)?,
        ResultsFormat::Csv => print_rows(&a.dir, false)?,
        ResultsFormat::Table => print_rows(&a.dir, true)?,
    };
    if points == 0 {
        bail!("the campaign has no grid points");
    }
    Ok(())
}

/// Stdout, buffered: the documents are printed a grid point at a time.
fn stdout() -> BufWriter<Stdout> {
    BufWriter::with_capacity(1 << 16, Stdout)
}

/// The `meander.results/2` document, written as its points arrive; returns how
/// many points it has.
fn print_json(dir: &Path) -> Result<usize> {
    let mut doc = None;
    let head = CampaignAccess::for_folder(dir)?.results_stream(|head, p| {
        let w = match &mut doc {
            Some(w) => w,
            None => doc.insert(ResultsJsonWriter::start(stdout(), &head.campaign)?),
        };
        Ok(w.point(&p)?)
    })?;
    let doc = match doc {
        Some(w) => w,
        None => ResultsJsonWriter::start(stdout(), &head.campaign)?,
    };
    let points = doc.points();
    // A serving coordinator gives it; from the database, the folder's spec does.
    let provenance = head.provenance.unwrap_or_else(|| crate::provenance::of_folder(dir, &head.campaign));
    let mut out = doc.finish(Some(&provenance))?;
    writeln!(out)?;
    out.flush()?;
    Ok(points)
}

/// One line per grid point, kind (ea, ta) and lag: CSV, or the same columns
/// aligned; returns how many points there were.
fn print_rows(dir: &Path, aligned: bool) -> Result<usize> {
    let header = ["density", "radius", "kind", "t", "count", "msd", "msd_err", "alpha2", "tasks_done", "tracers"];
    let line = |cells: &[String]| {
        if aligned { cells.iter().map(|c| format!("{c:>12}")).collect::<Vec<_>>().join(" ") } else { cells.join(",") }
    };
    let access = CampaignAccess::for_folder(dir)?;
    let mut out = stdout();
    writeln!(out, "{}", line(&header.map(String::from)))?;
    let mut points = 0;
    access.results_stream(|_, p| {
        points += 1;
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
                writeln!(out, "{}", line(&cells))?;
            }
        }
        Ok(())
    })?;
    out.flush()?;
    Ok(points)
}

/// The `hist-csv` rows of every point with histograms, a point at a time; refused
/// when the campaign has points but none has histograms.
fn print_hist_csv(dir: &Path) -> Result<usize> {
    let mut out = stdout();
    let (mut points, mut any) = (0, false);
    CampaignAccess::for_folder(dir)?.results_stream(|_, p| {
        points += 1;
        write_hist_rows(&p, &mut any, &mut out)
    })?;
    out.flush()?;
    if !any && points > 0 {
        refuse!(
            "no grid point has displacement histograms: the campaign keeps none (hist_bins_per_decade = 0) \
             or has no results yet"
        );
    }
    Ok(points)
}

/// One point's `hist-csv` rows; the header goes before the first point that has
/// histograms (`any` says whether it has been written).
fn write_hist_rows(p: &ResultPoint, any: &mut bool, out: &mut impl Write) -> Result<()> {
    let Some(HistDoc { r_edges, ea, ta }) = &p.hist else { return Ok(()) };
    if !*any {
        writeln!(out, "density,radius,kind,t,bin,r_lo,r_hi,count,fraction,probability_density")?;
        *any = true;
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
    Ok(())
}
