//! What `meander simulate --format json` prints (`meander.simulate/2`, DESIGN.md).
//!
//! Types and their checks only: no I/O; the producers fill them in.

use crate::results::HistDoc;
use serde::{Deserialize, Serialize};
use sim_core::ensemble::TracersSummary;
use sim_core::{Geometry, MsdRow, Radius};

/// The parameters of the run, as given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimulateParams {
    pub rule: String,
    pub density: f64,
    pub radius: Radius,
    pub time: f64,
    pub tracers: u64,
    pub seed: u64,
    #[serde(rename = "box")]
    pub geometry: Geometry,
    pub delta_max_frac: f64,
    pub lags_per_decade: u32,
    pub equilibrate: f64,
    /// Absent in `/1` documents (before histograms).
    #[serde(default)]
    pub hist_bins_per_decade: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimulateDoc {
    pub schema: String,
    pub params: SimulateParams,
    /// Ensemble average from the measurement start.
    pub ea: Vec<MsdRow>,
    /// Time average over origins along each trajectory.
    pub ta: Vec<MsdRow>,
    /// The tracers' displacement histograms (absent with `hist_bins_per_decade = 0`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hist: Option<HistDoc>,
    pub tracers_summary: TracersSummary,
    pub events: u64,
    pub wall_seconds: f64,
    pub events_per_second: f64,
}

impl SimulateDoc {
    /// `/1` with `params.hist_bins_per_decade` and `hist` (old keys unchanged).
    pub const SCHEMA: &'static str = "meander.simulate/2";
}
