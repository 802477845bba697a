//! The campaign spec (TOML), its validation, and the tasks it enumerates.
//!
//! It reads no file: callers hand it the TOML text.

use crate::CampaignSchema;
use crate::wire::TaskSpec;
use serde::{Deserialize, Serialize};
use sim_core::histogram::{DEFAULT_BINS_PER_DECADE, MAX_BINS_PER_DECADE};
use sim_core::seeds::{derive, stream};
use sim_core::{Geometry, Params, Radius, Rule, Seeds, math};
use std::fmt;

/// A refused spec: which field and why, and where in the text when that is known
/// (what a binary puts before the message: `spec.toml:LINE:COLUMN: ...`).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("campaign spec: `{field}`: {reason}")]
pub struct SpecError {
    pub field: String,
    pub reason: String,
    pub location: Option<SpecLocation>,
}

impl SpecError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> SpecError {
        SpecError { field: field.into(), reason: reason.into(), location: None }
    }
}

/// A place in a spec's text: line and column, both counted from 1, the column in
/// characters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SpecLocation {
    pub line: usize,
    pub column: usize,
}

impl SpecLocation {
    /// The place of byte `offset` of `text` (of the character it falls in).
    pub fn of(text: &str, offset: usize) -> SpecLocation {
        let mut at = offset.min(text.len());
        while !text.is_char_boundary(at) {
            at -= 1;
        }
        let before = &text[..at];
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        SpecLocation { line: before.matches('\n').count() + 1, column: before[line_start..].chars().count() + 1 }
    }
}

impl fmt::Display for SpecLocation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.line, self.column)
    }
}

/// Where `field` (a dotted key path, as [`SpecError::field`] names it) is written in
/// `text`: at its value, or for a table at its name; the deepest part of the path
/// that is written when the rest is not (a default, say). None when not even the
/// first part is.
fn field_location(text: &str, field: &str) -> Option<SpecLocation> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let mut table = doc.get_ref();
    let mut found = None;
    for key in field.split('.') {
        let Some((k, v)) = table.iter().find(|(k, _)| k.get_ref().as_ref() == key) else { break };
        match v.get_ref() {
            DeValue::Table(t) => {
                found = Some(k.span().start);
                table = t;
            }
            _ => {
                found = Some(v.span().start);
                break;
            }
        }
    }
    found.map(|at| SpecLocation::of(text, at))
}

/// The largest campaign `meander init` accepts.
pub const MAX_TASKS: u64 = 100_000_000;
/// The most tracers a task may have, whatever the lags: a worker builds them all
/// first (4e9 tracers took its memory). Fewer fit in a report at most lag grids
/// (checked too: [`crate::ReportSize`]); this bounds what a worker takes from a
/// campaign made before that check.
pub const MAX_TRACERS_PER_TASK: u32 = 100_000;
/// The most grid points a campaign may have: each is a row of the status and the
/// results, listed in memory by every command that reads them (10^8 points would
/// take `meander init` more than 5 GB and minutes).
pub const MAX_POINTS: u64 = 1_000_000;

/// A campaign, as written in `campaign.toml` (DESIGN.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignSpec {
    #[serde(default)]
    pub schema: CampaignSchema,
    pub name: String,
    pub rule: Rule,
    /// Simulated time per tracer.
    pub time: f64,
    #[serde(rename = "box", default = "plane")]
    pub geometry: Geometry,
    /// Master seed of every task's disorder and starts.
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_delta_max_frac")]
    pub delta_max_frac: f64,
    #[serde(default = "default_lags_per_decade")]
    pub lags_per_decade: u32,
    #[serde(default)]
    pub equilibrate: f64,
    /// Bins per decade of the displacement histograms, 0 for none. A spec that does
    /// not name it gets [`DEFAULT_BINS_PER_DECADE`] in a new campaign and keeps the
    /// campaign's in an existing one; a stored spec without it is one of a campaign
    /// made before histograms, which has none ([`CampaignSpec::from_stored_toml`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hist_bins_per_decade: Option<u32>,
    pub grid: GridSpec,
    #[serde(default)]
    pub run: RunSpec,
}

fn plane() -> Geometry {
    Geometry::Plane
}
fn default_delta_max_frac() -> f64 {
    0.9
}
fn default_lags_per_decade() -> u32 {
    10
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    pub density: DensityAxis,
    pub radius: RadiusAxis,
    /// Disorder realisations per grid point: one task each.
    pub seeds: u32,
}

/// `density = [..]` or `density = { from, to, steps, scale }`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum DensityAxis {
    List(Vec<f64>),
    Range(DensityRange),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DensityRange {
    pub from: f64,
    pub to: f64,
    pub steps: u32,
    #[serde(default)]
    pub scale: Scale,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scale {
    #[default]
    Lin,
    Log,
}

/// `radius = [0.5, 2.0, "inf"]` or a single value.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RadiusAxis {
    One(Radius),
    List(Vec<Radius>),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    /// Independent starts in each task's disorder.
    #[serde(default = "default_tracers")]
    pub tracers_per_task: u32,
    /// How often a worker checkpoints and reports: "500ms", "30s", "5m", "1h".
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: String,
    /// Crashes (expired leases, failures) before a task is marked failed.
    #[serde(default = "default_max_attempts")]
    pub max_attempts: u32,
}

