//! Tests on synthetic families with known transition densities and exponents, with
//! seeded Gaussian noise: the estimates must fall within their own errors, and the
//! errors must match the spread of the estimates over many noise seeds.

use super::*;
use crate::stats::gaussian;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

const N0: f64 = 0.0898;
const MU: f64 = 4.0;
/// 2 nu - beta for nu = 4/3, beta = 5/36.
const L2_EXP: f64 = 2.0 * 4.0 / 3.0 - 5.0 / 36.0;

fn normal(rng: &mut Pcg64) -> f64 {
    gaussian(1.0 - rng.random::<f64>(), rng.random::<f64>())
}

/// `v = a |eps|^p` at `n0 (1 + eps)`, with Gaussian noise of relative size `rel`
/// (the stated error is the true standard deviation).
fn family(eps: &[f64], a: f64, p: f64, rel: f64, rng: &mut Pcg64) -> Vec<Observation> {
    eps.iter()
        .map(|&e| {
            let v = a * e.abs().powf(p);
            Observation { density: N0 * (1.0 + e), value: v * (1.0 + rel * normal(rng)), err: rel * v }
        })
        .collect()
}

const EPS_ABOVE: [f64; 7] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8];
const EPS_BELOW: [f64; 6] = [-0.08, -0.15, -0.25, -0.35, -0.45, -0.6];

/// One estimate with its reported (Birge-inflated) error, its fit's degrees of
/// freedom and Birge ratio.
type Estimate = (f64, f64, usize, f64);

fn estimate(f: &VanishingFit) -> Estimate {
    (f.density, f.err, f.dof, f.birge)
}

/// Checks the errors of estimates over many seeds against their spread.
///
/// The plain error (the reported one divided by the Birge ratio) is the fit's own:
/// the pulls `(estimate - truth) / plain error` must be unit normal, RMS within 4 of
/// its standard errors (about 1/sqrt(2m)) of 1, mean within 4/sqrt(m) of 0. The
/// reported error is conservative by design: its pull is `z / max(1, sqrt(chi2/dof))`
/// with `z` independent of the chi-square, of variance
/// [`stats::birge_pull_variance`]`(dof)` (0.80 at 5 degrees of freedom), and its RMS
/// must match the root of the mean of those to the same tolerance.
fn check_errors(estimates: &[Estimate], truth: f64, what: &str) {
    let m = estimates.len() as f64;
    let rms = |pulls: &[f64]| (pulls.iter().map(|p| p * p).sum::<f64>() / m).sqrt();
    let plain: Vec<f64> = estimates.iter().map(|(v, e, _, b)| (v - truth) / (e / b)).collect();
    let reported: Vec<f64> = estimates.iter().map(|(v, e, _, _)| (v - truth) / e).collect();
    let mean = plain.iter().sum::<f64>() / m;
    let tol = 4.0 / (2.0 * m).sqrt();
    assert!(mean.abs() < 4.0 / m.sqrt(), "{what}: mean pull {mean}");
    assert!((rms(&plain) - 1.0).abs() < tol, "{what}: rms pull of the plain errors {}", rms(&plain));
    let expected = (estimates.iter().map(|e| stats::birge_pull_variance(e.2)).sum::<f64>() / m).sqrt();
    assert!(
        (rms(&reported) - expected).abs() < tol,
        "{what}: rms pull of the reported errors {}, expected {expected}",
        rms(&reported)
    );
}

