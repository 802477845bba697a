//! The lease and report state machine, pure (no I/O, no clock): every operation is
//! a `decide_*` that reads the state and returns a decision or a refusal, and an
//! `apply` that changes the state. The server persists a decision in one SQLite
//! transaction and applies it here only once that committed, so what is in memory
//! is never ahead of what is on disk.
//!
//! Task states: `Queued -> Running(lease) -> Done`, `Running -> Queued` (release,
//! expiry, failure with attempts left) and `Running -> Failed` (attempts used up).

use std::collections::{BTreeSet, HashMap};

/// Milliseconds since the Unix epoch (the caller's clock).
pub type Ms = u64;

#[derive(Clone, Debug, PartialEq)]
pub struct Lease {
    pub lease_id: String,
    pub worker: String,
    pub expires_ms: Ms,
    /// The last accepted report's seq under this lease.
    pub seq: Option<u64>,
}

#[derive(Clone, Debug, PartialEq)]
pub enum TaskState {
    Queued,
    Running(Lease),
    Done,
    Failed { reason: String },
}

#[derive(Clone, Debug, PartialEq)]
pub struct TaskEntry {
    pub state: TaskState,
    /// Crashes so far (expired leases and reported failures).
    pub attempts: u32,
    /// Of the latest accepted snapshot.
    pub simulated_time: f64,
    /// Queue order: seed index, then point.
    pub seed_index: u32,
    pub point: u32,
}

/// Why a request changes nothing (answered 409).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("unknown lease")]
    UnknownLease,
    #[error("task {0} is not held by this lease")]
    WrongTask(u64),
    #[error("the lease has expired")]
    Expired,
    #[error("seq {got} does not advance past {last}")]
    StaleSeq { got: u64, last: u64 },
    #[error("simulated time goes backwards ({got} < {last})")]
    TimeBackwards { got: f64, last: f64 },
}

