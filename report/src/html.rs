//! `index.html`: one self-contained page (SVGs inlined, no script, no external
//! resource) with every figure and table.

use super::figures::radius_label;
use anyhow::{Context, Result};
use schemas::report::{Exponents, Figure, PointReport, Progress};
use std::fmt::Write as _;

/// `s` escaped for HTML text and attribute values.
pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn pm(v: Option<(f64, f64)>) -> String {
    v.map_or("–".into(), |(x, e)| format!("{x:.4e} ± {e:.2e}"))
}

/// The SVG file's content, ready to inline (no XML declaration).
fn inline_svg(path: &std::path::Path) -> Result<String> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let start = text.find("<svg").unwrap_or(0);
    Ok(text[start..].to_string())
}

/// The page: its head and introduction, the measured section, the grid points'
/// table, the per-task subsets (when there are tasks) and the figures.
pub fn index_html(
    campaign: &str,
    points: &[PointReport],
    figures: &[Figure],
    ex: &Exponents,
    has_tasks: bool,
    progress: &Progress,
    measured: &str,
) -> Result<String> {
    let mut h = page_head(campaign, points.len(), ex, has_tasks, progress);
    h.push_str(measured);
    h.push_str(&points_table(points));
    if has_tasks {
        h.push_str(&subsets_table(points));
    }
    h.push_str("<h2>Figures</h2>\n");
    for f in figures {
        h.push_str(&figure_html(f)?);
    }
    h.push_str("</body></html>\n");
    Ok(h)
}