#[test]
fn a_d_family_gives_back_its_transition_with_mu_fixed() {
    let mut rng = Pcg64::seed_from_u64(1);
    let opts = VanishingOptions::default();
    let mut est = Vec::new();
    for _ in 0..400 {
        let obs = family(&EPS_ABOVE, 0.02, MU, 0.1, &mut rng);
        let f = fit_vanishing(&obs, Side::Above, Exponent::Fixed(MU), &opts).unwrap();
        assert!((f.density - N0).abs() < 5.0 * f.err, "{f:?}");
        assert_eq!(f.exponent, MU);
        est.push(estimate(&f));
    }
    check_errors(&est, N0, "n_m from D, mu fixed");
    // One seed in detail: within 3 of its own errors, and the error a few per cent.
    let obs = family(&EPS_ABOVE, 0.02, MU, 0.1, &mut Pcg64::seed_from_u64(7));
    let f = fit_vanishing(&obs, Side::Above, Exponent::Fixed(MU), &opts).unwrap();
    assert!((f.density - N0).abs() < 3.0 * f.err && f.err < 0.05 * N0, "{f:?}");
    assert_eq!(f.used.len(), EPS_ABOVE.len());
    assert_eq!(f.used[0], N0 * 1.1, "nearest first");
}

#[test]
fn a_d_family_gives_back_its_transition_and_mu_with_mu_fitted() {
    let mut rng = Pcg64::seed_from_u64(2);
    let opts = VanishingOptions::default();
    let (mut n_est, mut mu_est) = (Vec::new(), Vec::new());
    for _ in 0..400 {
        let obs = family(&EPS_ABOVE, 0.02, MU, 0.03, &mut rng);
        let f = fit_vanishing(&obs, Side::Above, Exponent::Fitted, &opts).unwrap();
        n_est.push(estimate(&f));
        mu_est.push((f.exponent, f.exponent_err.unwrap(), f.dof, f.birge));
    }
    check_errors(&n_est, N0, "n_m from D, mu fitted");
    check_errors(&mu_est, MU, "mu fitted");
}

#[test]
fn an_l2_family_gives_back_its_transition() {
    let mut rng = Pcg64::seed_from_u64(3);
    let opts = VanishingOptions::default();
    let mut est = Vec::new();
    for _ in 0..400 {
        // l^2 = 30 (-eps)^-(2nu-beta): fit 1/l^2, whose relative error is l^2's.
        let l2: Vec<Observation> = family(&EPS_BELOW, 30.0, -L2_EXP, 0.1, &mut rng);
        let inv: Vec<Observation> = l2
            .iter()
            .map(|o| Observation { density: o.density, value: 1.0 / o.value, err: o.err / (o.value * o.value) })
            .collect();
        let f = fit_vanishing(&inv, Side::Below, Exponent::Fixed(L2_EXP), &opts).unwrap();
        est.push(estimate(&f));
    }
    check_errors(&est, N0, "n_m from l^2");
}

#[test]
fn too_few_points_are_refused_with_the_reason() {
    let obs = family(&[0.1, 0.2, 0.3], 0.02, MU, 0.1, &mut Pcg64::seed_from_u64(4));
    let e = fit_vanishing(&obs, Side::Above, Exponent::Fixed(MU), &VanishingOptions::default()).unwrap_err();
    assert_eq!(e, VanishingError::TooFewPoints { usable: 3, need: 4 });
    assert_eq!(e.to_string(), "3 usable points: need at least 4 to fit");
    let e = fit_vanishing(&[], Side::Below, Exponent::Fitted, &VanishingOptions::default()).unwrap_err();
    assert_eq!(e.to_string(), "0 usable points: need at least 4 to fit");
    // Points left out do not count.
    let mut obs = family(&[0.05, 0.2, 0.3, 0.4], 0.02, MU, 0.1, &mut Pcg64::seed_from_u64(5));
    obs[0].err = obs[0].value;
    let e = fit_vanishing(&obs, Side::Above, Exponent::Fixed(MU), &VanishingOptions::default()).unwrap_err();
    assert_eq!(e, VanishingError::TooFewPoints { usable: 3, need: 4 });
}

