//! `meander bench`: events per second on one core with MSD sampling on, at the
//! configurations BENCHMARKS.md reports, plus memory per tracer and the scaling
//! over cores. A measurement, not a test: it asserts nothing.

use crate::output::{Format, outln};
use anyhow::Result;
use clap::Args;
use host::{refuse, refused};
use serde::Serialize;
use sim_core::{CellCache, NoObserver, Params, Radius, Rule, RunLimit, Tracer, simulation_seeds};
use std::time::Instant;

#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// Events to simulate per configuration (and per core in the scaling run).
    #[arg(long, default_value_t = 4_000_000)]
    pub events: u64,
    /// Tracers per configuration, each given an equal share of the events.
    #[arg(long, default_value_t = 16)]
    pub tracers: u64,
    /// Simulated time per tracer (long, as in a real campaign: it sets the lag grid).
    #[arg(long, default_value_t = 1e10)]
    pub time: f64,
    /// `table`, `json` (an array of rows) or `csv` [default: table]. (`--json` is the
    /// deprecated spelling of `--format json`.)
    #[arg(long, value_enum)]
    pub format: Option<Format>,
}

#[derive(Serialize)]
struct Row {
    rule: &'static str,
    density: f64,
    /// A number, or "inf" (as `meander simulate`'s params).
    radius: Radius,
    events: u64,
    simulated_time: f64,
    seconds: f64,
    events_per_second: f64,
    ns_per_event: f64,
    tracer_bytes: usize,
    cache_bytes: usize,
    checkpoint_bytes: usize,
    cores: usize,
    scaling_efficiency: f64,
    /// The instruction-set level the binary was built for (`sim_core::cpu`).
    build: &'static str,
}

struct Measured {
    events: u64,
    simulated: f64,
    seconds: f64,
    tracer_bytes: usize,
    cache_bytes: usize,
    checkpoint_bytes: usize,
}

/// Runs tracers 0, 1, ..., `tracers - 1` of seed 12345 one after the other, an
/// equal share of `events` each. Several tracers, because one alone may end up
/// trapped on a few discs (at n* = 0.3 some are) and make the cheap events of a
/// small cage stand for all. Only the event loop is timed (not set-up or the
/// checkpoint size measurement).
fn measure(params: &Params, events: u64, tracers: u64) -> Measured {
    let mut m =
        Measured { events: 0, simulated: 0.0, seconds: 0.0, tracer_bytes: 0, cache_bytes: 0, checkpoint_bytes: 0 };
    let tracers = tracers.max(1);
    for index in 0..tracers {
        let share = events / tracers + u64::from(index < events % tracers);
        let seeds = simulation_seeds(12345, index);
        let mut cache = CellCache::new(Tracer::disorder_for(params, &seeds));
        let Ok(mut tracer) = Tracer::new(*params, seeds, &mut cache) else {
            break;
        };
        let started = Instant::now();
        tracer.run(&mut cache, RunLimit { until: None, max_events: Some(share) }, &mut NoObserver);
        m.seconds += started.elapsed().as_secs_f64();
        m.events += tracer.counters().events;
        m.simulated += tracer.time();
        m.tracer_bytes = m.tracer_bytes.max(tracer.memory_bytes());
        m.cache_bytes = m.cache_bytes.max(cache.memory_bytes());
        m.checkpoint_bytes = m.checkpoint_bytes.max(serde_json::to_string(&tracer).map_or(0, |s| s.len()));
    }
    m
}

/// Below this much timed work on one core a rate, and the scaling, are noise.
const TRUSTED_SECONDS: f64 = 0.5;

/// A rate as the table shows it: "-" when there was nothing to time.
fn shown(x: f64, f: impl Fn(f64) -> String) -> String {
    if x.is_finite() { f(x) } else { "-".into() }
}