#[derive(Clone, Debug, PartialEq)]
pub struct LeaseGrant {
    pub task_id: u64,
    pub lease: Lease,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ReportAccept {
    pub task_id: u64,
    pub seq: u64,
    pub simulated_time: f64,
    pub done: bool,
    /// The renewed expiry (unused when done).
    pub expires_ms: Ms,
}

/// Where a task goes when its lease ends without completing.
#[derive(Clone, Debug, PartialEq)]
pub struct Requeue {
    pub task_id: u64,
    pub attempts: u32,
    /// `None`: back to the queue; `Some(reason)`: failed for good.
    pub failed: Option<String>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ReleaseDecision {
    pub task_id: u64,
    /// The release's checkpoint advances past the last report: keep it.
    pub keep_checkpoint: bool,
    pub seq: u64,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Counts {
    pub queued: u64,
    pub running: u64,
    pub done: u64,
    pub failed: u64,
}

pub struct Core {
    tasks: Vec<TaskEntry>,
    queue: BTreeSet<(u32, u32, u64)>,
    leases: HashMap<String, u64>,
    max_attempts: u32,
    lease_timeout_ms: Ms,
    done: u64,
    failed: u64,
}

impl Core {
    /// A core over tasks `0..entries.len()` (task id = index).
    pub fn new(entries: Vec<TaskEntry>, max_attempts: u32, lease_timeout_ms: Ms) -> Core {
        let mut core = Core {
            tasks: Vec::new(),
            queue: BTreeSet::new(),
            leases: HashMap::new(),
            max_attempts: max_attempts.max(1),
            lease_timeout_ms,
            done: 0,
            failed: 0,
        };
        for e in entries {
            core.push(e);
        }
        core
    }

    /// Adds the next task (id = current count).
    pub fn push(&mut self, e: TaskEntry) {
        let id = self.tasks.len() as u64;
        self.tasks.push(e);
        self.index(id);
    }

    fn index(&mut self, id: u64) {
        let e = &self.tasks[id as usize];
        match &e.state {
            TaskState::Queued => {
                self.queue.insert((e.seed_index, e.point, id));
            }
            TaskState::Running(l) => {
                self.leases.insert(l.lease_id.clone(), id);
            }
            TaskState::Done => self.done += 1,
            TaskState::Failed { .. } => self.failed += 1,
        }
    }

    fn unindex(&mut self, id: u64) {
        let e = &self.tasks[id as usize];
        match &e.state {
            TaskState::Queued => {
                self.queue.remove(&(e.seed_index, e.point, id));
            }
            TaskState::Running(l) => {
                self.leases.remove(&l.lease_id);
            }
            TaskState::Done => self.done -= 1,
            TaskState::Failed { .. } => self.failed -= 1,
        }
    }

    fn set_state(&mut self, id: u64, state: TaskState) {
        self.unindex(id);
        self.tasks[id as usize].state = state;
        self.index(id);
    }

    pub fn task(&self, id: u64) -> Option<&TaskEntry> {
        self.tasks.get(id as usize)
    }

    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    pub fn counts(&self) -> Counts {
        Counts {
            queued: self.queue.len() as u64,
            running: self.leases.len() as u64,
            done: self.done,
            failed: self.failed,
        }
    }

    /// Nothing queued or running: no task can come back, workers may exit.
    pub fn campaign_done(&self) -> bool {
        self.queue.is_empty() && self.leases.is_empty()
    }

    /// Gives every running lease at least a full timeout from `now` (after a
    /// coordinator restart: its workers could not heartbeat while it was down).
    pub fn grace(&mut self, now: Ms) {
        let until = now + self.lease_timeout_ms;
        for id in self.leases.values() {
            if let TaskState::Running(l) = &mut self.tasks[*id as usize].state {
                l.expires_ms = l.expires_ms.max(until);
            }
        }
    }

    /// The first queued task, leased to `worker` under `lease_id`.
    pub fn decide_lease(&self, now: Ms, worker: &str, lease_id: &str) -> Option<LeaseGrant> {
        let &(_, _, task_id) = self.queue.first()?;
        Some(LeaseGrant {
            task_id,
            lease: Lease {
                lease_id: lease_id.to_string(),
                worker: worker.to_string(),
                expires_ms: now + self.lease_timeout_ms,
                seq: None,
            },
        })
    }

    fn held(&self, now: Ms, lease_id: &str, task_id: Option<u64>) -> Result<(u64, &Lease), Refusal> {
        let &id = self.leases.get(lease_id).ok_or(Refusal::UnknownLease)?;
        if let Some(t) = task_id
            && t != id
        {
            return Err(Refusal::WrongTask(t));
        }
        let TaskState::Running(l) = &self.tasks[id as usize].state else {
            return Err(Refusal::UnknownLease);
        };
        if now > l.expires_ms {
            return Err(Refusal::Expired);
        }
        Ok((id, l))
    }

    pub fn decide_report(
        &self,
        now: Ms,
        lease_id: &str,
        task_id: u64,
        seq: u64,
        simulated_time: f64,
        done: bool,
    ) -> Result<ReportAccept, Refusal> {
        let (id, lease) = self.held(now, lease_id, Some(task_id))?;
        if let Some(last) = lease.seq
            && seq <= last
        {
            return Err(Refusal::StaleSeq { got: seq, last });
        }
        let last_time = self.tasks[id as usize].simulated_time;
        // NaN is refused too.
        if simulated_time.is_nan() || simulated_time < last_time {
            return Err(Refusal::TimeBackwards { got: simulated_time, last: last_time });
        }
        Ok(ReportAccept { task_id: id, seq, simulated_time, done, expires_ms: now + self.lease_timeout_ms })
    }

    /// The renewed expiry of a heartbeat.
    pub fn decide_heartbeat(&self, now: Ms, lease_id: &str) -> Result<(u64, Ms), Refusal> {
        let (id, _) = self.held(now, lease_id, None)?;
        Ok((id, now + self.lease_timeout_ms))
    }

    pub fn decide_release(
        &self,
        now: Ms,
        lease_id: &str,
        task_id: u64,
        seq: u64,
        has_checkpoint: bool,
    ) -> Result<ReleaseDecision, Refusal> {
        let (id, lease) = self.held(now, lease_id, Some(task_id))?;
        let advances = lease.seq.is_none_or(|last| seq > last);
        Ok(ReleaseDecision { task_id: id, keep_checkpoint: has_checkpoint && advances, seq })
    }

    fn after_crash(&self, id: u64, reason: String) -> Requeue {
        let attempts = self.tasks[id as usize].attempts + 1;
        Requeue { task_id: id, attempts, failed: (attempts >= self.max_attempts).then_some(reason) }
    }

    pub fn decide_fail(&self, now: Ms, lease_id: &str, task_id: u64, reason: &str) -> Result<Requeue, Refusal> {
        let (id, _) = self.held(now, lease_id, Some(task_id))?;
        let attempts = self.tasks[id as usize].attempts + 1;
        Ok(self.after_crash(id, format!("failed {attempts} times, last: {reason}")))
    }

    /// Every lease expired at `now`, in task order.
    pub fn decide_expire(&self, now: Ms) -> Vec<Requeue> {
        let mut ids: Vec<u64> = self
            .leases
            .values()
            .copied()
            .filter(|&id| match &self.tasks[id as usize].state {
                TaskState::Running(l) => now > l.expires_ms,
                _ => false,
            })
            .collect();
        ids.sort_unstable();
        ids.into_iter()
            .map(|id| {
                let n = self.tasks[id as usize].attempts + 1;
                self.after_crash(id, format!("lease expired {n} times"))
            })
            .collect()
    }

    pub fn apply_lease(&mut self, g: &LeaseGrant) {
        self.set_state(g.task_id, TaskState::Running(g.lease.clone()));
    }

    pub fn apply_report(&mut self, r: &ReportAccept) {
        let id = r.task_id;
        self.tasks[id as usize].simulated_time = r.simulated_time;
        if r.done {
            self.set_state(id, TaskState::Done);
        } else if let TaskState::Running(l) = &mut self.tasks[id as usize].state {
            l.seq = Some(r.seq);
            l.expires_ms = r.expires_ms;
        }
    }

    pub fn apply_heartbeat(&mut self, id: u64, expires_ms: Ms) {
        if let TaskState::Running(l) = &mut self.tasks[id as usize].state {
            l.expires_ms = expires_ms;
        }
    }

    pub fn apply_release(&mut self, r: &ReleaseDecision) {
        self.set_state(r.task_id, TaskState::Queued);
    }

    pub fn apply_requeue(&mut self, r: &Requeue) {
        self.tasks[r.task_id as usize].attempts = r.attempts;
        let state = match &r.failed {
            None => TaskState::Queued,
            Some(reason) => TaskState::Failed { reason: reason.clone() },
        };
        self.set_state(r.task_id, state);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn core(n: u32, points: u32) -> Core {
        let entries = (0..n)
            .map(|i| TaskEntry {
                state: TaskState::Queued,
                attempts: 0,
                simulated_time: 0.0,
                seed_index: i / points,
                point: i % points,
            })
            .collect();
        Core::new(entries, 3, 1000)
    }

    fn lease(c: &mut Core, now: Ms, id: &str) -> LeaseGrant {
        let g = c.decide_lease(now, "w", id).expect("a task to lease");
        c.apply_lease(&g);
        g
    }

    fn report(c: &mut Core, now: Ms, l: &str, task: u64, seq: u64, t: f64, done: bool) -> Result<(), Refusal> {
        let r = c.decide_report(now, l, task, seq, t, done)?;
        c.apply_report(&r);
        Ok(())
    }

    #[test]
    fn leases_in_queue_order_and_completes() {
        let mut c = core(4, 2);
        let a = lease(&mut c, 0, "a");
        let b = lease(&mut c, 0, "b");
        assert_eq!((a.task_id, b.task_id), (0, 1));
        assert_eq!(c.counts().running, 2);
        report(&mut c, 10, "a", 0, 1, 5.0, false).unwrap();
        report(&mut c, 20, "a", 0, 2, 10.0, true).unwrap();
        assert_eq!(c.task(0).unwrap().state, TaskState::Done);
        // The lease is gone once done.
        assert_eq!(report(&mut c, 30, "a", 0, 3, 10.0, false), Err(Refusal::UnknownLease));
        assert!(!c.campaign_done());
        assert_eq!(c.counts(), Counts { queued: 2, running: 1, done: 1, failed: 0 });
    }

    #[test]
    fn duplicate_stale_and_backward_reports_are_refused() {
        let mut c = core(2, 2);
        lease(&mut c, 0, "a");
        report(&mut c, 1, "a", 0, 1, 5.0, false).unwrap();
        assert_eq!(report(&mut c, 2, "a", 0, 1, 5.0, false), Err(Refusal::StaleSeq { got: 1, last: 1 }));
        assert_eq!(report(&mut c, 2, "a", 0, 2, 4.0, false), Err(Refusal::TimeBackwards { got: 4.0, last: 5.0 }));
        assert!(matches!(report(&mut c, 2, "a", 0, 2, f64::NAN, false), Err(Refusal::TimeBackwards { .. })));
        assert_eq!(report(&mut c, 2, "a", 1, 2, 6.0, false), Err(Refusal::WrongTask(1)));
        assert_eq!(report(&mut c, 2, "zz", 0, 2, 6.0, false), Err(Refusal::UnknownLease));
        // Nothing refused changed anything.
        assert_eq!(c.task(0).unwrap().simulated_time, 5.0);
        report(&mut c, 3, "a", 0, 7, 6.0, false).unwrap();
    }

    #[test]
    fn expiry_requeues_then_fails_after_max_attempts() {
        let mut c = core(1, 1);
        for round in 1..=3u32 {
            let now = round as u64 * 10_000;
            let g = lease(&mut c, now, &format!("l{round}"));
            assert_eq!(g.task_id, 0);
            // Heartbeats keep it alive.
            let (id, exp) = c.decide_heartbeat(now + 900, &g.lease.lease_id).unwrap();
            c.apply_heartbeat(id, exp);
            assert!(c.decide_expire(now + 1500).is_empty());
            let ex = c.decide_expire(now + 2000);
            assert_eq!(ex.len(), 1);
            assert_eq!(ex[0].attempts, round);
            // A report after expiry (before the tick) is refused too.
            assert_eq!(report(&mut c, now + 2000, &g.lease.lease_id, 0, 1, 1.0, false), Err(Refusal::Expired));
            c.apply_requeue(&ex[0]);
            // The old lease is dead for good.
            assert_eq!(report(&mut c, now + 2001, &g.lease.lease_id, 0, 1, 1.0, false), Err(Refusal::UnknownLease));
        }
        assert_eq!(c.task(0).unwrap().state, TaskState::Failed { reason: "lease expired 3 times".into() });
        assert!(c.campaign_done());
        assert!(c.decide_lease(100_000, "w", "x").is_none());
    }

    #[test]
    fn release_keeps_progress_and_puts_the_task_first() {
        let mut c = core(3, 3);
        lease(&mut c, 0, "a");
        report(&mut c, 1, "a", 0, 4, 3.0, false).unwrap();
        let r = c.decide_release(2, "a", 0, 4, true).unwrap();
        assert!(!r.keep_checkpoint, "a release checkpoint at the last seq adds nothing");
        let r2 = c.decide_release(2, "a", 0, 5, true).unwrap();
        assert!(r2.keep_checkpoint);
        c.apply_release(&r);
        assert_eq!(c.task(0).unwrap().attempts, 0);
        assert_eq!(c.task(0).unwrap().simulated_time, 3.0);
        assert_eq!(lease(&mut c, 3, "b").task_id, 0);
        // A new lease starts its seq afresh; time still may not go back.
        assert!(matches!(report(&mut c, 4, "b", 0, 1, 2.0, false), Err(Refusal::TimeBackwards { .. })));
        report(&mut c, 4, "b", 0, 1, 3.5, false).unwrap();
    }

    #[test]
    fn fail_counts_attempts() {
        let mut c = core(1, 1);
        for k in 1..=3 {
            lease(&mut c, 0, &format!("l{k}"));
            let f = c.decide_fail(1, &format!("l{k}"), 0, "boom").unwrap();
            c.apply_requeue(&f);
        }
        match &c.task(0).unwrap().state {
            TaskState::Failed { reason } => assert_eq!(reason, "failed 3 times, last: boom"),
            s => panic!("{s:?}"),
        }
    }

    #[test]
    fn grace_after_restart() {
        let mut c = core(1, 1);
        lease(&mut c, 0, "a");
        c.grace(50_000);
        assert!(c.decide_expire(50_500).is_empty());
        assert_eq!(c.decide_expire(51_001).len(), 1);
    }
}
