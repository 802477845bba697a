//! What `meander percolation --format json` prints (`meander.percolation/1`).
//!
//! Types and their checks only: no I/O; the producers fill them in.

use analysis::percolation::{SizeEstimate, Wrapping};
use serde::{Deserialize, Serialize};

/// One point of the meandering line n*_m(R) = n*_c / (1 + R)^2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeanderingPoint {
    pub radius: f64,
    pub n_m: f64,
    pub n_m_err: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PercolationDoc {
    pub schema: String,
    pub n_c: f64,
    pub n_c_err: f64,
    pub eta_c: f64,
    pub eta_c_err: f64,
    pub reference_n_c: f64,
    pub sizes: Vec<f64>,
    pub samples: usize,
    pub seed: u64,
    pub wrapping: Wrapping,
    pub nu: f64,
    pub amplitude: f64,
    pub amplitude_err: f64,
    pub chi2: f64,
    pub dof: usize,
    pub per_size: Vec<SizeEstimate>,
    pub meandering: Vec<MeanderingPoint>,
    pub wall_seconds: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub provenance: Option<crate::Provenance>,
}

impl PercolationDoc {
    pub const SCHEMA: &'static str = "meander.percolation/1";
}
