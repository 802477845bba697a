//! `meander report`, `meander trajectory` and `meander percolation`, run as the user
//! runs them, on inputs built from real (short) simulations.

use serde_json::{Value, json};
use sim_core::{Geometry, Params, Radius, Rule};
use std::path::Path;
use std::process::Command;
use support::{Scratch, meander, meander_command, run_ok};

fn params(density: f64, radius: f64, time: f64) -> Params {
    Params {
        rule: Rule::WallFollow,
        density,
        radius: Radius::Finite(radius),
        time,
        equilibrate: 0.0,
        geometry: Geometry::Plane,
        delta_max_frac: 0.9,
        lags_per_decade: 10,
        hist_bins_per_decade: 0,
    }
}

const DENSITIES: [f64; 3] = [0.05, 0.2, 0.3];

/// A `meander.results/1` document (as written before displacement histograms) and a
/// `meander.task-curves/1` document from real runs: per (n*, R), 3 tasks of 2
/// tracers each, merged into the point.
fn synthetic_campaign(radii: &[f64]) -> (Value, Value) {
    let mut points = Vec::new();
    let mut tasks = Vec::new();
    let mut extras = Vec::new();
    for &r in radii {
        for &n in &DENSITIES {
            let p = params(n, r, 1500.0);
            let whole = sim_core::simulate(&p, 6, 7).unwrap();
            points.push(json!({
                "density": n, "radius": r, "tasks_done": 3, "tracers": 6,
                "ea": whole.ea, "ta": whole.ta,
            }));
            extras.push(json!({"density": n, "radius": r,
                "never_collided_fraction": whole.summary.never_collided_fraction}));
            for task in 0..3u64 {
                let t = sim_core::simulate(&p, 2, 100 + task).unwrap();
                tasks.push(json!({"density": n, "radius": r, "task_id": task, "ta": t.ta}));
            }
        }
    }
    (
        json!({"schema": "meander.results/1", "campaign": "test-mini", "points": points}),
        json!({"schema": "meander.task-curves/1", "tasks": tasks, "points": extras}),
    )
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} has no PNG signature", path.display());
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert!(info.width >= 100 && info.height >= 100);
    // Not a blank image: more than one colour.
    let first = &buf[..3];
    assert!(buf.chunks(3).any(|px| px != first), "{} is blank", path.display());
}

/// Parses an SVG and returns the number of data curves: `<polyline>`s of stroke
/// width 2 (the report draws data curves, and only them, with that width).
fn svg_curves(path: &Path) -> usize {
    let text = std::fs::read_to_string(path).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap_or_else(|e| panic!("{} is not valid XML: {e}", path.display()));
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    doc.descendants().filter(|n| n.has_tag_name("polyline") && n.attribute("stroke-width") == Some("2")).count()
}

/// Opens index.html in headless Chromium; returns the DOM, or None (loudly) when
/// Chromium is absent and MEANDER_REQUIRE_CHROMIUM is unset.
fn chromium_dom(index: &Path) -> Option<String> {
    let exe = ["chromium", "chromium-browser"]
        .into_iter()
        .find(|c| Command::new(c).arg("--version").output().is_ok_and(|o| o.status.success()));
    let Some(exe) = exe else {
        if std::env::var_os("MEANDER_REQUIRE_CHROMIUM").is_some() {
            panic!("MEANDER_REQUIRE_CHROMIUM is set but chromium is not installed");
        }
        eprintln!(
            "\n!!!!! SKIPPING the headless-Chromium check of index.html: chromium is not installed (apt-get install -y chromium; CI sets MEANDER_REQUIRE_CHROMIUM) !!!!!\n"
        );
        return None;
    };
    // One profile per run: two tests may render at once, and Chromium hands its URL
    // to a live instance that holds the profile instead of loading it.
    static PROFILES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let profile =
        Scratch::new(&format!("chromium-profile-{}", PROFILES.fetch_add(1, std::sync::atomic::Ordering::SeqCst)));
    let index = index.canonicalize().unwrap();
    let out = Command::new(exe)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(["--enable-logging=stderr", "--v=0", "--dump-dom"])
        .arg(format!("file://{}", index.display()))
        .output()
        .expect("cannot run chromium");
    drop(profile);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "chromium failed: {stderr}");
    let bad: Vec<&str> = stderr.lines().filter(|l| l.contains("Uncaught") || l.contains(":CONSOLE")).collect();
    assert!(bad.is_empty(), "index.html logged errors in Chromium:\n{}", bad.join("\n"));
    Some(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The `<text>` elements of an SVG: (x, y, text-anchor, text).
fn svg_texts(path: &Path) -> Vec<(f64, f64, String, String)> {
    let text = std::fs::read_to_string(path).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| {
            let num = |a: &str| n.attribute(a).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
            let s: String = n.children().filter_map(|c| c.text()).collect();
            (num("x"), num("y"), n.attribute("text-anchor").unwrap_or("start").to_string(), s.trim().to_string())
        })
        .collect()
}

