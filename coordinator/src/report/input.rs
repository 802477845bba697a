//! What `meander report` reads: the farm's merged results (`meander.results/1`,
//! DESIGN.md), optionally per-task MSD curves and per-point never-collided fractions
//! (`meander.task-curves/1`, documented here because only the report uses it;
//! `meander results --format task-curves` writes it from a campaign folder).

use crate::refusal::{refuse, refused};
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use sim_core::{MsdRow, Radius};
use std::path::Path;

/// Schema string of the merged results.
pub const RESULTS_SCHEMA: &str = "meander.results/1";
/// Schema string of the optional per-task input.
pub const TASK_CURVES_SCHEMA: &str = "meander.task-curves/1";

/// `meander results --dir D --format json`, exactly as DESIGN.md defines it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultsDoc {
    pub schema: String,
    pub campaign: String,
    /// Sorted by (radius, density).
    pub points: Vec<ResultPoint>,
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

/// `meander report --tasks FILE`: `{ "schema": "meander.task-curves/1", "tasks": [...],
/// "points": [...] }`, both lists optional.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskCurvesDoc {
    pub schema: String,
    #[serde(default)]
    pub tasks: Vec<TaskCurve>,
    #[serde(default)]
    pub points: Vec<PointExtra>,
}

impl TaskCurvesDoc {
    /// The per-task part of `input`, as `meander results --format task-curves`
    /// writes it, so that `meander report --results R --tasks T` draws what
    /// `--dir` draws.
    pub fn of(input: &ReportInput) -> TaskCurvesDoc {
        TaskCurvesDoc { schema: TASK_CURVES_SCHEMA.into(), tasks: input.tasks.clone(), points: input.extras.clone() }
    }
}

/// How many tasks a grid point has in all (known when the report reads a campaign
/// folder; a results file does not say).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointTasks {
    pub density: f64,
    pub radius: Radius,
    pub tasks: u64,
}

/// Everything the report is built from.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportInput {
    pub results: ResultsDoc,
    pub tasks: Vec<TaskCurve>,
    pub extras: Vec<PointExtra>,
    /// Tasks per grid point (empty when not known).
    pub totals: Vec<PointTasks>,
}

impl ReportInput {
    pub fn new(results: ResultsDoc) -> Self {
        Self { results, tasks: Vec::new(), extras: Vec::new(), totals: Vec::new() }
    }

    /// Adds a `meander.task-curves/1` document.
    pub fn with_task_curves(mut self, doc: TaskCurvesDoc) -> Result<Self> {
        if doc.schema != TASK_CURVES_SCHEMA {
            refuse!("task curves: schema is {:?}, expected {TASK_CURVES_SCHEMA:?}", doc.schema);
        }
        self.tasks.extend(doc.tasks);
        self.extras.extend(doc.points);
        Ok(self)
    }
}

/// Same grid point: densities and radii equal to a relative 1e-12.
pub fn same_point(d1: f64, r1: Radius, d2: f64, r2: Radius) -> bool {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs());
    close(d1, d2)
        && match (r1, r2) {
            (Radius::Infinite, Radius::Infinite) => true,
            (Radius::Finite(a), Radius::Finite(b)) => close(a, b),
            _ => false,
        }
}

/// Parses and checks a `meander.results/1` document.
pub fn parse_results(text: &str) -> Result<ResultsDoc> {
    let doc: ResultsDoc =
        serde_json::from_str(text).map_err(|e| refused(format!("not a meander.results/1 document: {e}")))?;
    if doc.schema != RESULTS_SCHEMA {
        refuse!("schema is {:?}, expected {RESULTS_SCHEMA:?}", doc.schema);
    }
    for p in &doc.points {
        if !(p.density.is_finite() && p.density >= 0.0) {
            refuse!("a point has density {}: must be finite and >= 0", p.density);
        }
    }
    Ok(doc)
}

/// Reads a results JSON file (`meander report --results FILE`).
pub fn load_results_file(path: &Path) -> Result<ResultsDoc> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    parse_results(&text).with_context(|| format!("in {}", path.display()))
}

/// Reads a `meander.task-curves/1` file (`meander report --tasks FILE`).
pub fn load_task_curves_file(path: &Path) -> Result<TaskCurvesDoc> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| refused(format!("{} is not a task-curves document: {e}", path.display())))
}

/// The merged results, per-task curves and never-collided fractions of a campaign
/// folder, read from its database (with or without a running coordinator), and how
/// many tasks each grid point has (for the report's "N of M tasks done").
pub fn load_campaign_results(dir: &Path) -> Result<ReportInput> {
    let data = crate::status_cmd::campaign_results(dir)
        .with_context(|| format!("cannot read the campaign in {} (is it a `meander init` folder?)", dir.display()))?;
    let mut input = ReportInput::new(data.results);
    input.tasks = data
        .curves
        .into_iter()
        .map(|c| TaskCurve { density: c.density, radius: c.radius, task_id: c.task_id, ta: c.ta })
        .collect();
    input.extras = data
        .never_collided
        .into_iter()
        .map(|(density, radius, never_collided_fraction)| PointExtra { density, radius, never_collided_fraction })
        .collect();
    input.totals = data
        .status
        .points
        .iter()
        .map(|p| PointTasks { density: p.density, radius: p.radius, tasks: p.queued + p.running + p.done + p.failed })
        .collect();
    Ok(input)
}
