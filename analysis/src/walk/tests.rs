//! Tests on synthetic task curves whose mean is an exact power law, with task-to-task
//! amplitudes and noise correlated along each curve (as a task's MSD is): d_w must
//! come back within its jackknife error, and that error must match the spread of d_w
//! over many seeded repetitions.

use super::*;
use crate::stats::gaussian;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

fn lags(t_max: f64) -> Vec<f64> {
    let n = (10.0 * (t_max / 0.01).log10()).round() as i32;
    (0..=n).map(|i| 0.01 * 10f64.powf(f64::from(i) / 10.0)).collect()
}

fn normal(rng: &mut Pcg64) -> f64 {
    gaussian(1.0 - rng.random::<f64>(), rng.random::<f64>())
}

/// `m` tasks, each `a_i t^(2/d_w) (1 + e_i(t))`: `a_i` uniform in [0.5, 1.5] (mean 1),
/// `e_i` an AR(1) sequence along the lags (correlation 0.9 between neighbours,
/// standard deviation `noise`), so the mean over tasks is `t^(2/d_w)` exactly.
fn tasks(m: usize, d_w: f64, t_max: f64, noise: f64, rng: &mut Pcg64) -> Vec<Vec<MsdPoint>> {
    let rho: f64 = 0.9;
    (0..m)
        .map(|_| {
            let a = 0.5 + rng.random::<f64>();
            let mut e = noise * normal(rng);
            lags(t_max)
                .into_iter()
                .map(|t| {
                    e = rho * e + (1.0 - rho * rho).sqrt() * noise * normal(rng);
                    MsdPoint { t, msd: a * t.powf(2.0 / d_w) * (1.0 + e).max(0.01), msd_err: 0.0 }
                })
                .collect()
        })
        .collect()
}

fn refs(c: &[Vec<MsdPoint>]) -> Vec<&[MsdPoint]> {
    c.iter().map(|v| v.as_slice()).collect()
}

#[test]
fn a_power_law_msd_gives_back_its_walk_dimension_and_a_right_error() {
    let mut rng = Pcg64::seed_from_u64(21);
    let opts = WalkOptions::default();
    let truth = 4.9;
    let reps = 300;
    let mut est = Vec::new();
    for _ in 0..reps {
        let c = tasks(40, truth, 1e6, 0.1, &mut rng);
        let w = walk_dimension(&refs(&c), &opts).unwrap();
        assert_eq!(w.tasks, 40);
        assert!((w.t_window.0 - 100.0).abs() < 1e-6 && (w.t_window.1 - 1e4).abs() < 1e-2, "{w:?}");
        assert_eq!(w.lags, 21);
        assert!((w.gamma * w.d_w - 2.0).abs() < 0.05, "{w:?}");
        est.push((w.d_w, w.err, w.drift.diff, w.drift.diff_err));
    }
    let m = reps as f64;
    let pulls: Vec<f64> = est.iter().map(|e| (e.0 - truth) / e.1).collect();
    let mean = pulls.iter().sum::<f64>() / m;
    let rms = (pulls.iter().map(|p| p * p).sum::<f64>() / m).sqrt();
    // Unit-normal pulls: mean within 4/sqrt(m), RMS within 4/sqrt(2m) of 1 (the
    // jackknife of a ratio is slightly biased at m = 40: 0.05 more is allowed).
    assert!(mean.abs() < 4.0 / m.sqrt(), "mean pull {mean}");
    assert!((rms - 1.0).abs() < 4.0 / (2.0 * m).sqrt() + 0.05, "rms pull {rms}");
    let vals: Vec<f64> = est.iter().map(|e| e.0).collect();
    let vm = vals.iter().sum::<f64>() / m;
    let sd = (vals.iter().map(|v| (v - vm).powi(2)).sum::<f64>() / (m - 1.0)).sqrt();
    let reported = est.iter().map(|e| e.1).sum::<f64>() / m;
    assert!((reported / sd - 1.0).abs() < 0.15, "mean jackknife error {reported} vs spread {sd}");
    // A power law has no drift: the halves agree within their errors.
    let drift_pulls: Vec<f64> = est.iter().map(|e| e.2 / e.3).collect();
    let drift_rms = (drift_pulls.iter().map(|p| p * p).sum::<f64>() / m).sqrt();
    assert!((drift_rms - 1.0).abs() < 4.0 / (2.0 * m).sqrt() + 0.05, "drift rms pull {drift_rms}");
}

#[test]
fn errors_shrink_as_one_over_the_root_of_the_tasks() {
    // The same family at 4x the tasks: the error halves (the scaling the paper-scale
    // cost estimate assumes), averaged over 40 repetitions to a few per cent.
    let mut rng = Pcg64::seed_from_u64(22);
    let mean_err = |m: usize, rng: &mut Pcg64| {
        (0..40)
            .map(|_| walk_dimension(&refs(&tasks(m, 4.9, 1e6, 0.1, rng)), &WalkOptions::default()).unwrap().err)
            .sum::<f64>()
            / 40.0
    };
    let (e1, e4) = (mean_err(30, &mut rng), mean_err(120, &mut rng));
    assert!((e1 / e4 - 2.0).abs() < 0.25, "{e1} / {e4}");
}

