//! The report's tables: `points.csv` (one row per grid point), `curves.csv`
//! (every curve, long format) and `tasks.csv` (the per-task classification).
//!
//! It computes nothing: it writes what `crate::analyse` found.

use crate::figures;
use schemas::report::{Outcome, PointReport};
use std::fmt::Write as _;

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
                Outcome::Ok(c) => (
                    serde_json::to_value(c.mobility)
                        .ok()
                        .and_then(|v| v.as_str().map(String::from))
                        .unwrap_or_default(),
                    opt(c.final_growth.map(|g| g.gamma)),
                    // A campaign's per-task curve is one group: its error is not known.
                    opt(c.final_growth.filter(|_| t.has_errors).map(|g| g.gamma_err)),
                    String::new(),
                ),
                Outcome::Failed(e) => ("undetermined".into(), String::new(), String::new(), e.clone()),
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
