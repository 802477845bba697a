//! The figures of what the points measure together: per radius, the rectified data
//! of each side of the meandering transition with the fitted lines and the located
//! density beside the formula's (`transitions_R*`), and the infinite-cluster local
//! exponent with the walk-dimension window and value (`walk_R*`).

use super::analyse::{meandering_density, points_of, radii};
use super::figures::Rectification;
use super::measure::Measured;
use super::plot::{Plot, Series, category_color, render};
use analysis::transitions::{Located, VanishingFit};
use anyhow::Result;
use schemas::report::{Exponents, Figure, PointReport, WalkEntry};
use sim_core::Radius;
use std::path::Path;

/// A fit's rectified line `(A |n - n0|^p)^(1/p) = A^(1/p) |n - n0|`, straight from
/// `n0` to its farthest point.
fn fit_line_series(f: &VanishingFit, color: plotters::style::RGBColor) -> Series {
    let far = f
        .used
        .iter()
        .copied()
        .fold(f.density, |a, b| if (b - f.density).abs() > (a - f.density).abs() { b } else { a });
    let slope = f.amplitude.powf(1.0 / f.exponent);
    let pts = vec![(f.density, 0.0, 0.0), (far, slope * (far - f.density).abs(), 0.0)];
    Series::new(format!("fit: n0 = {:.5} ± {:.5}", f.density, f.err), color, pts)
}

/// One panel: used points, left-out points and the fit, rectified with `1/p`.
fn panel(title: &str, y_label: &str, values: &[(f64, f64, f64)], fit: Option<&VanishingFit>, p: f64) -> Plot {
    let mut plot = Plot::new(title, "n*", y_label, false, false);
    plot.markers = true;
    let rect = |&(n, v, e): &(f64, f64, f64)| (n, v.powf(1.0 / p), (v.powf(1.0 / p - 1.0) * e / p).abs());
    let used = |n: f64| fit.is_some_and(|f| f.used.iter().any(|u| (u - n).abs() <= 1e-12 * n.abs()));
    let (a, b): (Vec<_>, Vec<_>) = values.iter().partition(|v| used(v.0));
    plot.series.push(Series::new("used".into(), category_color(0), a.iter().map(rect).collect()));
    plot.series.push(Series::new("not used".into(), category_color(3), b.iter().map(rect).collect()));
    if let Some(f) = fit
        && (f.exponent - p).abs() <= 1e-9 * p
    {
        plot.series.push(fit_line_series(f, category_color(1)));
    }
    if plot.curve_count() == 0 {
        plot.notes.push("no point on this side".into());
    }
    plot
}

fn transition_figure(dir: &Path, r: f64, pts: &[&PointReport], l: &Located, ex: &Exponents) -> Result<Figure> {
    let id = format!("transitions_R{r}");
    let a = 2.0 * ex.nu - ex.beta;
    let d_fit = l.sides.first().and_then(|s| s.fit.as_ref());
    let l_fit = l.sides.get(1).and_then(|s| s.fit.as_ref());
    let mu = d_fit.map_or(ex.mu, |f| f.exponent);
    let below: Vec<(f64, f64, f64)> = pts
        .iter()
        .filter(|p| !p.partial && l.bracket.is_none_or(|(_, hi)| p.density < hi))
        .filter_map(|p| {
            let (l2, e) = p.jackknife.as_ref().and_then(|j| j.l2).or(p.saturated_l2())?;
            (l2 > 0.0).then(|| (p.density, 1.0 / l2, e / (l2 * l2)))
        })
        .collect();
    let above: Vec<(f64, f64, f64)> = pts
        .iter()
        .filter(|p| !p.partial)
        .filter_map(|p| p.jackknife.as_ref().and_then(|j| j.d).or(p.diffusive_d()).map(|(d, e)| (p.density, d, e)))
        .collect();
    let mut left = panel(&format!("ℓ^(−2/(2ν−β)), R = {r}"), "ℓ^(−2/(2ν−β))", &below, l_fit, a);
    let mut right = panel(&format!("D^(1/μ), μ = {mu:.3}, R = {r}"), "D^(1/μ)", &above, d_fit, mu);
    let predicted = meandering_density(r);
    for p in [&mut left, &mut right] {
        p.vlines.push((predicted, "n*c/(1+R)²".into()));
        if let (Some(n), Some(e)) = (l.density, l.err) {
            // A vertical series, so that the legend says which line it is.
            let top = p.series.iter().flat_map(|s| s.points.iter().map(|q| q.1)).fold(0.0, f64::max);
            let label = format!("located n*m = {n:.5} ± {e:.5}");
            p.series.push(Series::new(label, category_color(2), vec![(n, 0.0, 0.0), (n, top, 0.0)]));
        }
    }
    let caption = format!(
        "The meandering transition at R = {r} located from the points: left, the saturated points below the growing ones, ℓ^(−2/(2ν−β)) with 2ν − β = {a:.4}, which vanishes linearly at n*m; right, the diffusive points, D^(1/μ) with μ = {mu:.3} ({}). Points the fits used, points they left out (too close to tell, or beyond the critical region), the fitted lines, the located density ({}) and the formula's n*c/(1+R)².",
        if d_fit.is_some_and(|f| f.exponent_err.is_some()) { "fitted" } else { "given, or the paper's when no D fit" },
        l.density.map_or("not located".into(), |n| format!("{n:.5} ± {:.5}", l.err.unwrap_or(f64::NAN)))
    );
    let curves = left.curve_count() + right.curve_count();
    if curves == 0 {
        return Ok(Figure {
            id,
            paper: "Fig. 7 (located)".into(),
            caption,
            curves: 0,
            files: None,
            skipped: Some("no saturated point below the growing ones and no diffusive point at this radius".into()),
        });
    }
    let files = render(dir, &id, (1200, 520), &Rectification { left, right })?;
    Ok(Figure { id, paper: "Fig. 7 (located)".into(), caption, curves, files: Some(files), skipped: None })
}

