//! A campaign large enough that its documents are large: 1200 grid points at
//! T = 1e10 (121 lags), whose merged results are some 29 MB of JSON, more than the
//! 10 MB an HTTP client reads by default. Every read through a serving
//! coordinator (status, results as JSON and CSV) must equal the same read from the
//! database, byte for byte. The tasks are cheap (densities so low that no tracer
//! meets a disc), their snapshots as large as at any density: the documents' sizes
//! are what this test is about. Time and memory at 10^4 points are measured by the
//! benchmark in BENCHMARKS.md, not here.

use support::coordinator::Server;
use support::files::Scratch;
use support::process::{meander, meander_ok};

const SPEC: &str = r#"
name = "scale-ci"
rule = "wall-follow"
time = 1e10
box = "infinite"

[grid]
density = { from = 0, to = 1e-9, steps = 12 }
radius = [RADII]
seeds = 1

[run]
tracers_per_task = 1
"#;

/// Each read of the campaign, as printed: status (JSON, CSV), results (JSON, CSV).
fn reads(camp: &str) -> Vec<(&'static str, String)> {
    let read = |args: &[&str]| meander_ok(&[args, &["--dir", camp]].concat());
    vec![
        ("status json", read(&["status", "--format", "json"])),
        ("status csv", read(&["status", "--format", "csv"])),
        ("results json", read(&["results", "--format", "json"])),
        ("results csv", read(&["results", "--format", "csv"])),
    ]
}

#[test]
fn a_large_campaign_reads_the_same_through_its_coordinator_as_from_its_database() {
    let radii: Vec<String> = (1..=100).map(|r| format!("{r}.0")).collect();
    let dir = Scratch::with_spec("large", &SPEC.replace("RADII", &radii.join(", ")));
    let camp = dir.str("camp");
    let (code, out, err) = meander(&["run", &dir.str("spec.toml"), "--dir", &camp, "--workers", "2"]);
    assert_eq!(code, 0, "meander run: {out}\n{err}");

    let from_db = reads(&camp);
    let status: serde_json::Value = serde_json::from_str(&from_db[0].1).expect("status JSON");
    assert_eq!(status["tasks"]["done"], 1200, "{}", status["tasks"]);
    assert_eq!(status["points"].as_array().map(Vec::len), Some(1200));
    let results: serde_json::Value = serde_json::from_str(&from_db[2].1).expect("results JSON");
    let points = results["points"].as_array().expect("points");
    assert_eq!(points.len(), 1200);
    assert!(points.iter().all(|p| p["ta"].as_array().map(Vec::len) == Some(121)), "a point without every lag");
    // Large enough that a whole-document read with a client's default limit fails.
    let json_bytes = from_db[2].1.len();
    assert!(json_bytes > 20 << 20, "results JSON of {json_bytes} bytes");
    assert_eq!(from_db[3].1.lines().count(), 1 + 1200 * 2 * 121);

    let server = Server::start(std::path::Path::new(&camp), &[]);
    let served = reads(&camp);
    for ((what, db), (_, api)) in from_db.iter().zip(&served) {
        assert!(
            db == api,
            "{what}: through the coordinator ({} bytes) differs from the database ({} bytes)",
            api.len(),
            db.len()
        );
    }
    server.stop();
}