fn default_tracers() -> u32 {
    4
}
fn default_checkpoint_every() -> String {
    "60s".into()
}
fn default_max_attempts() -> u32 {
    3
}

impl Default for RunSpec {
    fn default() -> RunSpec {
        RunSpec {
            tracers_per_task: default_tracers(),
            checkpoint_every: default_checkpoint_every(),
            max_attempts: default_max_attempts(),
        }
    }
}

/// One (density, radius) of the grid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridPoint {
    pub density: f64,
    pub radius: Radius,
}

impl GridPoint {
    /// Identity of the point: the bits of its coordinates.
    pub fn key(&self) -> (u64, u64) {
        (self.density.to_bits(), self.radius.value().to_bits())
    }

    /// Whether `stored`, a point of a campaign's database, is this point of its spec:
    /// the same radius and a density at most 2 units in the last place away: a
    /// database made by a build whose `exp` and `ln` came from the C library (whose
    /// last bit depends on the CPU) can hold log-axis densities a bit off what this
    /// build computes;
    /// distinct values of an axis are never that close (validation refuses them as
    /// appearing twice).
    pub fn is_stored_as(&self, stored: &GridPoint) -> bool {
        self.radius.value().to_bits() == stored.radius.value().to_bits() && same_value(self.density, stored.density)
    }
}

impl fmt::Display for GridPoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "density {} radius {}", self.density, self.radius)
    }
}

/// One task of the enumeration: its grid point (index into [`CampaignSpec::points`])
/// and its disorder realisation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TaskKey {
    pub task_id: u64,
    pub point: usize,
    pub seed_index: u32,
}

impl CampaignSpec {
    /// Parses a TOML spec and validates it.
    pub fn from_toml(text: &str) -> Result<CampaignSpec, SpecError> {
        let spec: CampaignSpec = toml::from_str(text).map_err(|e| {
            let msg = e.message().to_string();
            let start = e.span().map(|s| s.start);
            let (field, location) = match start {
                // A missing field's span is its whole table: name the table, and place
                // it at the table's header; not at the line the table starts on (the
                // first line of the file, for the top, which is not placed).
                Some(at) if msg.starts_with("missing field") => {
                    let header = text[at..].trim_start();
                    match header.strip_prefix('[') {
                        Some(rest) => (
                            rest.split(']').next().unwrap_or("spec").trim().to_string(),
                            Some(SpecLocation::of(text, text.len() - header.len())),
                        ),
                        None => ("spec (top level)".into(), None),
                    }
                }
                Some(at) => (locate(text, at), Some(SpecLocation::of(text, at))),
                None => ("spec".into(), None),
            };
            // serde's words for an untagged enum that matched no form say nothing useful.
            let msg = if msg.contains("untagged enum DensityAxis") {
                "expected a list of densities, e.g. [0.1, 0.2], or a range { from = 0.1, to = 0.3, steps = 5, \
                 scale = \"lin\" or \"log\" }"
                    .to_string()
            } else if msg.contains("untagged enum RadiusAxis") {
                "expected a radius (a number or \"inf\") or a list of them, e.g. [0.5, 2.0, \"inf\"]".to_string()
            } else {
                msg
            };
            SpecError { location, ..SpecError::new(field, msg) }
        })?;
        spec.validate().map_err(|e| SpecError { location: field_location(text, &e.field), ..e })?;
        Ok(spec)
    }

    /// Parses a spec as a campaign stored it: one stored before displacement
    /// histograms does not name `hist_bins_per_decade`, and its tasks (and their
    /// checkpoints) have none.
    pub fn from_stored_toml(text: &str) -> Result<CampaignSpec, SpecError> {
        let mut spec = CampaignSpec::from_toml(text)?;
        spec.hist_bins_per_decade.get_or_insert(0);
        Ok(spec)
    }

    /// The spec as TOML (what `meander init` stores), every setting written out.
    pub fn to_toml(&self) -> String {
        let settled = CampaignSpec { hist_bins_per_decade: Some(self.hist_bins()), ..self.clone() };
        toml::to_string(&settled).expect("a campaign spec always serialises")
    }

    /// Bins per decade of the displacement histograms (0: none).
    pub fn hist_bins(&self) -> u32 {
        self.hist_bins_per_decade.unwrap_or(DEFAULT_BINS_PER_DECADE)
    }

