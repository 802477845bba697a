//! Tests on synthetic curves with known answers.

use super::*;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

/// The simulator's lag grid: `k` per decade from 0.01 to `t_max`.
fn lags(k: u32, t_max: f64) -> Vec<f64> {
    let n = (k as f64 * (t_max / 0.01).log10()).round() as i32;
    (0..=n).map(|i| 0.01 * 10f64.powf(f64::from(i) / f64::from(k))).collect()
}

fn curve(t_max: f64, rel_err: f64, f: impl Fn(f64) -> f64) -> Vec<MsdPoint> {
    lags(10, t_max).into_iter().map(|t| MsdPoint { t, msd: f(t), msd_err: rel_err * f(t) }).collect()
}

/// Adds independent Gaussian noise of standard deviation `msd_err` to every point.
fn noisy(points: &[MsdPoint], seed: u64) -> Vec<MsdPoint> {
    let mut rng = Pcg64::seed_from_u64(seed);
    points
        .iter()
        .map(|p| {
            // Box-Muller.
            let u: f64 = 1.0 - rng.random::<f64>();
            let v: f64 = rng.random::<f64>();
            let g = (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos();
            MsdPoint { msd: p.msd + g * p.msd_err, ..*p }
        })
        .collect()
}

/// Persistent (run-and-tumble like) walk at unit speed with persistence time `tau`:
/// ballistic `t^2` for `t << tau`, diffusive with `D = tau / 2` for `t >> tau`.
fn persistent(tau: f64) -> impl Fn(f64) -> f64 {
    move |t| 2.0 * tau * tau * (t / tau - 1.0 + (-t / tau).exp())
}

fn saturating(l2: f64, tau: f64) -> impl Fn(f64) -> f64 {
    move |t| l2 * (1.0 - (-t / tau).exp())
}

/// Pulls `(estimate - truth) / error` over many noise seeds: their mean must be 0 within
/// 4 standard errors and their RMS must be at most 1 (errors are never too small; the
/// Birge inflation may make them slightly conservative) and not absurdly conservative.
fn check_pulls(pulls: &[f64], what: &str) {
    let m = pulls.len() as f64;
    let mean = pulls.iter().sum::<f64>() / m;
    let rms = (pulls.iter().map(|p| p * p).sum::<f64>() / m).sqrt();
    // For unit-variance pulls the mean has standard error 1/sqrt(m) and the RMS
    // 1/sqrt(2m) (0.05 for m = 200): allow 4 of those above 1, and down to 0.6 below.
    assert!(mean.abs() < 4.0 / m.sqrt(), "{what}: mean pull {mean}");
    assert!(rms < 1.0 + 4.0 / (2.0 * m).sqrt() && rms > 0.6, "{what}: rms pull {rms}");
    assert!(pulls.iter().all(|p| p.abs() < 5.0), "{what}: a pull beyond 5 sigma");
}

#[test]
fn diffusivity_curve_is_exact_for_power_laws() {
    let lin = curve(1e4, 0.0, |t| 4.0 * 0.3 * t);
    for p in diffusivity_curve(&lin).unwrap() {
        assert!((p.d - 0.3).abs() < 1e-12 * 0.3, "{p:?}");
    }
    let bal = curve(1.0, 0.0, |t| t * t);
    for p in diffusivity_curve(&bal).unwrap() {
        assert!((p.d - p.t / 2.0).abs() < 1e-12 * p.t, "{p:?}");
    }
}

#[test]
fn diffusivity_curve_follows_a_crossover() {
    // D(t) = (tau/2)(1 - exp(-t/tau)). The midpoint rule in log t errs by about
    // h^2/24 times the second log-derivative, h = ln(10)/10: below 0.5% here.
    let tau = 1.0;
    let d = diffusivity_curve(&curve(1e4, 0.0, persistent(tau))).unwrap();
    for p in &d {
        let exact = 0.5 * tau * (1.0 - (-p.t / tau).exp());
        assert!((p.d - exact).abs() < 5e-3 * exact, "{p:?} vs {exact}");
    }
    // At t = 1e4 the offset leaves a relative error ~ (h^2/8)(tau/t) ~ 1e-6.
    assert!((d.last().unwrap().d - 0.5).abs() < 1e-5 * 0.5);
}

#[test]
fn diffusivity_error_propagation_matches_the_noise() {
    // 4 D t with 1% independent noise: the spread of D(t) over seeds must match the
    // propagated error.
    let base = curve(1e3, 0.01, |t| 4.0 * 0.25 * t);
    let mut pulls = Vec::new();
    for seed in 0..20 {
        for p in diffusivity_curve(&noisy(&base, seed)).unwrap() {
            pulls.push((p.d - 0.25) / p.d_err);
        }
    }
    check_pulls(&pulls, "D(t)");
}

#[test]
fn local_exponent_of_power_laws() {
    let opts = ExponentOptions::default();
    for (a, gamma) in [(1.0, 2.0), (4.0, 1.0), (3.0, 0.581)] {
        let g = local_exponent(&curve(1e6, 1e-3, |t| a * t.powf(gamma)), &opts).unwrap();
        // 8 decades at 4 per decade (windows at the ends may merge).
        assert!(g.len() >= 30, "{}", g.len());
        for p in &g {
            assert!((p.gamma - gamma).abs() < 1e-9, "{p:?}");
            assert!(p.n_points >= 3 && p.t >= p.t_min && p.t <= p.t_max);
        }
    }
}

#[test]
fn local_exponent_of_noisy_power_law() {
    let base = curve(1e6, 0.01, |t| 3.0 * t.powf(0.581));
    let mut pulls = Vec::new();
    for seed in 0..10 {
        for p in local_exponent(&noisy(&base, 100 + seed), &ExponentOptions::default()).unwrap() {
            pulls.push((p.gamma - 0.581) / p.gamma_err);
        }
    }
    check_pulls(&pulls, "gamma");
    // Wider windows: fewer, more precise values.
    let wide = ExponentOptions { bins_per_decade: 1.0, window_decades: 1.0, min_points: 5 };
    let g = local_exponent(&noisy(&base, 7), &wide).unwrap();
    // Interior windows hold 10-11 points over a decade: sigma(gamma) ~ 0.01 / sqrt(sum
    // (ln t - mean)^2) ~ 0.004.
    let interior: Vec<_> = g.iter().filter(|p| p.n_points >= 10).collect();
    assert!(interior.len() >= 6);
    assert!(interior.iter().all(|p| p.gamma_err < 0.006 && (p.gamma - 0.581).abs() < 3.0 * p.gamma_err));
}

#[test]
fn long_time_diffusivity_of_a_persistent_walk() {
    // D = tau / 2 = 0.5, offset -2 tau^2 = -2, exact for t >> tau.
    let pts = curve(1e5, 1e-4, persistent(1.0));
    let fit = fit_long_time_diffusivity(&pts, &FitOptions::diffusive()).unwrap();
    assert!(fit.window.auto_window);
    assert!((fit.d - 0.5).abs() < 1e-9, "{fit:?}");
    assert!((fit.offset + 2.0).abs() < 1e-4, "{fit:?}");
    // The automatic window is the last two decades (max_decades).
    assert!((fit.window.t_min - 1e3).abs() < 1e-6 && (fit.window.t_max - 1e5).abs() < 1e-6);
    assert_eq!(fit.window.n_points, 21);
    // An explicit window.
    let o = FitOptions { window: FitWindow::Range { t_min: 100.0, t_max: 1000.0 }, ..FitOptions::diffusive() };
    let fit = fit_long_time_diffusivity(&pts, &o).unwrap();
    assert!(!fit.window.auto_window && fit.window.n_points == 11 && (fit.d - 0.5).abs() < 1e-9);
}

#[test]
fn long_time_diffusivity_with_noise() {
    let base = curve(1e5, 0.01, persistent(1.0));
    let mut pulls = Vec::new();
    for seed in 0..200 {
        let fit = fit_long_time_diffusivity(&noisy(&base, seed), &FitOptions::diffusive()).unwrap();
        // 21 points at 1% each: the relative error of D is ~0.3-1%.
        assert!(fit.d_err < 0.01 && fit.d_err > 1e-4, "{fit:?}");
        pulls.push((fit.d - 0.5) / fit.d_err);
    }
    check_pulls(&pulls, "D");
}

#[test]
fn diffusivity_fit_refuses_non_diffusive_data() {
    let sub = curve(1e5, 1e-3, |t| t.powf(0.581));
    assert!(matches!(fit_long_time_diffusivity(&sub, &FitOptions::diffusive()), Err(AnalysisError::NoFitWindow(_))));
    let flat = curve(1e5, 1e-3, saturating(5.0, 10.0));
    assert!(matches!(fit_long_time_diffusivity(&flat, &FitOptions::diffusive()), Err(AnalysisError::NoFitWindow(_))));
}

#[test]
fn localisation_length_of_a_saturating_curve() {
    let pts = curve(1e5, 1e-3, saturating(5.0, 10.0));
    let fit = fit_localisation_length(&pts, &FitOptions::plateau()).unwrap();
    assert!(fit.window.auto_window);
    assert!((fit.l2 - 5.0).abs() < 3.0 * fit.l2_err, "{fit:?}");
    assert!(fit.l2_err < 1e-3 * 5.0);
    // The window starts where exp(-t/tau) is below the errors: after ~5 tau.
    assert!(fit.window.t_min > 50.0, "{fit:?}");
}

#[test]
fn localisation_length_with_noise() {
    let base = curve(1e5, 0.01, saturating(5.0, 10.0));
    let mut pulls = Vec::new();
    for seed in 0..200 {
        let fit = fit_localisation_length(&noisy(&base, 1000 + seed), &FitOptions::plateau()).unwrap();
        pulls.push((fit.l2 - 5.0) / fit.l2_err);
    }
    check_pulls(&pulls, "l2");
}

#[test]
fn plateau_fit_refuses_a_growing_curve() {
    let lin = curve(1e5, 1e-3, |t| t);
    assert!(matches!(fit_localisation_length(&lin, &FitOptions::plateau()), Err(AnalysisError::NoFitWindow(_))));
}

fn classify(points: &[MsdPoint], ctx: StateContext) -> Classification {
    classify_state(points, &ctx, &ClassifyOptions::default()).unwrap()
}

#[test]
fn classifier_diffusive_and_undetermined() {
    let c = classify(&curve(1e5, 1e-3, persistent(1.0)), StateContext::new(2.0));
    assert_eq!(c.state, MotionState::Diffusive, "{:?}", c.evidence);
    let d = c.evidence.diffusivity.unwrap();
    assert!((d.d - 0.5).abs() < 3.0 * d.d_err);
    // Subdiffusive (the magnetotransport exponent), superdiffusive, too short.
    let c = classify(&curve(1e5, 1e-3, |t| t.powf(0.581)), StateContext::new(2.0));
    assert_eq!(c.state, MotionState::Undetermined, "{:?}", c.evidence);
    let g = c.evidence.final_growth.unwrap();
    assert!((g.gamma - 0.581).abs() < 1e-9);
    let c = classify(&curve(1e5, 1e-3, |t| t * t), StateContext::new(f64::INFINITY));
    assert_eq!(c.state, MotionState::Undetermined);
    let c = classify(&curve(0.5, 1e-3, |t| t), StateContext::new(2.0));
    assert_eq!(c.state, MotionState::Undetermined);
    assert!(c.evidence.final_growth.is_none());
    // Errors of 300%: the decade means are known to ~100%, so the final growth
    // (error ~0.6) is consistent with both 0 and 1: undetermined.
    let c = classify(&curve(1e5, 3.0, saturating(5.0, 10.0)), StateContext::new(2.0));
    assert_eq!(c.state, MotionState::Undetermined, "{:?}", c.evidence);
}

#[test]
fn classifier_localised_and_orbiting() {
    let sat = curve(1e5, 1e-3, saturating(5.0, 10.0));
    // Density supplied.
    let ctx = StateContext { density: Some(0.4), ..StateContext::new(2.0) };
    let c = classify(&sat, ctx);
    assert_eq!(c.state, MotionState::Localised);
    assert_eq!(c.evidence.basis, Some(SaturationBasis::Density));
    let p = c.evidence.plateau.unwrap();
    assert!((p.l2 - 5.0).abs() < 3.0 * p.l2_err);
    assert!((c.evidence.plateau_over_free_orbit.unwrap() - 5.0 / 8.0).abs() < 1e-3);
    let c = classify(&sat, StateContext { density: Some(0.03), ..ctx });
    assert_eq!(c.state, MotionState::Orbiting);
    // Never-collided fraction: p0 = exp(-n (A - pi)) with A = 8 pi at R = 2.
    let p0 = |n: f64| (-n * 7.0 * std::f64::consts::PI).exp();
    for (n, want) in [(0.02, MotionState::Orbiting), (0.42, MotionState::Localised)] {
        let ctx = StateContext { never_collided_fraction: Some(p0(n)), ..StateContext::new(2.0) };
        let c = classify(&sat, ctx);
        assert_eq!(c.state, want);
        assert_eq!(c.evidence.basis, Some(SaturationBasis::NeverCollided));
        assert!((c.evidence.density_from_never_collided.unwrap() - n).abs() < 1e-12);
    }
    // R < 1: A = pi (1 + R)^2.
    let n = density_from_never_collided((-0.3 * std::f64::consts::PI * 1.25).exp(), 0.5);
    assert!((n.unwrap() - 0.3).abs() < 1e-12);
    // Plateau heuristic: 2 R^2 = 8 at R = 2.
    let c = classify(&curve(1e5, 1e-3, saturating(8.0, 10.0)), StateContext::new(2.0));
    assert_eq!(c.state, MotionState::Orbiting);
    assert_eq!(c.evidence.basis, Some(SaturationBasis::Plateau));
    let c = classify(&curve(1e5, 1e-3, saturating(1.0, 10.0)), StateContext::new(2.0));
    assert_eq!(c.state, MotionState::Localised);
    // Straight lines cannot orbit.
    let c = classify(&sat, StateContext::new(f64::INFINITY));
    assert_eq!(c.state, MotionState::Localised);
    assert_eq!(c.evidence.basis, Some(SaturationBasis::StraightLines));
}

#[test]
fn classifier_sees_through_free_orbit_oscillations() {
    // Half the tracers on free circles of radius 2 (an undamped oscillation between 0
    // and 4 R^2 that never settles), half circling clusters with plateau 20.
    let r = 2.0f64;
    let f = move |t: f64| 0.5 * 2.0 * r * r * (1.0 - (t / r).cos()) + 0.5 * 20.0 * (1.0 - (-t / 30.0).exp());
    let pts: Vec<MsdPoint> = lags(10, 1e6).into_iter().map(|t| MsdPoint { t, msd: f(t), msd_err: 0.0 }).collect();
    let ctx = StateContext { density: Some(0.03), never_collided_fraction: Some(0.5), ..StateContext::new(r) };
    let c = classify(&pts, ctx);
    assert_eq!(c.state, MotionState::Orbiting, "{:?}", c.evidence);
    assert_eq!(c.evidence.basis, Some(SaturationBasis::Density));
}

#[test]
fn task_classes_and_mobile_average() {
    let mobile = [0.9, 1.0, 1.1].map(|s| curve(1e5, 1e-3, move |t| s * persistent(1.0)(t)));
    let trapped = [2.0, 3.0].map(|l2| curve(1e5, 1e-3, saturating(l2, 10.0)));
    let opts = ClassifyOptions::default();
    let all: Vec<&[MsdPoint]> = vec![&mobile[0], &trapped[0], &mobile[1], &trapped[1], &mobile[2]];
    assert_eq!(classify_task(&trapped[0], &opts).unwrap().mobility, Mobility::Trapped);
    assert_eq!(classify_task(&mobile[0], &opts).unwrap().mobility, Mobility::Mobile);
    let sub = mobile_average(&all, &opts).unwrap();
    assert_eq!(sub.mobile, vec![0, 2, 4]);
    assert_eq!(sub.trapped, vec![1, 3]);
    assert!(sub.undetermined.is_empty());
    for (i, p) in sub.msd.iter().enumerate() {
        let exact = persistent(1.0)(p.t);
        assert!((p.msd - exact).abs() < 1e-12 * exact);
        // sd of (0.9, 1.0, 1.1) is 0.1, divided by sqrt(3).
        assert!((p.msd_err - 0.1 / 3f64.sqrt() * exact).abs() < 1e-9 * exact, "{i}");
    }
    // The average of the mobile tasks is diffusive with D = 0.5.
    let d = fit_long_time_diffusivity(&sub.msd, &FitOptions::diffusive()).unwrap();
    assert!((d.d - 0.5).abs() < 3.0 * d.d_err);
    // One task keeps its own errors; a common prefix is used.
    let one = average_msd(&[&mobile[0][..50]]).unwrap();
    assert_eq!(one, mobile[0][..50].to_vec());
    let pre = average_msd(&[&mobile[0][..50], &mobile[1]]).unwrap();
    assert_eq!(pre.len(), 50);
}

#[test]
fn mean_and_sem_of_estimates() {
    let (m, s) = mean_and_sem(&[1.0, 2.0, 3.0, 4.0]).unwrap();
    assert_eq!(m, 2.5);
    assert!((s - (5.0f64 / 3.0 / 4.0).sqrt()).abs() < 1e-15);
    assert!(mean_and_sem(&[1.0]).is_none());
    assert!(mean_and_sem(&[1.0, f64::NAN]).is_none());
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let good = curve(10.0, 1e-3, |t| t);
    assert_eq!(diffusivity_curve(&good[..1]), Err(AnalysisError::TooFewPoints { need: 2, got: 1 }));
    let mut bad = good.clone();
    bad[3].t = bad[2].t;
    assert_eq!(local_exponent(&bad, &ExponentOptions::default()), Err(AnalysisError::NotIncreasing { index: 3 }));
    let mut bad = good.clone();
    bad[5].msd = f64::NAN;
    assert!(matches!(
        fit_long_time_diffusivity(&bad, &FitOptions::diffusive()),
        Err(AnalysisError::InvalidPoint { index: 5, .. })
    ));
    let mut bad = good.clone();
    bad[0].msd = 0.0;
    assert!(matches!(diffusivity_curve(&bad), Err(AnalysisError::InvalidPoint { index: 0, .. })));
    // ...but a zero MSD is legal for the decade-averaged classification.
    assert!(classify_state(&bad, &StateContext::new(1.0), &ClassifyOptions::default()).is_ok());
    let mut bad = good.clone();
    bad[1].msd_err = -1.0;
    assert!(matches!(
        fit_localisation_length(&bad, &FitOptions::plateau()),
        Err(AnalysisError::InvalidPoint { index: 1, .. })
    ));
    let o = ExponentOptions { bins_per_decade: 0.0, ..ExponentOptions::default() };
    assert!(matches!(local_exponent(&good, &o), Err(AnalysisError::InvalidOption { .. })));
    let o = FitOptions { window: FitWindow::Range { t_min: 5.0, t_max: 1.0 }, ..FitOptions::diffusive() };
    assert!(matches!(fit_long_time_diffusivity(&good, &o), Err(AnalysisError::InvalidOption { .. })));
    let o = FitOptions { window: FitWindow::Range { t_min: 1e6, t_max: 1e7 }, ..FitOptions::diffusive() };
    assert!(matches!(fit_long_time_diffusivity(&good, &o), Err(AnalysisError::NoFitWindow(_))));
    for ctx in [
        StateContext::new(0.0),
        StateContext::new(f64::NAN),
        StateContext { never_collided_fraction: Some(1.5), ..StateContext::new(1.0) },
        StateContext { density: Some(-1.0), ..StateContext::new(1.0) },
    ] {
        assert!(classify_state(&good, &ctx, &ClassifyOptions::default()).is_err());
    }
    assert_eq!(average_msd(&[]), Err(AnalysisError::Empty));
    let other = curve(10.0, 1e-3, |t| t).into_iter().map(|p| MsdPoint { t: p.t * 1.01, ..p }).collect::<Vec<_>>();
    assert!(matches!(average_msd(&[&good, &other]), Err(AnalysisError::LagMismatch { curve: 1, .. })));
    assert!(matches!(final_growth(&[]), Err(AnalysisError::TooFewPoints { .. })));
}

#[test]
fn serde_round_trip() {
    let pts = curve(1e5, 1e-3, saturating(5.0, 10.0));
    let c = classify(&pts, StateContext { density: Some(0.4), ..StateContext::new(0.5) });
    let json = serde_json::to_string(&c).unwrap();
    let back: Classification = serde_json::from_str(&json).unwrap();
    assert_eq!(back.state, c.state);
    assert_eq!(back.evidence.reason, c.evidence.reason);
    assert_eq!(back.evidence.basis, c.evidence.basis);
    let p: Vec<MsdPoint> = serde_json::from_str(&serde_json::to_string(&pts).unwrap()).unwrap();
    // serde_json's default float parser may differ in the last bit.
    for (a, b) in p.iter().zip(&pts) {
        assert!((a.t - b.t).abs() <= 1e-15 * b.t && (a.msd - b.msd).abs() <= 1e-15 * b.msd);
    }
}
