//! Shared helpers for the sim-core integration tests.
#![allow(dead_code)]

use sim_core::math::{Time, Vec2};
use sim_core::tracer::{EventKind, Observer, clearance};
use sim_core::{CellCache, Disorder, Obstacle, ObstacleId};

/// Records every event exactly (bits), to compare trajectories event for event.
#[derive(Default)]
pub struct EventLog {
    pub events: Vec<(u64, u64, u64, u64, EventKind, Option<ObstacleId>)>,
}

impl Observer for EventLog {
    fn event(&mut self, t: Time, at: Vec2, kind: EventKind, obstacle: Option<&Obstacle>) {
        self.events.push((
            t.hi.to_bits(),
            t.lo.to_bits(),
            at.x.to_bits(),
            at.y.to_bits(),
            kind,
            obstacle.map(|o| o.id),
        ));
    }
}

/// Checks the swimmer is never inside a disc, at every event and sample, with its own
/// obstacle lookup (independent of the tracer's cache).
pub struct InvariantChecker {
    pub lookup: CellCache,
    pub worst: f64,
    pub checks: u64,
    pub events: u64,
}

impl InvariantChecker {
    pub fn new(disorder: Disorder) -> Self {
        InvariantChecker { lookup: CellCache::new(disorder), worst: f64::INFINITY, checks: 0, events: 0 }
    }
    fn check(&mut self, p: Vec2) {
        let c = clearance(&mut self.lookup, p);
        self.worst = self.worst.min(c);
        self.checks += 1;
    }
}

impl Observer for InvariantChecker {
    fn event(&mut self, _t: Time, at: Vec2, _kind: EventKind, _o: Option<&Obstacle>) {
        self.events += 1;
        self.check(at);
    }
    fn sample(&mut self, _t: Time, at: Vec2) {
        self.check(at);
    }
}
