//! The check of a resumed tracer (`Tracer::validate`) refuses no state that a run
//! produces: every pause of many runs of random parameters, mid-flight and
//! mid-slide, at the end, on an eternal orbit, passes, before and after a JSON round
//! trip. (What it refuses: `schemas/tests/damaged_checkpoints.rs`.)

use sim_core::seeds::SplitMix64;
use sim_core::tracer::Segment;
use sim_core::{CellCache, Geometry, NoObserver, Params, Radius, Rule, RunLimit, RunStatus, Tracer, simulation_seeds};

#[test]
fn every_state_of_a_run_passes_the_resume_check() {
    let mut rng = SplitMix64::new(31);
    let (mut checked, mut mid_slide, mut orbiting, mut events) = (0u64, 0u64, 0u64, 0u64);
    for case in 0..120u64 {
        let rule = if case % 3 == 2 { Rule::Specular } else { Rule::WallFollow };
        let density = if case % 7 == 6 { 0.01 * rng.next_f64() } else { 0.02 + 0.7 * rng.next_f64() };
        let radius = match case % 4 {
            0 => Radius::Finite(0.05 + 0.5 * rng.next_f64()),
            1 => Radius::Finite(0.5 + 3.0 * rng.next_f64()),
            2 => Radius::Finite(3.0 + 100.0 * rng.next_f64()),
            _ => Radius::Infinite,
        };
        let mut params = Params::new(rule, density, radius, 2e3 + 2e4 * rng.next_f64());
        if case % 5 == 4 {
            params.geometry = Geometry::Periodic { side: 40.0 + 200.0 * rng.next_f64() };
        }
        if case % 6 == 5 {
            params.equilibrate = 300.0 * rng.next_f64();
        }
        params.lags_per_decade = [10, 3, 17][case as usize % 3];
        // A long run, whose bursts are further apart than T/1024 (the last sample
        // may then come well before the end), checked over its last stretch only.
        let long = case % 8 == 7;
        if long {
            (params.time, params.density) = (3e5 + 2e5 * rng.next_f64(), 0.5 + 0.2 * rng.next_f64());
        }
        if params.validate().is_err() {
            continue;
        }
        let seeds = simulation_seeds(99, case);
        let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
        let mut lookup = CellCache::new(Tracer::disorder_for(&params, &seeds));
        let mut tracer = Tracer::new(params, seeds, &mut cache).expect("a start");
        if long {
            let until = Some(params.equilibrate + params.time - 600.0 * rng.next_f64());
            tracer.run(&mut cache, RunLimit { until, max_events: None }, &mut NoObserver);
        }
        loop {
            let what = format!("case {case} {params:?} at t = {} ({} events)", tracer.time(), tracer.counters().events);
            let json = serde_json::to_string(&tracer).expect("serialises");
            let back: Tracer = serde_json::from_str(&json).expect("parses");
            for t in [&tracer, &back] {
                t.validate(&mut lookup).unwrap_or_else(|e| panic!("{what}: refused: {e}"));
            }
            checked += 1;
            mid_slide += u64::from(matches!(tracer.segment(), Segment::Slide { .. }));
            if tracer.is_finished() {
                orbiting += u64::from(tracer.counters().orbiting);
                break;
            }
            let limit = if rng.next_f64() < 0.3 {
                RunLimit { until: Some(tracer.time() + rng.next_f64() * 0.02 * tracer.total_time()), max_events: None }
            } else {
                RunLimit { until: None, max_events: Some((rng.next_f64() * 40.0) as u64) }
            };
            if tracer.run(&mut cache, limit, &mut NoObserver) == RunStatus::Finished {
                tracer.validate(&mut lookup).unwrap_or_else(|e| panic!("{what}, finished: refused: {e}"));
            }
        }
        events += tracer.counters().events;
    }
    println!("{checked} states of {events} events checked: {mid_slide} mid-slide, {orbiting} runs ended on an orbit");
    assert!(checked > 12_000 && mid_slide > 5_000 && orbiting > 3, "{checked} {mid_slide} {orbiting}");
}