    /// This spec, read as one for the campaign `stored` holds: settings it does not
    /// name (`hist_bins_per_decade`) are the campaign's, so that the spec file a
    /// campaign was made from before the setting existed still resumes it.
    pub fn for_campaign(&self, stored: &CampaignSpec) -> CampaignSpec {
        CampaignSpec { hist_bins_per_decade: self.hist_bins_per_decade.or(stored.hist_bins_per_decade), ..self.clone() }
    }

    /// The grid points, radius outermost, in the order written.
    pub fn points(&self) -> Vec<GridPoint> {
        let densities = self.grid.density.values();
        self.grid
            .radius
            .values()
            .into_iter()
            .flat_map(|radius| densities.iter().map(move |&density| GridPoint { density, radius }))
            .collect()
    }

    /// The parameters of every tracer at this point.
    pub fn params(&self, p: GridPoint) -> Params {
        Params {
            rule: self.rule,
            density: p.density,
            radius: p.radius,
            time: self.time,
            equilibrate: self.equilibrate,
            geometry: self.geometry,
            delta_max_frac: self.delta_max_frac,
            lags_per_decade: self.lags_per_decade,
            hist_bins_per_decade: self.hist_bins(),
        }
    }

    /// Milliseconds between checkpoints.
    pub fn checkpoint_every_ms(&self) -> u64 {
        crate::duration::parse_ms(&self.run.checkpoint_every).unwrap_or(60_000)
    }

    pub fn task_count(&self) -> u64 {
        self.points().len() as u64 * self.grid.seeds as u64
    }

    /// The full task description handed to a worker.
    pub fn task_spec(&self, task_id: u64, p: GridPoint, seed_index: u32) -> TaskSpec {
        TaskSpec {
            task_id,
            density: p.density,
            radius: p.radius,
            seed_index,
            params: self.params(p),
            tracers: self.run.tracers_per_task,
            disorder_seed: task_disorder_seed(self.seed, p, seed_index),
            checkpoint_every_ms: self.checkpoint_every_ms(),
        }
    }

    /// Checks every field and every grid point's parameters.
    /// Long on purpose: one flat list of field checks, each a few lines, in the spec's order.
    pub fn validate(&self) -> Result<(), SpecError> {
        if self.name.trim().is_empty() {
            return Err(SpecError::new("name", "must not be empty"));
        }
        if self.name.chars().any(|c| c.is_control()) {
            return Err(SpecError::new("name", "must not contain control characters"));
        }
        if !(self.time.is_finite() && self.time > 0.0) {
            return Err(SpecError::new("time", "must be a positive number"));
        }
        if self.grid.seeds == 0 {
            return Err(SpecError::new("grid.seeds", "must be at least 1"));
        }
        if self.run.tracers_per_task == 0 {
            return Err(SpecError::new("run.tracers_per_task", "must be at least 1"));
        }
        if self.run.tracers_per_task > MAX_TRACERS_PER_TASK {
            return Err(SpecError::new(
                "run.tracers_per_task",
                format!(
                    "at most {MAX_TRACERS_PER_TASK}: a worker builds every tracer of a task at once, and a \
                     task's reports carry every tracer's state (kilobytes each) in at most {} MiB",
                    crate::MAX_BODY_BYTES >> 20
                ),
            ));
        }
        if self.hist_bins() > MAX_BINS_PER_DECADE {
            return Err(SpecError::new(
                "hist_bins_per_decade",
                format!("{}: must be between 0 (no histograms) and {MAX_BINS_PER_DECADE}", self.hist_bins()),
            ));
        }
        if self.run.max_attempts == 0 {
            return Err(SpecError::new("run.max_attempts", "must be at least 1"));
        }
        match crate::duration::parse_ms(&self.run.checkpoint_every) {
            Ok(0) => {
                return Err(SpecError::new("run.checkpoint_every", "must be longer than 0"));
            }
            Ok(_) => {}
            Err(e) => return Err(SpecError::new("run.checkpoint_every", e.to_string())),
        }
        if let DensityAxis::Range(r) = &self.grid.density {
            if r.steps == 0 {
                return Err(SpecError::new("grid.density.steps", "must be at least 1"));
            }
            if r.steps > 1 && r.from == r.to {
                return Err(SpecError::new("grid.density", "from and to are equal: use steps = 1"));
            }
            if r.scale == Scale::Log && !(r.from > 0.0 && r.to > 0.0) {
                return Err(SpecError::new("grid.density", "a log scale needs from > 0 and to > 0"));
            }
        }
        // The point and task counts (`task_count`), from the axis lengths before any
        // axis is built: a range of 4e9 steps would take 32 GB to list.
        let (n_densities, n_radii) = (self.grid.density.len() as u128, self.grid.radius.values().len() as u128);
        let points = n_densities * n_radii;
        if points > MAX_POINTS as u128 {
            return Err(SpecError::new(
                "grid",
                format!(
                    "{points} grid points ({n_densities} densities x {n_radii} radii) is more than the limit of {MAX_POINTS}"
                ),
            ));
        }
        let planned = points * self.grid.seeds as u128;
        if planned > MAX_TASKS as u128 {
            return Err(SpecError::new("grid", format!("{planned} tasks is more than the limit of {MAX_TASKS}")));
        }
        let densities = self.grid.density.values();
        if densities.is_empty() {
            return Err(SpecError::new("grid.density", "list at least one density"));
        }
        if let Some(d) = first_duplicate(&densities) {
            return Err(SpecError::new("grid.density", format!("{d} appears twice")));
        }
        let radii = self.grid.radius.values();
        if radii.is_empty() {
            return Err(SpecError::new("grid.radius", "list at least one radius"));
        }
        let radius_values: Vec<f64> = radii.iter().map(|r| r.value()).collect();
        if let Some(r) = first_duplicate(&radius_values) {
            return Err(SpecError::new("grid.radius", format!("{r} appears twice")));
        }
        for p in self.points() {
            self.params(p).validate().map_err(|e| {
                // The spec's key: the flag's name with `_` (delta_max_frac).
                let field = match e.name {
                    "density" => "grid.density".to_string(),
                    "radius" => "grid.radius".to_string(),
                    other => other.replace('-', "_"),
                };
                SpecError::new(field, format!("{p}: {} ({})", e.reason, e.value))
            })?;
        }
        Ok(())
    }