#[test]
fn points_too_close_and_beyond_the_critical_region_are_left_out_with_reasons() {
    let mut rng = Pcg64::seed_from_u64(6);
    let mut obs = family(&[0.02, 0.1, 0.2, 0.3, 0.4, 0.5, 1.5, 2.0], 0.02, MU, 0.05, &mut rng);
    // Nearest: a value consistent with 0 (a point too close to tell).
    obs[0].err = obs[0].value;
    // Far: the quantity saturates (D past its maximum: lower than the one before).
    obs[6].value = 0.7 * obs[5].value;
    obs[6].err = 0.05 * obs[6].value;
    obs[7].value = 10.0;
    let f = fit_vanishing(&obs, Side::Above, Exponent::Fixed(MU), &VanishingOptions::default()).unwrap();
    assert_eq!(f.used.len(), 5, "{f:?}");
    assert!((f.density - N0).abs() < 3.0 * f.err, "{f:?}");
    let reason = |n: f64| f.left_out.iter().find(|l| l.density == n).map(|l| l.reason.clone()).unwrap();
    assert!(reason(obs[0].density).contains("too close to the transition to tell"), "{f:?}");
    assert!(reason(obs[6].density).contains("beyond the maximum"), "{f:?}");
    assert!(reason(obs[7].density).contains("beyond the maximum"), "{f:?}");

    // Curvature far out: a point 10 errors off the power law spoils the fit and is
    // left out by the p-value rule, with the point beyond it.
    let mut obs = family(&[0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7], 0.02, MU, 0.03, &mut Pcg64::seed_from_u64(8));
    obs[5].value *= 1.3;
    let f = fit_vanishing(&obs, Side::Above, Exponent::Fixed(MU), &VanishingOptions::default()).unwrap();
    assert_eq!(f.used.len(), 5, "{f:?}");
    assert!(f.left_out[0].reason.contains("outside the critical region"), "{f:?}");
    assert!(f.left_out[1].reason.contains("further"), "{f:?}");
}

#[test]
fn values_that_do_not_vanish_are_refused() {
    // l^2 itself (not 1/l^2) grows toward n0: past the nearest point every value is a
    // significant decrease away from the transition, so one point is left.
    let obs = family(&EPS_BELOW, 30.0, -L2_EXP, 0.05, &mut Pcg64::seed_from_u64(9));
    let e = fit_vanishing(&obs, Side::Below, Exponent::Fixed(L2_EXP), &VanishingOptions::default()).unwrap_err();
    assert_eq!(e, VanishingError::TooFewPoints { usable: 1, need: 4 });
    // A flat quantity (1 +- 0.05 everywhere): its rectified slope is not 2 errors from 0.
    let mut rng = Pcg64::seed_from_u64(10);
    let flat: Vec<Observation> = EPS_ABOVE
        .iter()
        .map(|e| Observation { density: N0 * (1.0 + e), value: 1.0 + 0.01 * normal(&mut rng), err: 0.05 })
        .collect();
    let e = fit_vanishing(&flat, Side::Above, Exponent::Fixed(MU), &VanishingOptions::default()).unwrap_err();
    assert!(matches!(e, VanishingError::NotVanishing { .. }), "{e:?}");
    assert!(e.to_string().starts_with("the values do not decrease toward the transition side"), "{e}");
}

