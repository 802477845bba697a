//! The merged results of a campaign (`meander.results/1`, what `meander results
//! --format json` and `GET /v1/results` give) and the per-task curves beside them
//! (`meander.task-curves/1`, what `meander results --format task-curves` writes and
//! `meander report --tasks` reads).

use serde::{Deserialize, Serialize};
use sim_core::{MsdRow, Radius};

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
    pub const SCHEMA: &'static str = "meander.results/1";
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
