//! What the campaign's points measure as a whole: the transition densities located
//! from them ([`analysis::transitions`]), the walk dimension at the point nearest
//! each meandering density ([`analysis::walk`]) with z and mu from it, and the
//! features the paper's claims name ([`analysis::landmarks`]).
//!
//! Glue only: the rules live in the analysis crate. The static predictions (n*_c and
//! n*_c/(1+R)^2) enter only as the comparison and, for the walk dimension of a radius
//! whose transition the points do not locate, as the choice of its grid point (said
//! in `point_basis`).

use super::analyse::{GAMMA_MAGNETO, msd_points, points_of, radii};
use super::input::{ReportInput, same_point};
use analysis::landmarks::{self, Valued};
use analysis::msd::{self, ClassifyOptions, Mobility, MotionState, MsdPoint};
use analysis::transitions::{
    self, CriticalExponents, Exponent, GridValue, LeftOut, LocateOptions, Located, PointState,
};
use analysis::walk::{self, WalkOptions};
use schemas::report::{
    Comparison, Exponents, LocalizationEntry, LocalizationRadius, MeanderingEntry, MeasuredExponents, MuUsed,
    PointReport, RadiusLandmarks, Transitions, WalkEntry,
};
use sim_core::Radius;

/// What the measurements are compared with, and the one choice the user makes.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasureOptions {
    /// The conductivity exponent of the meandering D fits: given (`--mu`) or fitted.
    pub mu: Option<f64>,
    /// The static n*_c of the predictions, its error, and where it comes from.
    pub n_c: f64,
    pub n_c_err: f64,
    pub n_c_source: String,
}

/// Everything [`measure`] gives.
#[derive(Debug, Clone)]
pub struct Measured {
    pub transitions: Transitions,
    pub walk_dimension: Vec<WalkEntry>,
    pub exponents_measured: MeasuredExponents,
    pub landmarks: Vec<RadiusLandmarks>,
}

const RULES: &str = "Sides from the points' states and densities alone: orbiting = saturated points below every \
growing point, localised = saturated points above every growing point, diffusive = points whose MSD grows \
linearly. Left out as too close to the transition to tell: points neither saturated nor diffusive, diffusive \
points whose final growth is below 1 by more than max(2 errors, 0.1) (crossover not over), and values within 2 \
errors of 0. Each side's fit starts from its 4 points nearest the transition and takes the next while the \
chi-square p-value stays >= 0.01; points past a significant maximum of the fitted quantity are left out. D and \
l^2 errors: delete-one jackknife over tasks (with per-task curves), else the fits' own. Density errors: fit \
covariance, Birge-inflated; two sides (or several radii) combined by weighted mean with a chi-square check.";

/// A point as the transition fits see it (D and l^2 with jackknife errors when the
/// per-task curves gave them).
fn grid_value(p: &PointReport) -> GridValue {
    let state = match p.state {
        MotionState::Diffusive => PointState::Diffusive,
        MotionState::Localised | MotionState::Orbiting => PointState::Saturated,
        MotionState::Undetermined => PointState::Undetermined,
    };
    let jk = p.jackknife.as_ref();
    GridValue {
        density: p.density,
        state,
        d: jk.and_then(|j| j.d).or(p.diffusive_d()),
        l2: jk.and_then(|j| j.l2).or(p.saturated_l2()),
        final_growth: p.classification.ok().and_then(|c| c.evidence.final_growth).map(|g| (g.gamma, g.gamma_err)),
    }
}

/// The points of a radius the fits may use, and those they may not (no data yet, or
/// partial) with why.
fn usable(pts: &[&PointReport]) -> (Vec<GridValue>, Vec<LeftOut>) {
    let mut values = Vec::new();
    let mut skipped = Vec::new();
    for p in pts {
        if p.no_data() {
            skipped.push(LeftOut { density: p.density, reason: "no results yet".into() });
        } else if p.partial {
            skipped
                .push(LeftOut { density: p.density, reason: "partial: includes unfinished tasks' snapshots".into() });
        } else {
            values.push(grid_value(p));
        }
    }
    (values, skipped)
}

fn with_skipped(mut l: Located, skipped: &[LeftOut]) -> Located {
    l.not_used.extend(skipped.iter().cloned());
    l
}

