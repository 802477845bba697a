//! Displacement histograms: for every lag of the grid, integer counts of the
//! displacement length `|r(t0 + t) - r(t0)|` in log-spaced bins (the self part of
//! the van Hove function, integrated over angle). They are fed the same `r^2` as the
//! MSD sums, and merged by integer addition, so any order or grouping of merges
//! gives the same counts.
//!
//! Bins, for `b` bins per decade (`1..=`[`MAX_BINS_PER_DECADE`]): `K = 11 b + 1`
//! edges `10^(-3 + i/b)`, `i = 0..K`, from 1e-3 to 1e8 disc radii, and `K + 1` bins:
//! bin 0 below the first edge, bin `j` from edge `j - 1` (included) to edge `j`
//! (excluded), bin `K` at or above the last edge. A value equal to an edge is counted
//! in the bin above it. Pairs are binned by their `r^2` against the squared edges (as
//! f64), from an index guessed from `r^2`'s exponent bits: no square root or
//! logarithm per pair.
//!
//! On the wire, counts are sparse: per lag, its non-zero bins in increasing order,
//! and a histogram read from text keeps that form, so its memory stays in proportion
//! to the text. A lag counted into holds its counts from its lowest to its highest
//! non-zero bin, so that a pair is counted at an index (the sampler counts several
//! pairs per event). Either way, memory grows with the span of bins the pairs met,
//! not with every bin of every lag.
//!
//! It knows nothing of samplers, tracers or documents.

use crate::math::pow10;
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// Bins per decade unless told otherwise (`meander simulate`, a campaign spec).
pub const DEFAULT_BINS_PER_DECADE: u32 = 8;
/// The most bins per decade (0 turns histograms off).
pub const MAX_BINS_PER_DECADE: u32 = 64;
/// The first and last edges, as powers of ten (in disc radii).
pub const FIRST_EDGE_DECADE: i32 = -3;
pub const LAST_EDGE_DECADE: i32 = 8;

/// One lag's non-zero bins: `(bin, count)`, bins increasing, counts > 0.
pub type SparseRow = Vec<(u32, u64)>;

/// One lag's counts in memory. As read from text, its non-zero bins, so that a
/// document's memory stays in proportion to its length; once counted into, its
/// counts from its lowest to its highest non-zero bin (both non-zero), so that a
/// pair is counted at an index. Rows are equal when their non-zero bins are.
#[derive(Clone, Debug)]
enum Row {
    Sparse(SparseRow),
    Dense { first: u32, counts: Vec<u64> },
}

impl Default for Row {
    fn default() -> Row {
        Row::Dense { first: 0, counts: Vec::new() }
    }
}

impl PartialEq for Row {
    fn eq(&self, o: &Row) -> bool {
        self.non_zero().eq(o.non_zero())
    }
}

impl Row {
    /// Counts `n > 0` pairs in bin `bin`.
    #[inline]
    fn add(&mut self, bin: u32, n: u64) {
        debug_assert!(n > 0, "a row only takes positive counts");
        if let Row::Dense { first, counts } = self
            && let Some(c) = bin.checked_sub(*first).and_then(|i| counts.get_mut(i as usize))
        {
            *c += n;
            return;
        }
        self.grow_to_add(bin, n);
    }

    /// [`Row::add`] for a bin outside the dense row, or to a sparse one.
    #[cold]
    fn grow_to_add(&mut self, bin: u32, n: u64) {
        self.cover(bin, bin);
        self.add(bin, n);
    }

    /// Adds `o`'s counts, the row grown at most once to hold them.
    fn merge(&mut self, o: &Row) {
        let mut bins = o.non_zero();
        let Some((lo, _)) = bins.next() else { return };
        let hi = bins.last().map_or(lo, |e| e.0);
        self.cover(lo, hi);
        for (bin, count) in o.non_zero() {
            self.add(bin, count);
        }
    }

    /// Makes the row dense over its bins and `lo..=hi`, its memory exactly that,
    /// unless it is already dense over them.
    fn cover(&mut self, lo: u32, hi: u32) {
        if let Row::Dense { first, counts } = self
            && !counts.is_empty()
            && *first <= lo
            && (hi - *first) < counts.len() as u32
        {
            return;
        }
        let (lo, hi) = self.non_zero().fold((lo, hi), |(lo, hi), (b, _)| (lo.min(b), hi.max(b)));
        let mut counts = vec![0; (hi - lo) as usize + 1];
        for (b, c) in self.non_zero() {
            counts[(b - lo) as usize] = c;
        }
        *self = Row::Dense { first: lo, counts };
    }