/// The value a log-axis tick label names (`10⁻³`, `2×10⁻³`), or None for other text.
fn log_label_value(l: &str) -> Option<f64> {
    let (m, pow) = match l.split_once('×') {
        Some((m, p)) => (m.parse::<f64>().ok()?, p),
        None => (1.0, l),
    };
    let exp: String = pow
        .strip_prefix("10")?
        .chars()
        .map(|c| match c {
            '\u{207b}' => Some('-'),
            '\u{00b9}' => Some('1'),
            '\u{00b2}' => Some('2'),
            '\u{00b3}' => Some('3'),
            c if ('\u{2070}'..='\u{2079}').contains(&c) => char::from_u32(c as u32 - 0x2070 + '0' as u32),
            _ => None,
        })
        .collect::<Option<String>>()?;
    Some(m * 10f64.powi(exp.parse().ok()?))
}

/// The tick labels of a plot with log axes say the values at their positions: on each
/// axis (y labels end-anchored, x labels centred) they are distinct and lie on one
/// straight line of pixel against log10(value), and no label is in another notation.
/// The x axis is checked when `x_log`.
fn assert_log_labels_match_positions(path: &Path, x_log: bool) {
    let texts = svg_texts(path);
    for (_, _, _, t) in &texts {
        assert!(!t.starts_with("0.0"), "{}: a tick label in fixed decimals: {t:?}", path.display());
    }
    for (anchor, vertical) in [("end", true), ("middle", false)] {
        if !vertical && !x_log {
            continue;
        }
        let ticks: Vec<(f64, f64)> = texts
            .iter()
            .filter(|t| t.2 == anchor)
            .filter_map(|t| log_label_value(&t.3).map(|v| (if vertical { t.1 } else { t.0 }, v.log10())))
            .collect();
        assert!(ticks.len() >= 2, "{}: fewer than 2 log labels on an axis: {texts:?}", path.display());
        let (a, b) = (ticks[0], ticks[ticks.len() - 1]);
        let slope = (b.0 - a.0) / (b.1 - a.1);
        assert!(slope.is_finite() && slope.abs() > 1.0, "{}: labels repeat: {ticks:?}", path.display());
        for &(px, lv) in &ticks {
            let want = a.0 + slope * (lv - a.1);
            assert!(
                (px - want).abs() < 2.0,
                "{}: label 10^{lv:.3} at {px} px, its value is at {want:.1} px",
                path.display()
            );
        }
    }
}

/// Where the map's n*c line is, in data units: its x in pixels read on the n* axis
/// through the tick labels below the plot.
fn map_n_c_line(path: &Path) -> f64 {
    let text = std::fs::read_to_string(path).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let line = doc
        .descendants()
        .find(|n| {
            n.has_tag_name("polyline")
                && n.attribute("stroke-width") == Some("3")
                && n.attribute("stroke") == Some("#000000")
        })
        .expect("the map has no n*c line");
    let pts = polyline_points(line);
    let bottom = pts.iter().map(|p| p.1).fold(f64::MIN, f64::max);
    let ticks: Vec<(f64, f64)> = svg_texts(path)
        .into_iter()
        .filter(|t| t.1 > bottom && t.2 == "middle")
        .filter_map(|t| t.3.parse::<f64>().ok().map(|v| (t.0, v)))
        .collect();
    assert!(ticks.len() >= 2, "no n* tick labels: {ticks:?}");
    let (a, b) = (ticks[0], ticks[ticks.len() - 1]);
    a.1 + (pts[0].0 - a.0) * (b.1 - a.1) / (b.0 - a.0)
}

/// The right end of a text in pixels (DejaVu Sans at 13 px: about 0.62 em a character).
fn text_right(t: &(f64, f64, String, String), size: f64) -> f64 {
    let w = 0.62 * size * t.3.chars().count() as f64;
    match t.2.as_str() {
        "end" => t.0,
        "middle" => t.0 + w / 2.0,
        _ => t.0 + w,
    }
}

