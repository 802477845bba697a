//! # sim-core
//!
//! The exact event-driven simulator of ideal circle microswimmers among random
//! overlapping hard discs (`../shared/MODEL.md`), and its observables. Pure and
//! deterministic: no I/O, no clock, no async; the same seeds give the same bits on
//! any thread count and across any number of checkpoint/resume cycles.
//!
//! Layout, by what a reader looks for:
//! - [`geometry`]: arc/disc first contact and disc/disc corners (pure functions);
//! - [`disorder`]: procedural Poisson discs per cell, plane or periodic box, the
//!   bounded cell cache and the brute-force reference;
//! - [`dynamics`]: the event searches (free flight to the next disc, slide to its
//!   exit or a corner);
//! - [`tracer`]: one swimmer's serialisable state and event loop, with both rules;
//! - [`observables`]: lag grid, EA/TA MSD sampler, mergeable accumulators;
//! - [`histogram`]: per-lag counts of displacement lengths (the van Hove function's
//!   self part), fed beside the MSD sums;
//! - [`ensemble`]: many tracers on rayon, combined;
//! - [`params`], [`seeds`], [`math`]: parameters and validation, seed derivation,
//!   numerics (double-double time, libm);
//! - [`cpu`]: whether this CPU has the instruction-set extensions the build uses.

pub mod cpu;
pub mod disorder;
pub mod dynamics;
pub mod ensemble;
pub mod geometry;
pub mod histogram;
pub mod math;
pub mod observables;
pub mod params;
pub mod seeds;
pub mod state_error;
pub mod tracer;

pub use disorder::{BruteForce, CellCache, Disorder, Obstacle, ObstacleId, ObstacleSource};
pub use ensemble::{EnsembleResult, TracerResult, simulate, simulation_seeds};
pub use histogram::DisplacementHistogram;
pub use observables::{MsdAccumulator, MsdRow};
pub use params::{Geometry, ParamError, Params, Radius, Rule};
pub use state_error::StateError;
pub use tracer::{Counters, NoObserver, Observer, RunLimit, RunStatus, Seeds, SimError, Tracer};