#[test]
fn a_point_without_an_error_is_left_out() {
    let mut obs = family(&EPS_ABOVE, 0.02, MU, 0.1, &mut Pcg64::seed_from_u64(15));
    obs[2].err = 0.0;
    let f = fit_vanishing(&obs, Side::Above, Exponent::Fixed(MU), &VanishingOptions::default()).unwrap();
    assert_eq!(f.used.len(), EPS_ABOVE.len() - 1);
    assert!(f.left_out[0].reason.contains("no error"), "{f:?}");
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let o = |v: f64, e: f64| Observation { density: 0.1, value: v, err: e };
    for bad in [o(f64::NAN, 1.0), o(1.0, f64::INFINITY), o(1.0, -1.0)] {
        assert!(matches!(
            fit_vanishing(&[bad], Side::Above, Exponent::Fitted, &VanishingOptions::default()),
            Err(VanishingError::Invalid(_))
        ));
    }
    let obs = family(&EPS_ABOVE, 0.02, MU, 0.1, &mut Pcg64::seed_from_u64(10));
    assert!(fit_vanishing(&obs, Side::Above, Exponent::Fixed(0.0), &VanishingOptions::default()).is_err());
    let opts = VanishingOptions { min_points: 2, ..VanishingOptions::default() };
    assert!(fit_vanishing(&obs, Side::Above, Exponent::Fixed(MU), &opts).is_err());
    // All at one density: no line.
    let same: Vec<Observation> = (0..5).map(|_| o(1.0, 0.1)).collect();
    assert!(fit_vanishing(&same, Side::Above, Exponent::Fixed(MU), &VanishingOptions::default()).is_err());
    assert!(fit_vanishing(&same, Side::Above, Exponent::Fitted, &VanishingOptions::default()).is_err());
}

/// A radius' grid as the report sees it: orbiting points with l^2 below, points too
/// close to tell around n0, diffusive points with D above, localised points near a
/// second transition at 0.36 (at which D also vanishes, with exponent 1.3).
fn synthetic_grid(rng: &mut Pcg64) -> Vec<GridValue> {
    let mut g = Vec::new();
    for o in family(&EPS_BELOW, 30.0, -L2_EXP, 0.08, rng) {
        g.push(GridValue {
            density: o.density,
            state: PointState::Saturated,
            d: None,
            l2: Some((o.value, o.err)),
            final_growth: Some((0.0, 0.05)),
        });
    }
    for e in [-0.03, 0.03, 0.06] {
        g.push(GridValue {
            density: N0 * (1.0 + e),
            state: PointState::Undetermined,
            d: None,
            l2: None,
            final_growth: Some((0.5, 0.05)),
        });
    }
    for o in family(&EPS_ABOVE, 0.02, MU, 0.08, rng) {
        g.push(GridValue {
            density: o.density,
            state: PointState::Diffusive,
            d: Some((o.value, o.err)),
            l2: None,
            final_growth: Some((1.0, 0.05)),
        });
    }
    for (n, l2) in [(0.38, 400.0), (0.40, 150.0), (0.43, 60.0), (0.47, 25.0), (0.5, 15.0)] {
        let l2 = l2 * (1.0 + 0.05 * normal(rng));
        g.push(GridValue {
            density: n,
            state: PointState::Saturated,
            d: None,
            l2: Some((l2, 0.05 * l2)),
            final_growth: Some((0.0, 0.05)),
        });
    }
    g
}

#[test]
fn sides_come_from_the_states_and_the_order_of_densities_alone() {
    let mut g = synthetic_grid(&mut Pcg64::seed_from_u64(11));
    // A saturated point amid the diffusive ones is on neither side.
    g.push(GridValue {
        density: 0.12,
        state: PointState::Saturated,
        d: None,
        l2: Some((50.0, 5.0)),
        final_growth: None,
    });
    // A diffusive point still in its crossover (growth 0.8 +- 0.05: 0.2 below 1, more
    // than max(2 x 0.05, 0.1)) is too close to tell; one at 0.92 +- 0.05 is not.
    g.push(GridValue {
        density: 0.0925,
        state: PointState::Diffusive,
        d: Some((1e-4, 1e-5)),
        l2: None,
        final_growth: Some((0.8, 0.05)),
    });
    g.push(GridValue {
        density: 0.2,
        state: PointState::Diffusive,
        d: Some((0.1, 0.01)),
        l2: None,
        final_growth: Some((0.92, 0.05)),
    });
    let s = split_sides(&g, &LocateOptions::default());
    assert_eq!(s.orbiting.len(), EPS_BELOW.len());
    assert_eq!(s.diffusive.len(), EPS_ABOVE.len() + 1);
    assert_eq!(s.localised.len(), 5);
    assert_eq!(s.other.len(), 5);
    let why = |n: f64| s.other.iter().find(|(p, _)| p.density == n).map(|(_, w)| w.clone()).unwrap();
    assert!(why(0.0925).contains("the crossover is not over: too close to the transition to tell"), "{}", why(0.0925));
    assert!(why(0.12).contains("saturated between growing points"));
    assert!(why(N0 * 0.97).starts_with("neither saturated nor diffusive within the run (final growth 0.500 +- 0.050)"));
    assert!(s.orbiting.iter().all(|p| p.density < N0) && s.localised.iter().all(|p| p.density > 0.36));
    // Nothing growing: no side can be told.
    let all_saturated: Vec<GridValue> = g.iter().filter(|p| p.state == PointState::Saturated).copied().collect();
    let s = split_sides(&all_saturated, &LocateOptions::default());
    assert!(s.orbiting.is_empty() && s.localised.is_empty() && s.other.len() == all_saturated.len());
}

