//! `meander report`: from a campaign's merged results (and, when available, per-task
//! curves) to the numbers and figures of the paper.
//!
//! Output in OUT:
//! - `summary.json` (`meander.report/1`): constants, every figure (or why it was
//!   skipped), and per grid point the MSD, D(t), gamma(t), the fits of D and l^2 with
//!   their windows, the state with its evidence, and the per-task subsets;
//! - `points.csv`: one row per grid point; `curves.csv`: every curve, long format;
//!   `tasks.csv`: the per-task classification (when task curves are given);
//! - `fig*.svg` and `fig*.png`; `index.html`, self-contained (SVGs inlined, no script).

pub mod analyse;
pub mod figures;
mod html;
pub mod input;
pub mod plot;

use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub use analyse::{Exponents, PointReport};
pub use figures::Figure;
pub use input::{ReportInput, load_campaign_results};

/// Schema string of `summary.json`.
pub const REPORT_SCHEMA: &str = "meander.report/1";

#[derive(Args, Debug, Clone)]
pub struct ReportArgs {
    /// Campaign folder: its results and per-task curves, read from its database
    /// read-only (also beside a running coordinator: run it on that host).
    #[arg(long, conflicts_with = "results", required_unless_present = "results")]
    pub dir: Option<PathBuf>,
    /// A `meander.results/1` JSON file instead of a campaign folder.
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

/// `summary.json`.
#[derive(Debug, Serialize)]
pub struct Summary<'a> {
    pub schema: &'static str,
    pub campaign: &'a str,
    pub generator: String,
    pub constants: Constants,
    pub progress: &'a Progress,
    pub figures: &'a [Figure],
    pub points: &'a [PointReport],
}

#[derive(Debug, Serialize)]
pub struct Constants {
    pub n_c: f64,
    pub gamma_magnetotransport: f64,
    pub exponents: Exponents,
    pub meandering_line: &'static str,
}

/// How far the campaign behind the report is: the report says so when it is not
/// finished (stderr and a banner atop index.html).
#[derive(Debug, Clone, Serialize)]
pub struct Progress {
    pub tasks_done: u64,
    /// All tasks of the grid (known when read from a campaign folder).
    pub tasks_total: Option<u64>,
    pub points: usize,
    /// Grid points with no MSD value yet.
    pub points_without_results: usize,
    /// Grid points drawn from (or with) unfinished tasks' partial snapshots.
    pub points_partial: usize,
}

impl Progress {
    pub fn of(points: &[PointReport]) -> Self {
        let totals: Option<Vec<u64>> = points.iter().map(|p| p.tasks_total).collect();
        Self {
            tasks_done: points.iter().map(|p| p.tasks_done).sum(),
            tasks_total: totals.filter(|_| !points.is_empty()).map(|t| t.iter().sum()),
            points: points.len(),
            points_without_results: points.iter().filter(|p| p.no_data()).count(),
            points_partial: points.iter().filter(|p| p.partial && !p.no_data()).count(),
        }
    }
    /// Whether anything is missing or partial.
    pub fn unfinished(&self) -> bool {
        self.tasks_total.is_some_and(|n| self.tasks_done < n)
            || self.points_without_results > 0
            || self.points_partial > 0
    }
    /// The notice of an unfinished campaign (None when it is finished).
    pub fn notice(&self) -> Option<String> {
        if !self.unfinished() {
            return None;
        }
        let head = match self.tasks_total {
            Some(n) => format!("unfinished campaign: {} of {n} tasks done", self.tasks_done),
            None => format!(
                "unfinished results: {} tasks done (the results file does not say how many tasks the grid has)",
                self.tasks_done
            ),
        };
        let pl = |k: usize| if k == 1 { "grid point has" } else { "grid points have" };
        let mut parts = vec![head];
        if self.points_without_results > 0 {
            let noun = if self.points == 1 { "grid point" } else { "grid points" };
            let verb = if self.points_without_results == 1 { "has" } else { "have" };
            parts.push(format!(
                "{} of {} {noun} {verb} no results yet (shown as such, not drawn)",
                self.points_without_results, self.points
            ));
        }
        if self.points_partial > 0 {
            parts.push(format!(
                "{} {} data from unfinished tasks' partial snapshots (drawn pale, with hollow markers, and marked \"partial\")",
                self.points_partial,
                pl(self.points_partial)
            ));
        }
        Some(parts.join("; "))
    }
}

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
    let figures = figures::all_figures(out, &points, ex)?;
    let progress = Progress::of(&points);
    let summary = Summary {
        schema: REPORT_SCHEMA,
        campaign: &input.results.campaign,
        generator: format!("meander {}", env!("CARGO_PKG_VERSION")),
        constants: Constants {
            n_c: analyse::N_C,
            gamma_magnetotransport: analyse::GAMMA_MAGNETO,
            exponents: *ex,
            meandering_line: "n*_m(R) = n*_c / (1 + R)^2",
        },
        progress: &progress,
        figures: &figures,
        points: &points,
    };
    write(out, "summary.json", &serde_json::to_string_pretty(&summary)?)?;
    write(out, "points.csv", &points_csv(&points))?;
    write(out, "curves.csv", &curves_csv(&points))?;
    let has_tasks = points.iter().any(|p| p.subsets.is_some());
    if has_tasks {
        write(out, "tasks.csv", &tasks_csv(&points))?;
    }
    let page = html::index_html(&input.results.campaign, &points, &figures, ex, has_tasks, &progress)?;
    write(out, "index.html", &page)?;
    Ok(ReportOutput { points, figures, progress, index: out.join("index.html") })
}