    /// The non-zero bins, increasing.
    fn non_zero(&self) -> impl Iterator<Item = (u32, u64)> + '_ {
        let (sparse, first, counts): (&[(u32, u64)], u32, &[u64]) = match self {
            Row::Sparse(sparse) => (sparse, 0, &[]),
            Row::Dense { first, counts } => (&[], *first, counts),
        };
        let dense = (first..).zip(counts.iter().copied()).filter(|e| e.1 > 0);
        sparse.iter().copied().chain(dense)
    }

    fn heap_bytes(&self) -> usize {
        match self {
            Row::Sparse(sparse) => sparse.capacity() * std::mem::size_of::<(u32, u64)>(),
            Row::Dense { counts, .. } => counts.capacity() * std::mem::size_of::<u64>(),
        }
    }
}

impl Serialize for Row {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.non_zero())
    }
}

/// The edges of one bins-per-decade setting, computed once per process.
#[derive(Debug)]
pub struct BinEdges {
    /// The edges in `|dr|`, increasing.
    pub r: Box<[f64]>,
    /// The edges squared (what `r^2` is compared with).
    pub r2: Box<[f64]>,
    /// `bin ~ scale * log2(r^2) + offset`: the first guess of [`BinEdges::bin_of`].
    scale: f64,
    offset: f64,
}

impl BinEdges {
    /// The edges for `bins_per_decade` in `1..=MAX_BINS_PER_DECADE`.
    pub fn of(bins_per_decade: u32) -> &'static BinEdges {
        static TABLES: [OnceLock<BinEdges>; MAX_BINS_PER_DECADE as usize] =
            [const { OnceLock::new() }; MAX_BINS_PER_DECADE as usize];
        assert!((1..=MAX_BINS_PER_DECADE).contains(&bins_per_decade), "bins per decade out of range");
        TABLES[bins_per_decade as usize - 1].get_or_init(|| BinEdges::compute(bins_per_decade))
    }

    fn compute(b: u32) -> BinEdges {
        let b = i64::from(b);
        let first = i64::from(FIRST_EDGE_DECADE) * b;
        let last = i64::from(LAST_EDGE_DECADE) * b;
        // One rounding in the exponent (none at whole decades), one in libm's pow.
        let r: Box<[f64]> = (first..=last).map(|i| pow10(i as f64 / b as f64)).collect();
        let r2 = r.iter().map(|e| e * e).collect();
        // bin = floor(b (log10 r + 3)) + 1 and log10 r = log10(2)/2 log2(r^2); the
        // bit pattern's log2 is low by 0 to 0.086, so half of that is added.
        let scale = 0.5 * b as f64 * std::f64::consts::LOG10_2;
        let offset = scale * 0.043 - first as f64 + 1.0;
        BinEdges { r, r2, scale, offset }
    }

    /// The number of bins, `K + 1` for `K` edges.
    pub fn bins(&self) -> usize {
        self.r.len() + 1
    }

    /// The bin of a pair with squared displacement `r2`: the number of edges whose
    /// square is at most `r2`. Exact whatever the guess: the guess (off by at most
    /// about one bin at 64 per decade) is only where the comparisons start.
    #[inline]
    pub fn bin_of(&self, r2: f64) -> usize {
        let edges = &self.r2;
        let k = edges.len();
        // log2 of a positive normal f64 to within 0.086: its bits read as a number.
        let log2 = r2.to_bits() as f64 * (1.0 / (1u64 << 52) as f64) - 1023.0;
        let guess = self.scale * log2 + self.offset;
        // `as` saturates (and takes NaN to 0): always an index in 0..=k.
        let mut j = (guess.max(0.0) as usize).min(k);
        while j < k && r2 >= edges[j] {
            j += 1;
        }
        while j > 0 && r2 < edges[j - 1] {
            j -= 1;
        }
        j
    }
}

/// Why a histogram cannot be read or merged.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum HistogramError {
    #[error("bins_per_decade = {0}: must be between 1 and {MAX_BINS_PER_DECADE}")]
    BinsPerDecade(u32),
    #[error("lag {lag}: bin {bin} is beyond the last bin ({last})")]
    BinOutOfRange { lag: usize, bin: u32, last: usize },
    #[error("lag {lag}: bins are not listed once each in increasing order")]
    Unordered { lag: usize },
    #[error("lag {lag}: bin {bin} is listed with a zero count (only non-zero bins are listed)")]
    ZeroCount { lag: usize, bin: u32 },
    #[error("cannot merge histograms of {0} and {1} bins per decade")]
    OtherBins(u32, u32),
    #[error("cannot merge histograms over {0} and {1} lags")]
    OtherLags(usize, usize),
}

