//! The merged results of a campaign (`meander.results/2`, what `meander results
//! --format json` and `GET /v1/results` give), the displacement histograms in them
//! and in `meander simulate`'s document ([`HistDoc`]), and the per-task curves beside them
//! (`meander.task-curves/1`, what `meander results --format task-curves` writes and
//! `meander report --tasks` reads).
//!
//! Types, their checks and their streamed encoding only: no file or network I/O of its
//! own.

use serde::{Deserialize, Serialize};
use sim_core::histogram::BinEdges;
use sim_core::observables::LagGridMismatch;
use sim_core::{DisplacementHistogram, MsdAccumulator, MsdRow, Radius};

/// `meander results --dir D --format json`, as DESIGN.md defines it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultsDoc {
    pub schema: String,
    pub campaign: String,
    /// Sorted by (radius, density).
    pub points: Vec<ResultPoint>,
    /// What produced the document (added by the command that prints or writes it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::Provenance>,
}

impl ResultsDoc {
    /// What this build writes: `/1` with a `hist` per point when histograms are kept.
    pub const SCHEMA: &'static str = "meander.results/2";
    /// What this build reads (`/1` is `/2` without histograms).
    pub const READABLE: [&'static str; 2] = ["meander.results/1", ResultsDoc::SCHEMA];
}

/// One grid point of the merged results.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultPoint {
    pub density: f64,
    /// A number or "inf".
    pub radius: Radius,
    pub tasks_done: u64,
    pub tracers: u64,
    /// Ensemble average from t = 0.
    pub ea: Vec<MsdRow>,
    /// Time average (the paper's choice; what the report analyses).
    pub ta: Vec<MsdRow>,
    /// The displacement histograms of the same pairs (absent when the campaign keeps
    /// none, or the point has no results yet).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hist: Option<HistDoc>,
}

/// Displacement histograms, per lag: `counts[j]` pairs with `|dr|` in bin `j` of
/// `r_edges` (K edges give K + 1 counts: below the first edge, between each pair of
/// edges, at or above the last; a length equal to an edge is counted above it).
/// The counts at a lag add up to that lag's MSD row's `count`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistDoc {
    /// Bin edges in `|dr|` (disc radii), log-spaced from 1e-3 to 1e8.
    pub r_edges: Vec<f64>,
    /// Ensemble average from the measurement start.
    pub ea: Vec<HistRow>,
    /// Time average.
    pub ta: Vec<HistRow>,
}

/// One lag's counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistRow {
    pub t: f64,
    pub counts: Vec<u64>,
}

impl HistDoc {
    /// The document of EA and TA histograms over lags `taus` (None unless both are
    /// kept, over the same bins and `taus`' lags).
    pub fn new(
        taus: &[f64],
        ea: Option<&DisplacementHistogram>,
        ta: Option<&DisplacementHistogram>,
    ) -> Option<HistDoc> {
        let (ea, ta) = (ea?, ta?);
        if ea.bins_per_decade() != ta.bins_per_decade() || ea.lags() != taus.len() || ta.lags() != taus.len() {
            return None;
        }
        let rows = |h: &DisplacementHistogram| {
            taus.iter().enumerate().map(|(k, &t)| HistRow { t, counts: h.dense_row(k) }).collect()
        };
        Some(HistDoc { r_edges: BinEdges::of(ea.bins_per_decade()).r.to_vec(), ea: rows(ea), ta: rows(ta) })
    }

    /// The histograms summed over groups (a grid point's tasks): None when the
    /// groups keep none (or there are no groups).
    pub fn summed(ea: &[&MsdAccumulator], ta: &[&MsdAccumulator]) -> Result<Option<HistDoc>, LagGridMismatch> {
        let (Some(first), Some(sum_ea), Some(sum_ta)) = (ea.first(), summed(ea)?, summed(ta)?) else {
            return Ok(None);
        };
        Ok(HistDoc::new(&first.taus, Some(&sum_ea), Some(&sum_ta)))
    }
}

/// The groups' histograms added up: None when none keeps one, an error when some do
/// and some do not, or their bins or lags differ.
fn summed(groups: &[&MsdAccumulator]) -> Result<Option<DisplacementHistogram>, LagGridMismatch> {
    let mut sum: Option<DisplacementHistogram> = None;
    for (i, g) in groups.iter().enumerate() {
        match (&g.hist, i) {
            (Some(h), 0) => sum = Some(h.clone()),
            (Some(h), _) => sum.as_mut().ok_or(LagGridMismatch::Histogram)?.merge(h)?,
            (None, _) if sum.is_some() => return Err(LagGridMismatch::Histogram),
            (None, _) => {}
        }
    }
    Ok(sum)
}

/// The TA MSD of one task (one disorder realisation) of a grid point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskCurve {
    pub density: f64,
    pub radius: Radius,
    pub task_id: u64,
    pub ta: Vec<MsdRow>,
}

/// Per-point facts beyond the MSD.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointExtra {
    pub density: f64,
    pub radius: Radius,
    /// Fraction of the point's tracers that never collided.
    pub never_collided_fraction: f64,
}

