//! The simulator against exact results and against itself: free circles, short
//! times, the hard-core invariant, and the cell machinery against a brute-force scan.

mod common;

use common::{EventLog, InvariantChecker};
use sim_core::seeds::SplitMix64;
use sim_core::{BruteForce, CellCache, Geometry, Params, Radius, Rule, RunLimit, Tracer, simulate, simulation_seeds};

#[test]
fn without_obstacles_the_msd_is_the_free_circle_exactly() {
    for &r in &[0.3, 1.0, 2.0, 25.0] {
        let params = Params { lags_per_decade: 7, ..Params::new(Rule::WallFollow, 0.0, Radius::Finite(r), 2000.0) };
        let res = simulate(&params, 3, 9).expect("valid parameters");
        for rows in [&res.ea, &res.ta] {
            assert!(!rows.is_empty());
            for row in rows.iter() {
                let want = 2.0 * r * r * (1.0 - (row.t / r).cos());
                // 1e-9 relative; an absolute floor of a few ulps of R^2 where 1 - cos(t/R) ~ 0.
                let tol = 1e-9 * want + 1e-13 * r * r;
                assert!((row.msd - want).abs() <= tol, "R={r} t={}: {} vs {want}", row.t, row.msd);
                assert!(row.count > 0);
            }
        }
        assert_eq!(res.summary.never_collided_fraction, 1.0);
    }
}

#[test]
fn an_eternal_orbit_keeps_its_phase_however_long_it_has_run() {
    // EA positions on an orbit sampled long after it began: at t ~ 1e10 an f64 elapsed
    // time resolves ~2e-6, which put the EA MSD at a lag of 0.01 off by ~1e-4 (1e-3 at
    // R ~ 1e-3, tens of per cent at a lag of 1e14). Radii are powers of two, so that the
    // reference 4 R^2 sin^2(t / 2R) has an exact argument however large t is (the
    // sine's own reduction is exact); same tolerance as the free circle.
    let tiny = 1.0 / 1024.0;
    for &(r, equilibrate, time) in &[(1.0, 1e10, 1000.0), (1.0, 1e12, 1000.0), (tiny, 1e10, 10.0), (0.25, 0.0, 1e14)] {
        let params = Params { equilibrate, ..Params::new(Rule::WallFollow, 0.0, Radius::Finite(r), time) };
        let res = simulate(&params, 2, 5).expect("valid parameters");
        for (name, rows) in [("EA", &res.ea), ("TA", &res.ta)] {
            assert!(!rows.is_empty());
            for row in rows.iter() {
                let half_turn = (row.t / (2.0 * r)).sin();
                let want = 4.0 * r * r * half_turn * half_turn;
                let tol = 1e-9 * want + 1e-13 * r * r;
                assert!(
                    (row.msd - want).abs() <= tol,
                    "{name} R={r} T0={equilibrate:e} t={}: {} vs {want} (relative {:e})",
                    row.t,
                    row.msd,
                    (row.msd - want).abs() / want
                );
            }
        }
    }
}

#[test]
fn every_tracer_starts_at_the_highest_density_allowed() {
    // At n* = 2 the square [0, 16]^2 searched before often held no void (one tracer
    // in ~200 could not start, which failed the whole run); the search now widens.
    let params = Params::new(Rule::WallFollow, sim_core::params::MAX_DENSITY, Radius::Finite(1.0), 1.0);
    let res = simulate(&params, 400, 21).expect("every tracer finds a void point");
    assert!(res.ea.iter().all(|row| row.count == 400));
    let above = Params::new(Rule::WallFollow, sim_core::params::MAX_DENSITY * 1.01, Radius::Finite(1.0), 1.0);
    let refusal = simulate(&above, 1, 1).expect_err("refused").to_string();
    assert!(refusal.contains("density") && refusal.contains("at most 2"), "{refusal}");
}

#[test]
fn at_short_times_the_msd_is_ballistic() {
    // MSD/t^2 - 1 is bounded by the probability of an event (a kink) within the lag
    // plus the curvature term t^2/(12 R^2): both known, so the tolerance is derived.
    for (rule, n, r) in [
        (Rule::WallFollow, 0.3, Radius::Finite(1.0)),
        (Rule::Specular, 0.1, Radius::Infinite),
        (Rule::WallFollow, 0.16, Radius::Finite(0.5)),
    ] {
        let params = Params::new(rule, n, r, 5000.0);
        let res = simulate(&params, 4, 3).expect("valid");
        let rate = res.events as f64 / (4.0 * 5000.0);
        let curvature = r.curvature();
        for row in res.ta.iter().filter(|row| row.t <= 0.05) {
            let dev = (row.msd / (row.t * row.t) - 1.0).abs();
            let bound = 2.0 * rate * row.t + row.t * row.t * curvature * curvature / 12.0 + 1e-12;
            assert!(dev <= bound, "{rule:?} n={n} t={}: MSD/t^2 - 1 = {dev} > {bound}", row.t);
        }
    }
}

