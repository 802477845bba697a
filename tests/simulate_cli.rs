//! `meander simulate` as outside scripts see it: the JSON contract of DESIGN.md,
//! the same bits on any `--threads`, and one-line refusals of bad input.

use std::process::Stdio;
use support::{meander, meander_command};

const BASE: &[&str] = &[
    "simulate",
    "--rule",
    "wall-follow",
    "--density",
    "0.3",
    "--radius",
    "1",
    "--time",
    "2000",
    "--tracers",
    "6",
    "--seed",
    "11",
];

#[test]
fn json_output_has_the_contract_keys() {
    let (code, out, err) = meander(BASE);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    assert_eq!(v["schema"], "meander.simulate/2");
    for key in ["rule", "density", "radius", "time", "tracers", "seed", "box", "delta_max_frac"] {
        assert!(!v["params"][key].is_null(), "params.{key} missing");
    }
    assert_eq!(v["params"]["box"], "infinite");
    for series in ["ea", "ta"] {
        let rows = v[series].as_array().expect("array");
        assert_eq!(rows.len(), 54, "lags 0.01..2000 at 10 per decade");
        for row in rows {
            for key in ["t", "count", "msd", "msd_err", "alpha2"] {
                assert!(row.get(key).is_some(), "{series} row lacks {key}");
            }
        }
    }
    for key in ["never_collided_fraction", "collisions_mean", "wall_time_fraction"] {
        assert!(v["tracers_summary"][key].is_number());
    }
    assert!(v["events"].as_u64().unwrap_or(0) > 1000);
    assert!(v["wall_seconds"].is_number() && v["events_per_second"].is_number());
    let (_, inf, _) = meander(&[
        "simulate",
        "--rule",
        "specular",
        "--density",
        "0.1",
        "--radius",
        "inf",
        "--time",
        "100",
        "--tracers",
        "1",
        "--seed",
        "1",
        "--box",
        "50",
    ]);
    let v: serde_json::Value = serde_json::from_str(&inf).expect("json");
    assert_eq!(v["params"]["radius"], "inf");
    assert_eq!(v["params"]["box"], 50.0);
}

#[test]
fn json_output_has_the_displacement_histograms_unless_turned_off() {
    let (code, out, err) = meander(BASE);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    assert_eq!(v["params"]["hist_bins_per_decade"], 8);
    let edges = v["hist"]["r_edges"].as_array().expect("r_edges");
    assert_eq!(edges.len(), 89);
    assert_eq!((edges[0].as_f64(), edges[88].as_f64()), (Some(1e-3), Some(1e8)));
    for series in ["ea", "ta"] {
        let rows = v["hist"][series].as_array().expect("hist rows");
        assert_eq!(rows.len(), 54);
        for (h, row) in rows.iter().zip(v[series].as_array().unwrap()) {
            assert_eq!(h["t"], row["t"]);
            let counts = h["counts"].as_array().unwrap();
            assert_eq!(counts.len(), 90, "K edges, K + 1 counts");
            assert_eq!(counts.iter().map(|c| c.as_u64().unwrap()).sum::<u64>(), row["count"].as_u64().unwrap());
        }
    }
    // Off: no `hist` at all, the same schema, and the MSD rows bit for bit.
    let mut args = BASE.to_vec();
    args.extend(["--hist-bins-per-decade", "0"]);
    let (code, off, err) = meander(&args);
    assert_eq!(code, 0, "{err}");
    let w: serde_json::Value = serde_json::from_str(&off).expect("one JSON object");
    assert!(w.get("hist").is_none());
    assert_eq!(w["schema"], "meander.simulate/2");
    assert_eq!(w["params"]["hist_bins_per_decade"], 0);
    assert_eq!((&w["ea"], &w["ta"]), (&v["ea"], &v["ta"]));
}

#[test]
fn thread_count_does_not_change_a_bit() {
    let strip = |s: &str| {
        let mut v: serde_json::Value = serde_json::from_str(s).expect("json");
        for k in ["wall_seconds", "events_per_second"] {
            v[k] = serde_json::Value::Null;
        }
        v.to_string()
    };
    let runs: Vec<String> = ["1", "2", "4"]
        .iter()
        .map(|t| {
            let mut args = BASE.to_vec();
            args.extend(["--threads", t]);
            strip(&meander(&args).1)
        })
        .collect();
    assert_eq!(runs[0], runs[1]);
    assert_eq!(runs[0], runs[2]);
}

