//! Figures of the displacement histograms (the self part of the van Hove
//! function), from the results' `hist`: per radius, the distribution
//! P(log10 |dr|, t) of the time-averaged displacements at four lags a decade apart,
//! for the grid points nearest n*_m(R) and n*_c, where a trapped and a mobile
//! population show as two humps; and the mobile fraction (the weight above the
//! largest localisation length) against t for every point of the radius.
//!
//! A campaign that keeps no histograms gets none of these figures. It draws from
//! the documents only: no fits of its own beyond reading the analysis' plateaus.

use super::analyse::{N_C, meandering_density, points_of, radii};
use super::figures::{draw_or_skip, radius_label};
use super::input::{ReportInput, same_point};
use super::plot::{Plot, Series, curve_color, pow10_label};
use anyhow::Result;
use schemas::report::{Figure, PointReport};
use schemas::{HistDoc, HistRow};
use sim_core::Radius;
use std::path::Path;

/// Every van Hove figure of the report (none when no point has histograms).
pub fn figures(dir: &Path, input: &ReportInput, points: &[PointReport]) -> Result<Vec<Figure>> {
    let hist_of = |p: &PointReport| {
        input
            .results
            .points
            .iter()
            .find(|q| same_point(q.density, q.radius, p.density, p.radius))
            .and_then(|q| q.hist.as_ref())
    };
    if !points.iter().any(|p| hist_of(p).is_some()) {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for r in radii(points) {
        let pts: Vec<(&PointReport, &HistDoc)> =
            points_of(points, r).into_iter().filter_map(|p| hist_of(p).map(|h| (p, h))).collect();
        let rl = radius_label(r);
        let threshold = mobile_threshold(&points_of(points, r), r);
        let mut targets = vec![(N_C, "n*c")];
        if let Radius::Finite(x) = r {
            targets.insert(0, (meandering_density(x), "n*m(R)"));
        }
        let mut drawn: Vec<f64> = Vec::new();
        for (target, name) in targets {
            let Some(&(p, h)) =
                pts.iter().min_by(|a, b| (a.0.density - target).abs().total_cmp(&(b.0.density - target).abs()))
            else {
                continue;
            };
            // One figure per point, though it is nearest both.
            if drawn.contains(&p.density) {
                continue;
            }
            drawn.push(p.density);
            out.push(distribution_figure(dir, p, h, &rl, name, target, threshold.as_ref())?);
        }
        out.push(mobile_fraction_figure(dir, &pts, &rl, threshold, &points_of(points, r))?);
    }
    Ok(out)
}

/// The largest localisation length `sqrt(l^2)` of the radius' saturated points,
/// else the orbit diameter 2R; with where it comes from.
fn mobile_threshold(pts: &[&PointReport], r: Radius) -> Option<(f64, String)> {
    let largest = pts
        .iter()
        .filter_map(|p| p.saturated_l2().filter(|(l2, _)| *l2 > 0.0).map(|(l2, _)| (l2.sqrt(), p.density)))
        .max_by(|a, b| a.0.total_cmp(&b.0));
    match (largest, r) {
        (Some((l, n)), _) => {
            Some((l, format!("ℓ = {l:.3} σ, the largest localisation length at this radius (n* = {n})")))
        }
        (None, Radius::Finite(x)) => {
            Some((2.0 * x, format!("2R = {} σ, the orbit diameter (no point of this radius is saturated)", 2.0 * x)))
        }
        (None, Radius::Infinite) => None,
    }
}

/// `(bin centre, P(log10 |dr|))` of a lag's row: the count over the pairs and the
/// bin's width in decades, for every bin between the first and last edges.
fn log_density(edges: &[f64], row: &HistRow) -> Vec<(f64, f64, f64)> {
    let total: u64 = row.counts.iter().sum();
    if total == 0 {
        return Vec::new();
    }
    (1..edges.len())
        .map(|j| {
            let (lo, hi) = (edges[j - 1], edges[j]);
            let width = (hi / lo).log10();
            ((lo * hi).sqrt(), row.counts[j] as f64 / (total as f64 * width), 0.0)
        })
        .collect()
}

/// The share of a row's pairs in bins wholly at or above `l`.
fn weight_above(edges: &[f64], row: &HistRow, l: f64) -> Option<f64> {
    let total: u64 = row.counts.iter().sum();
    let above: u64 = row.counts.iter().enumerate().filter(|(j, _)| *j > 0 && edges[j - 1] >= l).map(|(_, c)| c).sum();
    (total > 0).then(|| above as f64 / total as f64)
}

/// The TA rows at four lags a decade apart, the last a decade below the longest lag
/// with pairs (whose TA has only a few pairs per tracer).
fn four_lags(h: &HistDoc) -> Vec<&HistRow> {
    let Some(last) = h.ta.iter().rev().find(|r| r.counts.iter().any(|&c| c > 0)) else {
        return Vec::new();
    };
    let top = (last.t / 10.0).log10().floor().max(-2.0) as i32;
    (top - 3..=top)
        .filter_map(|k| {
            let want = 10f64.powi(k);
            h.ta.iter()
                .filter(|r| r.counts.iter().any(|&c| c > 0))
                .min_by(|a, b| (a.t / want).ln().abs().total_cmp(&(b.t / want).ln().abs()))
                .filter(|r| (r.t / want).log10().abs() < 0.05)
        })
        .collect()
}

/// The least P(log10 |dr|) drawn, the log scale's floor: at 8 bins per decade, a bin
/// holding 1/8000 of the pairs.
const DRAWN_FROM: f64 = 1e-3;

fn distribution_figure(
    dir: &Path,
    p: &PointReport,
    h: &HistDoc,
    rl: &str,
    near: &str,
    target: f64,
    threshold: Option<&(f64, String)>,
) -> Result<Figure> {
    let rows = four_lags(h);
    // A log scale, so that the populations' humps show beside the free circles' spike,
    // which is ten times higher.
    let mut plot =
        Plot::new(&format!("P(log₁₀|Δr|, t), n* = {}, R = {rl}", p.density), "|Δr| [σ]", "P(log₁₀|Δr|, t)", true, true);
    let n = rows.len();
    plot.series = rows
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let pairs: u64 = row.counts.iter().sum();
            let t = pow10_label(row.t.log10(), 3);
            Series::new(
                format!("t = {t} ({pairs} pairs)"),
                curve_color(i, n),
                log_density(&h.r_edges, row).into_iter().filter(|q| q.1 >= DRAWN_FROM).collect(),
            )
        })
        .collect();
    let mut caption = format!(
        "Distribution of the time-averaged displacement length at four lags a decade apart, at the grid point \
         nearest {near} = {target:.4} (n* = {}, R = {rl}): per bin of |Δr| (log-spaced, {:.0} per decade), its \
         pairs over all pairs at that lag and the bin's width in decades, on a log scale from 10⁻³ per \
         decade (pairs below 10⁻³ σ and above 10⁸ σ are left out). A trapped population stops moving (its \
         hump stays put as t grows) and a mobile one spreads \
         (its hump moves right); tracers on a free circle for ever make a spike at the chord 2R|sin(t/2R)|.",
        p.density,
        1.0 / (h.r_edges[1] / h.r_edges[0]).log10()
    );
    if let Some((l, why)) = threshold {
        plot.vlines.push((*l, "mobile above".into()));
        caption.push_str(&format!(" The vertical line: {why}."));
    }
    if p.partial {
        caption.push_str(" Includes unfinished tasks' partial snapshots.");
    }
    let key = if near == "n*c" { "nc" } else { "nm" };
    draw_or_skip(
        dir,
        format!("van_hove_{key}_R{rl}"),
        "van Hove (self part)",
        caption,
        plot,
        "no lag with pairs at this point",
        &[p],
    )
}