fn walk_figure(dir: &Path, w: &WalkEntry, p: &PointReport) -> Result<Option<Figure>> {
    let (Some(d), Some(s)) = (&w.detail, &p.subsets) else { return Ok(None) };
    let id = format!("walk_R{}", w.radius);
    let mut plot =
        Plot::new(&format!("γ∞(t) at n* = {}, R = {}", p.density, w.radius), "t [σ/v]", "γ∞(t)", true, false);
    plot.series.push(Series::new(
        format!("{} mobile tasks", d.tasks),
        category_color(0),
        s.gamma_inf.iter().filter(|g| g.t >= 1.0).map(|g| (g.t, g.gamma, g.gamma_err)).collect(),
    ));
    // The two lines are close: one label for both.
    let label = format!("γ∞ = 2/d_w = {:.3} ± {:.3}; paper 2/4.90 = {:.3}", d.gamma, d.gamma_err, 2.0 / 4.9);
    plot.hlines.push((d.gamma, label));
    plot.hlines.push((2.0 / 4.9, String::new()));
    plot.vlines.push((d.t_window.0, "window".into()));
    plot.vlines.push((d.t_window.1, String::new()));
    let caption = format!(
        "Local exponent (t >= 1) of the mobile tasks' mean TA MSD at n* = {} (R = {}), and the window [{:.3e}, {:.3e}] of the d_w fit (rule: [max(100, T/10⁵), T/100]): d_w = {:.3} ± {:.3} (jackknife over {} tasks); drift across the window {:+.3} ± {:.3}.",
        p.density, w.radius, d.t_window.0, d.t_window.1, d.d_w, d.err, d.tasks, d.drift.diff, d.drift.diff_err
    );
    let files = render(dir, &id, (820, 600), &plot)?;
    Ok(Some(Figure { id, paper: "Fig. 6b (d_w)".into(), caption, curves: 1, files: Some(files), skipped: None }))
}

/// The figures of [`Measured`], per finite radius.
pub fn figures(dir: &Path, points: &[PointReport], m: &Measured, ex: &Exponents) -> Result<Vec<Figure>> {
    let mut out = Vec::new();
    for r in radii(points) {
        let Radius::Finite(rv) = r else { continue };
        let pts = points_of(points, r);
        if let Some(e) = m.transitions.meandering.iter().find(|e| e.radius == rv) {
            out.push(transition_figure(dir, rv, &pts, &e.located, ex)?);
        }
        if let Some(w) = m.walk_dimension.iter().find(|w| w.radius == rv)
            && let Some(p) = pts.iter().find(|p| Some(p.density) == w.density)
            && let Some(f) = walk_figure(dir, w, p)?
        {
            out.push(f);
        }
    }
    Ok(out)
}