/// Long on purpose: one campaign's report, checked figure by figure.
#[test]
fn report_renders_every_figure_from_a_small_campaign() {
    let dir = Scratch::new("report");
    let (results, tasks) = synthetic_campaign(&[0.5, 2.0]);
    let rfile = dir.join("results.json");
    let tfile = dir.join("tasks.json");
    std::fs::write(&rfile, results.to_string()).unwrap();
    std::fs::write(&tfile, tasks.to_string()).unwrap();
    let out = dir.join("out");
    run_ok(
        meander_command().arg("report").arg("--results").arg(&rfile).arg("--tasks").arg(&tfile).arg("--out").arg(&out),
    );

    let summary: Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["schema"], "meander.report/2");
    assert_eq!(summary["campaign"], "test-mini");
    let points = summary["points"].as_array().unwrap();
    assert_eq!(points.len(), 6);
    for p in points {
        let state = p["state"].as_str().unwrap();
        assert!(["localised", "orbiting", "diffusive", "undetermined"].contains(&state));
        assert!(p["classification"]["ok"]["evidence"]["reason"].is_string());
        assert!(!p["msd"].as_array().unwrap().is_empty());
        assert!(!p["gamma"].as_array().unwrap().is_empty());
        assert_eq!(p["subsets"]["tasks"].as_array().unwrap().len(), 3);
        assert!(p["never_collided_fraction"].is_number());
    }

    let figures = summary["figures"].as_array().unwrap();
    let ids: Vec<&str> = figures.iter().map(|f| f["id"].as_str().unwrap()).collect();
    for want in [
        "fig5_msd_R0.5",
        "fig5_msd_R2",
        "fig5_dt_R0.5",
        "fig5_dt_R2",
        "fig6a_gamma_R0.5",
        "fig6a_gamma_R2",
        "fig6b_msd_mobile_R0.5",
        "fig6b_gamma_inf_R2",
        "fig4_d_vs_density",
        "fig3_diffusivity_map",
        "fig7_rectification",
    ] {
        assert!(ids.contains(&want), "figure {want} missing from {ids:?}");
    }
    // Results without histograms (meander.results/1) get no van Hove figures.
    assert!(!ids.iter().any(|id| id.starts_with("van_hove")), "{ids:?}");
    for f in figures {
        let id = f["id"].as_str().unwrap();
        if f["files"].is_null() {
            // Only the subset figures may be skipped (no mobile task in a short run),
            // and then with a reason.
            assert!(id.starts_with("fig6b"), "{id} skipped: {}", f["skipped"]);
            assert!(f["skipped"].is_string());
            continue;
        }
        let svg = out.join(format!("{id}.svg"));
        let png = out.join(format!("{id}.png"));
        assert_png(&png);
        let curves = svg_curves(&svg);
        assert_eq!(curves as u64, f["curves"].as_u64().unwrap(), "{id}");
        if id.starts_with("fig5_msd") || id.starts_with("fig6a") {
            assert_eq!(curves, DENSITIES.len(), "{id}: one curve per density");
        }
    }

    for csv in ["points.csv", "curves.csv", "tasks.csv"] {
        let text = std::fs::read_to_string(out.join(csv)).unwrap();
        assert!(text.lines().count() > 1, "{csv} is empty");
    }
    let pts = std::fs::read_to_string(out.join("points.csv")).unwrap();
    let header: Vec<&str> = pts.lines().next().unwrap().split(',').collect();
    for col in ["density", "radius", "state", "d", "d_err", "d_t_min", "l2", "l2_err"] {
        assert!(header.contains(&col), "points.csv lacks {col}");
    }

    // The grid's densities end at 0.3 (cells to 0.35): the map still draws n*c where
    // it is, not clamped to the last cell's edge.
    let map = out.join("fig3_diffusivity_map.svg");
    let nc = map_n_c_line(&map);
    assert!((nc - 0.359081).abs() < 0.003, "the map's n*c line is drawn at n* = {nc}");
    assert!(svg_texts(&map).iter().any(|t| t.3 == "log₁₀ (D / σv)"), "the colour bar has no units");
    // Log axes: every label is the value at its tick, in one notation.
    for (id, x_log) in [("fig4_d_vs_density", false), ("fig5_dt_R0.5", true), ("fig5_msd_R2", true)] {
        assert_log_labels_match_positions(&out.join(format!("{id}.svg")), x_log);
    }
    // Fig. 4's n*c label ends inside the figure.
    let fig4 = svg_texts(&out.join("fig4_d_vs_density.svg"));
    let label = fig4.iter().find(|t| t.3.starts_with("n*c")).expect("Fig. 4 has no n*c label");
    assert!(text_right(label, 13.0) <= 820.0, "Fig. 4's n*c label is cut off: {label:?}");

    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    for tag in ["<script", "<link", "src="] {
        assert!(!html.contains(tag), "index.html has {tag}: it must be self-contained");
    }
    // meander.results/1's msd_err is across tasks (DESIGN.md, README): so say the
    // page and the Fig. 5 captions.
    assert!(!html.contains("across tracers"), "index.html says its errors are across tracers");
    assert!(html.contains("standard errors across tasks"));
    let fig5 = figures.iter().find(|f| f["id"] == "fig5_msd_R0.5").unwrap();
    assert!(fig5["caption"].as_str().unwrap().contains("standard errors across tasks"));
    // A finished grid has no unfinished notice.
    assert!(!html.contains("id=\"unfinished\""));
    assert_eq!(summary["progress"]["points_partial"], 0);
    if let Some(dom) = chromium_dom(&out.join("index.html")) {
        for id in &ids {
            assert!(dom.contains(&format!("id=\"{id}\"")), "DOM lacks figure {id}");
        }
        let drawn = figures.iter().filter(|f| !f["files"].is_null()).count();
        assert_eq!(dom.matches("<svg").count(), drawn);
        assert!(dom.contains("id=\"points\""));
    }
}