fn mobile_fraction_figure(
    dir: &Path,
    pts: &[(&PointReport, &HistDoc)],
    rl: &str,
    threshold: Option<(f64, String)>,
    all: &[&PointReport],
) -> Result<Figure> {
    let id = format!("van_hove_mobile_R{rl}");
    let mut plot = Plot::new(&format!("mobile fraction, R = {rl}"), "t [σ/v]", "weight of |Δr| above ℓ", true, false);
    let Some((l, why)) = threshold else {
        let caption = "Mobile fraction against t: no threshold (no saturated point at this radius).".to_string();
        return draw_or_skip(
            dir,
            id,
            "van Hove (self part)",
            caption,
            plot,
            "no localisation length at this radius",
            all,
        );
    };
    let n = pts.len();
    plot.series = pts
        .iter()
        .enumerate()
        .map(|(i, (p, h))| {
            let curve =
                h.ta.iter().filter_map(|row| weight_above(&h.r_edges, row, l).map(|w| (row.t, w, 0.0))).collect();
            let label = if p.partial { format!("n* = {} (partial)", p.density) } else { format!("n* = {}", p.density) };
            let mut s = Series::new(label, curve_color(i, n), curve);
            s.partial = p.partial;
            s
        })
        .collect();
    let caption = format!(
        "Mobile fraction: the share of time-averaged displacements at lag t in bins wholly above {why}, one curve \
         per density. It rises from 0 as mobile tracers leave, and levels off at the fraction of them; trapped ones \
         never reach it."
    );
    draw_or_skip(dir, id, "van Hove (self part)", caption, plot, "no pairs at this radius", all)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t: f64, counts: Vec<u64>) -> HistRow {
        HistRow { t, counts }
    }

    #[test]
    fn densities_integrate_to_the_weight_between_the_edges() {
        let edges: Vec<f64> = (0..=8).map(|i| 10f64.powf(-1.0 + i as f64 / 4.0)).collect();
        let r = row(1.0, vec![1, 0, 3, 4, 0, 0, 0, 2, 0, 5]);
        let d = log_density(&edges, &r);
        assert_eq!(d.len(), 8);
        let integral: f64 = d.iter().map(|p| p.1 * 0.25).sum();
        assert!((integral - 9.0 / 15.0).abs() < 1e-12, "{integral}");
        // Bins wholly above 1.0 (edges[4]): bins 5..=9.
        assert_eq!(weight_above(&edges, &r, 1.0), Some(7.0 / 15.0));
        assert_eq!(weight_above(&edges, &row(1.0, vec![0; 10]), 1.0), None);
    }

    #[test]
    fn four_lags_are_decades_below_the_last_lag_with_pairs() {
        let taus: Vec<f64> = (0..=70).map(|k| 0.01 * 10f64.powf(k as f64 / 10.0)).collect();
        let ta = taus.iter().map(|&t| row(t, vec![u64::from(t <= 2e4)])).collect();
        let h = HistDoc { r_edges: vec![1.0], ea: Vec::new(), ta };
        let ts: Vec<f64> = four_lags(&h).iter().map(|r| r.t).collect();
        assert_eq!(ts.len(), 4);
        for (t, want) in ts.iter().zip([1.0, 10.0, 100.0, 1000.0]) {
            assert!((t / want - 1.0).abs() < 1e-9, "{ts:?}");
        }
    }
}