fn write(dir: &Path, name: &str, text: &str) -> Result<()> {
    let p = dir.join(name);
    std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |x| format!("{x}"))
}

fn csv_text(s: &str) -> String {
    format!("\"{}\"", s.replace('"', "\"\""))
}

/// One row per grid point.
pub fn points_csv(points: &[PointReport]) -> String {
    let mut s = String::from(
        "density,radius,epsilon,tasks_done,tasks_total,partial,tracers,state,basis,final_growth,final_growth_err,\
d,d_err,d_t_min,d_t_max,d_auto_window,l2,l2_err,l2_t_min,l2_t_max,l2_auto_window,\
never_collided_fraction,tasks_mobile,tasks_trapped,tasks_undetermined,reason\n",
    );
    for p in points {
        let c = p.classification.ok();
        let ev = c.map(|c| &c.evidence);
        let g = ev.and_then(|e| e.final_growth);
        let d = ev.and_then(|e| e.diffusivity).or(p.d_fit.ok().copied());
        let l = ev.and_then(|e| e.plateau).or(p.l2_fit.ok().copied());
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            p.density,
            figures::radius_label(p.radius),
            opt(p.epsilon),
            p.tasks_done,
            p.tasks_total.map_or(String::new(), |n| n.to_string()),
            p.partial,
            p.tracers,
            serde_json::to_value(p.state).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default(),
            ev.and_then(|e| e.basis)
                .and_then(|b| serde_json::to_value(b).ok())
                .and_then(|v| v.as_str().map(String::from))
                .unwrap_or_default(),
            opt(g.map(|g| g.gamma)),
            // Without errors in the MSD (one task) the growth's error is not known.
            opt(g.filter(|_| p.has_errors).map(|g| g.gamma_err)),
            opt(d.map(|f| f.d)),
            opt(d.map(|f| f.d_err)),
            opt(d.map(|f| f.window.t_min)),
            opt(d.map(|f| f.window.t_max)),
            d.map_or(String::new(), |f| f.window.auto_window.to_string()),
            opt(l.map(|f| f.l2)),
            opt(l.map(|f| f.l2_err)),
            opt(l.map(|f| f.window.t_min)),
            opt(l.map(|f| f.window.t_max)),
            l.map_or(String::new(), |f| f.window.auto_window.to_string()),
            opt(p.never_collided_fraction),
            p.subsets.as_ref().map_or(String::new(), |t| t.mobile.to_string()),
            p.subsets.as_ref().map_or(String::new(), |t| t.trapped.to_string()),
            p.subsets.as_ref().map_or(String::new(), |t| t.undetermined.to_string()),
            csv_text(&p.reason),
        );
    }
    s
}