    /// What a campaign being made (or extended) must also satisfy: every report of a
    /// task must fit in [`crate::MAX_BODY_BYTES`], or the task fails at its first
    /// one. Not part of [`CampaignSpec::validate`], which a stored spec passes each
    /// time it is loaded: the bound is conservative (up to ~1.8x), so a campaign made
    /// before this check, whose reports fit, still opens. The highest density samples
    /// the most lags in long streams, so its tracers' states are the largest.
    pub fn check_reports_fit(&self) -> Result<(), SpecError> {
        let Some(densest) = self.points().into_iter().max_by(|a, b| a.density.total_cmp(&b.density)) else {
            return Ok(());
        };
        let size = crate::ReportSize::of(&self.params(densest));
        if size.body(self.run.tracers_per_task) <= crate::MAX_BODY_BYTES as u64 {
            return Ok(());
        }
        let lags = sim_core::observables::lag_grid(self.lags_per_decade, self.time).len();
        Err(SpecError::new(
            "run.tracers_per_task",
            format!(
                "at most {} at these lags ({lags}: time = {}, lags_per_decade = {}): a task's reports carry every \
                 tracer's state, up to {:.1} kB each, and must fit in {} MiB; split the tracers over more seeds \
                 (grid.seeds) or use fewer lags_per_decade or hist_bins_per_decade",
                size.max_tracers(),
                self.time,
                self.lags_per_decade,
                size.per_tracer as f64 / 1e3,
                crate::MAX_BODY_BYTES >> 20
            ),
        ))
    }

    /// What differs between two specs, one line per field (empty when equal).
    pub fn differences(&self, new: &CampaignSpec) -> Vec<String> {
        let mut out = Vec::new();
        let mut cmp = |field: &str, a: String, b: String| {
            if a != b {
                out.push(format!("{field}: {a} -> {b}"));
            }
        };
        cmp("name", self.name.clone(), new.name.clone());
        cmp("rule", self.rule.name().into(), new.rule.name().into());
        cmp("time", self.time.to_string(), new.time.to_string());
        cmp("box", self.geometry.to_string(), new.geometry.to_string());
        cmp("seed", self.seed.to_string(), new.seed.to_string());
        cmp("delta_max_frac", self.delta_max_frac.to_string(), new.delta_max_frac.to_string());
        cmp("lags_per_decade", self.lags_per_decade.to_string(), new.lags_per_decade.to_string());
        cmp("equilibrate", self.equilibrate.to_string(), new.equilibrate.to_string());
        cmp("hist_bins_per_decade", self.hist_bins().to_string(), new.hist_bins().to_string());
        cmp("grid.density", format!("{:?}", self.grid.density.values()), format!("{:?}", new.grid.density.values()));
        let radii = |s: &CampaignSpec| {
            let v: Vec<String> = s.grid.radius.values().iter().map(|r| r.to_string()).collect();
            format!("[{}]", v.join(", "))
        };
        cmp("grid.radius", radii(self), radii(new));
        cmp("grid.seeds", self.grid.seeds.to_string(), new.grid.seeds.to_string());
        cmp("run.tracers_per_task", self.run.tracers_per_task.to_string(), new.run.tracers_per_task.to_string());
        cmp("run.checkpoint_every", self.run.checkpoint_every.clone(), new.run.checkpoint_every.clone());
        cmp("run.max_attempts", self.run.max_attempts.to_string(), new.run.max_attempts.to_string());
        out
    }

