//! Inputs beyond what a command can do are refused at once, in one line that says
//! what is wrong, instead of a panic, an allocation abort, a fork bomb or a run that
//! never ends (each case was found by trying: see the commit that added this file).

use support::{SPEC, init, meander, scratch, write};

/// Runs `meander args`, which must fail in one line naming `expected`.
fn refused(args: &[&str], expected: &str) {
    let (code, out, err) = meander(args);
    assert_ne!(code, 0, "{args:?} was accepted:\n{out}{err}");
    assert_ne!(code, 101, "{args:?} panicked:\n{err}");
    assert!(!err.contains("panicked") && !err.contains("memory allocation"), "{args:?}:\n{err}");
    assert_eq!(err.trim().lines().count(), 1, "{args:?}: not one line:\n{err}");
    assert!(err.contains(expected), "{args:?}: {expected:?} not said:\n{err}");
}

#[test]
fn commands_refuse_what_they_cannot_do_in_one_line() {
    let dir = scratch("limits");
    let d = dir.to_str().unwrap();
    // An index overflow, and 60 GB of cells.
    refused(&["percolation", "--sizes", "8,16,1e300", "--samples", "2"], "at most 1e4");
    refused(&["percolation", "--sizes", "8,16,100000", "--samples", "2"], "at most 1e4");
    // Each tracer's result (~128 bytes per lag) is kept until the ensemble is combined:
    // 10^6 tracers of 17,000 lags would be ~2 TB.
    let sim = ["simulate", "--rule", "wall-follow", "--density", "0", "--radius", "1", "--seed", "1"];
    refused(
        &[&sim[..], &["--time", "1e15", "--tracers", "1000000", "--lags-per-decade", "1000"]].concat(),
        "GB of results",
    );
    // One straight segment of 1e12 is drawn as what the picture needs: looking for
    // discs every unit along it would mean 5e11 cells (terabytes).
    let line = format!("{d}/line.svg");
    let (code, out, err) = meander(&[
        "trajectory",
        "--rule",
        "wall-follow",
        "--density",
        "0",
        "--radius",
        "inf",
        "--seed",
        "3",
        "--time",
        "1e12",
        "--out",
        &line,
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("1 segments") || err.contains("1 segments"), "{out}{err}");
    // A trajectory's segments are kept for drawing: about 5e6 of them here.
    let out = format!("{d}/long.svg");
    let long = ["trajectory", "--rule", "wall-follow", "--density", "0.25", "--radius", "1", "--seed", "3"];
    refused(&[&long[..], &["--time", "1e7", "--out", &out]].concat(), "shorter --time");
    refused(&[&long[..], &["--time", "100", "--out", "/nonexistent/dir/a.svg"]].concat(), "cannot write");
    // 32 GB to list the density axis.
    let huge_axis = SPEC.replace("[0.1, 0.3]", "{ from = 0.1, to = 0.3, steps = 4294967295 }");
    let spec = write(&dir.join("huge.toml"), &huge_axis);
    refused(&["init", &spec, "--dir", &format!("{d}/huge")], "more than the limit");
    // 18 exabytes of job scripts.
    let camp = init(&dir, SPEC);
    let camp = camp.to_str().unwrap();
    let submit = ["slurm", "submit", "--dry-run", "--dir", camp, "--cpus-per-task", "1", "--walltime", "01:00:00"];
    refused(&[&submit[..], &["--workers", "18446744073709551615"]].concat(), "at most 100000");
    // A fork bomb, and a campaign folder outside ./runs.
    let spec = write(&dir.join("spec.toml"), SPEC);
    refused(&["run", &spec, "--workers", "100000", "--dir", &format!("{d}/many")], "at most 1024");
    assert!(!dir.join("many").exists(), "the campaign was created before the refusal");
    let escaping = write(&dir.join("escape.toml"), &SPEC.replace("farm-test", "../../escapee"));
    refused(&["run", &escaping], "give --dir");
    refused(&["run", &spec, "--lease-timeout", "garbage", "--dir", &format!("{d}/typo")], "--lease-timeout");
    assert!(!dir.join("typo").exists(), "the campaign was created before the refusal");
    // Rates of nothing.
    refused(&["bench", "--events", "0"], "at least one per tracer");
    refused(&["bench", "--tracers", "0"], "--tracers");
    refused(&["bench-farm", "--workers", "0"], "--workers");
    // Files that are not campaign databases are named as such (sqlx's text said
    // neither which file nor what to do, and twice over).
    for (name, bytes) in [("garbage", &b"not a database\n"[..]), ("empty", &b""[..])] {
        let folder = dir.join(name);
        std::fs::create_dir_all(&folder).unwrap();
        std::fs::write(folder.join("campaign.db"), bytes).unwrap();
        let f = folder.to_str().unwrap();
        refused(&["status", "--dir", f], "campaign database");
        refused(&["results", "--dir", f, "--format", "json"], "meander init");
    }
}

/// `meander init` of `spec` (bytes) into a new folder must be refused as given
/// (status 2) in one line saying `expected`, creating nothing.
fn spec_refused(dir: &std::path::Path, name: &str, spec: &[u8], expected: &str) {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, spec).unwrap();
    let camp = dir.join(name);
    let (code, out, err) = meander(&["init", path.to_str().unwrap(), "--dir", camp.to_str().unwrap()]);
    assert_eq!(code, 2, "{name}: status {code}:\n{out}{err}");
    assert_eq!(err.trim().lines().count(), 1, "{name}: not one line:\n{err}");
    assert!(err.contains(expected), "{name}: {expected:?} not said:\n{err}");
    assert!(!camp.exists(), "{name}: the campaign was created");
}

