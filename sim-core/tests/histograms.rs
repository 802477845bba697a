//! The displacement histograms against exact results and against the MSD sums of
//! the same pairs: with no discs every pair of lag t lies in the bin of
//! 2R|sin(t/2R)|; at every lag the counts add up to the sums' pair count; the
//! second moment read off the bins (edges as bounds) brackets the MSD; histograms
//! survive checkpoints bit for bit; and a run's summed histograms do not depend on
//! the thread count.

use sim_core::histogram::BinEdges;
use sim_core::{
    CellCache, DisplacementHistogram, Geometry, MsdAccumulator, NoObserver, Params, Radius, Rule, RunLimit, Tracer,
    simulate, simulation_seeds,
};

/// The bins a pair of exact length `r` may land in: its own, or a neighbour when
/// `r^2` lies within roundoff (1e-9 relative) of an edge, where the computed
/// position difference may fall on either side. Also says whether that happened.
fn allowed_bins(e: &BinEdges, r: f64) -> (Vec<usize>, bool) {
    let r2 = r * r;
    let near = |x: f64| (r2 - x).abs() <= 1e-9 * x;
    let bin = e.bin_of(r2);
    let mut bins = vec![bin];
    let mut on_edge = false;
    if bin > 0 && near(e.r2[bin - 1]) {
        bins.push(bin - 1);
        on_edge = true;
    }
    if bin < e.r2.len() && near(e.r2[bin]) {
        bins.push(bin + 1);
        on_edge = true;
    }
    // r = 0 (a whole number of turns) is below the first edge however it rounds.
    (bins, on_edge)
}

/// Checks every count of `h` (over `taus`) lies in the bin of `exact(t)`; returns
/// how many lags had their length on an edge.
fn check_exact_bins(h: &DisplacementHistogram, taus: &[f64], exact: impl Fn(f64) -> f64, what: &str) -> usize {
    let mut on_edges = 0;
    for (k, &t) in taus.iter().enumerate() {
        let (bins, on_edge) = allowed_bins(h.edges(), exact(t));
        on_edges += usize::from(on_edge);
        assert!(h.row(k).next().is_some(), "{what}: no pair at lag {t}");
        for (bin, count) in h.row(k) {
            assert!(
                bins.contains(&(bin as usize)),
                "{what}: {count} pairs at lag {t} in bin {bin}, not in {bins:?} (|dr| = {})",
                exact(t)
            );
        }
    }
    on_edges
}

#[test]
fn with_no_discs_every_count_lies_in_the_bin_of_the_free_circle() {
    for (r, bins) in [(0.3, 8), (1.0, 8), (2.0, 64), (25.0, 3)] {
        let params = Params {
            lags_per_decade: 7,
            hist_bins_per_decade: bins,
            ..Params::new(Rule::WallFollow, 0.0, Radius::Finite(r), 2000.0)
        };
        let res = simulate(&params, 3, 9).expect("valid parameters");
        let taus: Vec<f64> = res.ta.iter().map(|row| row.t).collect();
        let chord = |t: f64| (2.0 * r * (t / (2.0 * r)).sin()).abs();
        for (name, h) in [("EA", &res.ea_hist), ("TA", &res.ta_hist)] {
            let h = h.as_ref().expect("histograms are kept");
            assert_eq!(h.bins_per_decade(), bins);
            check_exact_bins(h, &taus, chord, &format!("R = {r}, {name}"));
        }
    }
}

#[test]
fn with_no_discs_straight_lines_land_on_the_edges_they_reach() {
    // Lags 0.01 * 10^(k/10) and edges 10^(-3 + i/8) coincide every half decade
    // (|dr| = t exactly on a straight line): there the computed length may round to
    // either side of the edge. Periodic box: positions are not wrapped.
    for geometry in [Geometry::Plane, Geometry::Periodic { side: 50.0 }] {
        let params = Params { geometry, ..Params::new(Rule::Specular, 0.0, Radius::Infinite, 5e4) };
        let res = simulate(&params, 2, 3).expect("valid parameters");
        let taus: Vec<f64> = res.ta.iter().map(|row| row.t).collect();
        let mut on_edges = 0;
        for (name, h) in [("EA", &res.ea_hist), ("TA", &res.ta_hist)] {
            on_edges += check_exact_bins(h.as_ref().expect("kept"), &taus, |t| t, name);
        }
        // 0.01, 0.0316, ..., 3.16e4: 14 lags on an edge, in EA and TA.
        assert_eq!(on_edges, 2 * 14, "{geometry:?}");
    }
}

/// The counts of every lag add up to the sums' pair count (orbit pairs included).
fn assert_totals_match(acc: &MsdAccumulator, what: &str) {
    let h = acc.hist.as_ref().expect("histograms are kept");
    assert_eq!(h.lags(), acc.taus.len());
    for k in 0..acc.taus.len() {
        assert_eq!(h.total(k), u128::from(acc.totals(k).count), "{what}: lag {}", acc.taus[k]);
    }
}

