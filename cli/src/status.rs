//! `meander status`: a campaign's progress per grid point, from its coordinator's
//! API while one serves it, else read-only from its database
//! ([`coordinator::access`]), with its SLURM jobs' states.

use crate::output::outln;
use anyhow::Result;
use coordinator::access::CampaignAccess;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct StatusArgs {
    /// The campaign folder.
    #[arg(long)]
    pub dir: PathBuf,
    /// Print the `meander.status/1` JSON document instead of a table.
    #[arg(long)]
    pub json: bool,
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
            eprintln!("meander status: cannot ask SLURM for job states: {e}");
        }
        doc.slurm_jobs = Some(jobs.clone());
    }
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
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
    if let Some((jobs, err)) = &slurm {
        for line in slurm::job_status::status_lines(jobs, err.as_deref()) {
            outln!("{line}");
        }
    }
    Ok(())
}
