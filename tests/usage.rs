//! The command line as scripts see it, across subcommands: a value that starts with
//! `-` is its flag's to refuse, the exit status tells a refusal of the command as
//! given (2) from a failure (1), and a refused spec says where it is wrong
//! (`spec.toml:LINE:COLUMN: ...`).

use support::{SPEC, Scratch, meander, write};

/// `meander simulate` with `flag value` in place of (or added to) a valid line.
fn simulate_with(flag: &str, value: &str) -> (i32, String, String) {
    let line = "simulate --rule wall-follow --seed 1 --density 0.1 --radius 1 --time 10 --tracers 1";
    let mut args: Vec<&str> = line.split(' ').collect();
    match args.iter().position(|a| *a == flag) {
        Some(i) => args[i + 1] = value,
        None => args.extend([flag, value]),
    }
    meander(&args)
}

#[test]
fn a_value_that_starts_with_a_minus_is_refused_by_its_own_flag() {
    // clap took these for short options (`unexpected argument '-i'`): its test for a
    // negative number knows neither inf nor nan, nor an exponent's sign.
    for (flag, value, said) in [
        ("--radius", "-inf", "invalid radius = -inf"),
        ("--radius", "-infinity", "invalid radius = -inf"),
        ("--density", "-nan", "invalid density = NaN"),
        ("--density", "-inf", "invalid density = -inf"),
        ("--time", "-1e-5", "invalid time = -0.00001"),
        ("--density", "-.5", "invalid density = -0.5"),
        ("--equilibrate", "-1E+3", "invalid equilibrate = -1000"),
    ] {
        let (code, out, err) = simulate_with(flag, value);
        assert_eq!(code, 2, "{flag} {value}: {err}");
        assert!(out.is_empty(), "{flag} {value} ran: {out}");
        assert_eq!(err.trim().lines().count(), 1, "{flag} {value}: {err}");
        assert!(err.contains(said), "{flag} {value}: {said:?} not said: {err}");
        assert!(!err.contains("unexpected argument"), "{flag} {value}: {err}");
    }
    // A flag whose value is missing does not swallow the next flag.
    let (code, _, err) =
        meander(&["simulate", "--rule", "wall-follow", "--seed", "1", "--density", "0.1", "--radius", "--time", "10"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("a value is required for '--radius <RADIUS>'"), "{err}");
    // Other subcommands likewise, lists included.
    let (code, _, err) = meander(&["percolation", "--radii", "-inf"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--radii: -inf is not a finite positive radius"), "{err}");
    let (code, _, err) = meander(&["percolation", "--sizes", "-1e3,16,32"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--sizes: box side -1e3 is invalid"), "{err}");
    let dir = Scratch::new("usage-trajectory");
    let svg = dir.join("path.svg");
    let line = format!(
        "trajectory --rule specular --density 0.1 --radius -infinity --time 10 --seed 1 --out {}",
        svg.display()
    );
    let (code, _, err) = meander(&line.split(' ').collect::<Vec<_>>());
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("invalid radius = -inf"), "{err}");
    assert!(!svg.exists());
}

#[test]
fn the_exit_status_tells_a_refusal_from_a_failure() {
    let dir = Scratch::new("usage-status");
    let d = dir.to_str().unwrap();
    // 2: the command line or its input, refused before anything is done.
    let refusals: Vec<(Vec<String>, &str)> = vec![
        (vec!["simulate".into(), "--bogus".into()], "unexpected argument '--bogus'"),
        (
            ["simulate", "--rule", "wall-follow", "--seed", "1", "--density", "-0.1", "--radius", "1"]
                .iter()
                .chain(&["--time", "10", "--tracers", "1"])
                .map(|s| s.to_string())
                .collect(),
            "invalid density = -0.1",
        ),
        (vec!["bench".into(), "--tracers".into(), "0".into()], "--tracers: at least 1"),
        (
            ["trajectory", "--rule", "specular", "--density", "0.1", "--radius", "1", "--time", "10", "--seed", "1"]
                .iter()
                .chain(&["--out", "path.txt"])
                .map(|s| s.to_string())
                .collect(),
            "--out path.txt: the file name must end in .svg or .png",
        ),
        (vec!["status".into(), "--dir".into(), format!("{d}/none")], "no campaign in"),
        (vec!["serve".into(), "--dir".into(), d.into(), "--lease-timeout".into(), "10ms".into()], "--lease-timeout"),
        (
            vec!["report".into(), "--results".into(), write(&dir.join("r.json"), "{}"), "--out".into(), d.into()],
            "not a meander.results/2 document",
        ),
    ];
    for (args, said) in &refusals {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, _, err) = meander(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(said), "{args:?}: {said:?} not said: {err}");
    }
    // 1: a command that was accepted and then failed.
    let (code, _, err) = meander(&["report", "--results", &format!("{d}/missing.json"), "--out", &format!("{d}/out")]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("cannot read"), "{err}");
}

#[test]
fn a_refused_spec_says_its_file_line_and_column() {
    let dir = Scratch::new("usage-spec");
    // SPEC starts with an empty line: `seeds   = 2` is line 9, its value at column 11.
    let bad = write(&dir.join("bad.toml"), &SPEC.replace("seeds   = 2", "seeds   = \"two\""));
    let camp = dir.join("camp");
    let want = format!("error: {bad}:9:11: campaign spec: `grid.seeds`: invalid type: string \"two\", expected u32");
    for command in ["init", "run"] {
        let (code, _, err) = meander(&[command, &bad, "--dir", camp.to_str().unwrap()]);
        assert_eq!(code, 2, "{command}: {err}");
        assert_eq!(err.trim(), want, "{command}");
        assert!(!camp.exists(), "{command} created the campaign folder");
    }
    // A value that parses but is refused is placed at its value too (`time`, line 4).
    let neg = write(&dir.join("neg.toml"), &SPEC.replace("time = 50", "time = -50"));
    let (code, _, err) = meander(&["init", &neg, "--dir", camp.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert_eq!(err.trim(), format!("error: {neg}:4:8: campaign spec: `time`: must be a positive number"));
}
