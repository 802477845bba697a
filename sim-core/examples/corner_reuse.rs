//! An experiment, not the simulator: how many corner scans would a corner store
//! shared by the tracers of one task save?
//!
//! A farm task runs `--tracers` tracers in one disorder, started as the worker
//! starts them. Each runs in its own cell cache, as in the worker, and every corner
//! scan (a corner-list miss) is recorded by disc. Printed: the scans, the distinct
//! discs scanned per tracer (what an unbounded store of its own would scan) and
//! across the task (what an unbounded store shared by the task would scan), so the
//! worth of either store is an upper bound measured on the real dynamics.
//!
//! ```sh
//! cargo run --release -p sim-core --example corner_reuse -- \
//!     [--density 0.3] [--radius 1] [--time 1e7] [--tracers 4] [--task-seed 1]
//! ```
use sim_core::disorder::{Aabb, Corner, MemoHandle, SlideMemo};
use sim_core::math::Vec2;
use sim_core::seeds::{derive, stream};
use sim_core::{CellCache, NoObserver, Obstacle, ObstacleId, ObstacleSource, Params, Radius, Rule, RunLimit, Seeds};
use sim_core::{Disorder, Tracer};
use std::collections::HashSet;
use std::process::ExitCode;

/// A cell cache that records the disc of every corner scan it makes. Region visits
/// take the trait's default path through `visit`, which visits the same cells, so
/// the scans are the cache's own.
struct Recording {
    cache: CellCache,
    scanned: Vec<ObstacleId>,
}

impl ObstacleSource for Recording {
    fn disorder(&self) -> &Disorder {
        self.cache.disorder()
    }
    fn visit(&mut self, region: Aabb, already_seen: Option<Aabb>, visit: impl FnMut(&Obstacle)) {
        self.cache.visit(region, already_seen, visit)
    }
    fn visit_cells_where(
        &mut self,
        cells: (i64, i64, i64, i64),
        keep: impl Fn(Vec2) -> bool,
        visit: impl FnMut(&Obstacle),
    ) {
        self.cache.visit_cells_where(cells, keep, visit)
    }
    fn corners(&mut self, disc: &Obstacle) -> &[Corner] {
        let before = self.cache.corner_scans;
        let _ = self.cache.corners(disc);
        if self.cache.corner_scans != before {
            self.scanned.push(disc.id);
        }
        self.cache.corners(disc)
    }
    fn slide_memo(&mut self, disc: &Obstacle, k: u32, next: ObstacleId, from: Vec2) -> Option<(MemoHandle, SlideMemo)> {
        self.cache.slide_memo(disc, k, next, from)
    }
    fn set_slide_memo(&mut self, at: MemoHandle, memo: SlideMemo) {
        self.cache.set_slide_memo(at, memo)
    }
    fn caged(&self) -> bool {
        self.cache.caged()
    }
}

fn arg(args: &[String], name: &str, default: f64) -> Result<f64, String> {
    match args.iter().position(|a| a == name) {
        None => Ok(default),
        Some(i) => args
            .get(i + 1)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| format!("{name} needs a number, as in `{name} {default}`")),
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    const FLAGS: [&str; 5] = ["--density", "--radius", "--time", "--tracers", "--task-seed"];
    if let Some(unknown) = args.iter().step_by(2).find(|a| !FLAGS.contains(&a.as_str())) {
        eprintln!("corner_reuse: unknown argument {unknown}; the flags are {}", FLAGS.join(", "));
        return ExitCode::from(2);
    }
    let parsed = (|| {
        Ok::<_, String>((
            arg(&args, "--density", 0.3)?,
            arg(&args, "--radius", 1.0)?,
            arg(&args, "--time", 1e7)?,
            arg(&args, "--tracers", 4.0)? as u64,
            arg(&args, "--task-seed", 1.0)? as u64,
        ))
    })();
    let (density, radius, time, tracers, task_seed) = match parsed {
        Ok(v) => v,
        Err(e) => {
            eprintln!("corner_reuse: {e}");
            return ExitCode::from(2);
        }
    };
    let params = Params::new(Rule::WallFollow, density, Radius::Finite(radius), time);
    let mut task: HashSet<ObstacleId> = HashSet::new();
    let (mut scans, mut events, mut own_total) = (0u64, 0u64, 0u64);
    for j in 0..tracers {
        // As the farm seeds a task's tracers (`schemas::task_tracer_seeds`).
        let seeds = Seeds { disorder: task_seed, start: derive(task_seed, stream::START, j) };
        let mut source =
            Recording { cache: CellCache::new(Tracer::disorder_for(&params, &seeds)), scanned: Vec::new() };
        let mut tracer = match Tracer::new(params, seeds, &mut source) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("corner_reuse: cannot start tracer {j}: {e}");
                return ExitCode::FAILURE;
            }
        };
        tracer.run(&mut source, RunLimit::default(), &mut NoObserver);
        let own: HashSet<ObstacleId> = source.scanned.iter().copied().collect();
        scans += source.scanned.len() as u64;
        events += tracer.counters().events;
        own_total += own.len() as u64;
        println!(
            "tracer {j}: {} events, {} scans, {} distinct discs, {} cells generated",
            tracer.counters().events,
            source.scanned.len(),
            own.len(),
            source.cache.misses
        );
        task.extend(own);
    }
    println!(
        "task: {events} events, {scans} scans ({:.3} per event); an unbounded store per tracer scans {own_total} ({:.1} %), shared by the task {} ({:.1} %)",
        scans as f64 / events as f64,
        100.0 * own_total as f64 / scans as f64,
        task.len(),
        100.0 * task.len() as f64 / scans as f64,
    );
    ExitCode::SUCCESS
}