pub fn run(args: BenchArgs) -> Result<()> {
    if args.tracers == 0 {
        refuse!("--tracers: at least 1");
    }
    if args.events < args.tracers {
        refuse!(
            "--events {}: at least one per tracer (--tracers {}); a rate needs events to time",
            args.events,
            args.tracers
        );
    }
    let configs = [
        (Rule::WallFollow, 0.3, Radius::Finite(1.0)),
        (Rule::WallFollow, 0.16, Radius::Finite(0.5)),
        (Rule::WallFollow, 0.05, Radius::Finite(2.0)),
        (Rule::Specular, 0.005, Radius::Infinite),
    ];
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut rows = Vec::new();
    for (rule, density, radius) in configs {
        let params = Params::new(rule, density, radius, args.time);
        params.validate().map_err(refused)?;
        let single = measure(&params, args.events, args.tracers);
        // The same work on every core at once; its rate is all events over the
        // slowest core's event-loop time (the loops run side by side).
        let parallel: Vec<Measured> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..cores).map(|_| s.spawn(|| measure(&params, args.events, args.tracers))).collect();
            handles.into_iter().filter_map(|h| h.join().ok()).collect()
        });
        let parallel_events: u64 = parallel.iter().map(|m| m.events).sum();
        let wall = parallel.iter().map(|m| m.seconds).fold(1e-9, f64::max);
        let single_rate = single.events as f64 / single.seconds.max(1e-9);
        rows.push(Row {
            rule: rule.name(),
            density,
            radius,
            events: single.events,
            simulated_time: single.simulated,
            seconds: single.seconds,
            events_per_second: single_rate,
            // No event (every tracer orbits for ever from its start, or --time is
            // shorter than a flight): no rate to speak of; null in JSON, "-" in the table.
            ns_per_event: if single.events > 0 { 1e9 / single_rate } else { f64::NAN },
            tracer_bytes: single.tracer_bytes,
            cache_bytes: single.cache_bytes,
            checkpoint_bytes: single.checkpoint_bytes,
            cores,
            scaling_efficiency: if single.events > 0 {
                (parallel_events as f64 / wall) / (cores as f64 * single_rate)
            } else {
                f64::NAN
            },
            build: sim_core::cpu::build_level(),
        });
    }
    match Format::resolve(args.format, Format::Table) {
        Format::Json => outln!("{}", serde_json::to_string_pretty(&rows)?),
        Format::Csv => print_csv(&rows)?,
        Format::Table => print_table(&rows)?,
    }
    let short: Vec<String> = rows
        .iter()
        .filter(|r| r.events > 0 && r.seconds < TRUSTED_SECONDS)
        .map(|r| format!("{} n*={} R={} ({:.3} s)", r.rule, r.density, r.radius, r.seconds))
        .collect();
    if !short.is_empty() {
        // Timer resolution, cold caches and the other core's load weigh on a short
        // loop (its scaling can even come out above 100 %).
        tracing::warn!(
            "timed for less than {TRUSTED_SECONDS} s on one core, too short to trust: {}; give more --events",
            short.join(", ")
        );
    }
    Ok(())
}

fn print_csv(rows: &[Row]) -> Result<()> {
    outln!(
        "rule,density,radius,events,simulated_time,seconds,events_per_second,ns_per_event,tracer_bytes,cache_bytes,\
         checkpoint_bytes,cores,scaling_efficiency,build"
    );
    for r in rows {
        outln!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.rule,
            r.density,
            r.radius,
            r.events,
            r.simulated_time,
            r.seconds,
            r.events_per_second,
            crate::output::csv_number(Some(r.ns_per_event)),
            r.tracer_bytes,
            r.cache_bytes,
            r.checkpoint_bytes,
            r.cores,
            crate::output::csv_number(Some(r.scaling_efficiency)),
            r.build
        );
    }
    Ok(())
}

fn print_table(rows: &[Row]) -> Result<()> {
    outln!("built for {}", sim_core::cpu::build_level());
    outln!(
        "{:<12} {:>6} {:>4} {:>9} {:>10} {:>7} {:>10} {:>7} {:>9} {:>9} {:>9} {:>8}",
        "rule",
        "n*",
        "R",
        "events",
        "sim time",
        "s",
        "events/s",
        "ns/ev",
        "tracer B",
        "cache B",
        "ckpt B",
        "scaling"
    );
    for r in rows {
        outln!(
            "{:<12} {:>6} {:>4} {:>9} {:>10.3e} {:>7.2} {:>10.3e} {:>7} {:>9} {:>9} {:>9} {:>8} ({} cores)",
            r.rule,
            r.density,
            r.radius.to_string(),
            r.events,
            r.simulated_time,
            r.seconds,
            r.events_per_second,
            shown(r.ns_per_event, |x| format!("{x:.1}")),
            r.tracer_bytes,
            r.cache_bytes,
            r.checkpoint_bytes,
            shown(r.scaling_efficiency, |x| format!("{:.0}%", 100.0 * x)),
            r.cores
        );
    }
    Ok(())
}
