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
//!
//! Replays: a worker whose answer was lost (a dropped connection after the commit,
//! a coordinator killed between commit and answer) sends the same request again.
//! The exact replay of a lease's last accepted report (same lease, task, seq,
//! simulated time and `done`) is accepted again without being merged a second time
//! (it renews the lease like a heartbeat), and so is the replay of the report that
//! completed a task or of the release that ended a lease, for [`ENDED_MEMORY_MS`]
//! after it. Both survive a restart: a running lease's last seq is in the `tasks`
//! table, and each ended lease ([`Ended`]) is written to the `ended_leases` table
//! in the same transaction as the end itself, and given back to a new core with
//! [`Core::remember`]. Heartbeats are idempotent anyway.

pub use schemas::TaskCounts;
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
    /// The exact replay of the report accepted last: answered as accepted, but
    /// nothing is merged again (a running lease's expiry is renewed, as by a
    /// heartbeat; a completed task is left as it is).
    pub replay: bool,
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
    /// The replay of the release that ended this lease: answered ok, changes nothing.
    pub replay: bool,
}

/// How long the core remembers the lease that completed or released a task, to
/// answer a replay of that last request (its answer lost) as accepted: longer than
/// a worker retries a call (`--unreachable-timeout`, 120 s by default). Counted on
/// the wall clock from the end, across restarts: a worker's retries of a call start
/// when its answer is lost, right after the end, so a coordinator that was down
/// meanwhile needs no extra time to recognise the replay.
pub const ENDED_MEMORY_MS: Ms = 10 * 60 * 1000;

/// The last lease of a task that ended by completion or release.
#[derive(Clone, Debug, PartialEq)]
pub struct Ended {
    pub lease_id: String,
    pub seq: u64,
    /// `Some(simulated time)`: completed by a report; `None`: released.
    pub completed_at: Option<f64>,
    /// When it ended (forgotten [`ENDED_MEMORY_MS`] later).
    pub at_ms: Ms,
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
    /// By task: its last lease that ended by completion or release, for a while.
    ended: HashMap<u64, Ended>,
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
            ended: HashMap::new(),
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
    fn restore(&mut self, id: u64, entry: TaskEntry, ended: Option<Ended>) {
        self.unindex(id);
        self.tasks[id as usize] = entry;
        self.index(id);
        match ended {
            Some(e) => self.ended.insert(id, e),
            None => self.ended.remove(&id),
        };
    }

    /// Gives a new core a task's ended lease, as persisted by an earlier one (it is
    /// forgotten as if this core had seen it end, [`Core::decide_forget`]). False if
    /// there is no such task.
    pub fn remember(&mut self, task_id: u64, ended: Ended) -> bool {
        if task_id as usize >= self.tasks.len() {
            return false;
        }
        self.ended.insert(task_id, ended);
        true
    }

    /// The task's remembered ended lease, if any (for the writer to persist it).
    pub fn ended(&self, task_id: u64) -> Option<&Ended> {
        self.ended.get(&task_id)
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

    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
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
        let (id, lease) = match self.held(now, lease_id, Some(task_id)) {
            Ok(held) => held,
            Err(refusal @ Refusal::UnknownLease) => {
                // The report that completed the task, sent again?
                if done && self.ended_by(task_id, lease_id, seq, Some(simulated_time)) {
                    return Ok(ReportAccept { task_id, seq, simulated_time, done, expires_ms: now, replay: true });
                }
                return Err(refusal);
            }
            Err(refusal) => return Err(refusal),
        };
        let last_time = self.tasks[id as usize].simulated_time;
        if let Some(last) = lease.seq
            && seq <= last
        {
            // Only the last accepted report can be replayed exactly: its time is the
            // task's, and a report that completed the task has ended the lease.
            if seq == last && !done && simulated_time == last_time {
                return Ok(ReportAccept {
                    task_id: id,
                    seq,
                    simulated_time,
                    done,
                    expires_ms: now + self.lease_timeout_ms,
                    replay: true,
                });
            }
            return Err(Refusal::StaleSeq { got: seq, last });
        }
        // NaN is refused too.
        if simulated_time.is_nan() || simulated_time < last_time {
            return Err(Refusal::TimeBackwards { got: simulated_time, last: last_time });
        }
        Ok(ReportAccept {
            task_id: id,
            seq,
            simulated_time,
            done,
            expires_ms: now + self.lease_timeout_ms,
            replay: false,
        })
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
        let (id, lease) = match self.held(now, lease_id, Some(task_id)) {
            Ok(held) => held,
            Err(refusal @ Refusal::UnknownLease) => {
                // The release that ended this lease, sent again? (The task may be
                // leased to another worker by now: that changes nothing here.)
                if self.ended_by(task_id, lease_id, seq, None) {
                    return Ok(ReleaseDecision { task_id, keep_checkpoint: false, seq, replay: true });
                }
                return Err(refusal);
            }
            Err(refusal) => return Err(refusal),
        };
        let advances = lease.seq.is_none_or(|last| seq > last);
        Ok(ReleaseDecision { task_id: id, keep_checkpoint: has_checkpoint && advances, seq, replay: false })
    }