/// `{ "schema": "meander.task-curves/1", "tasks": [...], "points": [...] }`, both
/// lists optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskCurvesDoc {
    pub schema: String,
    #[serde(default)]
    pub tasks: Vec<TaskCurve>,
    #[serde(default)]
    pub points: Vec<PointExtra>,
    /// What produced the document.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::Provenance>,
}

impl TaskCurvesDoc {
    pub const SCHEMA: &'static str = "meander.task-curves/1";
}

/// The parts of a results document other than its points, as far as a stream has
/// read them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ResultsHead {
    pub schema: String,
    pub campaign: String,
    pub provenance: Option<crate::Provenance>,
}

/// Writes a `meander.results/2` document point by point, for results too large to
/// hold whole: the bytes are those of `serde_json::to_string(&ResultsDoc)` for the
/// same campaign, points and provenance.
pub struct ResultsJsonWriter<W: std::io::Write> {
    out: W,
    points: usize,
}

impl<W: std::io::Write> ResultsJsonWriter<W> {
    /// Writes the document's opening, up to its first point.
    pub fn start(mut out: W, campaign: &str) -> std::io::Result<Self> {
        out.write_all(b"{\"schema\":")?;
        serde_json::to_writer(&mut out, ResultsDoc::SCHEMA)?;
        out.write_all(b",\"campaign\":")?;
        serde_json::to_writer(&mut out, campaign)?;
        out.write_all(b",\"points\":[")?;
        Ok(ResultsJsonWriter { out, points: 0 })
    }

    /// Writes the next point (in the document's order: by radius, then density).
    pub fn point(&mut self, p: &ResultPoint) -> std::io::Result<()> {
        if self.points > 0 {
            self.out.write_all(b",")?;
        }
        serde_json::to_writer(&mut self.out, p)?;
        self.points += 1;
        Ok(())
    }

    /// Points written so far.
    pub fn points(&self) -> usize {
        self.points
    }

    /// What is written to (to take the bytes written so far out of a buffer).
    pub fn get_mut(&mut self) -> &mut W {
        &mut self.out
    }

    /// Closes the list of points, adds the provenance if any, and returns the output.
    pub fn finish(mut self, provenance: Option<&crate::Provenance>) -> std::io::Result<W> {
        self.out.write_all(b"]")?;
        if let Some(p) = provenance {
            self.out.write_all(b",\"provenance\":")?;
            serde_json::to_writer(&mut self.out, p)?;
        }
        self.out.write_all(b"}")?;
        Ok(self.out)
    }
}

/// Why [`read_results_stream`] stopped.
#[derive(Debug, thiserror::Error)]
pub enum ResultsStreamError<E> {
    #[error("not a meander.results document: {0}")]
    Json(#[from] serde_json::Error),
    /// The function given a point failed: its error.
    #[error("{0}")]
    Sink(E),
}

/// Reads a `meander.results` document (any of [`ResultsDoc::READABLE`]) from `reader` point by point, giving each
/// point to `on_point` with the head read before it (schema and campaign come
/// first in the documents meander writes), and returns the whole head: one point
/// in memory at a time, however large the document.
pub fn read_results_stream<R: std::io::Read, E>(
    reader: R,
    mut on_point: impl FnMut(&ResultsHead, ResultPoint) -> Result<(), E>,
) -> Result<ResultsHead, ResultsStreamError<E>> {
    let mut head = ResultsHead::default();
    let mut failed = None;
    let mut de = serde_json::Deserializer::from_reader(std::io::BufReader::with_capacity(1 << 16, reader));
    let seed = stream::DocSeed { head: &mut head, on_point: &mut on_point, failed: &mut failed };
    let parsed = serde::de::DeserializeSeed::deserialize(seed, &mut de).and_then(|()| de.end());
    match (parsed, failed) {
        (_, Some(e)) => Err(ResultsStreamError::Sink(e)),
        (Err(e), None) => Err(e.into()),
        (Ok(()), None) => Ok(head),
    }
}

/// The serde visitors of [`read_results_stream`].
mod stream {
    use super::{ResultPoint, ResultsHead};
    use serde::de::{DeserializeSeed, Error, IgnoredAny, MapAccess, SeqAccess, Visitor};
    use std::fmt;

    pub(super) struct DocSeed<'a, F, E> {
        pub head: &'a mut ResultsHead,
        pub on_point: &'a mut F,
        pub failed: &'a mut Option<E>,
    }

