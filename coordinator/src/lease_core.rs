//! The lease and report state machine, pure (no I/O, no clock): every operation is
//! a `decide_*` that reads the state and returns a decision or a refusal, and an
//! `apply` that changes the state. Changes are made only through a [`Tentative`]
//! batch: the coordinator's writer decides and applies a batch of requests one after
//! the other (so each decision sees the ones before it, e.g. a lease's seq advancing
//! twice), persists them in one SQLite transaction that is open meanwhile, and
//! commits the batch here only once that transaction committed; otherwise dropping
//! the batch restores every entry it touched. Nobody but the writer sees the core
//! while a batch is open and no answer leaves before the commit, so nothing anyone
//! observes is ahead of what is on disk.
//!
//! Task states: `Queued -> Running(lease) -> Done`, `Running -> Queued` (release,
//! expiry, failure with attempts left) and `Running -> Failed` (attempts used up).

use serde::{Deserialize, Serialize};
use std::collections::hash_map::Entry;
use std::collections::{BTreeSet, HashMap};
use std::ops::Deref;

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

/// Tasks by state: what the core holds now, the `tasks` object of the status
/// document, and the answer of `GET /v1/task-counts`.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TaskCounts {
    pub queued: u64,
    pub running: u64,
    pub done: u64,
    pub failed: u64,
}

/// Notices when the coordinator itself was away, so that its absence is not blamed
/// on its workers. A worker keeps its lease only by heartbeats the coordinator
/// handles; while the coordinator is stopped (SIGSTOP, a suspended laptop, a paused
/// VM), its wall clock steps forward or its database refuses writes, none are
/// handled, and at the next expiry check every live worker's lease would look
/// expired and cost its task an attempt (a task out of attempts fails for good).
/// Batches come at least once a second (the expiry tick), so a longer gap between
/// two of them on either clock (the monotonic one does not count a suspend, the
/// wall clock counts a step), or a last batch that was not persisted, means the
/// coordinator was away; the writer then gives every lease a full timeout, as after
/// a restart ([`Core::grace`]). A dead worker's task is re-queued one timeout later.
#[derive(Debug)]
pub struct Watchdog {
    /// The longest gap between batches that is not an absence.
    allowed: Ms,
    /// The wall and monotonic clocks at the last batch.
    last: Option<(Ms, Ms)>,
    last_failed: bool,
}

impl Watchdog {
    pub fn new(allowed: Ms) -> Watchdog {
        Watchdog { allowed, last: None, last_failed: false }
    }

    /// Before a batch, at wall time `wall` and monotonic time `mono`: how long since
    /// the last batch, if the coordinator was away (a gap over `allowed`, or a last
    /// batch that was not persisted).
    pub fn before_batch(&mut self, wall: Ms, mono: Ms) -> Option<Ms> {
        let gap = self.last.map(|(w, m)| wall.saturating_sub(w).max(mono.saturating_sub(m)));
        self.last = Some((wall, mono));
        gap.filter(|&g| g > self.allowed || self.last_failed)
    }

    pub fn after_batch(&mut self, persisted: bool) {
        self.last_failed = !persisted;
    }
}

