//! The statistics the other modules share: the weighted straight-line fit with its
//! covariance and Birge ratio, the chi-square tail probability, the weighted mean of
//! independent estimates with its consistency check, and the delete-one jackknife.
//!
//! Pure numerics on slices: no knowledge of MSD curves, densities or campaigns, and no
//! panics on any input (degenerate input gives `None`).

use serde::{Deserialize, Serialize};

/// Weighted least-squares straight line `y = a + b x`, with weights `1 / s^2`.
///
/// Errors are the fit covariance's, multiplied by the Birge ratio `sqrt(chi2 / dof)`
/// when that exceeds 1 (a model that does not describe the data widens its errors
/// instead of hiding behind them). `a` and `b` are correlated; `x_mean` is the
/// weighted mean of `x`, where the intercept and slope of the centred line
/// `y = y(x_mean) + b (x - x_mean)` are not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    pub a: f64,
    pub a_err: f64,
    pub b: f64,
    pub b_err: f64,
    /// Birge-inflated covariance of `a` and `b`.
    pub cov_ab: f64,
    pub x_mean: f64,
    /// The line's value at `x_mean` and its (inflated) error.
    pub y_mean: f64,
    pub y_mean_err: f64,
    pub chi2: f64,
    pub dof: usize,
    /// `max(1, sqrt(chi2 / dof))` (1 with no degree of freedom).
    pub birge: f64,
}

/// See [`Line`]. `None` for fewer than 2 points, unequal lengths, a weight that is
/// not finite and positive, or `x` values that are all the same.
pub fn fit_line(x: &[f64], y: &[f64], s: &[f64]) -> Option<Line> {
    let n = x.len();
    if n < 2 || y.len() != n || s.len() != n {
        return None;
    }
    let w: Vec<f64> = s.iter().map(|s| 1.0 / (s * s)).collect();
    if w.iter().any(|w| !(w.is_finite() && *w > 0.0)) || x.iter().chain(y).any(|v| !v.is_finite()) {
        return None;
    }
    let sw: f64 = w.iter().sum();
    let xm = w.iter().zip(x).map(|(w, x)| w * x).sum::<f64>() / sw;
    let ym = w.iter().zip(y).map(|(w, y)| w * y).sum::<f64>() / sw;
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for i in 0..n {
        sxx += w[i] * (x[i] - xm) * (x[i] - xm);
        sxy += w[i] * (x[i] - xm) * (y[i] - ym);
    }
    if !(sw.is_finite() && sxx.is_finite() && sxx > 0.0) {
        return None;
    }
    let b = sxy / sxx;
    let a = ym - b * xm;
    let chi2: f64 = (0..n).map(|i| ((y[i] - a - b * x[i]) / s[i]).powi(2)).sum();
    let dof = n - 2;
    let birge = if dof > 0 { (chi2 / dof as f64).sqrt().max(1.0) } else { 1.0 };
    let g = birge * birge;
    Some(Line {
        a,
        a_err: (g * (1.0 / sw + xm * xm / sxx)).sqrt(),
        b,
        b_err: (g / sxx).sqrt(),
        cov_ab: -g * xm / sxx,
        x_mean: xm,
        y_mean: ym,
        y_mean_err: (g / sw).sqrt(),
        chi2,
        dof,
        birge,
    })
}

/// The probability that a chi-square variable with `dof` degrees of freedom exceeds
/// `chi2` (the p-value of a fit): the regularised upper incomplete gamma function
/// `Q(dof/2, chi2/2)`. 1 for `dof = 0` or `chi2 <= 0`; `None` for a non-finite `chi2`.
pub fn chi2_p_value(chi2: f64, dof: usize) -> Option<f64> {
    if !chi2.is_finite() {
        return None;
    }
    if dof == 0 || chi2 <= 0.0 {
        return Some(1.0);
    }
    Some(gamma_q(0.5 * dof as f64, 0.5 * chi2))
}

/// `Q(a, x)` for `a > 0`, `x > 0`: series below `a + 1`, Lentz's continued fraction
/// above (Numerical Recipes, 6.2), to a relative 1e-14.
fn gamma_q(a: f64, x: f64) -> f64 {
    let ln_prefactor = a * x.ln() - x - libm::lgamma(a);
    if x < a + 1.0 {
        let (mut term, mut sum, mut ap) = (1.0 / a, 1.0 / a, a);
        for _ in 0..10_000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-15 {
                break;
            }
        }
        (1.0 - sum * ln_prefactor.exp()).clamp(0.0, 1.0)
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-15 {
                break;
            }
        }
        (ln_prefactor.exp() * h).clamp(0.0, 1.0)
    }
}

/// The weighted mean of independent estimates and how well they agree.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WeightedMean {
    pub value: f64,
    /// `1 / sqrt(sum of 1/err^2)`, times the Birge ratio when that exceeds 1.
    pub err: f64,
    /// Chi-square of the estimates about the mean.
    pub chi2: f64,
    /// Number of estimates minus 1.
    pub dof: usize,
    /// Its p-value (the consistency check: small means the estimates disagree by more
    /// than their errors allow).
    pub p_value: f64,
    pub birge: f64,
}