    impl<'de, F: FnMut(&ResultsHead, ResultPoint) -> Result<(), E>, E> DeserializeSeed<'de> for DocSeed<'_, F, E> {
        type Value = ();
        fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
            d.deserialize_map(self)
        }
    }

    impl<'de, F: FnMut(&ResultsHead, ResultPoint) -> Result<(), E>, E> Visitor<'de> for DocSeed<'_, F, E> {
        type Value = ();
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a meander.results object")
        }
        fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
            let (mut schema, mut campaign, mut points) = (false, false, false);
            while let Some(key) = map.next_key::<String>()? {
                match key.as_str() {
                    "schema" => (self.head.schema, schema) = (map.next_value()?, true),
                    "campaign" => (self.head.campaign, campaign) = (map.next_value()?, true),
                    "provenance" => self.head.provenance = map.next_value()?,
                    "points" => {
                        let seed =
                            PointsSeed { head: &*self.head, on_point: &mut *self.on_point, failed: &mut *self.failed };
                        map.next_value_seed(seed)?;
                        points = true;
                    }
                    _ => {
                        map.next_value::<IgnoredAny>()?;
                    }
                }
            }
            for (present, field) in [(schema, "schema"), (campaign, "campaign"), (points, "points")] {
                if !present {
                    return Err(A::Error::missing_field(field));
                }
            }
            Ok(())
        }
    }

    struct PointsSeed<'a, F, E> {
        head: &'a ResultsHead,
        on_point: &'a mut F,
        failed: &'a mut Option<E>,
    }

    impl<'de, F: FnMut(&ResultsHead, ResultPoint) -> Result<(), E>, E> DeserializeSeed<'de> for PointsSeed<'_, F, E> {
        type Value = ();
        fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
            d.deserialize_seq(self)
        }
    }

    impl<'de, F: FnMut(&ResultsHead, ResultPoint) -> Result<(), E>, E> Visitor<'de> for PointsSeed<'_, F, E> {
        type Value = ();
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a list of grid points")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
            while let Some(p) = seq.next_element::<ResultPoint>()? {
                if let Err(e) = (self.on_point)(self.head, p) {
                    *self.failed = Some(e);
                    return Err(A::Error::custom("stopped by the reader of the points"));
                }
            }
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim_core::MsdRow;

    fn doc(points: usize, provenance: bool) -> ResultsDoc {
        let row = |k: usize| MsdRow {
            t: 0.01 * (k + 1) as f64,
            count: k as u64 + 1,
            msd: 1.0 / 3.0,
            msd_err: None,
            alpha2: Some(0.1 * k as f64),
        };
        ResultsDoc {
            schema: ResultsDoc::SCHEMA.into(),
            campaign: "c \"quoted\"".into(),
            points: (0..points)
                .map(|i| ResultPoint {
                    density: 0.1 * i as f64,
                    radius: if i % 2 == 0 { Radius::Infinite } else { Radius::Finite(2.5) },
                    tasks_done: i as u64,
                    tracers: 7,
                    ea: (0..3).map(row).collect(),
                    ta: (0..i).map(row).collect(),
                    hist: (i % 2 == 1).then(|| HistDoc {
                        r_edges: vec![1e-3, 1e-2],
                        ea: vec![HistRow { t: 0.01, counts: vec![0, i as u64, 1] }],
                        ta: Vec::new(),
                    }),
                })
                .collect(),
            provenance: provenance.then(|| crate::Provenance { generator: "g".into(), ..Default::default() }),
        }
    }

    #[test]
    fn the_streamed_document_is_the_whole_documents_bytes_and_reads_back_point_by_point() {
        for (n, prov) in [(0, false), (1, true), (3, false), (4, true)] {
            let d = doc(n, prov);
            let mut w = ResultsJsonWriter::start(Vec::new(), &d.campaign).unwrap();
            for p in &d.points {
                w.point(p).unwrap();
            }
            let bytes = w.finish(d.provenance.as_ref()).unwrap();
            let whole = serde_json::to_string(&d).unwrap();
            assert_eq!(String::from_utf8(bytes).unwrap(), whole, "{n} points");
            let mut read = Vec::new();
            let head = read_results_stream(whole.as_bytes(), |h, p| {
                assert_eq!(h.campaign, d.campaign);
                read.push(p);
                Ok::<(), ()>(())
            })
            .unwrap();
            assert_eq!(
                (head.schema.as_str(), &head.campaign, &head.provenance),
                (ResultsDoc::SCHEMA, &d.campaign, &d.provenance)
            );
            assert_eq!(read, d.points);
        }
    }

    #[test]
    fn a_stream_stops_at_the_readers_error_and_at_a_broken_document() {
        let whole = serde_json::to_string(&doc(3, false)).unwrap();
        let mut seen = 0;
        let e = read_results_stream(whole.as_bytes(), |_, _| {
            seen += 1;
            if seen == 2 { Err("enough") } else { Ok(()) }
        });
        assert!(matches!(e, Err(ResultsStreamError::Sink("enough"))), "{e:?}");
        assert_eq!(seen, 2);
        let cut = &whole[..whole.len() - 40];
        let e = read_results_stream(cut.as_bytes(), |_, _| Ok::<(), ()>(()));
        assert!(matches!(e, Err(ResultsStreamError::Json(_))), "{e:?}");
        let e = read_results_stream(&br#"{"schema":"meander.results/1","points":[]}"#[..], |_, _| Ok::<(), &str>(()));
        assert!(e.unwrap_err().to_string().contains("missing field `campaign`"));
    }
}
