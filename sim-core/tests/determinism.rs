//! Same seed, same bits: whatever the thread count, and across checkpoints taken at
//! any point of a run (mid-flight and mid-slide), through a JSON round trip.

use sim_core::seeds::SplitMix64;
use sim_core::tracer::Segment;
use sim_core::{
    CellCache, Geometry, NoObserver, Params, Radius, Rule, RunLimit, RunStatus, Tracer, simulate, simulation_seeds,
};

fn bits(res: &sim_core::EnsembleResult) -> Vec<u64> {
    res.ea
        .iter()
        .chain(res.ta.iter())
        .flat_map(|r| {
            [
                r.t.to_bits(),
                r.count,
                r.msd.to_bits(),
                r.msd_err.map_or(0, f64::to_bits),
                r.alpha2.map_or(0, f64::to_bits),
            ]
        })
        .collect()
}

#[test]
fn same_seed_same_bits_on_1_2_and_4_threads() {
    let params = Params::new(Rule::WallFollow, 0.3, Radius::Finite(1.0), 3000.0);
    let runs: Vec<Vec<u64>> = [1, 2, 4]
        .iter()
        .map(|&n| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build().expect("thread pool");
            let res = pool.install(|| simulate(&params, 9, 42)).expect("valid");
            bits(&res)
        })
        .collect();
    assert_eq!(runs[0], runs[1]);
    assert_eq!(runs[0], runs[2]);
    let other = simulate(&params, 9, 43).expect("valid");
    assert_ne!(runs[0], bits(&other), "a different seed must give different numbers");
}

/// Runs a tracer to the end, checkpointing (serialise to JSON, drop everything,
/// deserialise, new cache) at random times and event counts.
fn run_with_checkpoints(params: &Params, index: u64, rng: &mut SplitMix64) -> (Tracer, u32, u32) {
    let seeds = simulation_seeds(7, index);
    let mut cache = CellCache::new(Tracer::disorder_for(params, &seeds));
    let mut tracer = Tracer::new(*params, seeds, &mut cache).expect("start");
    let (mut checkpoints, mut mid_slide) = (0, 0);
    loop {
        let limit = if rng.next_f64() < 0.5 {
            RunLimit { until: Some(tracer.time() + rng.next_f64() * 0.05 * tracer.total_time()), max_events: None }
        } else {
            RunLimit { until: None, max_events: Some((rng.next_f64() * 300.0) as u64) }
        };
        if tracer.run(&mut cache, limit, &mut NoObserver) == RunStatus::Finished {
            return (tracer, checkpoints, mid_slide);
        }
        checkpoints += 1;
        if matches!(tracer.segment(), Segment::Slide { .. }) {
            mid_slide += 1;
        }
        let json = serde_json::to_string(&tracer).expect("serialise");
        tracer = serde_json::from_str(&json).expect("deserialise");
        cache = CellCache::new(Tracer::disorder_for(params, tracer.seeds()));
    }
}

#[test]
fn resuming_from_checkpoints_equals_the_uninterrupted_run_bit_for_bit() {
    let mut rng = SplitMix64::new(5);
    let configs = [
        Params::new(Rule::WallFollow, 0.3, Radius::Finite(1.0), 2e4),
        Params::new(Rule::WallFollow, 0.05, Radius::Finite(2.0), 2e4),
        Params::new(Rule::Specular, 0.01, Radius::Infinite, 5e4),
        Params { equilibrate: 500.0, ..Params::new(Rule::WallFollow, 0.16, Radius::Finite(0.5), 2e4) },
        Params {
            geometry: Geometry::Periodic { side: 30.0 },
            ..Params::new(Rule::WallFollow, 0.2, Radius::Finite(1.5), 2e4)
        },
    ];
    let mut total_mid_slide = 0;
    for (i, params) in configs.iter().enumerate() {
        for t in 0..3u64 {
            let seeds = simulation_seeds(7, i as u64 * 10 + t);
            let mut cache = CellCache::new(Tracer::disorder_for(params, &seeds));
            let mut straight = Tracer::new(*params, seeds, &mut cache).expect("start");
            assert_eq!(straight.run(&mut cache, RunLimit::default(), &mut NoObserver), RunStatus::Finished);
            let (resumed, checkpoints, mid_slide) = run_with_checkpoints(params, i as u64 * 10 + t, &mut rng);
            total_mid_slide += mid_slide;
            assert!(checkpoints > 3 || straight.counters().orbiting, "config {i}: only {checkpoints} checkpoints");
            if straight != resumed {
                let a = serde_json::to_string(&straight).unwrap_or_default();
                let b = serde_json::to_string(&resumed).unwrap_or_default();
                let k = a.bytes().zip(b.bytes()).position(|(x, y)| x != y).unwrap_or(0);
                let lo = k.saturating_sub(300);
                panic!(
                    "config {i} tracer {t}: resumed run differs at byte {k}:\n{}\n{}",
                    &a[lo..(k + 100).min(a.len())],
                    &b[lo..(k + 100).min(b.len())]
                );
            }
            let a = serde_json::to_string(&straight.sampler().ta).expect("json");
            let b = serde_json::to_string(&resumed.sampler().ta).expect("json");
            assert_eq!(a, b);
        }
    }
    assert!(total_mid_slide > 10, "only {total_mid_slide} checkpoints were taken mid-slide");
}

/// A pause asked for at a time already past (a caller's `time() + step` rounded
/// below the double-double clock, or a plain earlier time) returns at once and
/// changes nothing: the clock never runs backwards and the run ends as if never asked.
#[test]
fn a_pause_at_a_time_already_past_changes_nothing() {
    let params = Params::new(Rule::WallFollow, 0.3, Radius::Finite(1.0), 2e4);
    let seeds = simulation_seeds(7, 3);
    let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
    let mut straight = Tracer::new(params, seeds, &mut cache).expect("start");
    let mut paused = straight.clone();
    straight.run(&mut cache, RunLimit::default(), &mut NoObserver);
    let mut rng = SplitMix64::new(17);
    let mut asked = 0;
    loop {
        let step = RunLimit { until: None, max_events: Some((rng.next_f64() * 50.0) as u64) };
        if paused.run(&mut cache, step, &mut NoObserver) == RunStatus::Finished {
            break;
        }
        let before = paused.clone();
        for until in [paused.time() - 1e-9 * paused.time(), paused.time() - 1.0, -1.0] {
            let status = paused.run(&mut cache, RunLimit { until: Some(until), max_events: None }, &mut NoObserver);
            assert_eq!(status, RunStatus::Paused, "until {until} at {}", before.time());
            assert_eq!(paused, before, "a pause at {until}, before the clock's {}, changed the state", before.time());
            asked += 1;
        }
        // At the clock's own f64, rounded either side of the pair: a pause there, after
        // an event due in the rounding if there is one, and never a step back.
        let status = paused.run(&mut cache, RunLimit { until: Some(paused.time()), max_events: None }, &mut NoObserver);
        assert_eq!(status, RunStatus::Paused);
        let (clock_before, clock_after) = (before.clock(), paused.clock());
        assert!(clock_before.le(clock_after), "the clock ran back from {clock_before:?} to {clock_after:?}");
        assert!(clock_after.to_f64() == before.time(), "{clock_after:?} from {}", before.time());
    }
    assert!(asked > 100, "{asked}");
    assert_eq!(paused, straight);
}
