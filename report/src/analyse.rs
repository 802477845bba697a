//! The numbers of the report: per grid point, the derived curves, fits and state
//! (all computed by the `analysis` crate), and the per-task subsets.
//!
//! It fits nothing itself and reads no file: every number comes from `analysis`.

use super::input::{ReportInput, same_point};
use analysis::msd::{
    self, Classification, ClassifyOptions, ExponentOptions, FitOptions, FitSpan, FitWindow, Mobility, MotionState,
    MsdPoint,
};
use analysis::stats;
use schemas::report::{Outcome, PointJackknife, PointReport, Subsets, TaskReport};
use schemas::{ResultPoint, TaskCurve};
use sim_core::{MsdRow, Radius};

pub use analysis::N_C;
/// Magnetotransport value of the local exponent at the meandering transition, 2/z.
pub const GAMMA_MAGNETO: f64 = 0.581;

/// `n*_m(R)` at the localisation threshold [`N_C`] (0 for R = infinity).
pub fn meandering_density(r: f64) -> f64 {
    analysis::meandering_density(N_C, r)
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
        jackknife: None,
        msd,
    };
    report.reason = point_reason(&report);
    report.jackknife = point_jackknife(&tasks, &report);
    report
}

/// The fewest tasks a point's jackknife is run on.
const MIN_JACKKNIFE_TASKS: usize = 4;

/// D and l^2 of the point with errors from the delete-one jackknife over its tasks:
/// the estimator is the point's own fit, on its window, applied to the mean of the
/// tasks' curves. It keeps what the fits' errors (lags taken as independent) miss:
/// the correlation along a task's curve, and how many of the tasks are mobile.
fn point_jackknife(tasks: &[&TaskCurve], p: &PointReport) -> Option<PointJackknife> {
    if tasks.len() < MIN_JACKKNIFE_TASKS {
        return None;
    }
    let curves: Vec<Vec<MsdPoint>> = tasks.iter().map(|t| msd_points(&t.ta)).collect();
    let mean_without = |skip: Option<usize>| {
        let kept: Vec<&[MsdPoint]> =
            curves.iter().enumerate().filter(|(i, _)| Some(*i) != skip).map(|(_, c)| c.as_slice()).collect();
        msd::average_msd(&kept).ok()
    };
    let window = |s: &FitSpan| FitWindow::Range { t_min: s.t_min, t_max: s.t_max };
    let evidence = &p.classification.ok()?.evidence;
    let d = evidence.diffusivity.as_ref().filter(|_| p.state == MotionState::Diffusive).and_then(|f| {
        let o = FitOptions { window: window(&f.window), ..FitOptions::diffusive() };
        stats::jackknife(curves.len(), |skip| Some(msd::fit_long_time_diffusivity(&mean_without(skip)?, &o).ok()?.d))
    });
    let l2 = evidence.plateau.as_ref().filter(|_| p.saturated_l2().is_some()).and_then(|f| {
        let o = FitOptions { window: window(&f.window), ..FitOptions::plateau() };
        stats::jackknife(curves.len(), |skip| Some(msd::fit_localisation_length(&mean_without(skip)?, &o).ok()?.l2))
    });
    Some(PointJackknife { tasks: curves.len(), d, l2 })
}

fn subsets(tasks: &[&TaskCurve], opts: &ClassifyOptions) -> Subsets {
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