/// The second moment from the bins, with each pair at its bin's lower and upper
/// edge, brackets the MSD sum of the same pairs (bins are compared in r^2, so this
/// holds pair by pair; the sums round at 1e-12).
fn assert_second_moment_bracketed(acc: &MsdAccumulator, what: &str) {
    let h = acc.hist.as_ref().expect("histograms are kept");
    let e = h.edges();
    for k in 0..acc.taus.len() {
        let (mut lo, mut hi) = (0.0, 0.0);
        for (bin, count) in h.row(k) {
            let bin = bin as usize;
            lo += count as f64 * if bin == 0 { 0.0 } else { e.r2[bin - 1] };
            hi += count as f64 * e.r2.get(bin).copied().unwrap_or(f64::INFINITY);
        }
        let sum = acc.totals(k).sum_r2;
        assert!(
            lo <= sum * (1.0 + 1e-12) && sum <= hi * (1.0 + 1e-12),
            "{what}: lag {}: {lo} <= {sum} <= {hi}",
            acc.taus[k]
        );
    }
}

#[test]
fn counts_add_up_to_the_msd_count_and_bracket_its_sum() {
    // Diffusive, localised and orbiting tracers (the last two finish on eternal
    // orbits, whose pairs are counted rather than sampled), wall-follow and specular.
    let configs = [
        (Rule::WallFollow, 0.3, Radius::Finite(1.0)),
        (Rule::WallFollow, 0.5, Radius::Finite(0.5)),
        (Rule::WallFollow, 0.02, Radius::Finite(0.5)),
        (Rule::Specular, 0.1, Radius::Finite(2.0)),
        (Rule::Specular, 0.05, Radius::Infinite),
    ];
    let mut orbit_pairs = 0;
    for (rule, density, radius) in configs {
        let params = Params { equilibrate: 10.0, ..Params::new(rule, density, radius, 3000.0) };
        for i in 0..6 {
            let seeds = simulation_seeds(77, i);
            let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
            let mut tracer = Tracer::new(params, seeds, &mut cache).expect("a start");
            tracer.run(&mut cache, RunLimit::default(), &mut NoObserver);
            let what = format!("{rule:?} n* = {density} R = {radius}, tracer {i}");
            for acc in [&tracer.sampler().ea, &tracer.sampler().ta] {
                assert_totals_match(acc, &what);
                assert_second_moment_bracketed(acc, &what);
            }
            orbit_pairs += tracer.sampler().ta.lags.iter().map(|l| l.orbit_pairs).sum::<u64>();
        }
        // And summed over an ensemble, against its rows.
        let res = simulate(&params, 5, 78).expect("valid");
        for (rows, h) in [(&res.ea, &res.ea_hist), (&res.ta, &res.ta_hist)] {
            let h = h.as_ref().expect("kept");
            for (k, row) in rows.iter().enumerate() {
                assert_eq!(h.total(k), u128::from(row.count), "{rule:?} n* = {density}: lag {}", row.t);
            }
        }
    }
    assert!(orbit_pairs > 0, "no tracer ended on an eternal orbit: the counted pairs went untested");
}

#[test]
fn histograms_survive_checkpoints_and_threads_bit_for_bit() {
    let params = Params::new(Rule::WallFollow, 0.3, Radius::Finite(1.0), 2000.0);
    let seeds = simulation_seeds(5, 1);
    let mut cache = CellCache::new(Tracer::disorder_for(&params, &seeds));
    let mut straight = Tracer::new(params, seeds, &mut cache).expect("a start");
    let mut stopped = straight.clone();
    straight.run(&mut cache, RunLimit::default(), &mut NoObserver);
    for until in [1.5, 37.0, 400.25, 1999.0] {
        stopped.run(&mut cache, RunLimit { until: Some(until), max_events: None }, &mut NoObserver);
        let text = serde_json::to_string(&stopped).expect("serialises");
        stopped = serde_json::from_str(&text).expect("reads back");
        stopped.validate(&mut cache).expect("a checkpoint of a real run passes its check");
    }
    stopped.run(&mut cache, RunLimit::default(), &mut NoObserver);
    assert_eq!(stopped, straight);
    assert!(straight.sampler().ta.hist.as_ref().is_some_and(|h| (0..h.lags()).any(|k| h.row(k).count() > 3)));

    let runs: Vec<_> = [1, 3]
        .iter()
        .map(|&n| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(n).build().expect("thread pool");
            let res = pool.install(|| simulate(&params, 7, 11)).expect("valid");
            serde_json::to_string(&(res.ea_hist, res.ta_hist)).expect("serialises")
        })
        .collect();
    assert_eq!(runs[0], runs[1]);
}

#[test]
fn no_histograms_when_turned_off_and_the_msd_unchanged() {
    let on = Params::new(Rule::WallFollow, 0.2, Radius::Finite(1.5), 1000.0);
    let off = Params { hist_bins_per_decade: 0, ..on };
    let (a, b) = (simulate(&on, 4, 2).expect("valid"), simulate(&off, 4, 2).expect("valid"));
    assert!(b.ea_hist.is_none() && b.ta_hist.is_none());
    assert!(b.tracers.iter().all(|t| t.ta.hist.is_none()));
    assert_eq!(a.ea, b.ea);
    assert_eq!(a.ta, b.ta);
    // A state without histograms serialises as before they existed: no key for them.
    let seeds = simulation_seeds(2, 0);
    let mut cache = CellCache::new(Tracer::disorder_for(&off, &seeds));
    let t = Tracer::new(off, seeds, &mut cache).expect("a start");
    let text = serde_json::to_string(&t).expect("serialises");
    assert!(!text.contains("hist"), "{text:.300}");
}