/// A results document of an unfinished campaign: at R = 1, n* = 0.2 has its 2 tasks
/// done; n* = 0.3 has none done and one running task's snapshot (one tracer, so no
/// errors); at R = 4, n* = 0.2 has nothing yet. With the per-task curves.
fn unfinished_campaign() -> (Value, Value) {
    let p = params(0.2, 1.0, 1500.0);
    let done = sim_core::simulate(&p, 4, 7).unwrap();
    let running = sim_core::simulate(&params(0.3, 1.0, 600.0), 1, 8).unwrap();
    let points = json!([
        {"density": 0.2, "radius": 1.0, "tasks_done": 2, "tracers": 4, "ea": done.ea, "ta": done.ta},
        {"density": 0.3, "radius": 1.0, "tasks_done": 0, "tracers": 1, "ea": running.ea, "ta": running.ta},
        {"density": 0.2, "radius": 4.0, "tasks_done": 0, "tracers": 0, "ea": [], "ta": []},
    ]);
    let tasks: Vec<Value> = [(0.2, 0u64, &done.ta), (0.2, 1, &done.ta), (0.3, 2, &running.ta)]
        .into_iter()
        .map(|(n, id, ta)| json!({"density": n, "radius": 1.0, "task_id": id, "ta": ta}))
        .collect();
    (
        json!({"schema": "meander.results/1", "campaign": "test-unfinished", "points": points}),
        json!({"schema": "meander.task-curves/1", "tasks": tasks}),
    )
}

#[test]
fn report_of_an_unfinished_campaign_says_so_and_marks_partial_data() {
    let dir = Scratch::new("report-unfinished");
    let (results, tasks) = unfinished_campaign();
    let rfile = dir.join("results.json");
    let tfile = dir.join("tasks.json");
    std::fs::write(&rfile, results.to_string()).unwrap();
    std::fs::write(&tfile, tasks.to_string()).unwrap();
    let out = dir.join("out");
    let run = run_ok(
        meander_command().arg("report").arg("--results").arg(&rfile).arg("--tasks").arg(&tfile).arg("--out").arg(&out),
    );
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("report: unfinished results: 2 tasks done"), "{stderr}");
    assert!(stderr.contains("1 of 3 grid points has no results yet"), "{stderr}");
    assert!(stderr.contains("1 grid point has data from unfinished tasks' partial snapshots"), "{stderr}");

    let summary: Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["progress"]["points_without_results"], 1);
    assert_eq!(summary["progress"]["points_partial"], 1);
    let pts = &summary["points"];
    assert_eq!(pts[0]["partial"], false);
    assert_eq!(pts[1]["partial"], true);
    assert_eq!(pts[1]["partial_tasks"], 1);
    let reason = pts[1]["reason"].as_str().unwrap();
    assert!(reason.starts_with("PARTIAL (0 tasks done; includes 1 unfinished task's partial snapshot)"), "{reason}");
    // One tracer: the growth has no error, which is not said to be 0.
    assert!(!reason.contains("+- 0.000"), "{reason}");
    assert!(reason.contains("(no error: fewer than 2 tasks)"), "{reason}");
    assert_eq!(pts[2]["reason"], "no results yet (0 tasks done)");

    let csv = std::fs::read_to_string(out.join("points.csv")).unwrap();
    assert!(csv.contains("\"no results yet (0 tasks done)\""), "{csv}");
    assert!(!csv.contains("need at least"), "{csv}");
    // tasks.csv says, in its last column, whether each row's point is complete: not
    // the partial one; not known for the other (a results file does not say how many
    // tasks a point has).
    let tasks_csv = std::fs::read_to_string(out.join("tasks.csv")).unwrap();
    let complete: Vec<(&str, &str)> =
        tasks_csv.lines().map(|l| (l.split(',').next().unwrap(), l.rsplit(',').next().unwrap())).collect();
    assert_eq!(complete, [("density", "point_complete"), ("0.2", ""), ("0.2", ""), ("0.3", "false")], "{tasks_csv}");
    // The partial curve is drawn, and labelled so.
    let msd = svg_texts(&out.join("fig5_msd_R1.svg"));
    assert!(msd.iter().any(|t| t.3 == "n* = 0.3 (partial)"), "{msd:?}");
    assert!(msd.iter().any(|t| t.3 == "n* = 0.2"));
    assert_eq!(svg_curves(&out.join("fig5_msd_R1.svg")), 2);
    // The radius without results is skipped as such.
    let figures = summary["figures"].as_array().unwrap();
    let skipped = figures.iter().find(|f| f["id"] == "fig5_msd_R4").unwrap();
    assert_eq!(skipped["skipped"], "no results yet at this radius");
    // Fig. 7: every point is above n*m(1) = 0.0898, so the left panel is empty and
    // says why inside the figure.
    let fig7 = svg_texts(&out.join("fig7_rectification.svg"));
    assert!(fig7.iter().any(|t| t.3.starts_with("no saturated")), "{fig7:?}");
    // The map tags the partial cell.
    assert!(svg_texts(&out.join("fig3_diffusivity_map.svg")).iter().any(|t| t.3 == "partial"));

    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("<p id=\"unfinished\" class=\"unfinished\"><strong>unfinished results: 2 tasks done"));
    assert!(html.contains("<tr class=\"partial\">"));
    assert!(html.contains("diffusive (partial)") || html.contains("undetermined (partial)"), "no partial state");
    if let Some(dom) = chromium_dom(&out.join("index.html")) {
        assert!(dom.contains("id=\"unfinished\""), "the notice is not in the page Chromium renders");
        assert!(dom.contains("no results yet"));
    }
}

