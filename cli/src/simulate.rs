//! `meander simulate`: one process, no coordinator. Runs independent tracers on a
//! rayon pool and prints the DESIGN.md contract (`--format json`, with a
//! `provenance` object), a table or CSV rows.

use crate::output::{Format, csv_number, outln};
use anyhow::{Context, Result};
use clap::Args;
use host::{refuse, refused};
use schemas::HistDoc;
use schemas::simulate::SimulateDoc;
use serde::Serialize;
use sim_core::ensemble::TracersSummary;
use sim_core::params::DEFAULT_DELTA_MAX_FRAC;
use sim_core::{Geometry, MsdRow, Params, Radius, Rule};
use std::time::Instant;

#[derive(Args, Debug, Clone)]
pub struct SimulateArgs {
    /// Interaction rule: wall-follow (the paper's) or specular.
    #[arg(long, value_parser = parse_rule)]
    pub rule: Rule,
    /// Reduced obstacle density n* (discs per unit area, disc radius 1).
    #[arg(long, allow_negative_numbers = true)]
    pub density: f64,
    /// Orbit radius R in units of the disc radius, or "inf" for straight lines.
    #[arg(long, value_parser = parse_radius, allow_negative_numbers = true)]
    pub radius: Radius,
    /// Measured simulated time T per tracer.
    #[arg(long, allow_negative_numbers = true)]
    pub time: f64,
    /// Number of independent tracers (each with its own disorder realisation).
    #[arg(long)]
    pub tracers: u64,
    /// Master seed; tracer i uses seeds derived from (seed, i).
    #[arg(long)]
    pub seed: u64,
    /// "infinite" (the plane) or the side L of a periodic box.
    #[arg(long = "box", default_value = "infinite", value_parser = parse_geometry)]
    pub geometry: Geometry,
    /// Exit-angle range Dmax as a fraction of pi/2 (must be < 1).
    #[arg(long, default_value_t = DEFAULT_DELTA_MAX_FRAC, allow_negative_numbers = true)]
    pub delta_max_frac: f64,
    /// Whether `--delta-max-frac` was given on the command line (set by `main`).
    #[arg(skip)]
    pub delta_max_frac_given: bool,
    /// MSD lags per decade.
    #[arg(long, default_value_t = 10)]
    pub lags_per_decade: u32,
    /// Bins per decade of |dr| of the displacement histograms (0 to 64; 0: none).
    #[arg(long, default_value_t = sim_core::histogram::DEFAULT_BINS_PER_DECADE)]
    pub hist_bins_per_decade: u32,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Run each tracer for T0 before measuring.
    #[arg(long, default_value_t = 0.0)]
    pub equilibrate: f64,
    /// What to print: `json` (DESIGN.md's `meander.simulate/2`), `table`, or `csv`
    /// (one row per kind, ea or ta, and lag) [default: table on a terminal, else json].
    #[arg(long, value_enum)]
    pub format: Option<Format>,
}

fn parse_rule(s: &str) -> Result<Rule, String> {
    Rule::parse(s).map_err(|e| e.reason)
}
fn parse_radius(s: &str) -> Result<Radius, String> {
    Radius::parse(s).map_err(|e| e.reason)
}
fn parse_geometry(s: &str) -> Result<Geometry, String> {
    Geometry::parse(s).map_err(|e| e.reason)
}

impl SimulateArgs {
    pub fn params(&self) -> Params {
        Params {
            rule: self.rule,
            density: self.density,
            radius: self.radius,
            time: self.time,
            equilibrate: self.equilibrate,
            geometry: self.geometry,
            delta_max_frac: self.delta_max_frac,
            lags_per_decade: self.lags_per_decade,
            hist_bins_per_decade: self.hist_bins_per_decade,
        }
    }
}

#[derive(Serialize)]
struct JsonParams {
    rule: &'static str,
    density: f64,
    radius: Radius,
    time: f64,
    tracers: u64,
    seed: u64,
    #[serde(rename = "box")]
    geometry: Geometry,
    delta_max_frac: f64,
    lags_per_decade: u32,
    equilibrate: f64,
    hist_bins_per_decade: u32,
}

#[derive(Serialize)]
struct JsonOutput<'a> {
    schema: &'static str,
    params: JsonParams,
    ea: &'a [MsdRow],
    ta: &'a [MsdRow],
    #[serde(skip_serializing_if = "Option::is_none")]
    hist: Option<HistDoc>,
    tracers_summary: TracersSummary,
    events: u64,
    wall_seconds: f64,
    events_per_second: f64,
    provenance: schemas::Provenance,
}

/// The most tracers of one `meander simulate`.
const MAX_TRACERS: u64 = 1_000_000;

/// Half of this machine's memory, or 8 GB where that cannot be read.
fn memory_budget() -> f64 {
    host::platform::total_memory_bytes().map_or(8e9, |b| 0.5 * b as f64)
}

/// Says that `--delta-max-frac`, when given, has no effect with the specular rule
/// (whatever its value: the default written out too).
pub fn warn_if_ignored(rule: Rule, delta_max_frac_given: bool) {
    if rule == Rule::Specular && delta_max_frac_given {
        tracing::warn!("--delta-max-frac has no effect with --rule specular (it is wall-follow's)");
    }
}

/// Builds the rayon pool `--threads` asks for.
pub fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let mut b = rayon::ThreadPoolBuilder::new();
    if let Some(n) = threads {
        schemas::check_threads("--threads", n).map_err(refused)?;
        b = b.num_threads(n);
    }
    b.build().context("could not start the worker threads")
}