/// The document's head (title, style) and the introduction: the unfinished banner,
/// the analysis's conventions and constants, and the data files.
fn page_head(campaign: &str, n_points: usize, ex: &Exponents, has_tasks: bool, progress: &Progress) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        r#"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>meander report: {c}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 1300px; color: #222; }}
table {{ border-collapse: collapse; font-size: 13px; margin: 1em 0; }}
th, td {{ border: 1px solid #ccc; padding: 3px 6px; text-align: right; }}
td.l, th.l {{ text-align: left; }}
figure {{ margin: 1.5em 0; }}
figure svg {{ max-width: 100%; height: auto; border: 1px solid #eee; }}
figcaption {{ font-size: 14px; max-width: 900px; }}
.skipped {{ color: #a40; }}
.unfinished {{ background: #fff3cd; border: 2px solid #d9a400; padding: 0.6em 1em; font-size: 16px; }}
tr.partial td {{ background: #fff8e1; }}
tr.nodata td {{ color: #888; }}
</style></head><body>
<h1>meander report: {c}</h1>
{banner}<p>{n} grid points. Analysis of the time-averaged MSD (the paper's choice); errors are standard errors across tasks (independent disorder realisations: the spread of the tasks' own MSDs, as <code>meander results</code> merges them; a point with one task has none), propagated to the fits as if lags were independent (see <code>sim_core::analysis</code>). Constants: n*<sub>c</sub> = 0.359081, n*<sub>m</sub>(R) = n*<sub>c</sub>/(1+R)², ν = {nu:.4}, β = {beta:.4}, μ = {mu}. Data: <a href="summary.json">summary.json</a>, <a href="points.csv">points.csv</a>, <a href="curves.csv">curves.csv</a>{tasks}.</p>
"#,
        c = esc(campaign),
        banner = progress.notice().map_or(String::new(), |n| format!(
            "<p id=\"unfinished\" class=\"unfinished\"><strong>{}</strong></p>\n",
            esc(&n)
        )),
        n = n_points,
        nu = ex.nu,
        beta = ex.beta,
        mu = ex.mu,
        tasks = if has_tasks { r#", <a href="tasks.csv">tasks.csv</a>"# } else { "" },
    );
    h
}

/// The grid points' table: one row per point.
fn points_table(points: &[PointReport]) -> String {
    let mut h = String::new();
    h.push_str("<h2>Grid points</h2>\n<table id=\"points\"><tr><th>n*</th><th>R</th><th>ε</th><th>tasks done</th><th>tracers</th><th class=\"l\">state</th><th>D [σv]</th><th>D window t</th><th>ℓ² [σ²]</th><th>ℓ² window t</th><th>p₀</th><th class=\"l\">evidence</th></tr>\n");
    for p in points {
        h.push_str(&point_row(p));
    }
    h.push_str("</table>\n");
    h
}

/// A point's row: its state, the fits its classification used (else its own), and
/// the evidence; greyed when it has no data, shaded when partial.
fn point_row(p: &PointReport) -> String {
    let c = p.classification.ok();
    let ev = c.map(|c| &c.evidence);
    let d = ev.and_then(|e| e.diffusivity).or(p.d_fit.ok().copied());
    let l = ev.and_then(|e| e.plateau).or(p.l2_fit.ok().copied());
    let class = if p.no_data() {
        " class=\"nodata\""
    } else if p.partial {
        " class=\"partial\""
    } else {
        ""
    };
    format!(
        "<tr{class}><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"l\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"l\">{}</td></tr>\n",
        p.density,
        radius_label(p.radius),
        p.epsilon.map_or("–".into(), |e| format!("{e:.3}")),
        p.tasks_total.map_or(p.tasks_done.to_string(), |n| format!("{} of {n}", p.tasks_done)),
        p.tracers,
        esc(&p.state_label()),
        pm(d.map(|f| (f.d, f.d_err))),
        d.map_or("–".into(), |f| format!("{:.3e}–{:.3e}", f.window.t_min, f.window.t_max)),
        pm(l.map(|f| (f.l2, f.l2_err))),
        l.map_or("–".into(), |f| format!("{:.3e}–{:.3e}", f.window.t_min, f.window.t_max)),
        p.never_collided_fraction.map_or("–".into(), |x| format!("{x:.4}")),
        esc(&p.reason),
    )
}

/// The per-task subsets' table: one row per point that has them.
fn subsets_table(points: &[PointReport]) -> String {
    let mut h = String::new();
    h.push_str("<h2>Per-task subsets</h2>\n<table id=\"subsets\"><tr><th>n*</th><th>R</th><th>mobile</th><th>trapped</th><th>undetermined</th><th>last γ∞</th></tr>\n");
    for p in points {
        let Some(s) = &p.subsets else { continue };
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            p.density,
            radius_label(p.radius),
            s.mobile,
            s.trapped,
            s.undetermined,
            s.gamma_inf.last().map_or("–".into(), |g| format!("{:.3} ± {:.3}", g.gamma, g.gamma_err)),
        );
    }
    h.push_str("</table>\n");
    h
}

/// A figure: its SVG inlined with the caption and a link to the PNG, or why it was
/// skipped.
fn figure_html(f: &Figure) -> Result<String> {
    let mut h = String::new();
    let _ = writeln!(
        h,
        "<figure id=\"{id}\" class=\"figure\"><h3>{paper}: {id}</h3>",
        id = esc(&f.id),
        paper = esc(&f.paper)
    );
    match (&f.files, &f.skipped) {
        (Some(files), _) => {
            h.push_str(&inline_svg(&files.svg)?);
            let png = files.png.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let _ = writeln!(h, "\n<figcaption>{} (<a href=\"{}\">PNG</a>)</figcaption>", esc(&f.caption), esc(&png));
        }
        (None, why) => {
            let _ = writeln!(
                h,
                "<p class=\"skipped\">Skipped: {}.</p><figcaption>{}</figcaption>",
                esc(why.as_deref().unwrap_or("no data")),
                esc(&f.caption)
            );
        }
    }
    h.push_str("</figure>\n");
    Ok(h)
}

/// `page` with a line saying what produced its results, before its end.
pub fn with_provenance(page: String, provenance: Option<&schemas::Provenance>) -> String {
    let Some(p) = provenance else { return page };
    let line = format!("<p class=\"provenance\">Source: {}.</p>\n</body></html>\n", esc(&p.line()));
    match page.rfind("</body></html>") {
        Some(at) => format!("{}{line}", &page[..at]),
        None => page + &line,
    }
}
