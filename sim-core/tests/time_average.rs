//! The TA MSD is built from exact position differences: recompute every pair the
//! sampler is meant to use straight from the recorded trajectory segments and
//! compare sums and counts. Any block averaging, a wrong origin, or a lost pair
//! would show.

use sim_core::math::Time;
use sim_core::observables::{ORIGINS_PER_LAG, burst_spacing, lag_grid};
use sim_core::tracer::Segment;
use sim_core::{CellCache, Observer, Params, Radius, Rule, RunLimit, Tracer, simulation_seeds};

#[derive(Default)]
struct Segments(Vec<Segment>);
impl Observer for Segments {
    fn segment(&mut self, s: &Segment) {
        self.0.push(*s);
    }
}

fn position(segments: &[Segment], t: Time, kappa: f64) -> sim_core::math::Vec2 {
    // The segment containing t: the last one starting at or before it.
    let i = segments.partition_point(|s| s.start_time().le(t)).saturating_sub(1);
    segments[i].position_at(t, kappa)
}

#[test]
fn every_ta_pair_is_an_exact_difference_of_trajectory_positions() {
    for (rule, n, r, eq) in [
        (Rule::WallFollow, 0.3, Radius::Finite(1.0), 0.0),
        (Rule::Specular, 0.05, Radius::Infinite, 37.5),
        (Rule::WallFollow, 0.1, Radius::Finite(2.0), 0.0),
    ] {
        let params = Params { equilibrate: eq, ..Params::new(rule, n, r, 3e4) };
        let seeds = simulation_seeds(3, 1);
        let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
        let mut segs = Segments::default();
        let mut tracer = Tracer::new(params, seeds, &mut cache).expect("start");
        segs.0.push(*tracer.segment());
        tracer.run(&mut cache, RunLimit::default(), &mut segs);
        assert!(!tracer.counters().orbiting, "pick a tracer that keeps colliding");
        let kappa = r.curvature();
        let origin = Time::from_f64(eq);
        let end = origin.add_f64(params.time);
        let b = burst_spacing(&params);
        let taus = lag_grid(params.lags_per_decade, params.time);
        for (k, &tau) in taus.iter().enumerate() {
            let (mut count, mut sum) = (0u64, 0.0);
            if tau < ORIGINS_PER_LAG as f64 * b {
                for j in 0u64.. {
                    let o = origin.plus(Time::product(j as f64, b));
                    let e = o.add_f64(tau);
                    if !e.le(end) {
                        break;
                    }
                    sum += (position(&segs.0, e, kappa) - position(&segs.0, o, kappa)).norm2();
                    count += 1;
                }
            } else {
                let spacing = tau / ORIGINS_PER_LAG as f64;
                for j in ORIGINS_PER_LAG.. {
                    let e = origin.plus(Time::product(j as f64, spacing));
                    if !e.le(end) {
                        break;
                    }
                    let o = origin.plus(Time::product((j - ORIGINS_PER_LAG) as f64, spacing));
                    sum += (position(&segs.0, e, kappa) - position(&segs.0, o, kappa)).norm2();
                    count += 1;
                }
            }
            let got = tracer.sampler().ta.totals(k);
            assert_eq!(got.count, count, "{rule:?} lag {tau}: pair count");
            assert!(
                (got.sum_r2 - sum).abs() <= 1e-10 * sum.abs() + 1e-300,
                "{rule:?} lag {tau}: sum r^2 {} vs {sum}",
                got.sum_r2
            );
        }
    }
}