/// Every curve in long format: `curve` is msd_ta, msd_ea, d, gamma, msd_mobile or
/// gamma_inf; `t_min`/`t_max`/`n_points` are the window of a gamma value.
pub fn curves_csv(points: &[PointReport]) -> String {
    let mut s = String::from("density,radius,curve,t,value,err,t_min,t_max,n_points\n");
    for p in points {
        let (n, r) = (p.density, figures::radius_label(p.radius));
        let mut row = |curve: &str, t: f64, v: f64, e: f64, w: Option<(f64, f64, usize)>| {
            let w = w.map_or(",,".to_string(), |(a, b, k)| format!("{a},{b},{k}"));
            let _ = writeln!(s, "{n},{r},{curve},{t},{v},{e},{w}");
        };
        for m in &p.msd {
            row("msd_ta", m.t, m.msd, m.msd_err, None);
        }
        for m in &p.msd_ea {
            row("msd_ea", m.t, m.msd, m.msd_err, None);
        }
        for d in &p.diffusivity {
            row("d", d.t, d.d, d.d_err, None);
        }
        for g in &p.gamma {
            row("gamma", g.t, g.gamma, g.gamma_err, Some((g.t_min, g.t_max, g.n_points)));
        }
        if let Some(sub) = &p.subsets {
            for m in &sub.mobile_msd {
                row("msd_mobile", m.t, m.msd, m.msd_err, None);
            }
            for g in &sub.gamma_inf {
                row("gamma_inf", g.t, g.gamma, g.gamma_err, Some((g.t_min, g.t_max, g.n_points)));
            }
        }
    }
    s
}

/// The per-task classification; `point_complete` (the last column) says whether
/// every task of the row's grid point is done (`false`: the point's rows may change,
/// and more may come; empty when not known).
pub fn tasks_csv(points: &[PointReport]) -> String {
    let mut s = String::from("density,radius,task_id,mobility,final_growth,final_growth_err,note,point_complete\n");
    for p in points {
        let Some(sub) = &p.subsets else { continue };
        let complete = p.complete().map_or(String::new(), |c| c.to_string());
        for t in &sub.tasks {
            let (m, g, e, note) = match &t.class {
                analyse::Outcome::Ok(c) => (
                    serde_json::to_value(c.mobility)
                        .ok()
                        .and_then(|v| v.as_str().map(String::from))
                        .unwrap_or_default(),
                    opt(c.final_growth.map(|g| g.gamma)),
                    // A campaign's per-task curve is one group: its error is not known.
                    opt(c.final_growth.filter(|_| t.has_errors).map(|g| g.gamma_err)),
                    String::new(),
                ),
                analyse::Outcome::Failed(e) => ("undetermined".into(), String::new(), String::new(), e.clone()),
            };
            let _ = writeln!(
                s,
                "{},{},{},{m},{g},{e},{},{complete}",
                p.density,
                figures::radius_label(p.radius),
                t.task_id,
                csv_text(&note)
            );
        }
    }
    s
}

/// `meander report`.
pub fn run(args: ReportArgs) -> Result<()> {
    if !(args.mu.is_finite() && args.mu > 0.0) {
        crate::refusal::refuse!("--mu {}: must be finite and positive", args.mu);
    }
    let mut input = match (&args.dir, &args.results) {
        (_, Some(f)) => ReportInput::new(input::load_results_file(f)?),
        (Some(d), None) => load_campaign_results(d)?,
        (None, None) => crate::refusal::refuse!("give --dir D or --results FILE"),
    };
    if let Some(t) = &args.tasks {
        input = input.with_task_curves(input::load_task_curves_file(t)?)?;
    }
    let ex = Exponents { mu: args.mu, ..Exponents::default() };
    let out = write_report(&input, &args.out, &ex)?;
    let drawn = out.figures.iter().filter(|f| f.files.is_some()).count();
    if let Some(n) = out.progress.notice() {
        eprintln!("report: {n}");
    }
    eprintln!(
        "report: {} grid points, {drawn} figures ({} skipped), {}",
        out.points.len(),
        out.figures.len() - drawn,
        out.index.display()
    );
    Ok(())
}
