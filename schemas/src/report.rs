//! The summary of `meander report` (`summary.json`, `meander.report/2`): per grid
//! point the derived curves, fits and state with their evidence, the figures drawn
//! or skipped, how far the campaign behind it is, and what the campaign's points
//! measure as a whole: the transition densities located from them, the walk
//! dimension and the exponents z and mu, and the features the paper's claims name.
//! Written for outside scripts; meander itself never reads it back.

use analysis::landmarks::{MsdMaximum, SpanBelow, Valued};
use analysis::msd::{
    Classification, DiffusivityFit, DiffusivityPoint, ExponentPoint, MotionState, MsdPoint, PlateauFit, TaskClass,
};
use analysis::stats::WeightedMean;
use analysis::transitions::Located;
use analysis::walk::WalkDimension;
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
    /// D and l^2 with errors from the delete-one jackknife over tasks (with per-task
    /// curves), which the transition fits use.
    pub jackknife: Option<PointJackknife>,
}

/// A point's D and l^2 (each on its fit's window) with jackknife errors over tasks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PointJackknife {
    pub tasks: usize,
    /// `(D, err)` of a diffusive point.
    pub d: Option<(f64, f64)>,
    /// `(l^2, err)` of a saturated point.
    pub l2: Option<(f64, f64)>,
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
    pub transitions: Transitions,
    /// Per finite radius, at the point nearest its meandering density.
    pub walk_dimension: Vec<WalkEntry>,
    /// The radii's d_w combined, and z and mu from it.
    pub exponents_measured: MeasuredExponents,
    /// Per radius, the features the paper's claims name.
    pub landmarks: Vec<RadiusLandmarks>,
    /// What produced the results behind the report (when they say).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::Provenance>,
}

impl ReportSummary {
    pub const SCHEMA: &'static str = "meander.report/2";
}

/// The transition densities located from the campaign's points
/// (`analysis::transitions`), beside the static predictions.
#[derive(Debug, Clone, Serialize)]
pub struct Transitions {
    /// One per finite radius: `density` null with a `reason` when not located.
    pub meandering: Vec<MeanderingEntry>,
    pub localization: LocalizationEntry,
    /// The exponents used: nu, beta, and mu (a number, or "fitted").
    pub nu: f64,
    pub beta: f64,
    pub mu: MuUsed,
    /// The rules, for a human (which points are used, which left out).
    pub rules: String,
}

/// The conductivity exponent of the D fits: given (`--mu`) or fitted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(untagged)]
pub enum MuUsed {
    Given(f64),
    Fitted(&'static str),
}

/// A located density against a prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Comparison {
    /// The static prediction and its error.
    pub predicted: f64,
    pub predicted_err: f64,
    /// `density - predicted`.
    pub difference: f64,
    /// The difference in units of the combined error.
    pub difference_sigmas: f64,
    /// The difference relative to the prediction.
    pub relative_difference: f64,
}

impl Comparison {
    /// None when nothing was located.
    pub fn of(located: &Located, predicted: f64, predicted_err: f64) -> Option<Comparison> {
        let (d, e) = (located.density?, located.err?);
        let diff = d - predicted;
        Some(Comparison {
            predicted,
            predicted_err,
            difference: diff,
            difference_sigmas: diff / (e * e + predicted_err * predicted_err).sqrt(),
            relative_difference: diff / predicted,
        })
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct MeanderingEntry {
    pub radius: f64,
    #[serde(flatten)]
    pub located: Located,
    /// Against `n*_c / (1 + R)^2` (`prediction_source` says which n*_c).
    pub comparison: Option<Comparison>,
    pub predicted: f64,
    pub prediction_source: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct LocalizationEntry {
    #[serde(flatten)]
    pub located: Located,
    pub per_radius: Vec<LocalizationRadius>,
    pub comparison: Option<Comparison>,
    pub predicted: f64,
    pub prediction_source: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct LocalizationRadius {
    pub radius: Radius,
    #[serde(flatten)]
    pub located: Located,
}

/// d_w at one radius (`analysis::walk`).
#[derive(Debug, Clone, Serialize)]
pub struct WalkEntry {
    pub radius: f64,
    /// The grid point used (None: the radius has no point).
    pub density: Option<f64>,
    /// How it was chosen: nearest the located n*_m, or nearest the prediction.
    pub point_basis: String,
    pub d_w: Option<f64>,
    pub err: Option<f64>,
    pub t_window: Option<(f64, f64)>,
    /// Mobile tasks averaged.
    pub tasks: usize,
    /// All tasks with curves at the point.
    pub tasks_total: usize,
    pub reason: Option<String>,
    pub detail: Option<WalkDimension>,
}

/// d_w combined over radii, and z and mu from it.
#[derive(Debug, Clone, Serialize)]
pub struct MeasuredExponents {
    /// Weighted mean of the radii's d_w with its consistency check.
    pub d_w: Option<WeightedMean>,
    pub radii: Vec<f64>,
    /// `z = 2 d_w / (2 + d_f - d)`, `d_f = 91/48`, `d = 2`.
    pub z: Option<(f64, f64)>,
    /// `mu = (z - 2)(nu - beta/2)`.
    pub mu: Option<(f64, f64)>,
    pub reason: Option<String>,
}

/// The features at one radius that the paper's claims name (`analysis::landmarks`).
#[derive(Debug, Clone, Serialize)]
pub struct RadiusLandmarks {
    pub radius: Radius,
    /// The largest D of the diffusive points and the densities of its neighbours.
    pub d_largest: Option<(Valued, f64, f64)>,
    /// The significant (2 sigma) local maxima of D(n*).
    pub d_maxima: Vec<Valued>,
    /// At the point nearest n*_m (as for d_w): the MSD's first local maximum in
    /// time, and the longest span of its local exponent below 0.581 by 2 errors.
    pub near_transition: Option<f64>,
    pub msd_maximum: Option<MsdMaximum>,
    pub gamma_below_magneto: Option<SpanBelow>,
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