#[test]
fn table_format_is_for_people() {
    let mut args = BASE.to_vec();
    args.extend(["--format", "table"]);
    let (code, out, _) = meander(&args);
    assert_eq!(code, 0);
    assert!(out.contains("EA msd") && out.contains("TA msd") && out.lines().count() > 50);
}

#[test]
fn a_reader_that_goes_away_ends_output_quietly_and_a_full_disk_is_an_error() {
    // The pipe's read end is closed before the run (tens of milliseconds) can write,
    // so the first write fails with EPIPE, which must end the run quietly, not panic (status 101).
    let mut args = BASE.to_vec();
    let time = args.iter().position(|a| *a == "--time").unwrap() + 1;
    args[time] = "2e5";
    for format in ["table", "json"] {
        let mut child = meander_command()
            .args(&args)
            .args(["--format", format])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "--format {format}: {:?}, {err}", out.status);
        assert!(err.is_empty(), "--format {format}: {err}");
    }
    // A write that fails otherwise (here /dev/full: no space) is an error, in one line.
    let full = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
    let out = meander_command().args(BASE).stdout(full).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("cannot write to stdout") && err.contains("No space left"), "{err}");
}

#[test]
fn a_negative_value_is_refused_by_its_own_flag() {
    // clap would take `-1` for an unknown option `-1`; each flag's own check must name
    // it, and the hint the subcommand's help.
    for (flag, value) in [("--box", "-10"), ("--equilibrate", "-1"), ("--threads", "-1"), ("--seed", "-1")] {
        let mut args: Vec<&str> = BASE.to_vec();
        if let Some(i) = args.iter().position(|a| *a == flag) {
            args[i + 1] = value;
        } else {
            args.extend([flag, value]);
        }
        let (code, _, err) = meander(&args);
        assert_ne!(code, 0, "{flag} {value} was accepted");
        assert_eq!(err.trim().lines().count(), 1, "{flag} {value}: {err}");
        assert!(!err.contains("unexpected argument"), "{flag} {value}: {err}");
        let name = flag.trim_start_matches("--");
        assert!(err.contains(name), "{flag} {value} is not named: {err}");
    }
    let (_, _, err) = meander(&["simulate", "--bogus"]);
    assert!(err.contains("see meander simulate --help"), "{err}");
}

#[test]
fn delta_max_frac_given_with_the_specular_rule_is_warned_about() {
    // Given explicitly, even at its default value; not when left out, nor with
    // wall-follow, whose flag it is.
    let warning = "WARN simulate: --delta-max-frac has no effect with --rule specular";
    let line = |rule: &str, extra: &[&str]| {
        let mut args = vec!["simulate", "--rule", rule, "--density", "0.1", "--radius", "2", "--time", "50"];
        args.extend(["--tracers", "1", "--seed", "3"]);
        args.extend(extra);
        meander(&args)
    };
    for value in ["0.9", "0.5"] {
        let (code, _, err) = line("specular", &["--delta-max-frac", value]);
        assert_eq!(code, 0, "{err}");
        assert_eq!(err.matches(warning).count(), 1, "--delta-max-frac {value}: {err}");
        let (code, _, err) = line("specular", &[&format!("--delta-max-frac={value}")]);
        assert_eq!((code, err.matches(warning).count()), (0, 1), "--delta-max-frac={value}: {err}");
    }
    let (code, _, err) = line("specular", &[]);
    assert_eq!((code, err.as_str()), (0, ""));
    let (code, _, err) = line("wall-follow", &["--delta-max-frac", "0.9"]);
    assert_eq!((code, err.as_str()), (0, ""));
    // `meander trajectory` takes the flag too, and says the same.
    let svg = std::env::temp_dir().join(format!("meander-specular-warning-{}.svg", std::process::id()));
    let line = format!(
        "trajectory --rule specular --density 0.1 --radius 2 --time 50 --seed 3 --delta-max-frac 0.9 --out {}",
        svg.display()
    );
    let (code, _, err) = meander(&line.split(' ').collect::<Vec<_>>());
    let _ = std::fs::remove_file(&svg);
    assert_eq!(code, 0, "{err}");
    assert!(err.contains("WARN trajectory: --delta-max-frac has no effect"), "{err}");
}

