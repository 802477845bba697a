//! `meander bench`: events per second on one core with MSD sampling on, at the
//! configurations BENCHMARKS.md reports, plus memory per tracer and the scaling
//! over cores. A measurement, not a test: it asserts nothing.

use anyhow::Result;
use clap::Args;
use serde::Serialize;
use sim_core::{CellCache, NoObserver, Params, Radius, Rule, RunLimit, Tracer, simulation_seeds};
use std::time::Instant;

#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// Simulated time per configuration and tracer.
    #[arg(long, default_value_t = 2e5)]
    pub time: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Row {
    rule: &'static str,
    density: f64,
    radius: String,
    events: u64,
    seconds: f64,
    events_per_second: f64,
    ns_per_event: f64,
    tracer_bytes: usize,
    cache_bytes: usize,
    cores: usize,
    scaling_efficiency: f64,
}

fn one(params: &Params, index: u64) -> (u64, f64, usize, usize) {
    let seeds = simulation_seeds(12345, index);
    let mut cache = CellCache::new(Tracer::disorder_for(params, &seeds));
    let started = Instant::now();
    let Ok(mut tracer) = Tracer::new(*params, seeds, &mut cache) else {
        return (0, 0.0, 0, 0);
    };
    tracer.run(&mut cache, RunLimit::default(), &mut NoObserver);
    (
        tracer.counters().events,
        started.elapsed().as_secs_f64(),
        tracer.memory_bytes(),
        cache.memory_bytes(),
    )
}

pub fn run(args: BenchArgs) -> Result<()> {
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
        params.validate()?;
        let (events, seconds, tracer_bytes, cache_bytes) = one(&params, 0);
        // The same work on every core at once: per-core rate relative to one core.
        let started = Instant::now();
        let parallel: Vec<(u64, f64, usize, usize)> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..cores as u64)
                .map(|i| {
                    let p = params;
                    s.spawn(move || one(&p, i))
                })
                .collect();
            handles.into_iter().filter_map(|h| h.join().ok()).collect()
        });
        let wall = started.elapsed().as_secs_f64();
        let par_events: u64 = parallel.iter().map(|r| r.0).sum();
        let efficiency = (par_events as f64 / wall) / (cores as f64 * events as f64 / seconds);
        rows.push(Row {
            rule: rule.name(),
            density,
            radius: radius.to_string(),
            events,
            seconds,
            events_per_second: events as f64 / seconds,
            ns_per_event: 1e9 * seconds / events.max(1) as f64,
            tracer_bytes,
            cache_bytes,
            cores,
            scaling_efficiency: efficiency,
        });
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!(
            "{:<12} {:>7} {:>5} {:>12} {:>8} {:>12} {:>8} {:>10} {:>10} {:>12}",
            "rule", "n*", "R", "events", "s", "events/s", "ns/ev", "tracer B", "cache B", "scaling"
        );
        for r in &rows {
            println!(
                "{:<12} {:>7} {:>5} {:>12} {:>8.2} {:>12.3e} {:>8.1} {:>10} {:>10} {:>9.0}% ({} cores)",
                r.rule,
                r.density,
                r.radius,
                r.events,
                r.seconds,
                r.events_per_second,
                r.ns_per_event,
                r.tracer_bytes,
                r.cache_bytes,
                100.0 * r.scaling_efficiency,
                r.cores
            );
        }
    }
    Ok(())
}