/// Counts of displacement lengths per lag (see the module doc).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(try_from = "HistogramText")]
pub struct DisplacementHistogram {
    bins_per_decade: u32,
    rows: Vec<Row>,
    edges: Edges,
}

/// [`BinEdges`] by reference, equal when the bins per decade are (they are a pure
/// function of it).
#[derive(Clone, Copy, Debug)]
struct Edges(&'static BinEdges);

impl PartialEq for Edges {
    fn eq(&self, o: &Edges) -> bool {
        std::ptr::eq(self.0, o.0)
    }
}

/// The JSON form: `{"bins_per_decade": b, "lags": [[[bin, count], ...], ...]}`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct HistogramText {
    bins_per_decade: u32,
    lags: Vec<SparseRow>,
}

impl TryFrom<HistogramText> for DisplacementHistogram {
    type Error = HistogramError;
    fn try_from(t: HistogramText) -> Result<DisplacementHistogram, HistogramError> {
        if !(1..=MAX_BINS_PER_DECADE).contains(&t.bins_per_decade) {
            return Err(HistogramError::BinsPerDecade(t.bins_per_decade));
        }
        let edges = BinEdges::of(t.bins_per_decade);
        let last = edges.bins() - 1;
        for (lag, row) in t.lags.iter().enumerate() {
            if row.windows(2).any(|w| w[0].0 >= w[1].0) {
                return Err(HistogramError::Unordered { lag });
            }
            if let Some(&(bin, _)) = row.iter().find(|e| e.0 as usize > last) {
                return Err(HistogramError::BinOutOfRange { lag, bin, last });
            }
            if let Some(&(bin, _)) = row.iter().find(|e| e.1 == 0) {
                return Err(HistogramError::ZeroCount { lag, bin });
            }
        }
        let rows = t.lags.into_iter().map(Row::Sparse).collect();
        Ok(DisplacementHistogram { bins_per_decade: t.bins_per_decade, rows, edges: Edges(edges) })
    }
}

impl Serialize for DisplacementHistogram {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct Text<'a> {
            bins_per_decade: u32,
            lags: &'a [Row],
        }
        Text { bins_per_decade: self.bins_per_decade, lags: &self.rows }.serialize(s)
    }
}

impl DisplacementHistogram {
    /// Empty counts over `lags` lags (`bins_per_decade` in `1..=MAX_BINS_PER_DECADE`).
    pub fn new(bins_per_decade: u32, lags: usize) -> DisplacementHistogram {
        DisplacementHistogram {
            bins_per_decade,
            rows: vec![Row::default(); lags],
            edges: Edges(BinEdges::of(bins_per_decade)),
        }
    }

    pub fn bins_per_decade(&self) -> u32 {
        self.bins_per_decade
    }

    pub fn edges(&self) -> &'static BinEdges {
        self.edges.0
    }

    pub fn lags(&self) -> usize {
        self.rows.len()
    }

    /// Lag `lag`'s non-zero bins, increasing.
    pub fn row(&self, lag: usize) -> impl Iterator<Item = (u32, u64)> + '_ {
        self.rows[lag].non_zero()
    }

    /// Counts a pair of lag `lag` with squared displacement `r2`.
    #[inline]
    pub fn add(&mut self, lag: usize, r2: f64) {
        self.add_many(lag, r2, 1);
    }

    /// Counts `n` pairs of lag `lag`, all with squared displacement `r2`.
    #[inline]
    pub fn add_many(&mut self, lag: usize, r2: f64, n: u64) {
        self.add_many_in_bin(lag, self.edges.0.bin_of(r2) as u32, n);
    }

    /// Counts `n` pairs of lag `lag` in bin `bin`, found before by
    /// [`BinEdges::bin_of`] (for a displacement counted again and again).
    #[inline]
    pub(crate) fn add_many_in_bin(&mut self, lag: usize, bin: u32, n: u64) {
        debug_assert!((bin as usize) < self.edges.0.bins(), "bin {bin} beyond the last");
        if n > 0 {
            self.rows[lag].add(bin, n);
        }
    }

    /// Adds `o`'s counts to these: the same counts whatever the order and grouping.
    pub fn merge(&mut self, o: &DisplacementHistogram) -> Result<(), HistogramError> {
        if self.bins_per_decade != o.bins_per_decade {
            return Err(HistogramError::OtherBins(self.bins_per_decade, o.bins_per_decade));
        }
        if self.rows.len() != o.rows.len() {
            return Err(HistogramError::OtherLags(self.rows.len(), o.rows.len()));
        }
        for (a, b) in self.rows.iter_mut().zip(&o.rows) {
            a.merge(b);
        }
        Ok(())
    }

    /// The pairs counted at lag `lag` (as u128: the counts of a damaged state, whose
    /// totals are being checked, may add up past u64).
    pub fn total(&self, lag: usize) -> u128 {
        self.rows[lag].non_zero().map(|e| u128::from(e.1)).sum()
    }

    /// Bytes of memory its counts take (beside the struct itself).
    pub fn heap_bytes(&self) -> usize {
        self.rows.capacity() * std::mem::size_of::<Row>() + self.rows.iter().map(Row::heap_bytes).sum::<usize>()
    }

    /// Lag `lag`'s counts, every bin (`K + 1` of them).
    pub fn dense_row(&self, lag: usize) -> Vec<u64> {
        let mut out = vec![0; self.edges.0.bins()];
        for (bin, count) in self.rows[lag].non_zero() {
            out[bin as usize] = count;
        }
        out
    }
}