#[test]
fn the_swimmer_is_never_inside_an_obstacle() {
    let mut rng = SplitMix64::new(2024);
    let mut total_events = 0u64;
    let mut worst = f64::INFINITY;
    let mut checks = 0u64;
    let mut case = 0u64;
    while total_events < 10_000_000 {
        let rule = if case % 3 == 2 { Rule::Specular } else { Rule::WallFollow };
        let density = 0.02 + 0.6 * rng.next_f64();
        let radius = match case % 4 {
            0 => Radius::Finite(0.05 + 0.5 * rng.next_f64()),
            1 => Radius::Finite(0.5 + 3.0 * rng.next_f64()),
            2 => Radius::Finite(3.0 + 100.0 * rng.next_f64()),
            _ => Radius::Infinite,
        };
        let geometry =
            if case % 5 == 4 { Geometry::Periodic { side: 40.0 + 200.0 * rng.next_f64() } } else { Geometry::Plane };
        let mut params = Params::new(rule, density, radius, 1e7);
        params.geometry = geometry;
        if params.validate().is_err() {
            case += 1;
            continue;
        }
        let seeds = simulation_seeds(77, case);
        let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
        let mut checker = InvariantChecker::new(Tracer::disorder_for(&params, &seeds));
        let mut tracer = Tracer::new(params, seeds, &mut cache).expect("start found");
        tracer.run(&mut cache, RunLimit { until: None, max_events: Some(400_000) }, &mut checker);
        total_events += checker.events.max(1);
        checks += checker.checks;
        worst = worst.min(checker.worst);
        assert!(checker.worst >= -1e-9, "case {case} {params:?}: inside a disc by {}", -checker.worst);
        case += 1;
    }
    println!(
        "invariant: {total_events} events, {checks} checks over {case} cases; worst clearance {worst:e} (>= -1e-9 required)"
    );
}

#[test]
fn the_cell_cache_changes_nothing_event_for_event() {
    let cases = [
        (Rule::WallFollow, 0.3, Radius::Finite(1.0), Geometry::Periodic { side: 30.0 }),
        (Rule::WallFollow, 0.16, Radius::Finite(0.5), Geometry::Periodic { side: 25.0 }),
        (Rule::WallFollow, 0.05, Radius::Finite(2.0), Geometry::Periodic { side: 40.0 }),
        (Rule::Specular, 0.05, Radius::Infinite, Geometry::Periodic { side: 30.0 }),
        (Rule::Specular, 0.2, Radius::Finite(3.0), Geometry::Periodic { side: 35.0 }),
        (Rule::WallFollow, 0.45, Radius::Finite(1.0), Geometry::Plane),
        (Rule::WallFollow, 0.6, Radius::Infinite, Geometry::Plane),
    ];
    for (i, (rule, n, r, g)) in cases.into_iter().enumerate() {
        let mut params = Params::new(rule, n, r, 1e6);
        params.geometry = g;
        for t in 0..3u64 {
            let seeds = simulation_seeds(500 + i as u64, t);
            let limit = RunLimit { until: None, max_events: Some(20_000) };
            let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
            let mut a = Tracer::new(params, seeds, &mut cache).expect("start");
            let mut log_a = EventLog::default();
            a.run(&mut cache, limit, &mut log_a);
            let mut brute = BruteForce::new(Tracer::disorder_for(&params, &seeds), 80.0);
            let mut b = Tracer::new(params, seeds, &mut brute).expect("start");
            let mut log_b = EventLog::default();
            b.run(&mut brute, limit, &mut log_b);
            assert!(!brute.left_window, "case {i}: the tracer left the brute-force window; make it larger");
            assert!(log_a.events.len() > 100 || a.counters().orbiting, "case {i}: too few events to compare");
            assert_eq!(log_a.events.len(), log_b.events.len(), "case {i} tracer {t}");
            for (k, (x, y)) in log_a.events.iter().zip(&log_b.events).enumerate() {
                assert_eq!(x, y, "case {i} tracer {t}: event {k} differs");
            }
            assert_eq!(a, b, "case {i} tracer {t}: final states differ");
        }
    }
}
