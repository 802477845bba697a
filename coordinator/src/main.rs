//! `meander`: the user's binary. `simulate` runs tracers in one process; the
//! campaign commands (init, serve, run, status, results, report, slurm) farm them
//! out.

mod access;
mod bench_cmd;
mod bench_farm;
mod db;
mod folder;
mod init_cmd;
mod lease_core;
mod output;
mod percolation_cmd;
mod refusal;
mod report;
mod report_body;
mod retry_cmd;
mod run_cmd;
mod server;
mod simulate_cmd;
mod slurm_cmd;
mod status_cmd;
mod trajectory_cmd;
mod writer;

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "meander",
    version,
    about = "Ideal circle microswimmers in crowded media: exact simulation and campaign farm"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run independent tracers in this process and print their MSD.
    Simulate(simulate_cmd::SimulateArgs),
    /// Measure simulator speed (events per second per core) and memory per tracer.
    Bench(bench_cmd::BenchArgs),
    /// Create a campaign folder from a spec (or check / extend an existing one).
    Init(init_cmd::InitArgs),
    /// Serve a campaign's tasks to workers over HTTP (the coordinator).
    Serve(server::ServeArgs),
    /// Show a campaign's progress per grid point (through the coordinator's API while one serves the
    /// folder, else from its database, read-only).
    Status(status_cmd::StatusArgs),
    /// Print a campaign's merged MSD per grid point as CSV or JSON, or each task's TA MSD
    /// for `meander report --tasks`.
    Results(status_cmd::ResultsArgs),
    /// Load-test a coordinator with many simulated workers (loopback only).
    BenchFarm(bench_farm::BenchFarmArgs),
    /// Run a campaign on this machine: init or resume, serve, N workers, progress.
    Run(run_cmd::RunArgs),
    /// Queue a campaign's failed tasks again (attempts reset, checkpoints kept).
    Retry(retry_cmd::RetryArgs),
    /// Run a campaign's workers (and, if need be, its coordinator) as SLURM jobs.
    Slurm(slurm_cmd::SlurmArgs),
    /// Figures, fits and states of a campaign's results (the paper's Figs. 3-7).
    Report(report::ReportArgs),
    /// Draw the obstacles and the path of one swimmer (as the paper's Fig. 2).
    Trajectory(trajectory_cmd::TrajectoryArgs),
    /// Static percolation of the discs: the threshold n*_c and the meandering line n*_m(R).
    ///
    /// n*_c is the density of the obstacle discs (radius 1, centres uniform: discs per
    /// unit area) above which the void between them no longer percolates; in two
    /// dimensions that is where the discs themselves start to. It is extrapolated from
    /// the wrapping of disc clusters in periodic boxes of several sides L. The halo
    /// argument turns it into the meandering line n*_m(R) = n*_c / (1 + R)^2: below it
    /// a swimmer on circles of radius R only orbits finite clusters of discs.
    Percolation(percolation_cmd::PercolationArgs),
}

/// The command line with `-1` taken as a value wherever one is expected, in every
/// subcommand (clap's setting does not pass down to subcommands by itself), so that
/// `--seed -1` is refused by the flag's own check, which says what is allowed,
/// rather than as an unknown option `-1`.
fn command_line() -> clap::Command {
    fn negative_numbers_everywhere(mut cmd: clap::Command) -> clap::Command {
        for sub in cmd.get_subcommands_mut() {
            *sub = negative_numbers_everywhere(std::mem::take(sub));
        }
        cmd.allow_negative_numbers(true)
    }
    negative_numbers_everywhere(Cli::command())
}

/// Whether a word that starts with `-` is a number rather than an option: what Rust
/// reads as one (`-inf`, `-infinity`, `-nan`, `-1e-5`, `-.5`, none of which clap's
/// negative-number test knows), or a `-` and a digit (`-5s`, `-1,2`). No option of
/// meander starts so.
fn is_hyphen_number(word: &str) -> bool {
    word.strip_prefix('-')
        .is_some_and(|rest| word.parse::<f64>().is_ok() || rest.starts_with(|c: char| c.is_ascii_digit() || c == '.'))
}