#[test]
fn a_drifting_exponent_shows_in_the_drift_check() {
    // MSD = t^0.3 + t^0.6 / 100: the local exponent rises across the window.
    let c: Vec<Vec<MsdPoint>> = (0..20)
        .map(|i| {
            let a = 1.0 + 0.01 * i as f64;
            lags(1e7)
                .into_iter()
                .map(|t| MsdPoint { t, msd: a * (t.powf(0.3) + t.powf(0.6) / 100.0), msd_err: 0.0 })
                .collect()
        })
        .collect();
    let w = walk_dimension(&refs(&c), &WalkOptions::default()).unwrap();
    // Exactly: the halves' slopes are 0.319 and 0.348 (tasks differ only in amplitude,
    // so the jackknife error is 0 to rounding).
    assert!((w.drift.gamma_early - 0.3186).abs() < 1e-3 && (w.drift.gamma_late - 0.3484).abs() < 1e-3, "{w:?}");
    assert!(w.drift.diff > 0.02 && w.drift.diff > 1e6 * w.drift.diff_err, "{w:?}");
    // The window of T = 1e7: [100, 1e5].
    assert!((w.t_window.0 - 100.0).abs() < 1e-6 && (w.t_window.1 - 1e5).abs() < 1.0);
    // T = 1e9: 3 decades at most, ending at T/100: [1e4, 1e7].
    let long: Vec<Vec<MsdPoint>> = (0..8)
        .map(|i| {
            lags(1e9).into_iter().map(|t| MsdPoint { t, msd: (1.0 + i as f64) * t.sqrt(), msd_err: 0.0 }).collect()
        })
        .collect();
    let w = walk_dimension(&refs(&long), &WalkOptions::default()).unwrap();
    assert!((w.t_window.0 - 1e4).abs() < 1e-2 && (w.t_window.1 - 1e7).abs() < 10.0, "{w:?}");
    assert!((w.d_w - 4.0).abs() < 1e-9 && w.err < 1e-9, "{w:?}");
}

#[test]
fn too_few_tasks_or_too_short_runs_are_refused_with_the_reason() {
    let mut rng = Pcg64::seed_from_u64(23);
    let c = tasks(5, 4.9, 1e6, 0.1, &mut rng);
    let e = walk_dimension(&refs(&c), &WalkOptions::default()).unwrap_err();
    assert_eq!(e, WalkError::TooFewTasks { got: 5, need: 8 });
    assert_eq!(e.to_string(), "5 mobile tasks: need at least 8 for a jackknife");
    // T = 5e4 (the last lag 10^4.7): T/100 ends the window 0.7 decades above t = 100.
    let c = tasks(10, 4.9, 5e4, 0.1, &mut rng);
    let e = walk_dimension(&refs(&c), &WalkOptions::default()).unwrap_err();
    assert!(matches!(e, WalkError::TooShort { .. }), "{e:?}");
    assert_eq!(e.to_string(), "the runs are too short: T/100 = 5.012e2 leaves 0.70 decades above t = 1.000e2, need 1");
    let c = tasks(10, 4.9, 1e4, 0.1, &mut rng);
    assert!(matches!(walk_dimension(&refs(&c), &WalkOptions::default()), Err(WalkError::TooShort { .. })));
    let flat: Vec<Vec<MsdPoint>> = (0..10)
        .map(|i| lags(1e6).into_iter().map(|t| MsdPoint { t, msd: 5.0 + i as f64, msd_err: 0.0 }).collect())
        .collect();
    assert!(matches!(walk_dimension(&refs(&flat), &WalkOptions::default()), Err(WalkError::NotGrowing(_))));
    let bad = WalkOptions { min_tasks: 1, ..WalkOptions::default() };
    assert!(matches!(walk_dimension(&refs(&flat), &bad), Err(WalkError::Invalid(_))));
    let mut odd = tasks(10, 4.9, 1e6, 0.1, &mut rng);
    odd[3][5].t *= 1.01;
    assert_eq!(walk_dimension(&refs(&odd), &WalkOptions::default()), Err(WalkError::BadCurves));
}

#[test]
fn z_and_mu_follow_the_paper() {
    // The paper: d_w = 4.90 +- 0.45 gives z = 5.17 +- 0.48 and mu = (z - 2)(nu - beta/2) ~ 4.0.
    let (z, ze) = dynamic_exponent(4.90, 0.45);
    assert!((z - 5.17).abs() < 0.005 && (ze - 0.475).abs() < 0.001, "{z} {ze}");
    let (mu, me) = conductivity_exponent(z, ze, 4.0 / 3.0, 5.0 / 36.0);
    assert!((mu - 4.0).abs() < 0.02 && (me - 0.60).abs() < 0.01, "{mu} {me}");
    let c = combine(&[(4.8, 0.3), (5.2, 0.4)]).unwrap();
    assert!(c.value > 4.8 && c.value < 5.0 && c.dof == 1 && c.p_value > 0.4);
    assert!(combine(&[]).is_none());
}