#[test]
fn impossible_input_is_refused_in_one_line() {
    let cases: &[(&str, &str, &str)] = &[
        ("--density", "-0.1", "density"),
        ("--radius", "0", "radius"),
        ("--time", "0", "time"),
        ("--time", "-3", "time"),
        ("--delta-max-frac", "1.0", "delta-max-frac"),
        ("--box", "3", "box"),
        ("--box", "inf", "give `infinite` for the plane"),
        ("--radius", "banana", "radius"),
        ("--radius", "4e-320", "radius"),
        ("--equilibrate", "1e300", "equilibrate"),
        ("--threads", "100000", "threads"),
        ("--tracers", "4294967296", "tracers"),
        ("--hist-bins-per-decade", "65", "invalid hist-bins-per-decade = 65: must be between 0 (no histograms) and 64"),
        ("--hist-bins-per-decade", "-1", "hist-bins-per-decade"),
    ];
    for (flag, value, name) in cases {
        let mut args: Vec<&str> = BASE.to_vec();
        if let Some(i) = args.iter().position(|a| a == flag) {
            args[i + 1] = value;
        } else {
            args.extend([*flag, *value]);
        }
        let (code, out, err) = meander(&args);
        assert_ne!(code, 0, "{flag} {value} was accepted");
        assert!(out.is_empty());
        assert_eq!(err.trim().lines().count(), 1, "{flag} {value}: not one line: {err}");
        assert!(err.contains(name), "{flag} {value}: {err}");
        assert!(!err.contains("panicked"));
    }
    let (code, _, err) = meander(&["simulate", "--bogus"]);
    assert_ne!(code, 0);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    // Missing arguments are named, on the one line.
    let (code, _, err) = meander(&["simulate", "--rule", "wall-follow", "--density", "0.3"]);
    assert_eq!(code, 2);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    for missing in ["--radius", "--time", "--tracers", "--seed"] {
        assert!(err.contains(missing), "{missing} is not named: {err}");
    }
}

#[test]
fn bench_measures_the_four_configurations_and_names_the_build() {
    // The speed figures themselves are for BENCHMARKS.md, not for a test; this
    // checks what the bench reports: the four configurations, the events
    // asked for (fewer only where tracers settle on eternal orbits), and the
    // instruction-set level of the binary, so that recorded figures say what ran.
    let (code, out, err) = meander(&["bench", "--events", "40000", "--tracers", "4", "--time", "1e5", "--json"]);
    assert_eq!(code, 0, "{err}");
    let rows: Vec<serde_json::Value> = serde_json::from_str(&out).unwrap();
    // The radius as `meander simulate`'s params give it: a number, or "inf" (it was
    // a string, "1", for every radius).
    let configs: Vec<(String, f64, serde_json::Value)> = rows
        .iter()
        .map(|r| (r["rule"].as_str().unwrap().into(), r["density"].as_f64().unwrap(), r["radius"].clone()))
        .collect();
    let want = [
        ("wall-follow", 0.3, serde_json::json!(1.0)),
        ("wall-follow", 0.16, serde_json::json!(0.5)),
        ("wall-follow", 0.05, serde_json::json!(2.0)),
        ("specular", 0.005, serde_json::json!("inf")),
    ];
    assert_eq!(configs, want.map(|(a, b, c)| (a.to_string(), b, c)));
    let build = if cfg!(all(target_feature = "avx2", not(target_feature = "avx512f"))) {
        "x86-64-v3"
    } else if cfg!(all(target_arch = "x86_64", not(target_feature = "sse4.2"))) {
        "x86-64"
    } else {
        ""
    };
    for r in &rows {
        let events = r["events"].as_u64().unwrap();
        assert!(events > 0 && events <= 40_000, "{r}");
        assert!(r["events_per_second"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["tracer_bytes"].as_u64().unwrap() > 0 && r["checkpoint_bytes"].as_u64().unwrap() > 0, "{r}");
        if !build.is_empty() {
            assert_eq!(r["build"], build, "{r}");
        }
    }
    // At (0.3, 1) no tracer settles on an orbit: every event asked for is run.
    assert_eq!(rows[0]["events"], 40_000);
    // A few milliseconds of timing are noise (the scaling can exceed 100 %): said
    // on stderr, naming each configuration, after the table.
    let (code, table, err) = meander(&["bench", "--events", "4000", "--tracers", "2", "--time", "1e4"]);
    assert_eq!(code, 0);
    let warning = err.lines().find(|l| l.contains("WARN bench: timed for less than 0.5 s"));
    assert!(
        warning.is_some_and(|w| w.contains("wall-follow n*=0.3 R=1 (")
            && w.contains("specular n*=0.005 R=inf (")
            && w.ends_with("give more --events")),
        "{err}"
    );
    assert!(
        table.lines().next().is_some_and(|l| l.starts_with("built for x86")) || !cfg!(target_arch = "x86_64"),
        "{table}"
    );
}
