//! The section of `index.html` with what the points measure together: the located
//! transitions beside the static predictions, the walk dimension per radius and
//! combined with z and mu, and the features the paper's claims name. Every number
//! is summary.json's; a refusal shows its reason.

use super::figures::radius_label;
use super::html::esc;
use analysis::transitions::Located;
use schemas::report::{Comparison, MeasuredExponents, MuUsed, RadiusLandmarks, ReportSummary, Transitions, WalkEntry};
use std::fmt::Write as _;

fn pm(v: f64, e: f64) -> String {
    format!("{v:.5} ± {e:.5}")
}

fn located_cell(l: &Located) -> String {
    match (l.density, l.err) {
        (Some(d), Some(e)) => pm(d, e),
        _ => format!("<span class=\"skipped\">not located: {}</span>", esc(l.reason.as_deref().unwrap_or("no fit"))),
    }
}

fn comparison_cells(c: Option<&Comparison>) -> String {
    c.map_or("<td>–</td><td>–</td>".into(), |c| {
        format!("<td>{:+.2}σ</td><td>{:+.1} %</td>", c.difference_sigmas, 100.0 * c.relative_difference)
    })
}

/// Each side's fit in one line, or its refusal.
fn sides_cell(l: &Located) -> String {
    let mut parts: Vec<String> = l
        .sides
        .iter()
        .map(|s| match (&s.fit, &s.reason) {
            (Some(f), _) => {
                let exp = f.exponent_err.map_or(String::new(), |e| format!(", exponent {:.2} ± {:.2}", f.exponent, e));
                format!(
                    "{}: {} from {} points (p = {:.2}{exp})",
                    esc(&s.quantity),
                    pm(f.density, f.err),
                    f.used.len(),
                    f.p_value
                )
            }
            (None, why) => format!("{}: {}", esc(&s.quantity), esc(why.as_deref().unwrap_or("no fit"))),
        })
        .collect();
    if let Some(c) = &l.consistency {
        parts.push(format!("agreement: χ² = {:.2} for {} dof, p = {:.2}", c.chi2, c.dof, c.p_value));
    }
    if !l.not_used.is_empty() {
        let n: Vec<String> = l.not_used.iter().map(|o| format!("{}", o.density)).collect();
        parts.push(format!("not used (too close to tell, or on neither side): n* = {}", n.join(", ")));
    }
    parts.join("<br>")
}

/// The section: the transitions table, the walk dimension per radius, the exponents
/// combined from it, and the paper's landmarks.
pub fn section(s: &ReportSummary) -> String {
    let mut h = transitions_table(&s.transitions);
    h.push_str(&walk_table(&s.walk_dimension));
    h.push_str(&exponents_table(&s.exponents_measured));
    h.push_str(&landmarks_table(&s.landmarks));
    h
}

/// The located transitions beside the formulas: one row per radius's n*m, one for n*c.
fn transitions_table(t: &Transitions) -> String {
    let mut h = String::new();
    let mu = match t.mu {
        MuUsed::Given(m) => format!("μ = {m} (given with --mu)"),
        MuUsed::Fitted(_) => "μ fitted".into(),
    };
    let _ = writeln!(
        h,
        "<h2>Transitions located from the data</h2>\n<p>Without the formulas: which points are on which side, and the fits, use the points alone; the formulas' values appear only in the comparison columns. ν = {:.4}, β = {:.4}, {mu}. {}</p>",
        t.nu,
        t.beta,
        esc(&t.rules)
    );
    h.push_str("<table id=\"transitions\"><tr><th class=\"l\">transition</th><th>located</th><th class=\"l\">method</th><th>formula</th><th>difference / combined error</th><th>relative difference</th><th>states bracket</th><th class=\"l\">sides</th></tr>\n");
    for m in &t.meandering {
        let _ = writeln!(
            h,
            "<tr><td class=\"l\">n*<sub>m</sub>(R = {})</td><td>{}</td><td class=\"l\">{}</td><td>{:.5}</td>{}<td>{}</td><td class=\"l\">{}</td></tr>",
            m.radius,
            located_cell(&m.located),
            esc(&m.located.method),
            m.predicted,
            comparison_cells(m.comparison.as_ref()),
            m.located.bracket.map_or("–".into(), |(a, b)| format!("{a} – {b}")),
            sides_cell(&m.located)
        );
    }
    let l = &t.localization;
    let per: Vec<String> = l
        .per_radius
        .iter()
        .map(|p| format!("R = {}: {}<br>{}", radius_label(p.radius), located_cell(&p.located), sides_cell(&p.located)))
        .collect();
    let _ = writeln!(
        h,
        "<tr><td class=\"l\">n*<sub>c</sub></td><td>{}</td><td class=\"l\">{}</td><td>{:.5}</td>{}<td>–</td><td class=\"l\">{}</td></tr>\n</table>",
        located_cell(&l.located),
        esc(&l.located.method),
        l.predicted,
        comparison_cells(l.comparison.as_ref()),
        per.join("<br>")
    );
    h
}