/// Weighted mean (weights `1/err^2`) of estimates `(value, err)`. `None` when there
/// are none or an error is not finite and positive.
pub fn weighted_mean(estimates: &[(f64, f64)]) -> Option<WeightedMean> {
    if estimates.is_empty() || estimates.iter().any(|&(v, e)| !(v.is_finite() && e.is_finite() && e > 0.0)) {
        return None;
    }
    let sw: f64 = estimates.iter().map(|&(_, e)| 1.0 / (e * e)).sum();
    let value = estimates.iter().map(|&(v, e)| v / (e * e)).sum::<f64>() / sw;
    let chi2: f64 = estimates.iter().map(|&(v, e)| ((v - value) / e).powi(2)).sum();
    let dof = estimates.len() - 1;
    let birge = if dof > 0 { (chi2 / dof as f64).sqrt().max(1.0) } else { 1.0 };
    Some(WeightedMean {
        value,
        err: birge / sw.sqrt(),
        chi2,
        dof,
        p_value: chi2_p_value(chi2, dof).unwrap_or(0.0),
        birge,
    })
}

/// The delete-one jackknife of an estimator over `m` independent units (tasks):
/// `estimate(None)` on all of them, `estimate(Some(i))` without unit `i`. Returns the
/// full-sample estimate and the jackknife standard error
/// `sqrt((m-1)/m * sum_i (theta_i - mean theta_i)^2)`. `None` for fewer than 2 units
/// or when any estimate fails.
pub fn jackknife(m: usize, estimate: impl Fn(Option<usize>) -> Option<f64>) -> Option<(f64, f64)> {
    if m < 2 {
        return None;
    }
    let full = estimate(None).filter(|v| v.is_finite())?;
    let mut thetas = Vec::with_capacity(m);
    for i in 0..m {
        thetas.push(estimate(Some(i)).filter(|v| v.is_finite())?);
    }
    let mean = thetas.iter().sum::<f64>() / m as f64;
    let ss: f64 = thetas.iter().map(|t| (t - mean).powi(2)).sum();
    Some((full, ((m as f64 - 1.0) / m as f64 * ss).sqrt()))
}

/// The variance of a pull `z / max(1, sqrt(chi2 / dof))`, `z` unit normal and
/// independent of `chi2 ~ chi-square(dof)`: what a Birge-inflated error gives for a
/// linear fit with right weights, `E[min(1, dof / chi2)] = P(chi2 <= dof) + dof *
/// E[1/chi2; chi2 > dof]` (1 for no degree of freedom). The tail is integrated
/// numerically (Simpson in `ln x`, to about 1e-9).
#[cfg(test)]
pub(crate) fn birge_pull_variance(dof: usize) -> f64 {
    if dof == 0 {
        return 1.0;
    }
    let k = dof as f64;
    let ln_norm = -(0.5 * k) * 2f64.ln() - libm::lgamma(0.5 * k);
    // In s = ln x: (k / x) f_k(x) dx = k f_k(e^s) ds.
    let g = |s: f64| k * (ln_norm + (0.5 * k - 1.0) * s - 0.5 * s.exp()).exp();
    let (a, b, n) = (k.ln(), (k + 60.0 + 20.0 * k).ln(), 20_000);
    let h = (b - a) / n as f64;
    let mut tail = g(a) + g(b);
    for i in 1..n {
        tail += if i % 2 == 1 { 4.0 } else { 2.0 } * g(a + i as f64 * h);
    }
    tail *= h / 3.0;
    1.0 - chi2_p_value(k, dof).unwrap_or(0.0) + tail
}

