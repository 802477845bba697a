//! `meander results`: a campaign's merged MSD per grid point as CSV or JSON
//! ([`schemas::ResultsDoc`]), or each task's TA MSD for `meander report --tasks`.

use crate::output::outln;
use anyhow::{Result, bail};
use coordinator::access::CampaignAccess;
use std::path::PathBuf;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResultsFormat {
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
    #[arg(long)]
    pub dir: PathBuf,
    #[arg(long, value_enum, default_value = "csv")]
    pub format: ResultsFormat,
}

pub fn run(a: ResultsArgs) -> Result<()> {
    let points = match a.format {
        ResultsFormat::TaskCurves => {
            let input = crate::report::load_campaign_results(&a.dir)?;
            outln!("{}", serde_json::to_string(&report::input::task_curves_doc(&input))?);
            input.results.points.len()
        }
        ResultsFormat::Json => {
            let doc = CampaignAccess::for_folder(&a.dir)?.results_doc()?;
            outln!("{}", serde_json::to_string(&doc)?);
            doc.points.len()
        }
        ResultsFormat::Csv => {
            let doc = CampaignAccess::for_folder(&a.dir)?.results_doc()?;
            let f = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
            outln!("density,radius,kind,t,count,msd,msd_err,alpha2,tasks_done,tracers");
            for p in &doc.points {
                for (kind, rows) in [("ea", &p.ea), ("ta", &p.ta)] {
                    for r in rows.iter() {
                        outln!(
                            "{},{},{kind},{},{},{},{},{},{},{}",
                            p.density,
                            p.radius,
                            r.t,
                            r.count,
                            if r.msd.is_finite() { r.msd.to_string() } else { String::new() },
                            f(r.msd_err),
                            f(r.alpha2),
                            p.tasks_done,
                            p.tracers
                        );
                    }
                }
            }
            doc.points.len()
        }
    };
    if points == 0 {
        bail!("the campaign has no grid points");
    }
    Ok(())
}
