//! The numbers of the report: per grid point, the derived curves, fits and state
//! (all computed by the `analysis` crate), and the per-task subsets.

use super::input::{ReportInput, ResultPoint, same_point};
use analysis::msd::{
    self, Classification, ClassifyOptions, DiffusivityFit, DiffusivityPoint, ExponentOptions, ExponentPoint,
    FitOptions, Mobility, MotionState, MsdPoint, PlateauFit, TaskClass,
};
use serde::Serialize;
use sim_core::{MsdRow, Radius};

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

pub use analysis::N_C;
/// Magnetotransport value of the local exponent at the meandering transition, 2/z.
pub const GAMMA_MAGNETO: f64 = 0.581;

/// `n*_m(R)` at the localisation threshold [`N_C`] (0 for R = infinity).
pub fn meandering_density(r: f64) -> f64 {
    analysis::meandering_density(N_C, r)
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
    fn of<E: std::fmt::Display>(r: Result<T, E>) -> Self {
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

/// MSD rows as analysis points: rows without samples or with a non-positive or
/// non-finite MSD are dropped (logarithms need MSD > 0); a missing error is 0.
pub fn msd_points(rows: &[MsdRow]) -> Vec<MsdPoint> {
    rows.iter()
        .filter(|r| r.count > 0 && r.msd.is_finite() && r.msd > 0.0 && r.t > 0.0)
        .map(|r| MsdPoint {
            t: r.t,
            msd: r.msd,
            msd_err: r.msd_err.filter(|e| e.is_finite() && *e >= 0.0).unwrap_or(0.0),
        })
        .collect()
}

/// Whether MSD rows carry errors (any row with a finite `msd_err`).
fn rows_have_errors(rows: &[MsdRow]) -> bool {
    rows.iter().any(|r| r.count > 0 && r.msd_err.is_some_and(f64::is_finite))
}

/// The classifier's reason with its "+- 0.000" (an unknown error read as 0) said as
/// what it is.
fn without_unknown_error(reason: &str, c: &Classification) -> String {
    match c.evidence.final_growth {
        Some(g) => reason.replace(
            &format!("{:.3} +- {:.3}", g.gamma, g.gamma_err),
            &format!("{:.3} (no error: fewer than 2 tasks)", g.gamma),
        ),
        None => reason.to_string(),
    }
}

fn point_reason(p: &PointReport) -> String {
    if p.no_data() {
        let none = if p.tracers > 0 { ", and its snapshots so far have no MSD value" } else { "" };
        return format!("no results yet ({}{none})", p.tasks_text());
    }
    let why = match &p.classification {
        Outcome::Ok(c) if p.has_errors => c.evidence.reason.clone(),
        Outcome::Ok(c) => without_unknown_error(&c.evidence.reason, c),
        Outcome::Failed(e) => format!("analysis failed: {e}"),
    };
    if !p.partial {
        return why;
    }
    let unfinished = match p.partial_tasks {
        Some(1) => "1 unfinished task's partial snapshot".to_string(),
        Some(k) => format!("{k} unfinished tasks' partial snapshots"),
        None => "unfinished tasks' partial snapshots".to_string(),
    };
    format!("PARTIAL ({}; includes {unfinished}): {why}", p.tasks_text())
}

fn analyse_point(p: &ResultPoint, input: &ReportInput, opts: &ClassifyOptions) -> PointReport {
    let msd = msd_points(&p.ta);
    let r = p.radius.value();
    let p0 = input
        .extras
        .iter()
        .find(|e| same_point(e.density, e.radius, p.density, p.radius))
        .map(|e| e.never_collided_fraction);
    let ctx = msd::StateContext { orbit_radius: r, never_collided_fraction: p0, density: Some(p.density), n_c: N_C };
    let classification = if msd.is_empty() {
        Outcome::Failed("no results yet".into())
    } else {
        Outcome::of(msd::classify_state(&msd, &ctx, opts))
    };
    let state = classification.ok().map_or(MotionState::Undetermined, |c| c.state);
    let tasks: Vec<_> = input.tasks.iter().filter(|t| same_point(t.density, t.radius, p.density, p.radius)).collect();
    let subsets = (!tasks.is_empty()).then(|| subsets(&tasks, opts));
    let tasks_total =
        input.totals.iter().find(|t| same_point(t.density, t.radius, p.density, p.radius)).map(|t| t.tasks);
    // With the per-task curves, every task with data is one of them; without, a point
    // with data but no finished task is partial for sure.
    let partial_tasks = (!tasks.is_empty()).then(|| (tasks.len() as u64).saturating_sub(p.tasks_done));
    let partial = match partial_tasks {
        Some(k) => k > 0,
        None => p.tasks_done == 0 && !msd.is_empty(),
    };
    let mut report = PointReport {
        density: p.density,
        radius: p.radius,
        tasks_done: p.tasks_done,
        tasks_total,
        partial_tasks,
        partial,
        has_errors: rows_have_errors(&p.ta),
        tracers: p.tracers,
        epsilon: r.is_finite().then(|| {
            let m = meandering_density(r);
            (p.density - m) / m
        }),
        never_collided_fraction: p0,
        msd_ea: msd_points(&p.ea),
        diffusivity: msd::diffusivity_curve(&msd).unwrap_or_default(),
        gamma: msd::local_exponent(&msd, &ExponentOptions::default()).unwrap_or_default(),
        d_fit: Outcome::of(msd::fit_long_time_diffusivity(&msd, &FitOptions::diffusive())),
        l2_fit: Outcome::of(msd::fit_localisation_length(&msd, &FitOptions::plateau())),
        classification,
        state,
        reason: String::new(),
        subsets,
        msd,
    };
    report.reason = point_reason(&report);
    report
}

fn subsets(tasks: &[&super::input::TaskCurve], opts: &ClassifyOptions) -> Subsets {
    let curves: Vec<Vec<MsdPoint>> = tasks.iter().map(|t| msd_points(&t.ta)).collect();
    let reports: Vec<TaskReport> = tasks
        .iter()
        .zip(&curves)
        .map(|(t, c)| TaskReport {
            task_id: t.task_id,
            class: Outcome::of(msd::classify_task(c, opts)),
            has_errors: rows_have_errors(&t.ta),
        })
        .collect();
    let count = |m: Mobility| reports.iter().filter(|r| r.class.ok().map(|c| c.mobility) == Some(m)).count();
    let mobile: Vec<&[MsdPoint]> = reports
        .iter()
        .zip(&curves)
        .filter(|(r, _)| r.class.ok().map(|c| c.mobility) == Some(Mobility::Mobile))
        .map(|(_, c)| c.as_slice())
        .collect();
    let mobile_msd = if mobile.is_empty() { Vec::new() } else { msd::average_msd(&mobile).unwrap_or_default() };
    let gamma_inf = msd::local_exponent(&mobile_msd, &ExponentOptions::default()).unwrap_or_default();
    Subsets {
        mobile: count(Mobility::Mobile),
        trapped: count(Mobility::Trapped),
        undetermined: reports.len() - count(Mobility::Mobile) - count(Mobility::Trapped),
        tasks: reports,
        mobile_msd,
        gamma_inf,
    }
}

/// Analyses every grid point, in the results' order.
pub fn analyse(input: &ReportInput) -> Vec<PointReport> {
    let opts = ClassifyOptions::default();
    input.results.points.iter().map(|p| analyse_point(p, input, &opts)).collect()
}

/// The distinct radii of the points, in increasing order (infinity last).
pub fn radii(points: &[PointReport]) -> Vec<Radius> {
    let mut out: Vec<Radius> = Vec::new();
    for p in points {
        if !out.iter().any(|r| same_point(0.0, *r, 0.0, p.radius)) {
            out.push(p.radius);
        }
    }
    out.sort_by(|a, b| a.value().total_cmp(&b.value()));
    out
}

/// The points of one radius, by increasing density.
pub fn points_of(points: &[PointReport], r: Radius) -> Vec<&PointReport> {
    let mut v: Vec<&PointReport> = points.iter().filter(|p| same_point(0.0, p.radius, 0.0, r)).collect();
    v.sort_by(|a, b| a.density.total_cmp(&b.density));
    v
}
