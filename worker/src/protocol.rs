//! The coordinator's wire types, as the worker sees them.
//!
//! Placeholder until the `schemas` crate lands: the same names and fields as the
//! protocol in issue 3, to be replaced by re-exports from `schemas`.

use serde::{Deserialize, Serialize};
use sim_core::{MsdAccumulator, Params, Seeds, Tracer};

pub const CHECKPOINT_SCHEMA: &str = "meander.checkpoint/1";
pub const SNAPSHOT_SCHEMA: &str = "meander.snapshot/1";

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskSpec {
    pub task_id: u64,
    pub density: f64,
    pub radius: sim_core::Radius,
    pub seed_index: u32,
    pub params: Params,
    pub tracers: u32,
    pub disorder_seed: u64,
    pub checkpoint_every_ms: u64,
}

/// The seeds of tracer `j` of a task.
pub fn task_tracer_seeds(task_disorder_seed: u64, j: u32) -> Seeds {
    sim_core::simulation_seeds(task_disorder_seed, u64::from(j))
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskCheckpoint {
    pub schema: String,
    pub task_id: u64,
    pub tracers: Vec<Tracer>,
}

/// Counters summed over a task's tracers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SnapshotCounters {
    pub collisions: u64,
    pub never_collided: u32,
    pub wall_time: f64,
    pub tracers: u32,
    pub finished: u32,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskSnapshot {
    pub schema: String,
    pub task_id: u64,
    pub simulated_time: f64,
    pub events: u64,
    pub ea: MsdAccumulator,
    pub ta: MsdAccumulator,
    pub counters: SnapshotCounters,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LeaseRequest {
    pub worker: String,
    pub threads: u32,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LeaseResponse {
    pub lease_id: String,
    pub task: TaskSpec,
    pub checkpoint: Option<String>,
    pub lease_timeout_ms: u64,
    pub heartbeat_ms: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReportRequest {
    pub lease_id: String,
    pub task_id: u64,
    pub seq: u64,
    pub snapshot: TaskSnapshot,
    pub checkpoint: String,
    pub done: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReportResponse {
    pub accepted: bool,
    pub lease_expires_ms: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct HeartbeatRequest {
    pub lease_id: String,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReleaseRequest {
    pub lease_id: String,
    pub task_id: u64,
    pub checkpoint: Option<String>,
    pub seq: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FailRequest {
    pub lease_id: String,
    pub task_id: u64,
    pub reason: String,
}

pub const CAMPAIGN_HEADER: &str = "X-Meander-Campaign";