pub fn run(args: SimulateArgs) -> Result<()> {
    let (params, pool) = check(&args)?;
    let started = Instant::now();
    // Valid parameters leave one refusal: no void to start in (lower the density).
    let result = pool.install(|| sim_core::simulate(&params, args.tracers, args.seed)).map_err(refused)?;
    let wall = started.elapsed().as_secs_f64();
    let provenance = schemas::Provenance {
        rule: Some(params.rule.name().to_string()),
        time: Some(params.time),
        geometry: Some(params.geometry),
        seed: Some(args.seed),
        lags_per_decade: Some(params.lags_per_decade),
        ..schemas::Provenance::of_build(crate::BUILD)
    };
    let out = JsonOutput {
        schema: SimulateDoc::SCHEMA,
        params: JsonParams {
            rule: params.rule.name(),
            density: params.density,
            radius: params.radius,
            time: params.time,
            tracers: args.tracers,
            seed: args.seed,
            geometry: params.geometry,
            delta_max_frac: params.delta_max_frac,
            lags_per_decade: params.lags_per_decade,
            equilibrate: params.equilibrate,
            hist_bins_per_decade: params.hist_bins_per_decade,
        },
        ea: &result.ea,
        ta: &result.ta,
        hist: result
            .tracers
            .first()
            .and_then(|r| HistDoc::new(&r.ea.taus, result.ea_hist.as_ref(), result.ta_hist.as_ref())),
        tracers_summary: result.summary,
        events: result.events,
        wall_seconds: wall,
        events_per_second: result.events as f64 / wall.max(1e-9),
        provenance,
    };
    match Format::resolve(args.format, Format::Json) {
        Format::Json => outln!("{}", serde_json::to_string(&out)?),
        Format::Table => print_table(&out)?,
        Format::Csv => print_csv(&out)?,
    }
    Ok(())
}

/// The flags checked (a run that would not fit in memory refused before it starts),
/// and the thread pool they ask for.
fn check(args: &SimulateArgs) -> Result<(Params, rayon::ThreadPool)> {
    if args.tracers == 0 {
        refuse!("--tracers must be at least 1");
    }
    if args.tracers > MAX_TRACERS {
        refuse!(
            "--tracers {}: at most {MAX_TRACERS} in one process; run more as a campaign (meander run)",
            args.tracers
        );
    }
    let params = args.params();
    params.validate().map_err(refused)?;
    warn_if_ignored(params.rule, args.delta_max_frac_given);
    // Every tracer's result stays in memory until the ensemble is combined, and its
    // size grows with the lags (--lags-per-decade, --time): refused before the run
    // rather than swapping or killed by the OOM killer after it.
    let per_tracer = sim_core::TracerResult::bytes_for(&params) as f64;
    let needed = per_tracer * args.tracers as f64;
    let budget = memory_budget();
    if needed > budget {
        refuse!(
            "--tracers {} would keep {:.1} GB of results in memory ({:.0} kB per tracer at these lags), more than \
             half of this machine's {:.1} GB: use fewer tracers or --lags-per-decade, or run a campaign (meander run)",
            args.tracers,
            needed / 1e9,
            per_tracer / 1e3,
            2.0 * budget / 1e9
        );
    }
    Ok((params, thread_pool(args.threads)?))
}

fn print_csv(o: &JsonOutput<'_>) -> Result<()> {
    outln!("kind,t,count,msd,msd_err,alpha2");
    for (kind, rows) in [("ea", o.ea), ("ta", o.ta)] {
        for r in rows {
            outln!(
                "{kind},{},{},{},{},{}",
                r.t,
                r.count,
                csv_number(Some(r.msd)),
                csv_number(r.msd_err),
                csv_number(r.alpha2)
            );
        }
    }
    Ok(())
}

fn fmt_err(e: Option<f64>) -> String {
    e.map_or("-".to_string(), |e| format!("{e:.3e}"))
}

fn print_table(o: &JsonOutput<'_>) -> Result<()> {
    let p = &o.params;
    // Dmax is the wall-follow rule's; T0 only when the run had one.
    let dmax = if p.rule == "wall-follow" { format!("  Dmax = {} pi/2", p.delta_max_frac) } else { String::new() };
    let t0 = if p.equilibrate > 0.0 { format!("  T0 = {}", p.equilibrate) } else { String::new() };
    outln!(
        "meander simulate: rule {}  n* = {}  R = {}  T = {}{t0}  box {}  tracers {}  seed {}{dmax}",
        p.rule,
        p.density,
        p.radius,
        p.time,
        p.geometry,
        p.tracers,
        p.seed
    );
    outln!(
        "events {}  ({:.3e}/s over {:.2} s)  never collided {:.1}%  collisions/tracer {:.4e}  time on walls {:.1}%",
        o.events,
        o.events_per_second,
        o.wall_seconds,
        100.0 * o.tracers_summary.never_collided_fraction,
        o.tracers_summary.collisions_mean,
        100.0 * o.tracers_summary.wall_time_fraction
    );
    outln!();
    outln!(
        "{:>11}  {:>11} {:>10}  {:>11} {:>10}  {:>9}  {:>12}",
        "t",
        "EA msd",
        "± err",
        "TA msd",
        "± err",
        "TA α2",
        "TA pairs"
    );
    for (ea, ta) in o.ea.iter().zip(o.ta.iter()) {
        outln!(
            "{:>11.4e}  {:>11.4e} {:>10}  {:>11.4e} {:>10}  {:>9}  {:>12}",
            ea.t,
            ea.msd,
            fmt_err(ea.msd_err),
            ta.msd,
            fmt_err(ta.msd_err),
            ta.alpha2.map_or("-".to_string(), |a| format!("{a:.3}")),
            ta.count
        );
    }
    Ok(())
}
