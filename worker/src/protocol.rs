//! The coordinator's wire types, as the worker sees them.
//!
//! Placeholder until the `schemas` crate lands: the same names and fields as the
//! protocol in issue 3, to be replaced by re-exports from `schemas`.

use serde::{Deserialize, Serialize};
use sim_core::{Counters, MsdAccumulator, Params, Seeds, Tracer};

pub const CHECKPOINT_SCHEMA: &str = "meander.checkpoint/1";
pub const SNAPSHOT_SCHEMA: &str = "meander.snapshot/1";

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskSpec {
    pub task_id: i64,
    pub density: f64,
    pub radius: sim_core::Radius,
    pub seed_index: u64,
    pub params: Params,
    pub tracers: u32,
    pub disorder_seed: u64,
    pub checkpoint_every_ms: u64,
}

/// The seeds of the `tracers` tracers of a task.
pub fn task_tracer_seeds(spec: &TaskSpec) -> Vec<Seeds> {
    (0..spec.tracers as u64)
        .map(|j| sim_core::simulation_seeds(spec.disorder_seed, j))
        .collect()
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskCheckpoint {
    pub schema: String,
    pub task_id: i64,
    pub tracers: Vec<Tracer>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskSnapshot {
    pub schema: String,
    pub task_id: i64,
    pub simulated_time: f64,
    pub events: u64,
    pub ea: MsdAccumulator,
    pub ta: MsdAccumulator,
    pub counters: Vec<Counters>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LeaseRequest {
    pub worker: String,
    pub threads: u32,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LeaseResponse {
    pub lease_id: i64,
    pub task: TaskSpec,
    pub checkpoint: Option<String>,
    pub lease_timeout_ms: u64,
    pub heartbeat_ms: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReportRequest {
    pub lease_id: i64,
    pub task_id: i64,
    pub seq: u64,
    pub snapshot: TaskSnapshot,
    pub checkpoint: String,
    pub done: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReportResponse {
    pub accepted: bool,
    pub lease_expires_ms: Option<u64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HeartbeatRequest {
    pub lease_id: i64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReleaseRequest {
    pub lease_id: i64,
    pub task_id: i64,
    pub checkpoint: String,
    pub seq: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FailRequest {
    pub lease_id: i64,
    pub task_id: i64,
    pub reason: String,
}

pub const CAMPAIGN_HEADER: &str = "X-Meander-Campaign";
