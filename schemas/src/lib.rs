//! # schemas
//!
//! Every document that crosses a process or file boundary, one serde type each:
//! the campaign spec (TOML) and the tasks it enumerates ([`spec`]); the
//! coordinator's HTTP protocol, the checkpoint envelope and the result snapshot
//! ([`wire`]); the merged results and per-task curves ([`results`]); the status
//! and task counts ([`status`]); the SLURM job records ([`slurm_jobs`]); what
//! `simulate`, `percolation` and `report` write ([`simulate`], [`percolation`],
//! [`report`]); and the `provenance` object each of them carries ([`provenance`]). Outside scripts parse these; changing one means bumping its
//! schema string.
//!
//! It may not do I/O or know how a document travels (HTTP, files, SQL): it says
//! what the documents are and checks them.
//!
//! Versioning: the HTTP routes carry the protocol version (`/v1/...`,
//! [`PROTOCOL_VERSION`]); the documents that are stored or forwarded verbatim
//! ([`TaskCheckpoint`], [`TaskSnapshot`], the campaign spec) carry a `schema` string
//! that is checked on reading: an unknown version is refused with a clear error.
//! Every type refuses unknown fields.
//!
//! Checkpoints hold `Pcg64` generators (u128 state): serialise them with
//! [`TaskCheckpoint::to_json`] / [`TaskCheckpoint::from_json`] (typed, straight to a
//! string), never through `serde_json::Value`.

pub mod duration;
pub mod percolation;
pub mod provenance;
pub mod report;
pub mod results;
pub mod simulate;
pub mod slurm_jobs;
pub mod spec;
pub mod status;
pub mod wire;

pub use provenance::{Build, Provenance};
pub use results::{HistDoc, HistRow, PointExtra, ResultPoint, ResultsDoc, TaskCurve, TaskCurvesDoc};
pub use slurm_jobs::{RecordedJob, SlurmJobRecord, SlurmJobStatus};
pub use status::{PointStatus, StatusDoc, TaskCounts};

pub use spec::{
    CampaignSpec, DensityAxis, GridPoint, GridSpec, RadiusAxis, RunSpec, Scale, SpecError, TaskKey, enumerate_tasks,
    point_hash, task_disorder_seed, task_tracer_seeds,
};
pub use wire::*;

/// The `schema` entry of a campaign database's meta table.
pub const CAMPAIGN_DB_SCHEMA: &str = "meander.campaign-db/1";

/// The HTTP protocol version: routes are `/v{PROTOCOL_VERSION}/...`.
pub const PROTOCOL_VERSION: u32 = 1;

/// The most threads any meander process may be asked for: far above any node's
/// cores, and far below where starting them takes seconds or exhausts the process
/// limit.
pub const MAX_THREADS: usize = 1024;

/// Checks a thread count given with `flag` (`--threads`, `--threads-per-worker`).
pub fn check_threads(flag: &str, n: usize) -> Result<(), String> {
    match n {
        0 => Err(format!("{flag} must be at least 1")),
        n if n > MAX_THREADS => {
            Err(format!("{flag} {n}: at most {MAX_THREADS} (one per core is fastest; results do not depend on it)"))
        }
        _ => Ok(()),
    }
}

/// Declares a unit type that serialises as one fixed schema string and refuses any
/// other on reading, naming both.
macro_rules! schema_tag {
    ($(#[$m:meta])* $name:ident, $value:literal) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
        pub struct $name;

        impl $name {
            pub const VALUE: &'static str = $value;
        }

        impl serde::Serialize for $name {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str($value)
            }
        }

        impl<'de> serde::Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<$name, D::Error> {
                let s = String::deserialize(d)?;
                if s == $value {
                    Ok($name)
                } else {
                    Err(serde::de::Error::custom(format!(
                        "unsupported schema version \"{s}\" (this build reads \"{}\")",
                        $value
                    )))
                }
            }
        }
    };
}

schema_tag!(
    /// `schema = "meander.campaign/1"` (optional in the TOML file).
    CampaignSchema,
    "meander.campaign/1"
);
schema_tag!(
    /// The schema of [`TaskCheckpoint`].
    CheckpointSchema,
    "meander.checkpoint/1"
);
schema_tag!(
    /// The schema of [`TaskSnapshot`].
    SnapshotSchema,
    "meander.snapshot/1"
);