/// `args` with each number that starts with `-` and follows a long flag that takes a
/// value joined to it (`--radius -inf` becomes `--radius=-inf`), so that clap gives
/// it to the flag, whose own check then refuses it, instead of reading it as short
/// options (`unexpected argument '-i'`). Only such numbers are joined: a flag whose
/// value is missing (`--radius --time 10`) is still said to lack one. Words after
/// `--` (`meander slurm submit ... -- --qos=long`) are left as they are. `cmd` is
/// the built command line ([`clap::Command::build`]), which says what takes a value.
fn join_hyphen_numbers(cmd: &clap::Command, args: Vec<std::ffi::OsString>) -> Vec<std::ffi::OsString> {
    let mut out = Vec::with_capacity(args.len());
    let mut words = args.into_iter();
    out.extend(words.next());
    let mut cmd = cmd;
    let mut words = words.peekable();
    while let Some(word) = words.next() {
        let Some(text) = word.to_str() else {
            out.push(word);
            continue;
        };
        if text == "--" {
            out.push(word);
            out.extend(words);
            break;
        }
        if let Some(sub) = cmd.find_subcommand(text) {
            cmd = sub;
            out.push(word);
            continue;
        }
        let takes_value = text.strip_prefix("--").filter(|name| !name.contains('=')).is_some_and(|name| {
            cmd.get_arguments().any(|a| a.get_long() == Some(name) && a.get_action().takes_values())
        });
        let next = words.peek().and_then(|w| w.to_str());
        match next {
            Some(value) if takes_value && is_hyphen_number(value) => {
                out.push(format!("{text}={value}").into());
                words.next();
            }
            // The flag's value, whatever it reads like (a subcommand's name, say).
            Some(value) if takes_value && !value.starts_with('-') => {
                out.push(word);
                out.extend(words.next());
            }
            _ => out.push(word),
        }
    }
    out
}

/// Where a usage error's reader finds help: the subcommand's own `--help` when the
/// line names one.
fn help_hint() -> String {
    let sub = std::env::args().nth(1).filter(|a| Cli::command().find_subcommand(a).is_some());
    match sub {
        Some(s) => format!("see meander {s} --help"),
        None => "see meander --help".to_string(),
    }
}

/// clap's error as one line: its first line, with the indented list that follows it
/// (the missing arguments, for one) joined on, without the usage block.
fn one_line(text: &str) -> String {
    let mut lines = text.lines();
    let mut line = lines.next().unwrap_or("invalid arguments").trim_end().to_string();
    let listed: Vec<&str> =
        lines.take_while(|l| l.starts_with("  ")).map(str::trim).filter(|l| !l.is_empty()).collect();
    if !listed.is_empty() {
        if !line.ends_with(':') {
            line.push(':');
        }
        line.push(' ');
        line.push_str(&listed.join(", "));
    }
    line
}