/// Everything campaign-level, from the analysed points and the per-task curves.
pub fn measure(points: &[PointReport], input: &ReportInput, ex: &Exponents, opts: &MeasureOptions) -> Measured {
    let crit = CriticalExponents { nu: ex.nu, beta: ex.beta, mu: opts.mu.map_or(Exponent::Fitted, Exponent::Fixed) };
    let locate = LocateOptions::default();
    let rs = radii(points);
    let mut meandering = Vec::new();
    let mut per_radius_nc = Vec::new();
    let mut walks = Vec::new();
    let mut marks = Vec::new();
    for &r in &rs {
        let pts = points_of(points, r);
        let (values, skipped) = usable(&pts);
        per_radius_nc.push(LocalizationRadius {
            radius: r,
            located: with_skipped(transitions::locate_localisation(&values, &crit, &locate), &skipped),
        });
        let mut near = None;
        if let Radius::Finite(rv) = r {
            let located = with_skipped(transitions::locate_meandering(&values, &crit, &locate), &skipped);
            let predicted = analysis::meandering_density(opts.n_c, rv);
            let predicted_err = analysis::meandering_density(opts.n_c_err, rv);
            let (target, basis) = match located.density {
                Some(n) => (n, format!("the grid point nearest the located n*_m = {n:.5}")),
                None => (predicted, format!("the grid point nearest n*_c/(1+R)^2 = {predicted:.5} (n*_m not located)")),
            };
            near = pts
                .iter()
                .filter(|p| !p.no_data())
                .min_by(|a, b| (a.density - target).abs().total_cmp(&(b.density - target).abs()))
                .copied();
            walks.push(walk_entry(rv, near, basis, input));
            meandering.push(MeanderingEntry {
                radius: rv,
                comparison: Comparison::of(&located, predicted, predicted_err),
                located,
                predicted,
                prediction_source: format!("n*_c/(1+R)^2 with n*_c = {} ({})", opts.n_c, opts.n_c_source),
            });
        }
        marks.push(radius_landmarks(r, &pts, near));
    }
    let refs: Vec<(f64, &Located)> = per_radius_nc.iter().map(|l| (l.radius.value(), &l.located)).collect();
    let combined = transitions::combine_radii(&refs);
    let localization = LocalizationEntry {
        comparison: Comparison::of(&combined, opts.n_c, opts.n_c_err),
        located: combined,
        per_radius: per_radius_nc,
        predicted: opts.n_c,
        prediction_source: opts.n_c_source.clone(),
    };
    let exponents_measured = measured_exponents(&walks, ex);
    Measured {
        transitions: Transitions {
            meandering,
            localization,
            nu: ex.nu,
            beta: ex.beta,
            mu: opts.mu.map_or(MuUsed::Fitted("fitted"), MuUsed::Given),
            rules: RULES.into(),
        },
        walk_dimension: walks,
        exponents_measured,
        landmarks: marks,
    }
}

/// d_w from the mobile tasks of the point `near` (the paper's selection: tasks whose
/// own MSD does not saturate).
fn walk_entry(radius: f64, near: Option<&PointReport>, point_basis: String, input: &ReportInput) -> WalkEntry {
    let mut e = WalkEntry {
        radius,
        density: near.map(|p| p.density),
        point_basis,
        d_w: None,
        err: None,
        t_window: None,
        tasks: 0,
        tasks_total: 0,
        reason: None,
        detail: None,
    };
    let Some(p) = near else {
        e.reason = Some("no grid point with results at this radius".into());
        return e;
    };
    let curves: Vec<Vec<MsdPoint>> = input
        .tasks
        .iter()
        .filter(|t| same_point(t.density, t.radius, p.density, p.radius))
        .map(|t| msd_points(&t.ta))
        .collect();
    e.tasks_total = curves.len();
    if curves.is_empty() {
        e.reason = Some("no per-task curves at this point (the report needs --dir, or --tasks with --results)".into());
        return e;
    }
    let opts = ClassifyOptions::default();
    let mobile: Vec<&[MsdPoint]> = curves
        .iter()
        .filter(|c| msd::classify_task(c, &opts).is_ok_and(|k| k.mobility == Mobility::Mobile))
        .map(|c| c.as_slice())
        .collect();
    e.tasks = mobile.len();
    match walk::walk_dimension(&mobile, &WalkOptions::default()) {
        Ok(w) => {
            e.d_w = Some(w.d_w);
            e.err = Some(w.err);
            e.t_window = Some(w.t_window);
            e.detail = Some(w);
        }
        Err(why) => e.reason = Some(why.to_string()),
    }
    e
}

fn measured_exponents(walks: &[WalkEntry], ex: &Exponents) -> MeasuredExponents {
    let with: Vec<&WalkEntry> = walks.iter().filter(|w| w.d_w.is_some() && w.err.is_some()).collect();
    let est: Vec<(f64, f64)> = with.iter().filter_map(|w| Some((w.d_w?, w.err?))).collect();
    let d_w = walk::combine(&est);
    let z = d_w.map(|m| walk::dynamic_exponent(m.value, m.err));
    MeasuredExponents {
        d_w,
        radii: with.iter().map(|w| w.radius).collect(),
        z,
        mu: z.map(|(z, e)| walk::conductivity_exponent(z, e, ex.nu, ex.beta)),
        reason: d_w.is_none().then(|| {
            if walks.is_empty() {
                "no finite radius in the grid".to_string()
            } else {
                walks
                    .iter()
                    .map(|w| format!("R = {}: {}", w.radius, w.reason.as_deref().unwrap_or("no d_w")))
                    .collect::<Vec<_>>()
                    .join("; ")
            }
        }),
    }
}

fn radius_landmarks(r: Radius, pts: &[&PointReport], near: Option<&PointReport>) -> RadiusLandmarks {
    let d: Vec<Valued> = pts
        .iter()
        .filter(|p| !p.partial)
        .filter_map(|p| {
            let (v, e) = p.jackknife.as_ref().and_then(|j| j.d).or(p.diffusive_d())?;
            Some(Valued { x: p.density, value: v, err: e })
        })
        .collect();
    RadiusLandmarks {
        radius: r,
        d_largest: landmarks::largest(&d),
        d_maxima: landmarks::significant_maxima(&d, 2.0),
        near_transition: near.map(|p| p.density),
        msd_maximum: near.and_then(|p| landmarks::msd_local_maximum(&p.msd, 1.0, 1000.0)),
        gamma_below_magneto: near.and_then(|p| landmarks::span_below(&p.gamma, GAMMA_MAGNETO, 2.0)),
    }
}