#[test]
fn report_of_a_campaign_folder_counts_its_tasks() {
    // A campaign just made by `meander init`: nothing done, every point without results.
    let dir = Scratch::new("report-fresh");
    let camp = support::init(
        &dir,
        "name = 'fresh'\nrule = 'wall-follow'\ntime = 1000\nbox = 'infinite'\n[grid]\ndensity = [0.2, 0.3]\nradius = [1.0]\nseeds = 3\n[run]\ntracers_per_task = 2\n",
    );
    let out = dir.join("out");
    let run = run_ok(meander_command().arg("report").arg("--dir").arg(&camp).arg("--out").arg(&out));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        stderr.contains("report: unfinished campaign: 0 of 6 tasks done; 2 of 2 grid points have no results yet"),
        "{stderr}"
    );
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("<strong>unfinished campaign: 0 of 6 tasks done"));
    assert!(html.contains("no results yet (0 of 3 tasks done)"));
    let csv = std::fs::read_to_string(out.join("points.csv")).unwrap();
    assert!(csv.lines().nth(1).unwrap().starts_with("0.2,1,1.2279"), "{csv}");
    assert!(csv.contains(",0,3,false,0,"), "tasks_done, tasks_total, partial, tracers: {csv}");
}

#[test]
fn tasks_csv_says_whether_each_rows_grid_point_is_complete() {
    // A finished campaign, then extended by a second seed: each point has its first
    // task done and its second queued, so its rows (the finished tasks') are final
    // but the point is not complete. No task is partial, so nothing else says so.
    let dir = Scratch::new("report-tasks-complete");
    let spec = |seeds: u32| {
        format!(
            "name = 'complete'\nrule = 'wall-follow'\ntime = 200\nbox = 'infinite'\n[grid]\ndensity = [0.2, 0.3]\n\
             radius = [1.0]\nseeds = {seeds}\n[run]\ntracers_per_task = 1\ncheckpoint_every = '1s'\n"
        )
    };
    let (one, two) = (dir.join("one.toml"), dir.join("two.toml"));
    std::fs::write(&one, spec(1)).unwrap();
    std::fs::write(&two, spec(2)).unwrap();
    let camp = dir.join("camp");
    run_ok(meander_command().arg("run").arg(&one).args(["--workers", "1", "--dir"]).arg(&camp));
    let last_column = |out: &Path| -> Vec<String> {
        let text = std::fs::read_to_string(out.join("tasks.csv")).unwrap();
        text.lines().map(|l| l.rsplit(',').next().unwrap().to_string()).collect()
    };
    let out = dir.join("finished");
    run_ok(meander_command().arg("report").arg("--dir").arg(&camp).arg("--out").arg(&out));
    assert_eq!(last_column(&out), ["point_complete", "true", "true"]);
    run_ok(meander_command().args(["init"]).arg(&two).arg("--dir").arg(&camp).arg("--extend"));
    let out = dir.join("extended");
    run_ok(meander_command().arg("report").arg("--dir").arg(&camp).arg("--out").arg(&out));
    assert_eq!(last_column(&out), ["point_complete", "false", "false"]);
    let points = std::fs::read_to_string(out.join("points.csv")).unwrap();
    assert_eq!(points.matches(",1,2,false,").count(), 2, "tasks_done, tasks_total, partial: {points}");
}