    /// Whether `task_id`'s remembered ended lease is `lease_id` at `seq`, ended by
    /// a report completing it at `completed_at` (`None`: by a release).
    fn ended_by(&self, task_id: u64, lease_id: &str, seq: u64, completed_at: Option<f64>) -> bool {
        self.ended
            .get(&task_id)
            .is_some_and(|e| e.lease_id == lease_id && e.seq == seq && e.completed_at == completed_at)
    }

    /// The tasks whose ended lease is remembered since more than
    /// [`ENDED_MEMORY_MS`] before `now` (forgotten by [`Tentative::apply_forget`]).
    pub fn decide_forget(&self, now: Ms) -> Vec<u64> {
        let mut ids: Vec<u64> = self
            .ended
            .iter()
            .filter(|(_, e)| now.saturating_sub(e.at_ms) > ENDED_MEMORY_MS)
            .map(|(&id, _)| id)
            .collect();
        ids.sort_unstable();
        ids
    }

    /// The ids of the running leases.
    pub fn lease_ids(&self) -> impl Iterator<Item = &str> {
        self.leases.keys().map(String::as_str)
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

    fn apply_report(&mut self, r: &ReportAccept, now: Ms) {
        let id = r.task_id;
        if r.replay {
            // Merged already: a sign of life only.
            if let TaskState::Running(l) = &mut self.tasks[id as usize].state {
                l.expires_ms = r.expires_ms;
            }
            return;
        }
        self.tasks[id as usize].simulated_time = r.simulated_time;
        if r.done {
            if let TaskState::Running(l) = &self.tasks[id as usize].state {
                let ended = Ended {
                    lease_id: l.lease_id.clone(),
                    seq: r.seq,
                    completed_at: Some(r.simulated_time),
                    at_ms: now,
                };
                self.ended.insert(id, ended);
            }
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

    fn apply_release(&mut self, r: &ReleaseDecision, now: Ms) {
        if r.replay {
            return;
        }
        if let TaskState::Running(l) = &self.tasks[r.task_id as usize].state {
            let ended = Ended { lease_id: l.lease_id.clone(), seq: r.seq, completed_at: None, at_ms: now };
            self.ended.insert(r.task_id, ended);
        }
        self.set_state(r.task_id, TaskState::Queued);
    }

    fn apply_forget(&mut self, id: u64) {
        self.ended.remove(&id);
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
    /// Each touched task's entry (and remembered ended lease) as it was before the
    /// batch (its first touch).
    before: HashMap<u64, (TaskEntry, Option<Ended>)>,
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
            slot.insert((e.clone(), self.core.ended.get(&id).cloned()));
        }
        change(self.core);
    }

    pub fn apply_lease(&mut self, g: &LeaseGrant) {
        self.change(g.task_id, |c| c.apply_lease(g));
    }

    /// `now`: the batch's time (when a completion is remembered).
    pub fn apply_report(&mut self, r: &ReportAccept, now: Ms) {
        self.change(r.task_id, |c| c.apply_report(r, now));
    }

    pub fn apply_heartbeat(&mut self, id: u64, expires_ms: Ms) {
        self.change(id, |c| c.apply_heartbeat(id, expires_ms));
    }

    pub fn apply_release(&mut self, r: &ReleaseDecision, now: Ms) {
        self.change(r.task_id, |c| c.apply_release(r, now));
    }

    pub fn apply_forget(&mut self, id: u64) {
        self.change(id, |c| c.apply_forget(id));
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
        for (id, (entry, ended)) in self.before.drain() {
            self.core.restore(id, entry, ended);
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
        c.apply_report(&r, now);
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
        // An exact replay is accepted (see below); the same seq with another time is not.
        assert_eq!(report(&mut c, 2, "a", 0, 1, 5.0, false), Ok(()));
        assert_eq!(report(&mut c, 2, "a", 0, 1, 5.5, false), Err(Refusal::StaleSeq { got: 1, last: 1 }));
        assert_eq!(report(&mut c, 2, "a", 0, 2, 4.0, false), Err(Refusal::TimeBackwards { got: 4.0, last: 5.0 }));
        assert!(matches!(report(&mut c, 2, "a", 0, 2, f64::NAN, false), Err(Refusal::TimeBackwards { .. })));
        assert_eq!(report(&mut c, 2, "a", 1, 2, 6.0, false), Err(Refusal::WrongTask(1)));
        assert_eq!(report(&mut c, 2, "zz", 0, 2, 6.0, false), Err(Refusal::UnknownLease));
        // Nothing refused changed anything.
        assert_eq!(c.task(0).unwrap().simulated_time, 5.0);
        report(&mut c, 3, "a", 0, 7, 6.0, false).unwrap();
    }

    /// The worker sends a report again when its answer was lost (the coordinator
    /// committed it, then the connection dropped or the coordinator was killed):
    /// that exact replay is accepted (not refused as stale, which made the worker
    /// drop a task it still held) and renews the lease, but merges nothing twice.
    #[test]
    fn an_exact_replay_of_the_last_report_is_accepted_without_merging_it_again() {
        let mut c = core(2, 2);
        lease(&mut c, 0, "a");
        report(&mut c, 100, "a", 0, 1, 5.0, false).unwrap();
        let before = c.clone();
        let r = c.decide_report(600, "a", 0, 1, 5.0, false).unwrap();
        assert!(r.replay, "{r:?}");
        assert_eq!(r.expires_ms, 1600, "a replay renews the lease like a heartbeat");
        c.apply_report(&r, 600);
        match &c.task(0).unwrap().state {
            TaskState::Running(l) => assert_eq!((l.seq, l.expires_ms), (Some(1), 1600)),
            s => panic!("{s:?}"),
        }
        assert_eq!(c.task(0).unwrap().simulated_time, 5.0);
        assert_eq!(c.counts(), before.counts());
        // Not an exact replay: the same seq with another time or `done`, an older seq.
        assert_eq!(report(&mut c, 700, "a", 0, 1, 6.0, false), Err(Refusal::StaleSeq { got: 1, last: 1 }));
        assert_eq!(report(&mut c, 700, "a", 0, 1, 5.0, true), Err(Refusal::StaleSeq { got: 1, last: 1 }));
        report(&mut c, 800, "a", 0, 2, 7.0, false).unwrap();
        assert_eq!(report(&mut c, 900, "a", 0, 1, 5.0, false), Err(Refusal::StaleSeq { got: 1, last: 2 }));
        // Only the holder of the lease: another lease's id is refused as before.
        assert_eq!(report(&mut c, 900, "b", 0, 2, 7.0, false), Err(Refusal::UnknownLease));
        // An expired lease's replay is refused too.
        assert_eq!(report(&mut c, 1900, "a", 0, 2, 7.0, false), Err(Refusal::Expired));
    }

    #[test]
    fn a_replay_of_the_completing_report_or_of_the_release_is_accepted_while_remembered() {
        let mut c = core(3, 3);
        lease(&mut c, 0, "a");
        lease(&mut c, 0, "b");
        report(&mut c, 10, "a", 0, 1, 5.0, false).unwrap();
        report(&mut c, 20, "a", 0, 2, 9.0, true).unwrap();
        let done = c.clone();
        // The completing report again: accepted as done, nothing changes.
        let r = c.decide_report(30, "a", 0, 2, 9.0, true).unwrap();
        assert!(r.replay && r.done, "{r:?}");
        c.apply_report(&r, 30);
        assert_eq!(c, done);
        assert_eq!(c.counts().done, 1);
        // Not that report: refused.
        assert_eq!(report(&mut c, 30, "a", 0, 3, 9.0, true), Err(Refusal::UnknownLease));
        assert_eq!(report(&mut c, 30, "a", 0, 2, 8.0, true), Err(Refusal::UnknownLease));
        assert_eq!(report(&mut c, 30, "a", 0, 2, 9.0, false), Err(Refusal::UnknownLease));
        assert_eq!(report(&mut c, 30, "x", 0, 2, 9.0, true), Err(Refusal::UnknownLease));
        // A release, then its replay, even once the task is leased again.
        let rel = c.decide_release(40, "b", 1, 1, true).unwrap();
        c.apply_release(&rel, 40);
        assert_eq!(lease(&mut c, 50, "c").task_id, 1);
        let again = c.decide_release(60, "b", 1, 1, true).unwrap();
        assert!(again.replay && !again.keep_checkpoint, "{again:?}");
        let before = c.clone();
        c.apply_release(&again, 60);
        assert_eq!(c, before, "the replay must not release the new lease");
        assert!(matches!(&c.task(1).unwrap().state, TaskState::Running(l) if l.lease_id == "c"));
        assert_eq!(c.decide_release(60, "b", 1, 2, true), Err(Refusal::UnknownLease), "another seq");
        assert_eq!(c.decide_report(60, "b", 1, 1, 0.0, true), Err(Refusal::UnknownLease), "not a report's");
        // Remembered for ENDED_MEMORY_MS, then forgotten.
        assert!(c.decide_forget(20 + ENDED_MEMORY_MS).is_empty());
        assert_eq!(c.decide_forget(21 + ENDED_MEMORY_MS), vec![0]);
        assert_eq!(c.decide_forget(41 + ENDED_MEMORY_MS), vec![0, 1]);
        let mut t = c.tentative();
        for id in t.decide_forget(41 + ENDED_MEMORY_MS) {
            t.apply_forget(id);
        }
        t.commit();
        assert_eq!(report(&mut c, 50 + ENDED_MEMORY_MS, "a", 0, 2, 9.0, true), Err(Refusal::UnknownLease));
        assert_eq!(c.decide_release(50 + ENDED_MEMORY_MS, "b", 1, 1, true), Err(Refusal::UnknownLease));
    }

    /// A new core given the ended leases an earlier one persisted (a restart)
    /// answers their replays as the earlier one would, and forgets them as it would.
    #[test]
    fn ended_leases_given_to_a_new_core_are_recognised_and_forgotten_as_before() {
        let mut c = core(3, 3);
        let completed = Ended { lease_id: "a".into(), seq: 2, completed_at: Some(9.0), at_ms: 20 };
        assert!(c.remember(0, completed.clone()));
        assert!(c.remember(1, Ended { lease_id: "b".into(), seq: 1, completed_at: None, at_ms: 40 }));
        assert!(!c.remember(3, completed.clone()), "no task 3");
        assert_eq!(c.ended(0), Some(&completed));
        let r = c.decide_report(30, "a", 0, 2, 9.0, true).unwrap();
        assert!(r.replay && r.done, "{r:?}");
        assert!(c.decide_release(30, "b", 1, 1, false).unwrap().replay);
        assert_eq!(c.decide_report(30, "a", 0, 2, 9.5, true), Err(Refusal::UnknownLease));
        assert_eq!(c.decide_forget(21 + ENDED_MEMORY_MS), vec![0]);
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
        c.apply_release(&r, 2);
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
            t.apply_report(&r, 1);
            Ok(())
        };
        report(&mut t, "a", 0, 1, 1.0, false).unwrap();
        // A replay of the seq just accepted in the same batch: accepted, not merged.
        let replay = t.decide_report(1, "a", 0, 1, 1.0, false).unwrap();
        assert!(replay.replay);
        t.apply_report(&replay, 1);
        assert_eq!(report(&mut t, "a", 0, 1, 1.5, false), Err(Refusal::StaleSeq { got: 1, last: 1 }));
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
        fn report(&mut self, r: &ReportAccept, now: Ms);
        fn heartbeat(&mut self, id: u64, expires: Ms);
        fn release(&mut self, r: &ReleaseDecision, now: Ms);
        fn requeue(&mut self, r: &Requeue);
        fn forget(&mut self, id: u64);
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
        fn report(&mut self, r: &ReportAccept, now: Ms) {
            self.0.apply_report(r, now)
        }
        fn heartbeat(&mut self, id: u64, expires: Ms) {
            self.0.apply_heartbeat(id, expires)
        }
        fn release(&mut self, r: &ReleaseDecision, now: Ms) {
            self.0.apply_release(r, now)
        }
        fn requeue(&mut self, r: &Requeue) {
            self.0.apply_requeue(r)
        }
        fn forget(&mut self, id: u64) {
            self.0.apply_forget(id)
        }
    }

    impl Apply for Tentative<'_> {
        fn lease(&mut self, g: &LeaseGrant) {
            self.apply_lease(g)
        }
        fn report(&mut self, r: &ReportAccept, now: Ms) {
            self.apply_report(r, now)
        }
        fn heartbeat(&mut self, id: u64, expires: Ms) {
            self.apply_heartbeat(id, expires)
        }
        fn release(&mut self, r: &ReleaseDecision, now: Ms) {
            self.apply_release(r, now)
        }
        fn requeue(&mut self, r: &Requeue) {
            self.apply_requeue(r)
        }
        fn forget(&mut self, id: u64) {
            self.apply_forget(id)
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
            // Now and then a long pause, so that remembered ended leases are forgotten.
            if next(rng).is_multiple_of(50) {
                now += ENDED_MEMORY_MS / 2;
            }
            let ended: Vec<(u64, Ended)> = {
                let mut e: Vec<_> = a.ended.iter().map(|(&id, e)| (id, e.clone())).collect();
                e.sort_by_key(|(id, _)| *id);
                e
            };
            let replay = if ended.is_empty() { None } else { Some(&ended[next(rng) as usize % ended.len()]) };
            if let (0, Some((id, e))) = (next(rng) % 5, replay) {
                // The replay of a completion or a release (its answer lost).
                match e.completed_at {
                    Some(t) => {
                        if let Ok(r) = a.decide_report(now, &e.lease_id, *id, e.seq, t, true) {
                            a.report(&r, now);
                        }
                    }
                    None => {
                        if let Ok(r) = a.decide_release(now, &e.lease_id, *id, e.seq, true) {
                            a.release(&r, now);
                        }
                    }
                }
                continue;
            }
            match (next(rng) % 6, pick) {
                (1, Some((id, l))) => {
                    let (seq, time, done) = (next(rng) % 6, (next(rng) % 10) as f64, next(rng).is_multiple_of(4));
                    if let Ok(r) = a.decide_report(now, l, *id, seq, time, done) {
                        a.report(&r, now);
                    }
                }
                (2, Some((_, l))) => {
                    if let Ok((id, exp)) = a.decide_heartbeat(now, l) {
                        a.heartbeat(id, exp);
                    }
                }
                (3, Some((id, l))) => {
                    if let Ok(r) = a.decide_release(now, l, *id, next(rng) % 6, next(rng).is_multiple_of(2)) {
                        a.release(&r, now);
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
                    for id in a.decide_forget(now) {
                        a.forget(id);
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