/// A bound on the JSON of a histogram over lags `taus` whose lag `k` counts at most
/// `pairs[k]` pairs, each no longer than its lag (the swimmer moves at unit speed):
/// `(bytes, quotes)`. Lag `k` has at most as many non-zero bins as there are bins up
/// to its lag's, and as pairs; each is written `[bin,count],`, and the counts, which
/// add up to at most the pairs, have at most [`most_digits`] digits in all.
pub fn json_bound(bins_per_decade: u32, taus: &[f64], pairs: &[u64]) -> (u64, u64) {
    let edges = BinEdges::of(bins_per_decade);
    // `{"bins_per_decade":64,"lags":[` and `]}`, with the key and comma before it.
    let (mut bytes, quotes) = (48, 6);
    for (&t, &n) in taus.iter().zip(pairs) {
        // Roundoff may put a pair of length t a little above it.
        let reach = t * (1.0 + 1e-9);
        let bins = edges.bin_of(reach * reach) as u64 + 1;
        let entries = bins.min(n);
        bytes += 3 + entries * (4 + digits(bins - 1)) + most_digits(entries, n);
    }
    (bytes, quotes)
}

fn digits(x: u64) -> u64 {
    u64::from(x.checked_ilog10().unwrap_or(0) + 1)
}

/// The most decimal digits `n` counts of at least 1 that add up to at most `p` can
/// have in all (`n <= p`): each starts at one digit, and the cheapest extra digits
/// (9 more pairs for a second, 90 for a third, ...) are bought first.
pub fn most_digits(n: u64, p: u64) -> u64 {
    let (mut total, mut left, mut cost) = (n, p.saturating_sub(n), 9u64);
    loop {
        let more = (left / cost).min(n);
        total += more;
        if more < n {
            return total;
        }
        left -= more * cost;
        cost = cost.saturating_mul(10);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn next(state: &mut u64) -> u64 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        *state
    }

    /// The bin by definition: how many squared edges are at most `r2`.
    fn bin_by_counting(e: &BinEdges, r2: f64) -> usize {
        e.r2.iter().filter(|&&x| x <= r2).count()
    }

    #[test]
    fn edges_span_1e_minus_3_to_1e8_with_whole_decades_exact() {
        for b in [1, 3, 8, 64] {
            let e = BinEdges::of(b);
            assert_eq!(e.r.len(), 11 * b as usize + 1);
            assert_eq!(e.bins(), 11 * b as usize + 2);
            assert_eq!(e.r[0], 1e-3);
            assert_eq!(*e.r.last().unwrap(), 1e8);
            assert_eq!(e.r[3 * b as usize], 1.0);
            assert!(e.r.windows(2).all(|w| w[0] < w[1]) && e.r2.windows(2).all(|w| w[0] < w[1]));
            let ratio = 10f64.powf(1.0 / b as f64);
            assert!(e.r.windows(2).all(|w| (w[1] / w[0] / ratio - 1.0).abs() < 1e-12));
        }
    }

    #[test]
    fn a_value_on_an_edge_is_counted_above_it() {
        for b in [1, 8, 64] {
            let e = BinEdges::of(b);
            for (i, &x) in e.r2.iter().enumerate() {
                assert_eq!(e.bin_of(x), i + 1, "b = {b}: on edge {i}");
                assert_eq!(e.bin_of(next_down(x)), i, "b = {b}: just below edge {i}");
                assert_eq!(e.bin_of(next_up(x)), i + 1, "b = {b}: just above edge {i}");
            }
            assert_eq!(e.bin_of(0.0), 0);
            assert_eq!(e.bin_of(f64::MIN_POSITIVE / 4.0), 0);
            assert_eq!(e.bin_of(f64::MAX), e.bins() - 1);
            assert_eq!(e.bin_of(f64::INFINITY), e.bins() - 1);
        }
    }

    fn next_up(x: f64) -> f64 {
        f64::from_bits(x.to_bits() + 1)
    }
    fn next_down(x: f64) -> f64 {
        f64::from_bits(x.to_bits() - 1)
    }

    #[test]
    fn the_guess_never_changes_the_bin() {
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        for b in [1, 2, 7, 8, 13, 64] {
            let e = BinEdges::of(b);
            for _ in 0..200_000 {
                // Log-uniform over 1e-12 to 1e20 (beyond both ends).
                let u = (next(&mut s) >> 11) as f64 / (1u64 << 53) as f64;
                let r2 = pow10(-12.0 + 32.0 * u);
                assert_eq!(e.bin_of(r2), bin_by_counting(e, r2), "b = {b}, r2 = {r2:e}");
            }
        }
    }

    #[test]
    fn merging_in_any_order_and_grouping_gives_the_same_counts() {
        let mut s = 17u64;
        let parts: Vec<DisplacementHistogram> = (0..6)
            .map(|_| {
                let mut h = DisplacementHistogram::new(8, 5);
                for _ in 0..(next(&mut s) % 300) {
                    let lag = (next(&mut s) % 5) as usize;
                    let r2 = pow10(-8.0 + 20.0 * (next(&mut s) % 1000) as f64 / 1000.0);
                    h.add_many(lag, r2, next(&mut s) % 3);
                }
                h
            })
            .collect();
        let fold = |order: &[usize]| {
            let mut h = DisplacementHistogram::new(8, 5);
            for &i in order {
                h.merge(&parts[i]).unwrap();
            }
            h
        };
        let forward = fold(&[0, 1, 2, 3, 4, 5]);
        assert_eq!(fold(&[5, 3, 1, 0, 2, 4]), forward);
        // ((0 1) (2 3)) (4 5), grouped.
        let mut a = fold(&[0, 1]);
        a.merge(&fold(&[2, 3])).unwrap();
        let mut b = fold(&[4]);
        b.merge(&parts[5]).unwrap();
        a.merge(&b).unwrap();
        assert_eq!(a, forward);
        assert_eq!(serde_json::to_string(&a).unwrap(), serde_json::to_string(&forward).unwrap());
        assert!((0..5).map(|k| forward.total(k)).sum::<u128>() > 0);
    }

    #[test]
    fn a_row_is_the_same_whichever_end_it_grows_from() {
        let r2s = [4.0, 1e-10, 1e30, 4.0, 0.5];
        let (mut up, mut down) = (DisplacementHistogram::new(8, 1), DisplacementHistogram::new(8, 1));
        for &r2 in &r2s {
            up.add(0, r2);
        }
        for &r2 in r2s.iter().rev() {
            down.add(0, r2);
        }
        assert_eq!(up, down);
        assert_eq!(up.row(0).collect::<Vec<_>>(), [(0, 1), (23, 1), (27, 2), (89, 1)]);
        assert_eq!(up.total(0), 5);
    }

    #[test]
    fn a_histogram_read_from_text_takes_memory_in_proportion_to_it() {
        // Rows whose two bins lie at the ends of the range: dense, each would take
        // 706 counts; read, two entries.
        let row = "[[0,1],[705,1]]";
        let text = format!(r#"{{"bins_per_decade":64,"lags":[{}]}}"#, vec![row; 10_000].join(","));
        let h: DisplacementHistogram = serde_json::from_str(&text).unwrap();
        assert!(h.heap_bytes() <= 8 * text.len(), "{} bytes of memory for {} of text", h.heap_bytes(), text.len());
        let mut counted = DisplacementHistogram::new(64, 10_000);
        counted.merge(&h).unwrap();
        assert_eq!(counted, h);
        assert_eq!(serde_json::to_string(&counted).unwrap(), text);
    }

    #[test]
    fn json_is_sparse_and_reads_back_exactly() {
        let mut h = DisplacementHistogram::new(8, 3);
        h.add(0, 1e-10);
        h.add(0, 1e-10);
        h.add(2, 4.0);
        h.add_many(2, 1e30, 5);
        let text = serde_json::to_string(&h).unwrap();
        assert_eq!(text, r#"{"bins_per_decade":8,"lags":[[[0,2]],[],[[27,1],[89,5]]]}"#);
        let back: DisplacementHistogram = serde_json::from_str(&text).unwrap();
        assert_eq!(back, h);
        assert_eq!(back.dense_row(2).iter().sum::<u64>(), 6);
        assert_eq!(back.dense_row(2)[27], 1);
    }

    #[test]
    fn damaged_json_is_refused_with_the_reason() {
        let bad = |text: &str| serde_json::from_str::<DisplacementHistogram>(text).unwrap_err().to_string();
        assert!(bad(r#"{"bins_per_decade":0,"lags":[]}"#).contains("between 1 and 64"));
        assert!(bad(r#"{"bins_per_decade":65,"lags":[]}"#).contains("between 1 and 64"));
        assert!(bad(r#"{"bins_per_decade":8,"lags":[[[90,1]]]}"#).contains("beyond the last bin (89)"));
        assert!(bad(r#"{"bins_per_decade":8,"lags":[[],[[3,1],[3,1]]]}"#).contains("lag 1: bins are not listed"));
        assert!(bad(r#"{"bins_per_decade":8,"lags":[[[4,1],[3,1]]]}"#).contains("increasing order"));
        assert!(bad(r#"{"bins_per_decade":8,"lags":[[[4,0]]]}"#).contains("zero count"));
        assert!(bad(r#"{"bins_per_decade":8,"lags":[[[4,-1]]]}"#).contains("invalid value"));
        assert!(bad(r#"{"bins_per_decade":8,"lags":[],"x":1}"#).contains("unknown field"));
    }

    #[test]
    fn merging_other_grids_is_an_error() {
        let mut a = DisplacementHistogram::new(8, 3);
        assert_eq!(a.merge(&DisplacementHistogram::new(4, 3)), Err(HistogramError::OtherBins(8, 4)));
        assert_eq!(a.merge(&DisplacementHistogram::new(8, 4)), Err(HistogramError::OtherLags(3, 4)));
    }

    #[test]
    fn the_most_digits_are_those_of_the_best_split() {
        // Every split of p into n positive parts, for small n and p.
        fn best(n: u64, p: u64) -> u64 {
            if n == 1 {
                return p.to_string().len() as u64;
            }
            (1..=p - (n - 1)).map(|c| c.to_string().len() as u64 + best(n - 1, p - c)).max().unwrap()
        }
        for n in 1..=3 {
            for p in n..=250 {
                assert_eq!(most_digits(n, p), best(n, p), "n = {n}, p = {p}");
            }
        }
        assert_eq!(most_digits(1, u64::MAX), 20);
        assert_eq!(most_digits(3, 3), 3);
    }

    #[test]
    fn the_json_bound_holds_for_full_rows() {
        // Every reachable bin of every lag filled, its pairs spread evenly or piled
        // on one bin (counts always add up to at most the lag's pairs).
        let taus = [1e-3, 0.05, 1.0, 2e3, 1e9];
        let pairs = [7u64, 1, 123_456, u64::MAX / 2, 3];
        for piled in [false, true] {
            let mut h = DisplacementHistogram::new(8, taus.len());
            for (k, (&t, &n)) in taus.iter().zip(&pairs).enumerate() {
                let e = h.edges();
                let entries = (e.bin_of(t * t) as u64 + 1).min(n);
                for bin in 0..entries as usize {
                    let count = match (piled, bin) {
                        (true, 0) => n - (entries - 1),
                        (true, _) => 1,
                        (false, 0) => n / entries + n % entries,
                        (false, _) => n / entries,
                    };
                    h.add_many(k, if bin == 0 { 0.0 } else { e.r2[bin - 1] }, count);
                }
                assert_eq!(h.row(k).count() as u64, entries);
                assert_eq!(h.total(k), u128::from(n));
            }
            let text = format!(",\"hist\":{}", serde_json::to_string(&h).unwrap());
            let (bytes, _) = json_bound(8, &taus, &pairs);
            assert!(text.len() as u64 <= bytes, "{} > {bytes}", text.len());
        }
    }
}