#[test]
fn a_report_from_exported_files_draws_what_the_campaign_folder_draws() {
    // `meander results --format json` and `--format task-curves` carry what the
    // report needs from a campaign (the per-task curves were in no file a command
    // wrote): the mobile-task figures and the per-task table come out the same.
    let dir = Scratch::with_spec(
        "report-exported",
        "name = 'exported'\nrule = 'wall-follow'\ntime = 300\nbox = 'infinite'\n[grid]\ndensity = [0.2, 0.3]\n\
         radius = [1.0]\nseeds = 2\n[run]\ntracers_per_task = 2\ncheckpoint_every = '1s'\n",
    );
    let spec = dir.join("spec.toml");
    let camp = dir.join("camp");
    run_ok(meander_command().arg("run").arg(&spec).args(["--workers", "1", "--dir"]).arg(&camp));
    let export = |format: &str, file: &Path| {
        let out = run_ok(meander_command().args(["results", "--format", format, "--dir"]).arg(&camp));
        std::fs::write(file, &out.stdout).unwrap();
        serde_json::from_slice::<Value>(&out.stdout).unwrap()
    };
    let (rfile, tfile) = (dir.join("results.json"), dir.join("tasks.json"));
    export("json", &rfile);
    let tasks = export("task-curves", &tfile);
    assert_eq!(tasks["schema"], "meander.task-curves/1");
    assert_eq!(tasks["tasks"].as_array().map(Vec::len), Some(4), "{tasks}");
    assert_eq!(tasks["points"].as_array().map(Vec::len), Some(2), "{tasks}");
    let from_dir = dir.join("from-dir");
    run_ok(meander_command().arg("report").arg("--dir").arg(&camp).arg("--out").arg(&from_dir));
    let from_files = dir.join("from-files");
    run_ok(
        meander_command()
            .arg("report")
            .arg("--results")
            .arg(&rfile)
            .arg("--tasks")
            .arg(&tfile)
            .arg("--out")
            .arg(&from_files),
    );
    let read = |out: &Path, name: &str| std::fs::read_to_string(out.join(name)).unwrap();
    for figure in [
        "fig6b_msd_mobile_R1.svg",
        "fig6b_gamma_inf_R1.svg",
        "van_hove_nm_R1.svg",
        "van_hove_nc_R1.svg",
        "van_hove_mobile_R1.svg",
    ] {
        assert_eq!(read(&from_dir, figure), read(&from_files, figure), "{figure}");
    }
    // The displacement histograms' figures: four lags a decade apart at the points
    // nearest n*_m(1) = 0.0898 (here 0.2) and n*_c (0.3), the mobile fraction of both.
    let summary: Value = serde_json::from_str(&read(&from_dir, "summary.json")).unwrap();
    let figure = |id: &str| summary["figures"].as_array().unwrap().iter().find(|f| f["id"] == id).cloned();
    for (id, curves, near) in
        [("van_hove_nm_R1", 4, "n* = 0.2,"), ("van_hove_nc_R1", 4, "n* = 0.3,"), ("van_hove_mobile_R1", 2, "")]
    {
        let f = figure(id).unwrap_or_else(|| panic!("no figure {id}"));
        assert!(f["skipped"].is_null(), "{id} skipped: {}", f["skipped"]);
        assert_eq!(f["curves"], curves, "{id}");
        assert_eq!(svg_curves(&from_dir.join(format!("{id}.svg"))), curves, "{id}");
        assert!(f["caption"].as_str().unwrap().contains(near), "{id}: {}", f["caption"]);
        assert_png(&from_dir.join(format!("{id}.png")));
    }
    if let Some(dom) = chromium_dom(&from_dir.join("index.html")) {
        for id in ["van_hove_nm_R1", "van_hove_nc_R1", "van_hove_mobile_R1"] {
            assert!(dom.contains(&format!("id=\"{id}\"")), "DOM lacks figure {id}");
        }
    }
    // Each row but its last column: whether the point is complete, which only the
    // folder knows (empty from files).
    let rows = |out: &Path| -> Vec<String> {
        read(out, "tasks.csv").lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect()
    };
    assert_eq!(rows(&from_dir), rows(&from_files));
    assert_eq!(rows(&from_dir).len(), 5);
}

#[test]
fn report_skips_the_map_for_a_single_radius() {
    let dir = Scratch::new("report-single");
    let (results, _) = synthetic_campaign(&[1.0]);
    let rfile = dir.join("results.json");
    std::fs::write(&rfile, results.to_string()).unwrap();
    let out = dir.join("out");
    run_ok(meander_command().arg("report").arg("--results").arg(&rfile).arg("--out").arg(&out));
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let map = summary["figures"].as_array().unwrap().iter().find(|f| f["id"] == "fig3_diffusivity_map").unwrap();
    assert!(map["files"].is_null());
    assert!(map["skipped"].as_str().unwrap().contains("at least 2"));
    assert!(!out.join("fig3_diffusivity_map.svg").exists());
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("Skipped: the grid has 3 densities and 1 radii"));
    assert!(out.join("fig5_msd_R1.png").exists());
}