    /// Why `new` is not an extension of `self` (only new seeds or new grid points,
    /// and run settings that do not change any result), or `Ok` if it is.
    pub fn check_extension(&self, new: &CampaignSpec) -> Result<(), String> {
        let fixed = [
            "name",
            "rule",
            "time",
            "box",
            "seed",
            "delta_max_frac",
            "lags_per_decade",
            "equilibrate",
            "hist_bins_per_decade",
            "run.tracers_per_task",
        ];
        for d in self.differences(new) {
            let field = d.split(':').next().unwrap_or("");
            if fixed.contains(&field) {
                return Err(format!(
                    "{d}: changing {field} would change the results of tasks already run; start a new campaign folder instead"
                ));
            }
        }
        if new.grid.seeds < self.grid.seeds {
            return Err(format!(
                "grid.seeds: {} -> {}: an extension cannot remove seeds",
                self.grid.seeds, new.grid.seeds
            ));
        }
        let new_points: Vec<(u64, u64)> = new.points().iter().map(GridPoint::key).collect();
        for p in self.points() {
            if !new_points.contains(&p.key()) {
                return Err(format!("grid: the point ({p}) is gone: an extension cannot remove grid points"));
            }
        }
        Ok(())
    }
}

/// The field at a byte offset of the TOML text (the key of that line), for errors;
/// control characters in it escaped, so that the refusal stays one line on a
/// terminal (a `\r` in a key rewrote the line's start).
fn locate(text: &str, offset: usize) -> String {
    let field = locate_raw(text, offset);
    if !field.contains(char::is_control) {
        return field;
    }
    field.chars().map(|c| if c.is_control() { c.escape_default().to_string() } else { c.to_string() }).collect()
}

fn locate_raw(text: &str, offset: usize) -> String {
    let mut section = String::new();
    let mut key = String::new();
    let mut pos = 0;
    for line in text.split_inclusive('\n') {
        let t = line.trim();
        if t.starts_with('[') {
            section = t.trim_matches(|c| c == '[' || c == ']').trim().to_string();
            key.clear();
        } else if t.starts_with('#') {
            // A comment names no field, even with an `=` in it.
        } else if let Some((k, _)) = t.split_once('=') {
            key = k.trim().to_string();
        }
        if offset < pos + line.len() {
            break;
        }
        pos += line.len();
    }
    match (section.is_empty(), key.is_empty()) {
        (true, true) => "spec".into(),
        (true, false) => key,
        (false, true) => section,
        (false, false) => format!("{section}.{key}"),
    }
}

/// Whether two axis values are one: equal (0 and -0 are one value, and one row of
/// the database), or at most [`ULPS_OF_ONE_VALUE`] units in the last place apart
/// (see [`GridPoint::is_stored_as`]).
fn same_value(a: f64, b: f64) -> bool {
    a == b || a.to_bits().abs_diff(b.to_bits()) <= ULPS_OF_ONE_VALUE
}

/// How far apart in the last place a density may be stored and computed: one
/// rounding of each of the C library's `exp` and `ln` (which are faithful, not
/// always correctly rounded, and vary by CPU).
const ULPS_OF_ONE_VALUE: u64 = 2;

fn first_duplicate(values: &[f64]) -> Option<f64> {
    // Sorted, values the same within a few ulps are neighbours: O(n log n), where
    // comparing every pair would take minutes for an axis of a million steps.
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted.windows(2).find(|w| same_value(w[0], w[1])).map(|w| w[1])
}

