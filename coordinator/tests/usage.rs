//! The command line as scripts see it, across subcommands: the exit status tells a
//! refusal of the command as given (2) from a failure (1).

mod common;

use common::{meander, scratch, write};

#[test]
fn the_exit_status_tells_a_refusal_from_a_failure() {
    let dir = scratch("usage-status");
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
            "not a meander.results/1 document",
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
    let _ = std::fs::remove_dir_all(&dir);
}
