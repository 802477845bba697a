//! The merged results of a campaign (`meander.results/2`, what `meander results
//! --format json` and `GET /v1/results` give), the displacement histograms in them
//! and in `meander simulate`'s document ([`HistDoc`]), and the per-task curves beside them
//! (`meander.task-curves/1`, what `meander results --format task-curves` writes and
//! `meander report --tasks` reads).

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