// Clone and PartialEq for the tests: a rolled-back batch must leave the core equal
// to a copy taken before it, indexes included.
#[cfg_attr(test, derive(Clone, Debug, PartialEq))]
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

    /// Puts a task's whole entry back (undoing a batch); the indexes follow, as they
    /// are a function of the entries alone.
    fn restore(&mut self, id: u64, entry: TaskEntry) {
        self.unindex(id);
        self.tasks[id as usize] = entry;
        self.index(id);
    }

    /// Opens a batch of changes, kept by [`Tentative::commit`] or undone when the
    /// batch is dropped uncommitted.
    pub fn tentative(&mut self) -> Tentative<'_> {
        Tentative { core: self, before: HashMap::new() }
    }

    pub fn task(&self, id: u64) -> Option<&TaskEntry> {
        self.tasks.get(id as usize)
    }

    pub fn len(&self) -> usize {
        self.tasks.len()
    }

    pub fn counts(&self) -> TaskCounts {
        TaskCounts {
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

    fn apply_lease(&mut self, g: &LeaseGrant) {
        self.set_state(g.task_id, TaskState::Running(g.lease.clone()));
    }

    fn apply_report(&mut self, r: &ReportAccept) {
        let id = r.task_id;
        self.tasks[id as usize].simulated_time = r.simulated_time;
        if r.done {
            self.set_state(id, TaskState::Done);
        } else if let TaskState::Running(l) = &mut self.tasks[id as usize].state {
            l.seq = Some(r.seq);
            l.expires_ms = r.expires_ms;
        }
    }

    fn apply_heartbeat(&mut self, id: u64, expires_ms: Ms) {
        if let TaskState::Running(l) = &mut self.tasks[id as usize].state {
            l.expires_ms = expires_ms;
        }
    }

    fn apply_release(&mut self, r: &ReleaseDecision) {
        self.set_state(r.task_id, TaskState::Queued);
    }

    fn apply_requeue(&mut self, r: &Requeue) {
        self.tasks[r.task_id as usize].attempts = r.attempts;
        let state = match &r.failed {
            None => TaskState::Queued,
            Some(reason) => TaskState::Failed { reason: reason.clone() },
        };
        self.set_state(r.task_id, state);
    }
}

/// Changes to a [`Core`] that are applied at once, so that the next decision of the
/// same batch sees them, but kept only by [`Tentative::commit`] (called once the
/// transaction persisting them committed). Dropped uncommitted, it puts back every
/// touched task's entry as it was: the core is then exactly as before the batch.
pub struct Tentative<'c> {
    core: &'c mut Core,
    /// Each touched task's entry as it was before the batch (its first touch).
    before: HashMap<u64, TaskEntry>,
}

/// Decisions read the core as the batch has left it so far.
impl Deref for Tentative<'_> {
    type Target = Core;
    fn deref(&self) -> &Core {
        self.core
    }
}

impl Tentative<'_> {
    /// Saves task `id`'s entry if this is the batch's first change to it, then
    /// makes the change.
    fn change(&mut self, id: u64, change: impl FnOnce(&mut Core)) {
        if let Entry::Vacant(slot) = self.before.entry(id)
            && let Some(e) = self.core.tasks.get(id as usize)
        {
            slot.insert(e.clone());
        }
        change(self.core);
    }

    pub fn apply_lease(&mut self, g: &LeaseGrant) {
        self.change(g.task_id, |c| c.apply_lease(g));
    }

    pub fn apply_report(&mut self, r: &ReportAccept) {
        self.change(r.task_id, |c| c.apply_report(r));
    }

    pub fn apply_heartbeat(&mut self, id: u64, expires_ms: Ms) {
        self.change(id, |c| c.apply_heartbeat(id, expires_ms));
    }

    pub fn apply_release(&mut self, r: &ReleaseDecision) {
        self.change(r.task_id, |c| c.apply_release(r));
    }

    pub fn apply_requeue(&mut self, r: &Requeue) {
        self.change(r.task_id, |c| c.apply_requeue(r));
    }

    /// Keeps the batch's changes (their transaction committed).
    pub fn commit(mut self) {
        self.before.clear();
    }
}

