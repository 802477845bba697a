//! The smallest command of docs/reproduction.md, run as the page runs it:
//! `meander run examples/paper/check.toml --workers 2`, then `meander report`, and
//! the summary's campaign-level keys checked for presence and sanity: a located
//! transition is a density inside the grid with a positive error, every refusal
//! carries its reason, a walk dimension comes with its window and tasks.

use serde_json::Value;
use std::path::{Path, PathBuf};
use support::{Scratch, meander_ok};

fn spec() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper/check.toml")
}

/// The grid's densities and radii, read from the spec the test runs.
fn grid() -> (Vec<f64>, Vec<f64>) {
    let text = std::fs::read_to_string(spec()).unwrap();
    let spec = schemas::spec::CampaignSpec::from_toml(&text).unwrap();
    let d = spec.grid.density.values();
    let r = spec.grid.radius.values().iter().map(|r| r.value()).collect();
    (d, r)
}

fn reason_of(v: &Value, what: &str) -> String {
    let r = v["reason"].as_str().unwrap_or_else(|| panic!("{what}: no value and no reason: {v}"));
    assert!(r.len() > 10, "{what}: a reason that says nothing: {r:?}");
    r.to_string()
}

/// A located density (or a refusal) as the summary gives it.
fn check_located(v: &Value, densities: &[f64], what: &str) {
    let (lo, hi) = (densities[0], densities[densities.len() - 1]);
    match v["density"].as_f64() {
        Some(n) => {
            let e = v["err"].as_f64().unwrap();
            assert!(n > lo && n < hi, "{what}: located {n} outside the grid [{lo}, {hi}]");
            assert!(e > 0.0 && e.is_finite(), "{what}: error {e}");
            assert!(v["method"].as_str().unwrap().ends_with("rectification"), "{what}: {v}");
        }
        None => {
            assert!(v["err"].is_null(), "{what}: an error without a value");
            reason_of(v, what);
        }
    }
    for side in v["sides"].as_array().unwrap() {
        if side["fit"].is_null() {
            reason_of(side, &format!("{what}, side {}", side["quantity"]));
        } else {
            let f = &side["fit"];
            assert!(f["used"].as_array().unwrap().len() >= 4, "{what}: {f}");
            assert!(f["err"].as_f64().unwrap() > 0.0 && f["p_value"].as_f64().unwrap() >= 0.0);
        }
    }
    for skipped in v["not_used"].as_array().unwrap() {
        assert!(densities.iter().any(|d| Some(*d) == skipped["density"].as_f64()), "{skipped}");
        reason_of(skipped, &format!("{what}, point left out"));
    }
}

#[test]
fn the_smallest_reproduction_command_gives_every_measurement_or_its_reason() {
    let dir = Scratch::new("check");
    let (camp, out) = (dir.str("check"), dir.join("report"));
    meander_ok(&["run", spec().to_str().unwrap(), "--workers", "2", "--dir", &camp]);
    meander_ok(&["report", "--dir", &camp, "--out", out.to_str().unwrap()]);
    let s: Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["schema"], "meander.report/2");
    let (densities, radii) = grid();

    let t = &s["transitions"];
    assert_eq!(t["mu"], "fitted");
    let meandering = t["meandering"].as_array().unwrap();
    assert_eq!(meandering.len(), radii.len());
    for (m, r) in meandering.iter().zip(&radii) {
        assert_eq!(m["radius"].as_f64(), Some(*r));
        let predicted = m["predicted"].as_f64().unwrap();
        assert!((predicted - 0.359_081_4 / (1.0 + r).powi(2)).abs() < 1e-12);
        check_located(m, &densities, &format!("n*_m({r})"));
        if m["density"].is_number() {
            let c = &m["comparison"];
            let diff = m["density"].as_f64().unwrap() - predicted;
            assert!((c["difference"].as_f64().unwrap() - diff).abs() < 1e-12);
            assert!(c["difference_sigmas"].as_f64().unwrap().is_finite());
        } else {
            assert!(m["comparison"].is_null());
        }
    }
    let loc = &t["localization"];
    check_located(loc, &densities, "n*_c");
    let per = loc["per_radius"].as_array().unwrap();
    assert_eq!(per.len(), radii.len());
    for p in per {
        check_located(p, &densities, &format!("n*_c at R = {}", p["radius"]));
    }

    let walks = s["walk_dimension"].as_array().unwrap();
    assert_eq!(walks.len(), radii.len());
    for w in walks {
        let n = w["density"].as_f64().unwrap();
        assert!(densities.contains(&n), "the walk's point {n} is a grid point");
        assert!(w["point_basis"].as_str().unwrap().starts_with("the grid point nearest"));
        let (tasks, total) = (w["tasks"].as_u64().unwrap(), w["tasks_total"].as_u64().unwrap());
        assert!(tasks <= total && total == 6, "{w}");
        match w["d_w"].as_f64() {
            Some(d_w) => {
                assert!(d_w > 0.0 && w["err"].as_f64().unwrap() > 0.0, "{w}");
                let win = w["t_window"].as_array().unwrap();
                let (a, b) = (win[0].as_f64().unwrap(), win[1].as_f64().unwrap());
                assert!(a >= 100.0 && b <= 2e5 / 100.0 * 1.0001 && a < b, "{w}");
            }
            None => {
                reason_of(w, "d_w");
            }
        }
    }
    let e = &s["exponents_measured"];
    match e["d_w"]["value"].as_f64() {
        Some(d_w) => {
            let z = e["z"][0].as_f64().unwrap();
            assert!((z - 96.0 / 91.0 * d_w).abs() < 1e-9);
        }
        None => {
            reason_of(e, "combined d_w");
        }
    }
    assert_eq!(s["landmarks"].as_array().unwrap().len(), radii.len());

    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    for id in ["transitions", "walk", "landmarks"] {
        assert!(html.contains(&format!("<table id=\"{id}\">")), "index.html has no {id} table");
    }
}