#[test]
fn the_meandering_density_from_both_sides() {
    let ex = CriticalExponents { nu: 4.0 / 3.0, beta: 5.0 / 36.0, mu: Exponent::Fixed(MU) };
    let opts = LocateOptions::default();
    let mut rng = Pcg64::seed_from_u64(12);
    let mut est = Vec::new();
    for _ in 0..300 {
        let l = locate_meandering(&synthetic_grid(&mut rng), &ex, &opts);
        let (n, e) = (l.density.unwrap(), l.err.unwrap());
        assert_eq!(l.method, "D^(1/mu) and l^2 rectification");
        assert!(l.consistency.is_some() && l.reason.is_none());
        let (lo, hi) = l.bracket.unwrap();
        assert!((lo - N0 * 0.92).abs() < 1e-12 && (hi - N0 * 1.1).abs() < 1e-12);
        est.push((n, e));
    }
    // The two sides' inflated errors, combined and inflated again by their
    // agreement: conservative, so the pulls' RMS is at most 1 (within 4 standard
    // errors) and not absurdly small; their mean is 0.
    let m = est.len() as f64;
    let pulls: Vec<f64> = est.iter().map(|(n, e)| (n - N0) / e).collect();
    let mean = pulls.iter().sum::<f64>() / m;
    let rms = (pulls.iter().map(|p| p * p).sum::<f64>() / m).sqrt();
    assert!(mean.abs() < 4.0 / m.sqrt(), "mean pull {mean}");
    assert!(rms < 1.0 + 4.0 / (2.0 * m).sqrt() && rms > 0.6, "rms pull {rms}");
}

#[test]
fn a_side_that_cannot_fit_says_why_and_the_other_still_locates() {
    let ex = CriticalExponents { nu: 4.0 / 3.0, beta: 5.0 / 36.0, mu: Exponent::Fixed(MU) };
    let mut g = synthetic_grid(&mut Pcg64::seed_from_u64(13));
    // Keep 3 orbiting points.
    let mut orbiting = 0;
    g.retain(|p| {
        if p.state == PointState::Saturated && p.density < N0 {
            orbiting += 1;
            orbiting <= 3
        } else {
            true
        }
    });
    let l = locate_meandering(&g, &ex, &LocateOptions::default());
    assert_eq!(l.method, "D^(1/mu) rectification");
    assert!(l.density.is_some() && l.consistency.is_none());
    assert_eq!(l.sides[1].reason.as_deref().unwrap(), "3 usable points: need at least 4 to fit");
    // Neither side: no density, and the reason names both.
    let few: Vec<GridValue> = g.iter().filter(|p| p.density < 0.2).take(6).copied().collect();
    let l = locate_meandering(&few, &ex, &LocateOptions::default());
    assert!(l.density.is_none() && l.err.is_none() && l.method == "none");
    let reason = l.reason.unwrap();
    assert!(
        reason.contains("D^(1/mu): ") && reason.contains("l^2: ") && reason.contains("need at least 4"),
        "{reason}"
    );
}

