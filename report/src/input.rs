//! What `meander report` reads: the farm's merged results ([`ResultsDoc`]),
//! optionally per-task MSD curves and per-point never-collided fractions
//! ([`TaskCurvesDoc`]).

use anyhow::{Context, Result};
use host::{refuse, refused};
use schemas::{PointExtra, ResultsDoc, TaskCurve, TaskCurvesDoc};
use serde::{Deserialize, Serialize};
use sim_core::Radius;
use std::path::Path;

/// The per-task part of `input`, as `meander results --format task-curves` writes
/// it, so that `meander report --results R --tasks T` draws what `--dir` draws.
pub fn task_curves_doc(input: &ReportInput) -> TaskCurvesDoc {
    TaskCurvesDoc {
        schema: TaskCurvesDoc::SCHEMA.into(),
        tasks: input.tasks.clone(),
        points: input.extras.clone(),
        provenance: input.results.provenance.clone(),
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
        if doc.schema != TaskCurvesDoc::SCHEMA {
            refuse!("task curves: schema is {:?}, expected {:?}", doc.schema, TaskCurvesDoc::SCHEMA);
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

/// Parses and checks a `meander.results/2` (or `/1`) document.
pub fn parse_results(text: &str) -> Result<ResultsDoc> {
    let doc: ResultsDoc =
        serde_json::from_str(text).map_err(|e| refused(format!("not a meander.results/2 document: {e}")))?;
    if !ResultsDoc::READABLE.contains(&doc.schema.as_str()) {
        refuse!("schema is {:?}, expected {:?} or {:?}", doc.schema, ResultsDoc::READABLE[1], ResultsDoc::READABLE[0]);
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