/// How d_w is measured, and its table: one row per radius.
fn walk_table(walk: &[WalkEntry]) -> String {
    let mut h = String::new();
    h.push_str("<h2>Walk dimension</h2>\n<p>γ<sub>∞</sub> is the least-squares slope of ln δr²<sub>∞</sub> against ln t over [max(100, T/10⁵), T/100] (at least a decade; T the run's last lag), δr²<sub>∞</sub> the mean of the mobile tasks' TA MSD; d<sub>w</sub> = 2/γ<sub>∞</sub>; errors by the delete-one jackknife over tasks. Drift: the slope of the window's second half minus that of its first (a plateau has none within its error).</p>\n");
    h.push_str("<table id=\"walk\"><tr><th>R</th><th>n*</th><th>d<sub>w</sub></th><th>window t</th><th>mobile / tasks</th><th>drift</th><th class=\"l\">point, or why none</th></tr>\n");
    for w in walk {
        let (dw, window, drift) = match (&w.detail, w.d_w, w.err) {
            (Some(d), Some(v), Some(e)) => (
                format!("{v:.3} ± {e:.3}"),
                format!("{:.3e} – {:.3e}", d.t_window.0, d.t_window.1),
                format!("{:+.3} ± {:.3}", d.drift.diff, d.drift.diff_err),
            ),
            _ => ("–".into(), "–".into(), "–".into()),
        };
        let why = match &w.reason {
            Some(r) => format!("{}; <span class=\"skipped\">{}</span>", esc(&w.point_basis), esc(r)),
            None => esc(&w.point_basis),
        };
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{dw}</td><td>{window}</td><td>{} / {}</td><td>{drift}</td><td class=\"l\">{why}</td></tr>",
            w.radius,
            w.density.map_or("–".into(), |d| d.to_string()),
            w.tasks,
            w.tasks_total
        );
    }
    h.push_str("</table>\n");
    h
}

/// d_w combined over radii, with z and mu from it, beside the paper's; or why none.
fn exponents_table(e: &MeasuredExponents) -> String {
    let mut h = String::new();
    match (&e.d_w, e.z, e.mu) {
        (Some(d), Some((z, ze)), Some((m, me))) => {
            let _ = writeln!(
                h,
                "<table id=\"exponents\"><tr><th class=\"l\">exponent</th><th>this campaign</th><th>paper</th></tr>\n<tr><td class=\"l\">d<sub>w</sub> (weighted mean over R = {}; χ² = {:.2} for {} dof, p = {:.2})</td><td>{:.3} ± {:.3}</td><td>4.90 ± 0.45</td></tr>\n<tr><td class=\"l\">z = 2 d<sub>w</sub> / d<sub>f</sub>, d<sub>f</sub> = 91/48</td><td>{z:.3} ± {ze:.3}</td><td>5.17 ± 0.48</td></tr>\n<tr><td class=\"l\">μ = (z − 2)(ν − β/2)</td><td>{m:.3} ± {me:.3}</td><td>4.0 ± 0.38</td></tr>\n</table>",
                e.radii.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(", "),
                d.chi2,
                d.dof,
                d.p_value,
                d.value,
                d.err
            );
        }
        _ => {
            let _ = writeln!(
                h,
                "<p class=\"skipped\">No walk dimension: {}.</p>",
                esc(e.reason.as_deref().unwrap_or("no radius gave one"))
            );
        }
    }
    h
}

/// The features the paper's claims name, one row per radius.
fn landmarks_table(landmarks: &[RadiusLandmarks]) -> String {
    let mut h = String::new();
    h.push_str("<h2>Features the paper's claims name</h2>\n<table id=\"landmarks\"><tr><th>R</th><th>largest D (n*, neighbours)</th><th>significant maxima of D(n*) (2σ)</th><th>near n*<sub>m</sub>: n*</th><th>MSD's first local maximum (t, δr², √δr², dip depth)</th><th>longest span of γ below 0.581 by 2σ</th></tr>\n");
    for m in landmarks {
        let largest = m.d_largest.map_or("–".into(), |(v, lo, hi)| {
            format!("{:.3e} ± {:.1e} at {} ({} – {})", v.value, v.err, v.x, lo, hi)
        });
        let maxima: Vec<String> = m.d_maxima.iter().map(|v| format!("{}", v.x)).collect();
        let msd_max = m.msd_maximum.map_or("none".into(), |x| {
            format!(
                "t = {:.3}, {:.2} ± {:.2} σ² ({:.2} σ), {:.1}σ deep",
                x.t,
                x.msd,
                x.msd_err,
                x.msd.sqrt(),
                x.depth_sigmas
            )
        });
        let span = m.gamma_below_magneto.map_or("none".into(), |x| {
            format!("{:.2} decades ({:.3e} – {:.3e}), min {:.3}", x.decades, x.t_from, x.t_to, x.gamma_min)
        });
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{largest}</td><td>{} ({})</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            radius_label(m.radius),
            maxima.len(),
            maxima.join(", "),
            m.near_transition.map_or("–".into(), |d| d.to_string()),
            if m.near_transition.is_some() { msd_max } else { "–".into() },
            if m.near_transition.is_some() { span } else { "–".into() }
        );
    }
    h.push_str("</table>\n");
    h
}