/// A standard normal deviate from two uniforms in (0, 1] and [0, 1) (Box-Muller), for
/// the seeded noise of tests.
#[cfg(test)]
pub(crate) fn gaussian(u: f64, v: f64) -> f64 {
    (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_through_exact_points_is_exact() {
        let x = [1.0, 2.0, 3.0, 5.0];
        let y: Vec<f64> = x.iter().map(|x| 2.0 - 0.5 * x).collect();
        let l = fit_line(&x, &y, &[0.1; 4]).unwrap();
        assert!((l.a - 2.0).abs() < 1e-12 && (l.b + 0.5).abs() < 1e-12);
        assert!(l.chi2 < 1e-20 && l.dof == 2 && l.birge == 1.0);
        // Unit weights times 0.1: var(b) = s^2 / Sxx.
        let xm = 11.0 / 4.0;
        let sxx: f64 = x.iter().map(|x| (x - xm) * (x - xm)).sum();
        assert!((l.b_err - 0.1 / sxx.sqrt()).abs() < 1e-12);
        assert!((l.cov_ab + 0.01 * xm / sxx).abs() < 1e-12);
    }

    #[test]
    fn degenerate_lines_are_none() {
        assert!(fit_line(&[1.0], &[1.0], &[1.0]).is_none());
        assert!(fit_line(&[1.0, 1.0], &[1.0, 2.0], &[1.0, 1.0]).is_none());
        assert!(fit_line(&[1.0, 2.0], &[1.0, 2.0], &[0.0, 1.0]).is_none());
        assert!(fit_line(&[1.0, 2.0], &[1.0, f64::NAN], &[1.0, 1.0]).is_none());
        assert!(fit_line(&[1.0, 2.0], &[1.0], &[1.0, 1.0]).is_none());
    }

    #[test]
    fn chi2_p_values_match_tables() {
        // Tabulated: P(chi2_1 > 3.841) = 0.05, P(chi2_2 > 5.991) = 0.05 (exactly
        // exp(-x/2) for 2 dof), P(chi2_10 > 18.307) = 0.05, P(chi2_10 > 2.558) = 0.99.
        assert!((chi2_p_value(3.841_459, 1).unwrap() - 0.05).abs() < 1e-6);
        assert!((chi2_p_value(7.0, 2).unwrap() - (-3.5f64).exp()).abs() < 1e-13);
        assert!((chi2_p_value(18.307_04, 10).unwrap() - 0.05).abs() < 1e-6);
        assert!((chi2_p_value(2.558_21, 10).unwrap() - 0.99).abs() < 1e-6);
        assert_eq!(chi2_p_value(0.0, 3), Some(1.0));
        assert_eq!(chi2_p_value(5.0, 0), Some(1.0));
        assert_eq!(chi2_p_value(f64::NAN, 3), None);
        assert!(chi2_p_value(1e4, 3).unwrap() < 1e-100);
    }

    #[test]
    fn the_birge_pull_variance_matches_closed_forms_and_a_simulation() {
        // dof 2: 1 - e^-1 + E1(1); dof > 2: P(chi2_k <= k) + k/(k-2) Q_{k-2}(k).
        assert!((birge_pull_variance(2) - (1.0 - (-1.0f64).exp() + 0.219_383_934_395_520_3)).abs() < 1e-8);
        for k in [3usize, 5, 10] {
            let kf = k as f64;
            let closed = 1.0 - chi2_p_value(kf, k).unwrap() + kf / (kf - 2.0) * chi2_p_value(kf, k - 2).unwrap();
            assert!((birge_pull_variance(k) - closed).abs() < 1e-8, "{k}");
        }
        assert_eq!(birge_pull_variance(0), 1.0);
        // dof 1 by simulation: 200,000 chi-square(1) draws (standard error ~ 0.001).
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let m = 200_000;
        let sim: f64 = (0..m)
            .map(|_| {
                let z = gaussian(1.0 - rng.random::<f64>(), rng.random::<f64>());
                (1.0 / (z * z)).min(1.0)
            })
            .sum::<f64>()
            / m as f64;
        assert!((birge_pull_variance(1) - sim).abs() < 0.005, "{} vs {sim}", birge_pull_variance(1));
    }

    #[test]
    fn weighted_mean_and_its_check() {
        let m = weighted_mean(&[(1.0, 1.0), (3.0, 1.0)]).unwrap();
        assert!((m.value - 2.0).abs() < 1e-15 && (m.chi2 - 2.0).abs() < 1e-15 && m.dof == 1);
        // chi2/dof = 2: the error is inflated by sqrt(2).
        assert!((m.err - (0.5f64).sqrt() * 2f64.sqrt()).abs() < 1e-12);
        let m = weighted_mean(&[(1.0, 1.0), (1.0, 2.0)]).unwrap();
        assert!((m.err - (1.0 / 1.25f64).sqrt()).abs() < 1e-12 && m.p_value == 1.0);
        assert!(weighted_mean(&[]).is_none());
        assert!(weighted_mean(&[(1.0, 0.0)]).is_none());
    }

    #[test]
    fn the_jackknife_of_a_mean_is_its_standard_error() {
        let v = [1.0, 4.0, 2.0, 8.0, 5.0];
        let m = v.len();
        let mean = |skip: Option<usize>| {
            let k: Vec<f64> = v.iter().enumerate().filter(|(i, _)| Some(*i) != skip).map(|(_, x)| *x).collect();
            Some(k.iter().sum::<f64>() / k.len() as f64)
        };
        let (est, err) = jackknife(m, mean).unwrap();
        let mu = 4.0;
        let sd = (v.iter().map(|x| (x - mu) * (x - mu)).sum::<f64>() / (m as f64 - 1.0)).sqrt();
        assert!((est - mu).abs() < 1e-12 && (err - sd / (m as f64).sqrt()).abs() < 1e-12);
        assert!(jackknife(1, mean).is_none());
        assert!(jackknife(3, |s| if s == Some(1) { None } else { Some(1.0) }).is_none());
    }
}