#[test]
fn the_localisation_density_and_its_combination_over_radii() {
    let ex = CriticalExponents { nu: 4.0 / 3.0, beta: 5.0 / 36.0, mu: Exponent::Fixed(MU) };
    let opts = LocateOptions::default();
    let mut rng = Pcg64::seed_from_u64(14);
    let mut per = Vec::new();
    for r in [0.5, 1.0, 2.0] {
        // Localised points at 0.36 (1 + eps) with l^2 = 5 eps^-(2nu-beta).
        let eps = [0.05, 0.1, 0.2, 0.3, 0.4];
        let g: Vec<GridValue> = family(&eps, 5.0, -L2_EXP, 0.05, &mut rng)
            .into_iter()
            .map(|o| GridValue {
                density: 0.36 / N0 * o.density,
                state: PointState::Saturated,
                d: None,
                l2: Some((o.value, o.err)),
                final_growth: Some((0.0, 0.05)),
            })
            .chain([GridValue {
                density: 0.3,
                state: PointState::Diffusive,
                d: Some((1.0, 0.01)),
                l2: None,
                final_growth: Some((1.0, 0.05)),
            }])
            .collect();
        let l = locate_localisation(&g, &ex, &opts);
        assert!(l.sides[1].reason.as_deref().unwrap().contains("1 usable point: need at least 4"), "{l:?}");
        assert_eq!(l.method, "l^2 rectification");
        assert!((l.density.unwrap() - 0.36).abs() < 3.0 * l.err.unwrap(), "{l:?}");
        let (lo, hi) = l.bracket.unwrap();
        assert!(lo == 0.3 && (hi - 0.378).abs() < 1e-12, "{l:?}");
        per.push((r, l));
    }
    let refs: Vec<(f64, &Located)> = per.iter().map(|(r, l)| (*r, l)).collect();
    let c = combine_radii(&refs);
    let w = c.consistency.unwrap();
    assert_eq!(w.dof, 2);
    assert!((c.density.unwrap() - 0.36).abs() < 3.0 * c.err.unwrap());
    assert!(c.err.unwrap() < per.iter().map(|(_, l)| l.err.unwrap()).fold(f64::INFINITY, f64::min));
    assert_eq!(c.method, "weighted mean over R = 0.5, R = 1, R = 2");
    let none = combine_radii(&[]);
    assert_eq!(none.reason.as_deref(), Some("no radius in the grid"));
}

#[test]
fn a_fit_the_states_contradict_is_refused_with_its_numbers() {
    let ex = CriticalExponents { nu: 4.0 / 3.0, beta: 5.0 / 36.0, mu: Exponent::Fixed(MU) };
    // D vanishing at 0.06 (mu = 4), below orbiting points up to 0.0826: the D side's
    // density is far below a saturated point, and refused; the l side still locates.
    let mut g = synthetic_grid(&mut Pcg64::seed_from_u64(16));
    for p in g.iter_mut().filter(|p| p.state == PointState::Diffusive) {
        let d = 0.02 * ((p.density - 0.06) / N0).powf(MU);
        p.d = Some((d, 0.03 * d));
    }
    let l = locate_meandering(&g, &ex, &LocateOptions::default());
    let why = l.sides[0].reason.as_deref().unwrap();
    assert!(why.starts_with("the fit gives 0.06") && why.contains("below the point at n* = 0.0826"), "{why}");
    assert_eq!(l.method, "l^2 rectification");
    // Without the orbiting points, the same fit is an extrapolation below the grid.
    let diffusive: Vec<GridValue> = g.iter().filter(|p| p.density > 0.095 && p.density < 0.3).copied().collect();
    let l = locate_meandering(&diffusive, &ex, &LocateOptions::default());
    let why = l.sides[0].reason.as_deref().unwrap();
    assert!(why.contains("outside the grid's densities") && l.density.is_none() && l.bracket.is_none(), "{why}");
}