impl Drop for Tentative<'_> {
    /// Undoes an uncommitted batch: whatever ended it (a failed write, a failed
    /// commit, an early return), the core goes back to what the database holds.
    fn drop(&mut self) {
        for (id, entry) in self.before.drain() {
            self.core.restore(id, entry);
        }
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
        assert_eq!(c.counts(), TaskCounts { queued: 2, running: 1, done: 1, failed: 0 });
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
    fn a_coordinator_away_longer_than_allowed_is_noticed_on_either_clock() {
        let mut w = Watchdog::new(2_000);
        assert_eq!(w.before_batch(1_000_000, 0), None, "the first batch has nothing to compare with");
        w.after_batch(true);
        // The once-a-second tick, a little late.
        assert_eq!(w.before_batch(1_001_500, 1_500), None);
        w.after_batch(true);
        // Stopped for 35 s: both clocks moved.
        assert_eq!(w.before_batch(1_036_500, 36_500), Some(35_000));
        w.after_batch(true);
        // Suspended: the monotonic clock stood still, the wall clock moved.
        assert_eq!(w.before_batch(1_100_000, 37_000), Some(63_500));
        w.after_batch(true);
        // The wall clock stepped back: the monotonic gap decides.
        assert_eq!(w.before_batch(1_000_000, 38_000), None);
        w.after_batch(false);
        // After a batch that was not persisted (its heartbeats were lost), even a
        // short gap counts.
        assert_eq!(w.before_batch(1_001_000, 39_000), Some(1_000));
        w.after_batch(true);
        assert_eq!(w.before_batch(1_002_000, 40_000), None);
    }

    #[test]
    fn grace_after_restart() {
        let mut c = core(1, 1);
        lease(&mut c, 0, "a");
        c.grace(50_000);
        assert!(c.decide_expire(50_500).is_empty());
        assert_eq!(c.decide_expire(51_001).len(), 1);
    }

    #[test]
    fn a_batch_sees_its_own_decisions() {
        let mut c = core(4, 2);
        let mut t = c.tentative();
        // Two leases in one batch: two different tasks.
        let a = t.decide_lease(0, "w", "a").unwrap();
        t.apply_lease(&a);
        let b = t.decide_lease(0, "w", "b").unwrap();
        t.apply_lease(&b);
        assert_eq!((a.task_id, b.task_id), (0, 1));
        let report = |t: &mut Tentative, l: &str, task, seq, time, done| -> Result<(), Refusal> {
            let r = t.decide_report(1, l, task, seq, time, done)?;
            t.apply_report(&r);
            Ok(())
        };
        report(&mut t, "a", 0, 1, 1.0, false).unwrap();
        // A replay of the seq just accepted in the same batch.
        assert_eq!(report(&mut t, "a", 0, 1, 1.0, false), Err(Refusal::StaleSeq { got: 1, last: 1 }));
        // Reports of one lease racing: 3 arrives before 2.
        report(&mut t, "a", 0, 3, 3.0, false).unwrap();
        assert_eq!(report(&mut t, "a", 0, 2, 2.0, false), Err(Refusal::StaleSeq { got: 2, last: 3 }));
        // Completion ends the lease for the rest of the batch.
        report(&mut t, "b", 1, 1, 9.0, true).unwrap();
        assert_eq!(report(&mut t, "b", 1, 2, 9.0, false), Err(Refusal::UnknownLease));
        assert_eq!(t.counts(), TaskCounts { queued: 2, running: 1, done: 1, failed: 0 });
        t.commit();
        assert_eq!(c.task(0).unwrap().simulated_time, 3.0);
        assert!(matches!(&c.task(0).unwrap().state, TaskState::Running(l) if l.seq == Some(3)));
        assert_eq!(c.task(1).unwrap().state, TaskState::Done);
        assert_eq!(c.counts(), TaskCounts { queued: 2, running: 1, done: 1, failed: 0 });
    }

    /// The operations a batch and a bare core both apply, so one random sequence can
    /// be run through either.
    trait Apply: Deref<Target = Core> {
        fn lease(&mut self, g: &LeaseGrant);
        fn report(&mut self, r: &ReportAccept);
        fn heartbeat(&mut self, id: u64, expires: Ms);
        fn release(&mut self, r: &ReleaseDecision);
        fn requeue(&mut self, r: &Requeue);
    }

    /// A bare core, for comparison (the server never applies outside a batch).
    struct Bare(Core);

    impl Deref for Bare {
        type Target = Core;
        fn deref(&self) -> &Core {
            &self.0
        }
    }

    impl Apply for Bare {
        fn lease(&mut self, g: &LeaseGrant) {
            self.0.apply_lease(g)
        }
        fn report(&mut self, r: &ReportAccept) {
            self.0.apply_report(r)
        }
        fn heartbeat(&mut self, id: u64, expires: Ms) {
            self.0.apply_heartbeat(id, expires)
        }
        fn release(&mut self, r: &ReleaseDecision) {
            self.0.apply_release(r)
        }
        fn requeue(&mut self, r: &Requeue) {
            self.0.apply_requeue(r)
        }
    }

    impl Apply for Tentative<'_> {
        fn lease(&mut self, g: &LeaseGrant) {
            self.apply_lease(g)
        }
        fn report(&mut self, r: &ReportAccept) {
            self.apply_report(r)
        }
        fn heartbeat(&mut self, id: u64, expires: Ms) {
            self.apply_heartbeat(id, expires)
        }
        fn release(&mut self, r: &ReleaseDecision) {
            self.apply_release(r)
        }
        fn requeue(&mut self, r: &Requeue) {
            self.apply_requeue(r)
        }
    }

    /// A small deterministic generator (no dependency needed for a test).
    fn next(state: &mut u64) -> u64 {
        *state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        *state >> 33
    }

    /// `steps` random requests (leases, reports, heartbeats, releases, failures,
    /// expiry) at advancing times, from `rng`'s state; returns the clock.
    fn random_requests(a: &mut impl Apply, rng: &mut u64, mut now: Ms, steps: u32, names: &mut u32) -> Ms {
        for _ in 0..steps {
            now += next(rng) % 400;
            let running: Vec<(u64, String)> = (0..a.len() as u64)
                .filter_map(|id| match &a.task(id)?.state {
                    TaskState::Running(l) => Some((id, l.lease_id.clone())),
                    _ => None,
                })
                .collect();
            let pick = if running.is_empty() { None } else { Some(&running[next(rng) as usize % running.len()]) };
            match (next(rng) % 6, pick) {
                (1, Some((id, l))) => {
                    let (seq, time, done) = (next(rng) % 6, (next(rng) % 10) as f64, next(rng).is_multiple_of(4));
                    if let Ok(r) = a.decide_report(now, l, *id, seq, time, done) {
                        a.report(&r);
                    }
                }
                (2, Some((_, l))) => {
                    if let Ok((id, exp)) = a.decide_heartbeat(now, l) {
                        a.heartbeat(id, exp);
                    }
                }
                (3, Some((id, l))) => {
                    if let Ok(r) = a.decide_release(now, l, *id, next(rng) % 6, next(rng).is_multiple_of(2)) {
                        a.release(&r);
                    }
                }
                (4, Some((id, l))) => {
                    if let Ok(r) = a.decide_fail(now, l, *id, "boom") {
                        a.requeue(&r);
                    }
                }
                (5, _) => {
                    for r in a.decide_expire(now) {
                        a.requeue(&r);
                    }
                }
                _ => {
                    *names += 1;
                    if let Some(g) = a.decide_lease(now, "w", &format!("l{names}")) {
                        a.lease(&g);
                    }
                }
            }
        }
        now
    }

    #[test]
    fn a_committed_batch_equals_its_requests_applied_one_by_one_and_a_dropped_one_changes_nothing() {
        let mut c = core(12, 3);
        let mut bare = Bare(core(12, 3));
        let (mut rng, mut now, mut names) = (7u64, 0, 0);
        for round in 0..300 {
            let before = c.clone();
            let (mut r2, mut n2) = (rng, names);
            if round % 3 == 0 {
                // Dropped (as when its transaction fails): exactly as before.
                let mut t = c.tentative();
                random_requests(&mut t, &mut r2, now, 1 + round % 9, &mut n2);
                drop(t);
                assert_eq!(c, before, "round {round}");
            } else {
                let mut t = c.tentative();
                let end = random_requests(&mut t, &mut rng, now, 1 + round % 9, &mut names);
                t.commit();
                random_requests(&mut bare, &mut r2, now, 1 + round % 9, &mut n2);
                now = end;
                assert_eq!(c, bare.0, "round {round}");
            }
        }
        // The sequence did exercise every kind of end.
        let counts = c.counts();
        assert!(counts.done > 0 && counts.failed > 0, "{counts:?}");
    }
}