impl DensityAxis {
    /// How many densities [`DensityAxis::values`] lists, without listing them.
    pub fn len(&self) -> usize {
        match self {
            DensityAxis::List(v) => v.len(),
            DensityAxis::Range(r) => r.steps as usize,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn values(&self) -> Vec<f64> {
        match self {
            DensityAxis::List(v) => v.clone(),
            DensityAxis::Range(r) => {
                if r.steps <= 1 {
                    return vec![r.from; r.steps as usize];
                }
                let n = (r.steps - 1) as f64;
                (0..r.steps)
                    .map(|i| {
                        if i == r.steps - 1 {
                            return r.to;
                        }
                        let f = i as f64 / n;
                        match r.scale {
                            Scale::Lin => r.from + (r.to - r.from) * f,
                            // libm's, not the C library's: glibc picks its exp/ln by
                            // CPU at run time, and a point's bits are its identity
                            // (and seed its disorder), so they must not depend on the
                            // machine that reads the spec.
                            Scale::Log => math::exp(math::ln(r.from) + (math::ln(r.to) - math::ln(r.from)) * f),
                        }
                    })
                    .collect()
            }
        }
    }
}

impl RadiusAxis {
    pub fn values(&self) -> Vec<Radius> {
        match self {
            RadiusAxis::One(r) => vec![*r],
            RadiusAxis::List(v) => v.clone(),
        }
    }
}

/// Every task of the spec, in queue order: seed index outermost, so every grid point
/// gets its first results early. `task_id = seed_index * points + point`.
pub fn enumerate_tasks(spec: &CampaignSpec) -> Vec<TaskKey> {
    let points = spec.points().len();
    (0..spec.grid.seeds)
        .flat_map(|seed_index| {
            (0..points).map(move |point| TaskKey {
                task_id: seed_index as u64 * points as u64 + point as u64,
                point,
                seed_index,
            })
        })
        .collect()
}

const POINT_STREAM: u64 = 0x0070_6f69_6e74; // "point"

/// A stable hash of a grid point (the bits of its density and radius).
pub fn point_hash(p: GridPoint) -> u64 {
    let (d, r) = p.key();
    derive(d, POINT_STREAM, r)
}

/// The disorder seed of task `(point, seed_index)` of a campaign with this master
/// seed: `derive(derive(master, point_hash, 0), DISORDER, seed_index)`.
pub fn task_disorder_seed(master_seed: u64, p: GridPoint, seed_index: u32) -> u64 {
    derive(derive(master_seed, point_hash(p), 0), stream::DISORDER, seed_index as u64)
}

/// The seeds of tracer `j` of a task: all tracers share the task's disorder and each
/// has its own start.
pub fn task_tracer_seeds(task_disorder_seed: u64, j: u32) -> Seeds {
    Seeds { disorder: task_disorder_seed, start: derive(task_disorder_seed, stream::START, j as u64) }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const FIG3: &str = r#"
name = "fig3-mini"
rule = "wall-follow"
time = 1e3
box = "infinite"
[grid]
density = [0.02, 0.04, 0.08]
radius  = [0.5, 2.0, "inf"]
seeds   = 4
[run]
tracers_per_task = 2
checkpoint_every = "500ms"
"#;

    fn err(text: &str) -> SpecError {
        CampaignSpec::from_toml(text).expect_err("spec should be refused")
    }

    #[test]
    fn parses_the_design_example_with_defaults() {
        let s = CampaignSpec::from_toml(FIG3).unwrap();
        assert_eq!(s.points().len(), 9);
        assert_eq!(s.task_count(), 36);
        assert_eq!(s.seed, 0);
        assert_eq!(s.delta_max_frac, 0.9);
        assert_eq!(s.lags_per_decade, 10);
        assert_eq!(s.run.max_attempts, 3);
        assert_eq!(s.checkpoint_every_ms(), 500);
        assert_eq!(s.points()[8].radius, Radius::Infinite);
        assert_eq!((s.hist_bins_per_decade, s.hist_bins()), (None, 8));
        // Round trip through the stored TOML, which writes every setting out.
        let back = CampaignSpec::from_stored_toml(&s.to_toml()).unwrap();
        assert_eq!(back, CampaignSpec { hist_bins_per_decade: Some(8), ..s.clone() });
        assert!(s.differences(&back).is_empty());
        assert_eq!(s.params(s.points()[0]).hist_bins_per_decade, 8);
    }

    #[test]
    fn a_campaign_stored_before_histograms_keeps_none() {
        // What `meander init` stored before the setting existed: no such line.
        let old = CampaignSpec::from_stored_toml(FIG3).unwrap();
        assert_eq!(old.hist_bins(), 0);
        assert_eq!(old.task_spec(0, old.points()[0], 0).params.hist_bins_per_decade, 0);
        // The spec file it was made from resumes it as it was (no difference to refuse),
        // while one that names another value is a change of results.
        let file = CampaignSpec::from_toml(FIG3).unwrap();
        assert!(old.differences(&file.for_campaign(&old)).is_empty());
        let named = CampaignSpec::from_toml(&format!("hist_bins_per_decade = 8\n{FIG3}")).unwrap();
        let why = old.check_extension(&named.for_campaign(&old)).unwrap_err();
        assert!(why.starts_with("hist_bins_per_decade: 0 -> 8"), "{why}");
        // A new campaign from the file stores the default, written out.
        assert!(file.to_toml().contains("hist_bins_per_decade = 8"));
        let off = CampaignSpec::from_toml(&format!("hist_bins_per_decade = 0\n{FIG3}")).unwrap();
        assert_eq!(CampaignSpec::from_stored_toml(&off.to_toml()).unwrap().hist_bins(), 0);
    }

    #[test]
    fn histogram_bins_are_refused_outside_0_to_64() {
        let e = err(&format!("hist_bins_per_decade = 65\n{FIG3}"));
        assert_eq!(e.field, "hist_bins_per_decade");
        assert!(e.reason.contains("between 0 (no histograms) and 64"), "{e}");
        assert_eq!(e.location.map(|l| (l.line, l.column)), Some((1, 24)));
        let e = err(&format!("hist_bins_per_decade = -1\n{FIG3}"));
        assert_eq!(e.field, "hist_bins_per_decade");
        CampaignSpec::from_toml(&format!("hist_bins_per_decade = 64\n{FIG3}")).unwrap();
    }

    #[test]
    fn integers_ranges_and_single_radius() {
        let s = CampaignSpec::from_toml(
            "name='a'\nrule='specular'\ntime=100\nbox=50\n[grid]\ndensity={from=0.01,to=1,steps=3,scale='log'}\nradius='inf'\nseeds=1\n",
        )
        .unwrap();
        let d = s.grid.density.values();
        assert_eq!(d.len(), 3);
        assert!((d[1] - 0.1).abs() < 1e-12);
        assert_eq!(d[2], 1.0);
        assert_eq!(s.geometry, Geometry::Periodic { side: 50.0 });
        assert_eq!(s.time, 100.0);
    }

    #[test]
    fn bad_specs_name_field_and_reason() {
        let e = err(&FIG3.replace("time = 1e3", "time = -1"));
        assert_eq!(e.field, "time");
        let e = err(&FIG3.replace("seeds   = 4", "seeds = 0"));
        assert_eq!(e.field, "grid.seeds");
        let e = err(&FIG3.replace("[0.02, 0.04, 0.08]", "[0.02, -0.04]"));
        assert_eq!(e.field, "grid.density");
        assert!(e.reason.contains("-0.04"), "{e}");
        let e = err(&FIG3.replace("[0.5, 2.0, \"inf\"]", "[0.0]"));
        assert_eq!(e.field, "grid.radius");
        let e = err(&FIG3.replace("\"500ms\"", "\"5 parsecs\""));
        assert_eq!(e.field, "run.checkpoint_every");
        let e = err(&FIG3.replace("[0.02, 0.04, 0.08]", "[0.02, 0.02]"));
        assert!(e.reason.contains("twice"), "{e}");
        let e = err(&FIG3.replace("wall-follow", "bounce"));
        assert_eq!(e.field, "rule");
        let e = err(&FIG3.replace("[run]", "[run]\nmax_attempts = 0"));
        assert_eq!(e.field, "run.max_attempts");
        // A missing top-level field is not blamed on the first line.
        let e = err(&format!("# a comment\n{}", FIG3.replace("rule = \"wall-follow\"\n", "")));
        assert_eq!(e.field, "spec (top level)", "{e}");
        assert!(e.reason.contains("missing field `rule`"), "{e}");
        let e = err(&FIG3.replace("[0.02, 0.04, 0.08]", "0.2"));
        assert!(e.reason.contains("expected a list of densities"), "{e}");
        // Refused from the axis lengths, before a density is listed (this axis alone
        // would take 32 GB).
        let e = err(&FIG3.replace("[0.02, 0.04, 0.08]", "{ from = 0.1, to = 0.3, steps = 4294967295 }"));
        assert_eq!(e.field, "grid");
        assert!(e.reason.contains("more than the limit"), "{e}");
        // A comment is no field (one with `=` named the error after it), and a control
        // character is said escaped, so that the refusal stays one line.
        let e = err(&format!("# a = b \u{1}\n{FIG3}"));
        assert_eq!(e.field, "spec", "{e}");
        let e = err(&FIG3.replacen("name", "\u{1}name", 1));
        assert_eq!(e.field, "\\u{1}name", "{e}");
        let e = err(&FIG3.replace("tracers_per_task = 2", "tracers\r_per_task = 2"));
        assert_eq!(e.field, "run.tracers\\r_per_task", "{e}");
        let e = err(&FIG3.replace("tracers_per_task = 2", "tracers_per_task = 4294967295"));
        assert_eq!(e.field, "run.tracers_per_task");
        assert!(e.reason.contains("at most 100000"), "{e}");
        // 0 and -0 are one density (one row of the database: it refused the second).
        let e = err(&FIG3.replace("[0.02, 0.04, 0.08]", "[0.0, 0.02, -0.0]"));
        assert_eq!(e.field, "grid.density");
        assert!(e.reason.contains("0 appears twice"), "{e}");
        // Too many grid points, however few tasks, refused before the axis is listed
        // (an axis of 10^8 steps would take minutes and more than 5 GB).
        let e = err(&FIG3
            .replace("[0.02, 0.04, 0.08]", "{ from = 0.01, to = 0.3, steps = 2000000 }")
            .replace("[0.5, 2.0, \"inf\"]", "[1.0]")
            .replace("seeds   = 4", "seeds = 1"));
        assert_eq!(e.field, "grid");
        assert!(e.reason.contains("2000000 grid points (2000000 densities x 1 radii) is more than the limit"), "{e}");
        // Near-twins anywhere in a long axis are found.
        let many: Vec<String> = (0..20_000).map(|i| format!("{}", 0.01 + i as f64 * 1e-5)).collect();
        let twin = format!("[{}, {}]", many.join(", "), 0.01 + 12_345.0 * 1e-5);
        let e = err(&FIG3.replace("[0.02, 0.04, 0.08]", &twin));
        assert!(e.reason.contains("twice"), "{e}");
    }

    #[test]
    fn refusals_say_where_they_are_written() {
        let at = |text: &str| err(text).location.map(|l| (l.line, l.column));
        // FIG3 starts with an empty line: `time` is on line 4, `seeds` on line 9.
        assert_eq!(at(&FIG3.replace("seeds   = 4", "seeds   = \"four\"")), Some((9, 11)));
        assert_eq!(at(&FIG3.replace("time = 1e3", "time = -1")), Some((4, 8)));
        assert_eq!(at(&FIG3.replace("[0.02, 0.04, 0.08]", "[0.02, -0.04]")), Some((7, 11)));
        assert_eq!(at(&FIG3.replace("\"500ms\"", "\"5 parsecs\"")), Some((12, 20)));
        assert_eq!(at(&FIG3.replace("[run]", "[run]\nlease_timeout = \"30s\"")), Some((11, 1)));
        let e = err(&FIG3.replace("box = \"infinite\"", "delta_max_frac = 1.0"));
        assert_eq!((e.field.as_str(), e.location.map(|l| l.to_string())), ("delta_max_frac", Some("5:18".into())));
        // A missing field is placed at its table's header; one of the top level nowhere.
        assert_eq!(at(&FIG3.replace("seeds   = 4\n", "")), Some((6, 1)));
        assert_eq!(at(&FIG3.replace("rule = \"wall-follow\"\n", "")), None);
        // Columns count characters, not bytes.
        assert_eq!(SpecLocation::of("\u{e9}=1\nxy", 3), SpecLocation { line: 1, column: 3 });
        assert_eq!(SpecLocation::of("\u{e9}=1\nxy", 1), SpecLocation { line: 1, column: 1 });
        assert_eq!(SpecLocation::of("\u{e9}=1\nxy", 6), SpecLocation { line: 2, column: 2 });
    }

    #[test]
    fn unknown_fields_and_versions_are_refused() {
        let e = err(&FIG3.replace("[run]", "[run]\nlease_timeout = \"30s\""));
        assert!(e.reason.contains("lease_timeout"), "{e}");
        assert_eq!(e.field, "run.lease_timeout");
        let e = err(&format!("colour = 'red'\n{FIG3}"));
        assert!(e.reason.contains("colour"), "{e}");
        let e = err(&format!("schema = 'meander.campaign/9'\n{FIG3}"));
        assert!(e.reason.contains("meander.campaign/9"), "{e}");
        CampaignSpec::from_toml(&format!("schema = 'meander.campaign/1'\n{FIG3}")).unwrap();
    }

    #[test]
    fn enumeration_is_round_robin_and_seeds_are_stable() {
        let s = CampaignSpec::from_toml(FIG3).unwrap();
        let tasks = enumerate_tasks(&s);
        assert_eq!(tasks.len(), 36);
        // Every point first with seed 0, then seed 1, ...
        for (i, t) in tasks.iter().enumerate() {
            assert_eq!(t.task_id, i as u64);
            assert_eq!(t.point, i % 9);
            assert_eq!(t.seed_index as usize, i / 9);
        }
        let pts = s.points();
        let a = task_disorder_seed(0, pts[0], 0);
        assert_ne!(a, task_disorder_seed(0, pts[0], 1));
        assert_ne!(a, task_disorder_seed(0, pts[1], 0));
        assert_ne!(a, task_disorder_seed(1, pts[0], 0));
        // Pinned: a change here silently changes every campaign's numbers.
        assert_eq!(a, 0x7648_7222_840d_f8df, "pinned value changed: {a:#x}");
        let t0 = task_tracer_seeds(a, 0);
        let t1 = task_tracer_seeds(a, 1);
        assert_eq!(t0.disorder, a);
        assert_eq!(t1.disorder, a);
        assert_ne!(t0.start, t1.start);
        let spec = s.task_spec(0, pts[0], 0);
        assert_eq!(spec.disorder_seed, a);
        assert_eq!(spec.tracers, 2);
        assert_eq!(spec.checkpoint_every_ms, 500);
    }

    #[test]
    fn extension_rules() {
        let old = CampaignSpec::from_toml(FIG3).unwrap();
        let more_seeds = CampaignSpec::from_toml(&FIG3.replace("seeds   = 4", "seeds = 8")).unwrap();
        assert!(old.check_extension(&more_seeds).is_ok());
        let more_points =
            CampaignSpec::from_toml(&FIG3.replace("[0.02, 0.04, 0.08]", "[0.02, 0.04, 0.08, 0.3]")).unwrap();
        assert!(old.check_extension(&more_points).is_ok());
        let fewer = CampaignSpec::from_toml(&FIG3.replace("[0.02, 0.04, 0.08]", "[0.02, 0.04]")).unwrap();
        assert!(old.check_extension(&fewer).unwrap_err().contains("gone"));
        let longer = CampaignSpec::from_toml(&FIG3.replace("time = 1e3", "time = 2e3")).unwrap();
        let why = old.check_extension(&longer).unwrap_err();
        assert!(why.starts_with("time: 1000 -> 2000"), "{why}");
        assert_eq!(old.differences(&longer), vec!["time: 1000 -> 2000".to_string()]);
    }
}
