//! The three states of the paper at known points of the phase diagram, judged by the
//! growth exponent of the TA MSD over the last decade, per tracer, with the error
//! from the spread across tracers.

use sim_core::{EnsembleResult, Params, Radius, Rule, simulate};

/// The growth exponent log10(MSD(t)/MSD(t/10)) of the tracer-averaged TA MSD over
/// the decade ending `decades_before_end` decades before T, with its jackknife error
/// over tracers (the log of a ratio of means: averaging per-tracer logs would be
/// biased low by their spread).
fn decade_exponent(params: &Params, tracers: u64, seed: u64, decades_before_end: usize) -> (f64, f64, f64) {
    decade_exponent_of(&simulate(params, tracers, seed).expect("valid"), params, decades_before_end)
}

fn decade_exponent_of(res: &EnsembleResult, params: &Params, decades_before_end: usize) -> (f64, f64, f64) {
    let k_end = res.ta.len() - 1 - decades_before_end * params.lags_per_decade as usize;
    let k_start = k_end - params.lags_per_decade as usize;
    let pairs: Vec<(f64, f64)> = res
        .tracers
        .iter()
        .map(|t| {
            let m = t.ta.msd();
            (m[k_start], m[k_end])
        })
        .collect();
    let gamma_without = |skip: Option<usize>| {
        let (mut a, mut b) = (0.0, 0.0);
        for (i, (x, y)) in pairs.iter().enumerate() {
            if Some(i) != skip {
                a += x;
                b += y;
            }
        }
        (b / a).log10()
    };
    let n = pairs.len() as f64;
    let full = gamma_without(None);
    let leave_one_out: Vec<f64> = (0..pairs.len()).map(|i| gamma_without(Some(i))).collect();
    let mean = leave_one_out.iter().sum::<f64>() / n;
    let err = ((n - 1.0) / n * leave_one_out.iter().map(|g| (g - mean) * (g - mean)).sum::<f64>()).sqrt();
    (full, err, res.summary.never_collided_fraction)
}

#[test]
fn dense_discs_localise_every_tracer() {
    // R = 1, n* = 0.45 > n*_c: every tracer is trapped, its MSD saturates. The largest
    // finite clusters take long to explore: T = 1e6.
    let params = Params::new(Rule::WallFollow, 0.45, Radius::Finite(1.0), 1e6);
    let res = simulate(&params, 16, 1).expect("valid");
    // The ensemble saturates: the same test as the orbiting phase's, over the decade
    // ending at T/10 (at lag T a tracer has a single pair, too noisy alone).
    let (gamma, err, _) = decade_exponent_of(&res, &params, 1);
    println!("n*=0.45 R=1: gamma = {gamma:.4} +- {err:.4}");
    assert!(gamma < 0.05 + 3.0 * err, "gamma = {gamma} +- {err}");
    // And each tracer grows far slower than any unbounded motion: diffusion gives 1
    // and the slowest, a walk on a critical percolating cluster, t^(2/d_w) = t^0.7
    // (d_w ~ 2.87). A trapped tracer's TA MSD over ~10 windows at T/10 fluctuates by
    // ~0.1-0.2 in this exponent (-0.19 to +0.13 across these 16), so 0.5 is the bound.
    let k_end = res.ta.len() - 1 - params.lags_per_decade as usize;
    for (i, t) in res.tracers.iter().enumerate() {
        let m = t.ta.msd();
        let growth = (m[k_end] / m[k_end - 10]).log10();
        assert!(growth < 0.5, "tracer {i} is not localised: MSD grows as t^{growth:.3} over the last decade");
    }
}

#[test]
fn sparse_discs_at_r2_orbit() {
    // R = 2, n* = 0.02 < n*_m = 0.0399: orbiting, the MSD saturates.
    let (gamma, err, never) = decade_exponent(&Params::new(Rule::WallFollow, 0.02, Radius::Finite(2.0), 1e5), 16, 2, 1);
    assert!(gamma < 0.05 + 3.0 * err, "gamma = {gamma} +- {err}");
    assert!(never > 0.0, "some tracers never collide at this density");
}

#[test]
fn between_the_transitions_the_msd_grows_linearly() {
    // The decade ending at T/10: each tracer averages over ~100 windows there, so the
    // exponent is measured to a few per cent.
    for (n, r, t) in [(0.1, 2.0, 1e6), (0.3, 1.0, 1e6)] {
        let (gamma, err, _) = decade_exponent(&Params::new(Rule::WallFollow, n, Radius::Finite(r), t), 24, 3, 1);
        println!("n*={n} R={r}: gamma = {gamma:.4} +- {err:.4}");
        assert!((gamma - 1.0).abs() < 3.0 * err, "n*={n} R={r}: gamma = {gamma} +- {err}");
        assert!(err < 0.05, "n*={n} R={r}: too noisy to tell ({err})");
    }
}
