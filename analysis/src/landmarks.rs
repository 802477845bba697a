//! Features of curves that the paper's claims name, each found by a stated rule with
//! its significance: the maxima of D(n*) (crowding-enhanced transport, two maxima for
//! R >~ 2), the MSD's local maximum in time (orbiting small clusters), and the span
//! of decades over which a local exponent stays below a value.
//!
//! "Significant" is `k` standard errors (default 2) of the difference of the two
//! values compared, errors treated as independent.

use crate::msd::{ExponentPoint, MsdPoint};
use serde::{Deserialize, Serialize};

/// A value at a position with its standard error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Valued {
    pub x: f64,
    pub value: f64,
    pub err: f64,
}

fn apart(a: &Valued, b: &Valued, k: f64) -> bool {
    a.value - b.value > k * (a.err * a.err + b.err * b.err).sqrt()
}

/// The significant local maxima of a sequence ordered by `x`, by hysteresis: a
/// maximum counts once the values have risen to it from the lowest value since the
/// last counted minimum (or the start) by more than `k` combined errors and then
/// fallen from it by more than `k` combined errors. A maximum at either end of the
/// sequence is not one (the grid may stop on a slope).
pub fn significant_maxima(points: &[Valued], k: f64) -> Vec<Valued> {
    let mut maxima = Vec::new();
    let Some(first) = points.first() else { return maxima };
    // `floor`: the lowest value before the current top; `run_min`: the lowest since
    // the phase began.
    let (mut floor, mut top, mut low, mut run_min) = (*first, *first, *first, *first);
    let mut rising = true;
    for p in &points[1..] {
        if rising {
            if p.value > top.value {
                floor = run_min;
                top = *p;
            } else if apart(&top, p, k) && apart(&top, &floor, k) {
                maxima.push(top);
                rising = false;
                low = *p;
            }
            if p.value < run_min.value {
                run_min = *p;
            }
        } else if p.value < low.value {
            low = *p;
        } else if apart(p, &low, k) {
            rising = true;
            floor = low;
            run_min = low;
            top = *p;
        }
    }
    maxima
}

/// The largest value (the global maximum) and its neighbours' positions, the bracket
/// within which the grid places it. `None` for an empty sequence.
pub fn largest(points: &[Valued]) -> Option<(Valued, f64, f64)> {
    let i = (0..points.len()).max_by(|&a, &b| points[a].value.total_cmp(&points[b].value))?;
    let lo = if i > 0 { points[i - 1].x } else { points[i].x };
    let hi = if i + 1 < points.len() { points[i + 1].x } else { points[i].x };
    Some((points[i], lo, hi))
}

/// The first local maximum of an MSD curve in `[t_from, t_to]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MsdMaximum {
    pub t: f64,
    pub msd: f64,
    pub msd_err: f64,
    /// The lowest MSD within a decade after it.
    pub dip: f64,
    /// `(msd - dip)` in units of its combined error (infinite with no errors).
    pub depth_sigmas: f64,
}

/// The first lag in `[t_from, t_to]` where the MSD stops increasing (not above the
/// next lag), with the depth of the dip that follows within a decade. `None` when
/// the MSD increases throughout.
pub fn msd_local_maximum(points: &[MsdPoint], t_from: f64, t_to: f64) -> Option<MsdMaximum> {
    let i = (0..points.len().saturating_sub(1))
        .find(|&i| points[i].t >= t_from && points[i].t <= t_to && points[i + 1].msd <= points[i].msd)?;
    let p = points[i];
    let dip = points[i + 1..]
        .iter()
        .take_while(|q| q.t <= 10.0 * p.t)
        .min_by(|a, b| a.msd.total_cmp(&b.msd))
        .copied()
        .unwrap_or(points[i + 1]);
    let e = (p.msd_err.powi(2) + dip.msd_err.powi(2)).sqrt();
    let depth_sigmas = if e > 0.0 { (p.msd - dip.msd) / e } else { f64::INFINITY };
    Some(MsdMaximum { t: p.t, msd: p.msd, msd_err: p.msd_err, dip: dip.msd, depth_sigmas })
}

/// The longest run of consecutive local exponents below `threshold` by more than `k`
/// errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpanBelow {
    /// First and last window centre of the run.
    pub t_from: f64,
    pub t_to: f64,
    /// Decades from the first window's first lag to the last window's last lag.
    pub decades: f64,
    /// The run's smallest exponent.
    pub gamma_min: f64,
}