/// Far from the origin (positions are not wrapped): a nearly ballistic run of
/// T = 1e10 ends ~1e10 away, where one ulp of a coordinate is ~2e-6, and its states
/// late in the run pass too (an absolute 1e-6 allowance inside a disc refused 34 of
/// 60,000 such checks; 1e-6 plus 4e-15 of the position's size refuses none).
#[test]
fn states_far_from_the_origin_pass_the_resume_check() {
    let mut rng = SplitMix64::new(11);
    let mut params = Params::new(Rule::WallFollow, 3e-4, Radius::Infinite, 1e10);
    params.equilibrate = 1e9;
    let seeds = simulation_seeds(13, 2);
    let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
    let mut lookup = CellCache::new(Tracer::disorder_for(&params, &seeds));
    let mut tracer = Tracer::new(params, seeds, &mut cache).expect("a start");
    let end = params.equilibrate + params.time;
    tracer.run(&mut cache, RunLimit { until: Some(end - 1e8), max_events: None }, &mut NoObserver);
    let far = tracer.position().x.abs().max(tracer.position().y.abs());
    let mut checked = 0;
    while !tracer.is_finished() && checked < 20_000 {
        let limit = if rng.next_f64() < 0.3 {
            RunLimit { until: Some(tracer.time() + rng.next_f64() * 100.0), max_events: None }
        } else {
            RunLimit { until: None, max_events: Some((rng.next_f64() * 5.0) as u64) }
        };
        tracer.run(&mut cache, limit, &mut NoObserver);
        let back: Tracer = serde_json::from_str(&serde_json::to_string(&tracer).expect("serialises")).expect("parses");
        for t in [&tracer, &back] {
            t.validate(&mut lookup).unwrap_or_else(|e| panic!("t = {}, at {:?}: refused: {e}", t.time(), t.position()));
        }
        checked += 1;
    }
    println!("{checked} states checked from {far:.3e} away");
    assert!(far > 8.6e9 && checked == 20_000, "{far} {checked}");
}

/// Very dilute specular runs (flights of ~1e5 to ~1e7): each reflection's hit point,
/// where the next flight starts, lies on its disc to the roundoff of the flight's
/// length, and every state passes the resume check. The discriminant's cancellation
/// (a^2 against |q|^2 - 1) put hit points up to 3e-2 inside their discs at n* = 1e-7,
/// and the check refused 2-30 % of the states at n* <= 1e-5.
#[test]
fn dilute_specular_flights_hit_their_discs_on_the_boundary() {
    let mut worst_ratio: f64 = 0.0;
    for (k, density) in [1e-5, 1e-6, 1e-7].into_iter().enumerate() {
        let params = Params::new(Rule::Specular, density, Radius::Infinite, 1e15);
        let seeds = simulation_seeds(1, k as u64);
        let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
        let mut lookup = CellCache::new(Tracer::disorder_for(&params, &seeds));
        let mut tracer = Tracer::new(params, seeds, &mut cache).expect("a start");
        let mut previous = tracer.position();
        let mut reflections = 0;
        while reflections < 2000 {
            tracer.run(&mut cache, RunLimit { until: None, max_events: Some(1) }, &mut NoObserver);
            tracer.validate(&mut lookup).unwrap_or_else(|e| panic!("n* = {density}, t = {}: {e}", tracer.time()));
            let Segment::Free { start, .. } = *tracer.segment() else { continue };
            if start == previous {
                continue;
            }
            let flight = (start - previous).norm();
            let depth = -sim_core::tracer::clearance(&mut lookup, start);
            // The hit point's roundoff: a few ulps of the flight (its start's own
            // rounding and the root's), and of the position.
            let scale = f64::EPSILON * flight.max(start.norm());
            worst_ratio = worst_ratio.max(depth / scale);
            assert!(
                depth <= 16.0 * scale,
                "n* = {density}: a hit {depth:.2e} inside its disc after a flight of {flight:.3e}"
            );
            previous = start;
            reflections += 1;
        }
    }
    println!("worst hit depth: {worst_ratio:.2} x EPSILON x the flight");
}