fn main() -> ExitCode {
    if sim_core::cpu::lacks_build_features() {
        // Plain writes of constant text: this CPU cannot run the formatting code
        // as this build compiled it.
        use std::io::Write;
        let _ = std::io::stderr().write_all(b"meander: ");
        let _ = std::io::stderr().write_all(sim_core::cpu::REFUSAL.as_bytes());
        return ExitCode::from(refusal::FAILED);
    }
    let mut cmd = command_line();
    cmd.build();
    let args = join_hyphen_numbers(&cmd, std::env::args_os().collect());
    let matches = cmd.try_get_matches_from_mut(args);
    let cli = match matches.and_then(|m| Ok((Cli::from_arg_matches(&m)?, m))) {
        Ok((mut cli, m)) => {
            // Whether --delta-max-frac was written out (its default is a value too).
            let given = |id| {
                m.subcommand().is_some_and(|(_, s)| s.value_source(id) == Some(clap::parser::ValueSource::CommandLine))
            };
            match &mut cli.command {
                Command::Simulate(a) => a.delta_max_frac_given = given("delta_max_frac"),
                Command::Trajectory(a) => a.delta_max_frac_given = given("delta_max_frac"),
                _ => {}
            }
            cli
        }
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(
                e.kind(),
                ErrorKind::DisplayHelp
                    | ErrorKind::DisplayVersion
                    | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
            ) {
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            // One line: what was wrong, and where to look.
            let text = e.render().to_string();
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "{} ({})", one_line(&text), help_hint());
            return ExitCode::from(refusal::USAGE);
        }
    };
    let result = match cli.command {
        Command::Simulate(a) => simulate_cmd::run(a),
        Command::Bench(a) => bench_cmd::run(a),
        Command::Init(a) => init_cmd::run(a),
        Command::Serve(a) => server::run(a),
        Command::Status(a) => status_cmd::run_status(a),
        Command::Results(a) => status_cmd::run_results(a),
        Command::BenchFarm(a) => bench_farm::run(a),
        Command::Run(a) => run_cmd::run(a),
        Command::Retry(a) => retry_cmd::run(a),
        Command::Slurm(a) => slurm_cmd::run(a),
        Command::Report(a) => report::run(a),
        Command::Trajectory(a) => trajectory_cmd::run(a),
        Command::Percolation(a) => percolation_cmd::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if output::is_stdout_closed(&e) => ExitCode::SUCCESS,
        Err(e) => {
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "error: {e:#}");
            ExitCode::from(refusal::exit_status(&e))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joined(line: &str) -> Vec<String> {
        let mut cmd = command_line();
        cmd.build();
        let args = std::iter::once("meander").chain(line.split(' ')).map(Into::into).collect();
        join_hyphen_numbers(&cmd, args).into_iter().map(|a| a.into_string().unwrap_or_default()).collect()
    }

    #[test]
    fn numbers_that_start_with_a_minus_are_joined_to_their_flag_only() {
        assert_eq!(
            joined("simulate --radius -inf --time -1e-5"),
            ["meander", "simulate", "--radius=-inf", "--time=-1e-5"]
        );
        // A flag without a value, a flag that takes none, and a word after `--` stay.
        assert_eq!(joined("simulate --radius --time 10"), ["meander", "simulate", "--radius", "--time", "10"]);
        assert_eq!(joined("status --json -1"), ["meander", "status", "--json", "-1"]);
        assert_eq!(
            joined("slurm submit --jobs -2 -- --comment -inf"),
            ["meander", "slurm", "submit", "--jobs=-2", "--", "--comment", "-inf"]
        );
        // A value that reads like a subcommand is a value. No command of meander has
        // both subcommands and a flag with a value, so a made-up one shows it: read
        // as the subcommand, `run` would leave `--n -inf` unjoined (run has no --n).
        let mut made_up = clap::Command::new("m").subcommand(
            clap::Command::new("outer")
                .arg(clap::Arg::new("dir").long("dir"))
                .arg(clap::Arg::new("n").long("n"))
                .subcommand(clap::Command::new("run")),
        );
        made_up.build();
        let args = "m outer --dir run --n -inf".split(' ').map(Into::into).collect();
        let out: Vec<_> = join_hyphen_numbers(&made_up, args).into_iter().map(|a| a.into_string().unwrap()).collect();
        assert_eq!(out, ["m", "outer", "--dir", "run", "--n=-inf"]);
        assert!(is_hyphen_number("-NaN") && is_hyphen_number("-5s") && is_hyphen_number("-.5"));
        assert!(!is_hyphen_number("-h") && !is_hyphen_number("--inf") && !is_hyphen_number("inf"));
    }
}