/// See [`SpanBelow`]; `None` when no exponent is below.
pub fn span_below(gamma: &[ExponentPoint], threshold: f64, k: f64) -> Option<SpanBelow> {
    let below = |g: &ExponentPoint| g.gamma + k * g.gamma_err < threshold;
    let mut best: Option<(usize, usize)> = None;
    let mut i = 0;
    while i < gamma.len() {
        if !below(&gamma[i]) {
            i += 1;
            continue;
        }
        let mut j = i;
        while j + 1 < gamma.len() && below(&gamma[j + 1]) {
            j += 1;
        }
        let span = |a: usize, b: usize| (gamma[b].t_max / gamma[a].t_min).log10();
        if best.is_none_or(|(a, b)| span(i, j) > span(a, b)) {
            best = Some((i, j));
        }
        i = j + 1;
    }
    let (a, b) = best?;
    Some(SpanBelow {
        t_from: gamma[a].t,
        t_to: gamma[b].t,
        decades: (gamma[b].t_max / gamma[a].t_min).log10(),
        gamma_min: gamma[a..=b].iter().map(|g| g.gamma).fold(f64::INFINITY, f64::min),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq(v: &[f64], e: f64) -> Vec<Valued> {
        v.iter().enumerate().map(|(i, &value)| Valued { x: i as f64, value, err: e }).collect()
    }

    #[test]
    fn one_and_two_maxima() {
        let one = seq(&[1.0, 2.0, 3.0, 4.0, 3.5, 1.0], 0.1);
        let m = significant_maxima(&one, 2.0);
        assert_eq!(m.len(), 1);
        assert_eq!(m[0].x, 3.0);
        let two = seq(&[1.0, 3.0, 2.0, 1.5, 2.5, 4.0, 0.5], 0.1);
        let m = significant_maxima(&two, 2.0);
        assert_eq!(m.iter().map(|m| m.x).collect::<Vec<_>>(), vec![1.0, 5.0]);
    }

    #[test]
    fn dips_within_the_errors_and_edges_are_not_maxima() {
        // The dip at 2 is 0.2 deep with combined errors 0.14: 1.4 sigma, not 2.
        let v = seq(&[1.0, 3.0, 2.8, 3.1, 1.0], 0.1);
        assert_eq!(significant_maxima(&v, 2.0).len(), 1);
        // Falling from the first point: no rise, no maximum; rising to the end: none.
        assert!(significant_maxima(&seq(&[4.0, 3.0, 2.0, 1.0], 0.1), 2.0).is_empty());
        assert!(significant_maxima(&seq(&[1.0, 2.0, 3.0], 0.1), 2.0).is_empty());
        assert!(significant_maxima(&[], 2.0).is_empty());
        // Large errors: nothing is significant.
        assert!(significant_maxima(&seq(&[1.0, 2.0, 1.0], 1.0), 2.0).is_empty());
    }

    #[test]
    fn the_largest_value_and_its_bracket() {
        let (m, lo, hi) = largest(&seq(&[1.0, 5.0, 2.0], 0.1)).unwrap();
        assert_eq!((m.x, lo, hi), (1.0, 0.0, 2.0));
        let (m, lo, hi) = largest(&seq(&[1.0, 2.0], 0.1)).unwrap();
        assert_eq!((m.x, lo, hi), (1.0, 0.0, 1.0));
        assert!(largest(&[]).is_none());
    }

    fn msd(v: &[(f64, f64)]) -> Vec<MsdPoint> {
        v.iter().map(|&(t, msd)| MsdPoint { t, msd, msd_err: 0.5 }).collect()
    }

    #[test]
    fn the_msd_maximum_is_the_first_stop_of_growth() {
        let c = msd(&[(1.0, 1.0), (3.0, 10.0), (10.0, 20.0), (30.0, 15.0), (100.0, 18.0), (300.0, 40.0)]);
        let m = msd_local_maximum(&c, 1.0, 1000.0).unwrap();
        assert_eq!((m.t, m.msd, m.dip), (10.0, 20.0, 15.0));
        assert!((m.depth_sigmas - 5.0 / 0.5f64.sqrt()).abs() < 1e-12);
        let growing = msd(&[(1.0, 1.0), (10.0, 2.0), (100.0, 3.0)]);
        assert!(msd_local_maximum(&growing, 1.0, 1000.0).is_none());
        // Outside the range: not found.
        assert!(msd_local_maximum(&c, 20.0, 1000.0).is_none());
    }

    fn exps(v: &[(f64, f64)]) -> Vec<ExponentPoint> {
        v.iter()
            .map(|&(t, gamma)| ExponentPoint {
                t,
                gamma,
                gamma_err: 0.01,
                t_min: t / 10f64.powf(0.25),
                t_max: t * 10f64.powf(0.25),
                n_points: 5,
            })
            .collect()
    }

    #[test]
    fn the_longest_run_below() {
        let g = exps(&[(1.0, 0.9), (10.0, 0.5), (100.0, 0.4), (1e3, 0.7), (1e4, 0.5), (1e5, 0.9)]);
        let s = span_below(&g, 0.581, 2.0).unwrap();
        assert_eq!((s.t_from, s.t_to, s.gamma_min), (10.0, 100.0, 0.4));
        assert!((s.decades - 1.5).abs() < 1e-12);
        // 0.57 +- 0.01 is not below 0.581 by 2 errors.
        assert!(span_below(&exps(&[(1.0, 0.57)]), 0.581, 2.0).is_none());
    }
}
