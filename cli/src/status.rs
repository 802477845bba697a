//! `meander status`: a campaign's progress per grid point, from its coordinator's
//! API while one serves it, else read-only from its database
//! ([`coordinator::access`]), with its SLURM jobs' states.

use crate::output::{Format, csv_number, outln};
use anyhow::Result;
use coordinator::access::CampaignAccess;
use schemas::StatusDoc;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    /// The campaign folder.
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    /// `table` (the default): the task counts and one line per grid point, then the
    /// SLURM jobs; `json`: the `meander.status/1` document; `csv`: one row per grid
    /// point. (`--json` is the deprecated spelling of `--format json`.)
    #[arg(long, value_enum)]
    pub format: Option<Format>,
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.4e}")).unwrap_or_else(|| "-".into())
}

pub fn run(a: StatusArgs) -> Result<()> {
    // The campaign's state first, then SLURM and the printing, with the database
    // (and its lock, when no coordinator serves it) let go.
    let (mut doc, recorded) = {
        let access = CampaignAccess::for_folder(&a.dir)?;
        (access.status_doc()?, access.recorded_jobs()?)
    };
    let slurm = slurm::job_status::status_section(&recorded);
    if let Some((jobs, err)) = &slurm {
        if let Some(e) = err {
            tracing::warn!("cannot ask SLURM for job states: {e}");
        }
        doc.slurm_jobs = Some(jobs.clone());
    }
    match Format::resolve(a.format, Format::Table) {
        Format::Json => {
            // A serving coordinator gives it; from the database, the folder's spec does.
            if doc.provenance.is_none() {
                doc.provenance = Some(crate::provenance::of_folder(&a.dir, &doc.campaign));
            }
            outln!("{}", serde_json::to_string_pretty(&doc)?);
        }
        Format::Csv => print_csv(&doc)?,
        Format::Table => print_table(&doc, slurm.as_ref())?,
    }
    Ok(())
}

fn print_csv(doc: &StatusDoc) -> Result<()> {
    outln!("density,radius,queued,running,done,failed,simulated_time,d_estimate,d_err");
    for p in &doc.points {
        outln!(
            "{},{},{},{},{},{},{},{},{}",
            p.density,
            p.radius,
            p.queued,
            p.running,
            p.done,
            p.failed,
            p.simulated_time,
            csv_number(p.d_estimate),
            csv_number(p.d_err)
        );
    }
    Ok(())
}

type SlurmSection = (Vec<schemas::SlurmJobStatus>, Option<String>);

fn print_table(doc: &StatusDoc, slurm: Option<&SlurmSection>) -> Result<()> {
    let t = doc.tasks;
    let all = t.queued + t.running + t.done + t.failed;
    outln!(
        "campaign {}: {} tasks: {} done, {} running, {} queued, {} failed",
        doc.campaign,
        all,
        t.done,
        t.running,
        t.queued,
        t.failed
    );
    outln!(
        "{:>10} {:>8} {:>7} {:>7} {:>7} {:>7} {:>12} {:>11} {:>10}",
        "density",
        "radius",
        "queued",
        "running",
        "done",
        "failed",
        "sim time",
        "D",
        "D err"
    );
    for p in &doc.points {
        outln!(
            "{:>10} {:>8} {:>7} {:>7} {:>7} {:>7} {:>12.4e} {:>11} {:>10}",
            p.density,
            p.radius.to_string(),
            p.queued,
            p.running,
            p.done,
            p.failed,
            p.simulated_time,
            opt(p.d_estimate),
            opt(p.d_err)
        );
    }
    if let Some((jobs, err)) = slurm {
        for line in slurm::job_status::status_lines(jobs, err.as_deref()) {
            outln!("{line}");
        }
    }
    Ok(())
}