#[test]
fn report_refuses_a_wrong_schema_and_explains_dir_failures() {
    let dir = Scratch::new("report-bad");
    let f = dir.join("r.json");
    std::fs::write(&f, r#"{"schema":"meander.simulate/1","campaign":"x","points":[]}"#).unwrap();
    let out =
        meander_command().arg("report").arg("--results").arg(&f).arg("--out").arg(dir.join("o")).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("meander.results/1"));
    // --dir reads the campaign database; a folder without one is named in the error.
    let out = meander_command()
        .arg("report")
        .arg("--dir")
        .arg(dir.join("no-such-campaign"))
        .arg("--out")
        .arg(dir.join("o"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-campaign") && err.contains("meander init"), "{err}");
    // --mu and --percolation are checked before any input is read: exit 2 and why.
    let p = dir.join("perc.json");
    std::fs::write(&p, r#"{"schema":"meander.percolation/1"}"#).unwrap();
    for (flag, value, says) in [
        ("--percolation", p.to_str().unwrap(), "not a meander.percolation/1 document"),
        ("--mu", "-1", "must be finite and positive"),
    ] {
        let (code, _, err) =
            meander(&["report", "--results", f.to_str().unwrap(), "--out", &dir.str("o"), flag, value]);
        assert_eq!(code, 2, "{flag} {value}: {err}");
        assert!(err.contains(flag) && err.contains(says), "{flag} {value}: {err}");
    }
}

fn kept_points(stderr: &str) -> usize {
    let s = stderr.split(" points kept").next().unwrap();
    s.rsplit(' ').next().unwrap().parse().unwrap()
}

#[test]
fn trajectory_draws_a_bounded_file_for_a_long_path() {
    let dir = Scratch::new("trajectory");
    for ext in ["svg", "png"] {
        let f = dir.join(format!("path.{ext}"));
        let out = run_ok(
            meander_command()
                .args(["trajectory", "--rule", "wall-follow", "--density", "0.25"])
                .args(["--radius", "1", "--time", "200000", "--seed", "3", "--out"])
                .arg(&f),
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        let kept = kept_points(&stderr);
        assert!(kept <= 20_000, "{kept} points kept: {stderr}");
        assert!(kept > 1000, "{stderr}");
        let size = std::fs::metadata(&f).unwrap().len();
        assert!(size < 4_000_000, "{} is {size} bytes", f.display());
        if ext == "png" {
            assert_png(&f);
        } else {
            let text = std::fs::read_to_string(&f).unwrap();
            let doc = roxmltree::Document::parse(&text).unwrap();
            let lines: Vec<_> = doc.descendants().filter(|n| n.has_tag_name("polyline")).collect();
            // Free arcs (width 1) and wall episodes (width 3) both drawn.
            assert!(lines.iter().any(|n| n.attribute("stroke-width") == Some("3")));
            assert!(lines.iter().any(|n| n.attribute("stroke-width") == Some("1")));
            assert!(doc.descendants().filter(|n| n.has_tag_name("circle")).count() > 10);
        }
    }
    // A short path keeps every sampled point (no decimation needed) and is small.
    let f = dir.join("short.svg");
    let out = run_ok(
        meander_command()
            .args(["trajectory", "--rule", "specular", "--density", "0.1"])
            .args(["--radius", "inf", "--time", "200", "--seed", "1", "--out"])
            .arg(&f),
    );
    assert!(kept_points(&String::from_utf8_lossy(&out.stderr)) >= 2);
    assert!(std::fs::metadata(&f).unwrap().len() < 500_000);
}

/// The points of an SVG `<polyline>`.
fn polyline_points(line: roxmltree::Node) -> Vec<(f64, f64)> {
    line.attribute("points")
        .unwrap()
        .split_whitespace()
        .map(|p| {
            let (x, y) = p.split_once(',').unwrap();
            (x.parse().unwrap(), y.parse().unwrap())
        })
        .collect()
}

/// The RGB pixels of a PNG, with its width.
fn png_pixels(path: &Path) -> (Vec<[u8; 3]>, usize) {
    let decoder = png::Decoder::new(std::io::Cursor::new(std::fs::read(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb, "{}", path.display());
    (buf.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(), info.width as usize)
}

#[test]
fn a_png_trajectory_draws_its_thick_wall_lines_where_the_svg_does() {
    // plotters' bitmap backend fills a thick line as one polygon with uncapped
    // inner corners, so a wall episode that reverses at a corner was drawn with a
    // spike reaching far into empty space (tens of pixels), absent from the SVG.
    // Both files are drawn from one description at one size, in the same pixels:
    // every wall-coloured pixel of the PNG must lie within a few pixels of a wall
    // line of the SVG (half the width, 1.5, times sqrt(2) at a 90 degree corner,
    // plus rounding).
    let dir = Scratch::new("trajectory-png");
    let draw = |name: &str| {
        let f = dir.join(name);
        run_ok(
            meander_command()
                .args(["trajectory", "--rule", "wall-follow", "--density", "0.25", "--radius", "1"])
                .args(["--time", "20000", "--seed", "3", "--out"])
                .arg(&f),
        );
        f
    };
    let (svg, png) = (draw("path.svg"), draw("path.png"));
    let text = std::fs::read_to_string(&svg).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let (pixels, width) = png_pixels(&png);
    let height = pixels.len() / width;
    const NEAR: i64 = 3;
    let mut near_wall = vec![false; pixels.len()];
    let mut segments = 0;
    for line in doc.descendants().filter(|n| n.has_tag_name("polyline") && n.attribute("stroke-width") == Some("3")) {
        let points = polyline_points(line);
        for w in points.windows(2) {
            segments += 1;
            let ((ax, ay), (bx, by)) = (w[0], w[1]);
            let (lo_x, hi_x) = (ax.min(bx) as i64 - NEAR, ax.max(bx) as i64 + NEAR);
            let (lo_y, hi_y) = (ay.min(by) as i64 - NEAR, ay.max(by) as i64 + NEAR);
            for y in lo_y.max(0)..=hi_y.min(height as i64 - 1) {
                for x in lo_x.max(0)..=hi_x.min(width as i64 - 1) {
                    let (px, py) = (x as f64, y as f64);
                    let (dx, dy) = (bx - ax, by - ay);
                    let len2 = dx * dx + dy * dy;
                    let t = if len2 > 0.0 { (((px - ax) * dx + (py - ay) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
                    if (px - ax - t * dx).hypot(py - ay - t * dy) <= NEAR as f64 {
                        near_wall[y as usize * width + x as usize] = true;
                    }
                }
            }
        }
    }
    assert!(segments > 1000, "{segments} wall segments in the SVG");
    const WALL: [u8; 3] = [215, 30, 30];
    let wall_pixels = pixels.iter().filter(|&&p| p == WALL).count();
    let stray: Vec<(usize, usize)> =
        (0..pixels.len()).filter(|&i| pixels[i] == WALL && !near_wall[i]).map(|i| (i % width, i / width)).collect();
    assert!(wall_pixels > 10_000, "{wall_pixels} wall pixels in the PNG");
    assert!(
        stray.is_empty(),
        "{} of {wall_pixels} wall pixels of the PNG lie more than {NEAR} px from every wall line of the SVG, e.g. {:?}",
        stray.len(),
        &stray[..stray.len().min(10)]
    );
}

fn percolation_json(args: &[&str]) -> Value {
    let out = run_ok(meander_command().arg("percolation").args(args).args(["--format", "json"]));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn percolation_small_run_is_sane_and_has_the_schema() {
    let v = percolation_json(&["--sizes", "8,12,16", "--samples", "300", "--seed", "5"]);
    assert_eq!(v["schema"], "meander.percolation/1");
    for key in ["n_c", "n_c_err", "eta_c", "sizes", "per_size", "meandering", "chi2"] {
        assert!(!v[key].is_null(), "missing {key}");
    }
    let n_c = v["n_c"].as_f64().unwrap();
    assert!((n_c - 0.359081).abs() < 0.05, "n_c = {n_c}");
    assert!(v["n_c_err"].as_f64().unwrap() > 0.0);
    assert_eq!(v["sizes"], json!([8.0, 12.0, 16.0]));
    let m = v["meandering"].as_array().unwrap();
    assert_eq!(m.len(), 2);
    assert_eq!(m[0]["radius"], 0.5);
    let n_m = m[0]["n_m"].as_f64().unwrap();
    assert!((n_m - n_c / 2.25).abs() < 1e-12);
    // Same seed, other thread count: same numbers.
    let w = percolation_json(&["--sizes", "8,12,16", "--samples", "300", "--seed", "5", "--threads", "1"]);
    assert_eq!(v["n_c"], w["n_c"]);
    // Bad input: a clear refusal.
    let out = meander_command().args(["percolation", "--sizes", "8,12"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 3"));
}

#[test]
fn percolation_table_gives_units_and_each_value_to_its_errors_digits() {
    let out = run_ok(meander_command().args(["percolation", "--sizes", "8,12,16", "--samples", "300", "--seed", "5"]));
    let table = String::from_utf8_lossy(&out.stdout);
    let json = percolation_json(&["--sizes", "8,12,16", "--samples", "300", "--seed", "5"]);
    // The criterion in the flag's words (it was Rust's `Horizontal`), the units.
    assert!(table.contains("(--wrapping horizontal)") && !table.contains("Horizontal"), "{table}");
    assert!(table.contains("side L (in disc radii)") && table.contains("discs per unit area"), "{table}");
    // `x ± e`: e with two significant digits, x to the same place, and the same
    // numbers as the JSON's, rounded.
    let pairs: Vec<(String, String)> = table
        .split(" ± ")
        .collect::<Vec<_>>()
        .windows(2)
        .map(|w| {
            let x = w[0].rsplit([' ', '(']).next().unwrap().to_string();
            let e = w[1].split([' ', ')', ',', '\n']).next().unwrap().to_string();
            (x, e)
        })
        .collect();
    assert!(pairs.len() >= 3 + 3 + 2, "a value ± error per size, n*_c, eta_c, a, and each n*_m: {pairs:?}");
    for (x, e) in &pairs {
        let places = |s: &str| s.split_once('.').map_or(0, |(_, f)| f.len());
        assert_eq!(places(x), places(e), "{x} ± {e}: not to the same place");
        let digits = e.replace('.', "").trim_start_matches('0').len();
        assert_eq!(digits, 2, "{e}: not two significant digits");
    }
    let n_c = format!("n*_c = {}", pairs.iter().map(|(x, e)| format!("{x} ± {e}")).nth(3).unwrap());
    let (x, e) = (json["n_c"].as_f64().unwrap(), json["n_c_err"].as_f64().unwrap());
    let d = pairs[3].1.split_once('.').map_or(0, |(_, f)| f.len());
    assert_eq!(n_c, format!("n*_c = {x:.d$} ± {e:.d$}"), "{table}");
    // The help says what the numbers are, and in which units.
    let help = run_ok(meander_command().args(["percolation", "--help"]));
    let help = String::from_utf8_lossy(&help.stdout);
    for said in ["in disc radii", "discs per", "unit area", "(horizontal)", "wraps around the box"] {
        assert!(help.contains(said), "--help does not say {said:?}:\n{help}");
    }
}

/// The issue's acceptance check: the defaults give n*_c within 1% of 0.359081 (on 2
/// cores in release mode this takes about 10-15 s, so it is not ignored).
#[test]
fn percolation_defaults_are_within_one_percent() {
    let started = std::time::Instant::now();
    let v = percolation_json(&[]);
    let n_c = v["n_c"].as_f64().unwrap();
    eprintln!("defaults: n_c = {n_c} +- {} in {:.1} s", v["n_c_err"], started.elapsed().as_secs_f64());
    assert!((n_c - 0.359081).abs() < 0.01 * 0.359081, "n_c = {n_c}");
    assert_eq!(v["sizes"], json!([16.0, 32.0, 64.0, 128.0]));
}