#[test]
fn specs_that_make_no_campaign_are_refused_as_given() {
    let dir = scratch("spec-limits");
    // Not UTF-8 (a byte of Latin-1): said where, as a spec error (it was a failure
    // to read the file, status 1).
    let latin1 = SPEC.replacen("wall-follow", "wall-follow\u{e9}", 1).replacen('\u{e9}', "\u{ff}", 1);
    let latin1: Vec<u8> = latin1.chars().map(|c| c as u32 as u8).collect();
    spec_refused(&dir, "latin1", &latin1, "latin1.toml:3:20: campaign spec: not UTF-8 text");
    // 0 and -0 are one density (the database's unique index refused the second, status 1).
    spec_refused(&dir, "zeros", SPEC.replace("[0.1, 0.3]", "[0.0, 0.1, -0.0]").as_bytes(), "0 appears twice");
    // More grid points than any command can list, however few tasks (10^8 points
    // took init minutes and more than 5 GB; 2*10^6 were created).
    let wide =
        SPEC.replace("[0.1, 0.3]", "{ from = 0.01, to = 0.4, steps = 2000000 }").replace("seeds   = 2", "seeds = 1");
    spec_refused(
        &dir,
        "wide",
        wide.as_bytes(),
        "4000000 grid points (2000000 densities x 2 radii) is more than the limit",
    );
    // More tracers than a report can carry at these lags (every task failed at its
    // first report, each attempt, when init let 1,000 tracers at T = 1e9 through).
    let crowded = SPEC.replace("time = 50", "time = 1e9").replace("tracers_per_task = 2", "tracers_per_task = 1000");
    spec_refused(&dir, "crowded", crowded.as_bytes(), "`run.tracers_per_task`: at most ");
    // A file of a spec's name that is no spec at all is not read whole.
    let huge = dir.join("huge.toml");
    std::fs::File::create(&huge).unwrap().set_len(65 << 20).unwrap();
    let (code, _, err) = meander(&["init", huge.to_str().unwrap(), "--dir", dir.join("huge").to_str().unwrap()]);
    assert_eq!((code, err.trim().lines().count()), (2, 1), "{err}");
    assert!(err.contains("larger than 64 MiB: not a campaign spec"), "{err}");
}
