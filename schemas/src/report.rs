//! The summary of `meander report` (`summary.json`, `meander.report/1`): per grid
//! point the derived curves, fits and state with their evidence, the figures drawn
//! or skipped, and how far the campaign behind it is. Written for outside scripts;
//! meander itself never reads it back.

use analysis::msd::{
    Classification, DiffusivityFit, DiffusivityPoint, ExponentPoint, MotionState, MsdPoint, PlateauFit, TaskClass,
};
use serde::Serialize;
use sim_core::Radius;
use std::path::PathBuf;

/// Exponents used for the rectification plots (Fig. 7), with where they come from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Exponents {
    /// 2D percolation correlation-length exponent, 4/3.
    pub nu: f64,
    /// 2D percolation order-parameter exponent, 5/36.
    pub beta: f64,
    /// Conductivity exponent: the paper's 4.0 for the wall-follow rule
    /// (`mu = (z - 2)(nu - beta/2)`); 1.82 for magnetotransport (specular).
    pub mu: f64,
}

impl Default for Exponents {
    fn default() -> Self {
        Self { nu: 4.0 / 3.0, beta: 5.0 / 36.0, mu: 4.0 }
    }
}

/// A result that may have failed: the value or why not.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome<T> {
    Ok(T),
    Failed(String),
}

impl<T> Outcome<T> {
    pub fn ok(&self) -> Option<&T> {
        match self {
            Outcome::Ok(v) => Some(v),
            Outcome::Failed(_) => None,
        }
    }
    pub fn of<E: std::fmt::Display>(r: Result<T, E>) -> Self {
        match r {
            Ok(v) => Outcome::Ok(v),
            Err(e) => Outcome::Failed(e.to_string()),
        }
    }
}

/// One task's classification.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskReport {
    pub task_id: u64,
    pub class: Outcome<TaskClass>,
    /// Its curve carries errors (`msd_err`); a campaign's per-task curves do not (one
    /// group), so their final-growth error is not known.
    pub has_errors: bool,
}

/// The per-task subsets of a grid point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Subsets {
    pub tasks: Vec<TaskReport>,
    pub mobile: usize,
    pub trapped: usize,
    pub undetermined: usize,
    /// TA MSD averaged over the mobile tasks (the infinite-cluster average).
    pub mobile_msd: Vec<MsdPoint>,
    /// Its local exponent, gamma_inf(t).
    pub gamma_inf: Vec<ExponentPoint>,
}

/// Everything derived for one grid point.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointReport {
    pub density: f64,
    pub radius: Radius,
    pub tasks_done: u64,
    /// The point's tasks in all (known when read from a campaign folder).
    pub tasks_total: Option<u64>,
    /// Unfinished tasks whose partial snapshots are merged into the data (known when
    /// the per-task curves are: with `--dir` or `--tasks`).
    pub partial_tasks: Option<u64>,
    /// The data include unfinished tasks' partial snapshots: drawn, but marked
    /// "partial" in every figure and table.
    pub partial: bool,
    /// Its MSD carries errors (`msd_err`: two or more tasks); without, error bars and
    /// the final-growth error are not known (not zero).
    pub has_errors: bool,
    pub tracers: u64,
    /// `(n* - n*_m(R)) / n*_m(R)` for finite R.
    pub epsilon: Option<f64>,
    pub never_collided_fraction: Option<f64>,
    /// The TA MSD (rows with no samples or a zero MSD dropped).
    pub msd: Vec<MsdPoint>,
    /// The EA MSD, same filtering.
    pub msd_ea: Vec<MsdPoint>,
    pub diffusivity: Vec<DiffusivityPoint>,
    pub gamma: Vec<ExponentPoint>,
    /// `MSD = 4 D t + c` over the automatic window.
    pub d_fit: Outcome<DiffusivityFit>,
    /// `l^2 = lim MSD` over the automatic window.
    pub l2_fit: Outcome<PlateauFit>,
    pub classification: Outcome<Classification>,
    pub state: MotionState,
    /// One line for a human: the evidence, why the analysis failed, or that the
    /// point has no results yet; prefixed with what is partial.
    pub reason: String,
    pub subsets: Option<Subsets>,
}

impl PointReport {
    pub fn r(&self) -> f64 {
        self.radius.value()
    }
    /// No MSD value for this point yet (no task has reported one).
    pub fn no_data(&self) -> bool {
        self.msd.is_empty()
    }
    /// Whether every task of the point is done: None when that is not known (from a
    /// results file, which does not say how many tasks a point has, for a point whose
    /// data are all from finished tasks).
    pub fn complete(&self) -> Option<bool> {
        match self.tasks_total {
            Some(n) => Some(self.tasks_done >= n && !self.partial),
            None if self.partial => Some(false),
            None => None,
        }
    }
    /// "k of n tasks done" (or "k tasks done" when the total is not known).
    pub fn tasks_text(&self) -> String {
        match self.tasks_total {
            Some(n) => format!("{} of {n} tasks done", self.tasks_done),
            None => format!("{} tasks done", self.tasks_done),
        }
    }
    /// The state, with " (partial)" for a point drawn from partial snapshots.
    pub fn state_label(&self) -> String {
        let s = serde_json::to_value(self.state).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default();
        if self.no_data() {
            "no results yet".into()
        } else if self.partial {
            format!("{s} (partial)")
        } else {
            s
        }
    }
    /// D of a diffusive point (the classifier's fit, else the automatic one).
    pub fn diffusive_d(&self) -> Option<(f64, f64)> {
        if self.state != MotionState::Diffusive {
            return None;
        }
        let ev = self.classification.ok()?;
        ev.evidence.diffusivity.as_ref().or(self.d_fit.ok()).map(|f| (f.d, f.d_err))
    }
    /// l^2 of a saturated point.
    pub fn saturated_l2(&self) -> Option<(f64, f64)> {
        if !matches!(self.state, MotionState::Localised | MotionState::Orbiting) {
            return None;
        }
        let ev = self.classification.ok()?;
        ev.evidence.plateau.as_ref().or(self.l2_fit.ok()).map(|f| (f.l2, f.l2_err))
    }
}

/// One figure of the report, drawn or skipped.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    /// File stem, e.g. `fig5_msd_R0.5`.
    pub id: String,
    /// Which figure of the paper it corresponds to.
    pub paper: String,
    pub caption: String,
    /// Data curves drawn (one per density, or per radius).
    pub curves: usize,
    pub files: Option<FigureFiles>,
    /// Why it was not drawn.
    pub skipped: Option<String>,
}

/// The files one figure was written to.
#[derive(Debug, Clone, Serialize)]
pub struct FigureFiles {
    pub svg: PathBuf,
    pub png: PathBuf,
}

/// `summary.json` of `meander report`.
#[derive(Debug, Clone, Serialize)]
pub struct ReportSummary {
    pub schema: String,
    pub campaign: String,
    pub generator: String,
    pub constants: Constants,
    pub progress: Progress,
    pub figures: Vec<Figure>,
    pub points: Vec<PointReport>,
    /// What produced the results behind the report (when they say).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::Provenance>,
}

impl ReportSummary {
    pub const SCHEMA: &'static str = "meander.report/1";
}

#[derive(Debug, Clone, Serialize)]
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
