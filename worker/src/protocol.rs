//! The coordinator's wire types, as the worker uses them: the `schemas` crate's.
//! It defines none of its own: the protocol lives in `schemas` alone.

pub use schemas::{
    CAMPAIGN_HEADER, FailRequest, HeartbeatRequest, LeaseRequest, LeaseResponse, MAX_BODY_BYTES, ReleaseRequest,
    ReportRequest, ReportResponse, SnapshotCounters, SnapshotError, TaskCheckpoint, TaskSnapshot, TaskSpec,
    task_tracer_seeds,
};
