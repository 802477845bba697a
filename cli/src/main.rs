//! # meander
//!
//! The user's binary: clap's definitions and one small module per subcommand,
//! each over the libraries (`simulate` and `bench` over sim-core; the campaign
//! commands over `coordinator`, `slurm` and `report`). It holds no logic the
//! libraries could: a module parses its flags, calls, and prints.

mod bench;
mod bench_farm;
mod init;
mod output;
mod percolation;
mod provenance;
mod report;
mod results;
mod retry;
mod run;
mod serve;
mod simulate;
mod slurm;
mod status;
mod stop;
mod trajectory;
mod wait;

use host::refusal;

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
    #[command(flatten)]
    log: host::log::LogArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run independent tracers in this process and print their MSD.
    Simulate(simulate::SimulateArgs),
    /// Measure simulator speed (events per second per core) and memory per tracer.
    Bench(bench::BenchArgs),
    /// Create a campaign folder from a spec (or check / extend an existing one).
    Init(init::InitArgs),
    /// Serve a campaign's tasks to workers over HTTP (the coordinator).
    Serve(serve::ServeArgs),
    /// Show a campaign's progress per grid point (through the coordinator's API while one serves the
    /// folder, else from its database, read-only).
    Status(status::StatusArgs),
    /// Print a campaign's merged MSD per grid point as CSV or JSON, or each task's TA MSD
    /// for `meander report --tasks`.
    Results(results::ResultsArgs),
    /// Load-test a coordinator with many simulated workers (loopback only).
    BenchFarm(bench_farm::BenchFarmArgs),
    /// Run a campaign on this machine: init or resume, serve, N workers, progress.
    Run(run::RunArgs),
    /// Queue a campaign's failed tasks again (attempts reset, checkpoints kept).
    Retry(retry::RetryArgs),
    /// Stop the coordinator that serves a campaign (wherever it runs), and wait until it is gone.
    ///
    /// By default it drains, as on SIGUSR2: it leases nothing more, waits (at most 30 s)
    /// for the running leases' last reports and releases, and exits; `--now` stops it at
    /// once, as SIGTERM does (the workers' leases then wait out their timeout). Exit
    /// status 0 once it is gone; 1 with the reason (no campaign, no coordinator, it did
    /// not stop in time).
    Stop(stop::StopArgs),
    /// Block until a campaign is done (no task queued or running).
    ///
    /// Exit status 0 if every task is done; 1 if any failed (listing where), or if no
    /// coordinator serves the campaign and no coordinator job of it is queued or running
    /// (nothing would finish it); 3 if `--timeout` passed first.
    Wait(wait::WaitArgs),
    /// Run a campaign's workers (and, if need be, its coordinator) as SLURM jobs.
    Slurm(slurm::SlurmArgs),
    /// Figures, fits and states of a campaign's results (the paper's Figs. 3-7).
    Report(report::ReportArgs),
    /// Draw the obstacles and the path of one swimmer (as the paper's Fig. 2).
    Trajectory(trajectory::TrajectoryArgs),
    /// Static percolation of the discs: the threshold n*_c and the meandering line n*_m(R).
    ///
    /// n*_c is the density of the obstacle discs (radius 1, centres uniform: discs per
    /// unit area) above which the void between them no longer percolates; in two
    /// dimensions that is where the discs themselves start to. It is extrapolated from
    /// the wrapping of disc clusters in periodic boxes of several sides L. The halo
    /// argument turns it into the meandering line n*_m(R) = n*_c / (1 + R)^2: below it
    /// a swimmer on circles of radius R only orbits finite clusters of discs.
    Percolation(percolation::PercolationArgs),
}

impl Command {
    /// The name this process gives itself in log lines.
    fn process_name(&self) -> &'static str {
        if let Command::Slurm(a) = self {
            return a.command.process_name();
        }
        match self {
            Command::Simulate(_) => "simulate",
            Command::Bench(_) => "bench",
            Command::Init(_) => "init",
            Command::Serve(_) => "serve",
            Command::Status(_) => "status",
            Command::Results(_) => "results",
            Command::BenchFarm(_) => "bench-farm",
            Command::Run(_) => "run",
            Command::Retry(_) => "retry",
            Command::Stop(_) => "stop",
            Command::Wait(_) => "wait",
            Command::Slurm(_) => "slurm",
            Command::Report(_) => "report",
            Command::Trajectory(_) => "trajectory",
            Command::Percolation(_) => "percolation",
        }
    }
}

/// The command line with `-1` taken as a value wherever one is expected, in every
/// subcommand (clap's setting does not pass down to subcommands by itself), so that
/// `--seed -1` is refused by the flag's own check, which says what is allowed,
/// rather than as an unknown option `-1`.
fn command_line() -> clap::Command {
    host::argv::negative_numbers_everywhere(Cli::command())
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

/// The flag spellings kept for one release after their rename (each use is warned of).
const RENAMED: &[host::argv::Renamed] = &[
    host::argv::Renamed { path: &["status"], old: "--json", new: &["--format", "json"] },
    host::argv::Renamed { path: &["bench"], old: "--json", new: &["--format", "json"] },
    host::argv::Renamed { path: &["slurm", "submit"], old: "--jobs", new: &["--workers"] },
    host::argv::Renamed { path: &["slurm", "autoscale"], old: "--max-jobs", new: &["--workers"] },
];

/// The build that writes every document's provenance.
pub const BUILD: schemas::Build =
    schemas::Build { version: env!("CARGO_PKG_VERSION"), git_commit: env!("MEANDER_GIT_COMMIT") };

/// The command line, parsed: the command and the deprecated spellings it used; or,
/// when there is nothing to run (help, a version, a usage error, said here), the
/// exit status.
fn parse_command_line() -> Result<(Cli, Vec<String>), ExitCode> {
    let mut cmd = command_line();
    cmd.build();
    let prepared = host::argv::prepare(&cmd, std::env::args_os().collect(), RENAMED);
    let matches = cmd.try_get_matches_from_mut(prepared.args);
    match matches.and_then(|m| Ok((Cli::from_arg_matches(&m)?, m))) {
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
            Ok((cli, prepared.deprecated))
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
                return Err(ExitCode::SUCCESS);
            }
            // One line: what was wrong, and where to look.
            let text = e.render().to_string();
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "{} ({})", host::argv::one_line(&text), help_hint());
            Err(ExitCode::from(refusal::USAGE))
        }
    }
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
    host::platform::watch_lifeline();
    let (cli, deprecated) = match parse_command_line() {
        Ok(parsed) => parsed,
        Err(code) => return code,
    };
    cli.log.init(cli.command.process_name());
    for warning in &deprecated {
        tracing::warn!("{warning}");
    }
    let log = cli.log.clone();
    let result = match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Init(a) => init::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Status(a) => status::run(a),
        Command::Results(a) => results::run(a),
        Command::BenchFarm(a) => bench_farm::run(a),
        Command::Run(a) => run::run(a, &log),
        Command::Retry(a) => retry::run(a),
        Command::Stop(a) => stop::run(a),
        Command::Wait(a) => wait::run(a),
        Command::Slurm(a) => slurm::run(a),
        Command::Report(a) => report::run(a),
        Command::Trajectory(a) => trajectory::run(a),
        Command::Percolation(a) => percolation::run(a),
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
