//! The autoscaler of `meander slurm autoscale`: a pure state machine. It is fed
//! [`Observation`]s (the campaign's task counts and the worker jobs SLURM shows) and
//! answers with a [`Decision`]; the caller submits and reports back with
//! [`Autoscaler::submitted`]. It holds no clock and calls nothing, so every rule
//! (target, rate limit, back-off) is tested with made-up times.

use crate::jobs::{ArrayPart, JobState, QueueEntry};
use std::collections::{HashSet, VecDeque};

/// The autoscaler's limits.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AutoscalePolicy {
    /// At most this many worker jobs (array elements) active at once.
    pub max_jobs: u64,
    /// At most this many submissions in any 60 s.
    pub max_submissions_per_minute: u32,
    /// At most this many workers in one submission (the cluster's MaxArraySize).
    pub max_array_size: u64,
    /// The first back-off after a failure; it doubles with each further failure.
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
}

/// What the autoscaler sees at one look.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Observation {
    pub now_ms: u64,
    /// Tasks waiting for a worker.
    pub queued_tasks: u64,
    /// Tasks leased to a worker.
    pub running_tasks: u64,
    /// Worker array elements pending, running or otherwise alive.
    pub active_workers: u64,
    /// Worker elements seen in a failed state (FAILED, NODE_FAIL, ...) since the last look.
    pub newly_failed_workers: u64,
}

/// Why the autoscaler waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitReason {
    /// As many workers are active as are useful (or allowed).
    Enough,
    /// The submission rate limit is reached.
    RateLimited,
    /// Backing off after failures, until this time (ms).
    BackingOff { until_ms: u64 },
    /// Workers are needed, but no coordinator serves the campaign and no coordinator
    /// job is queued or running: worker jobs would only fail.
    NoCoordinator,
}

impl Decision {
    /// The decision in words, for the autoscaler's log (`now_ms`: for how long a
    /// back-off lasts).
    pub fn describe(&self, now_ms: u64) -> String {
        match self {
            Decision::Finished => "no task queued or running: stopping".into(),
            Decision::Submit { workers: 1 } => "submitting 1 worker".into(),
            Decision::Submit { workers } => format!("submitting {workers} workers"),
            Decision::Wait(WaitReason::Enough) => "enough workers for the tasks left (or --workers); waiting".into(),
            Decision::Wait(WaitReason::RateLimited) => "--max-submit-rate reached; waiting".into(),
            Decision::Wait(WaitReason::BackingOff { until_ms }) => format!(
                "backing off after failed submissions or worker jobs, {} s more",
                until_ms.saturating_sub(now_ms).div_ceil(1000)
            ),
            Decision::Wait(WaitReason::NoCoordinator) => {
                "no coordinator serves the campaign; waiting for one before submitting".into()
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// No task is queued or running: the campaign is done.
    Finished,
    Wait(WaitReason),
    /// Submit one array of this many workers, then report with
    /// [`Autoscaler::submitted`].
    Submit {
        workers: u64,
    },
}

/// HyperQueue-autoalloc-like: keep `min(max_jobs, queued + running)` workers active,
/// submit at most `max_submissions_per_minute` arrays a minute, back off exponentially
/// after failed submissions and after worker jobs that failed.
#[derive(Debug, Clone)]
pub struct Autoscaler {
    policy: AutoscalePolicy,
    recent: VecDeque<u64>,
    consecutive_failures: u32,
    blocked_until_ms: u64,
}

impl Autoscaler {
    pub fn new(policy: AutoscalePolicy) -> Self {
        Self { policy, recent: VecDeque::new(), consecutive_failures: 0, blocked_until_ms: 0 }
    }

    pub fn consecutive_failures(&self) -> u32 {
        self.consecutive_failures
    }

    fn fail(&mut self, now_ms: u64, count: u64) {
        self.consecutive_failures = self.consecutive_failures.saturating_add(count.min(64) as u32);
        let shift = (self.consecutive_failures - 1).min(32);
        let delay = self.policy.backoff_initial_ms.saturating_mul(1u64 << shift).min(self.policy.backoff_max_ms);
        self.blocked_until_ms = self.blocked_until_ms.max(now_ms.saturating_add(delay));
    }

    /// What to do now.
    pub fn decide(&mut self, obs: &Observation) -> Decision {
        let remaining = obs.queued_tasks + obs.running_tasks;
        if remaining == 0 {
            return Decision::Finished;
        }
        if obs.newly_failed_workers > 0 {
            self.fail(obs.now_ms, obs.newly_failed_workers);
        }
        if obs.now_ms < self.blocked_until_ms {
            return Decision::Wait(WaitReason::BackingOff { until_ms: self.blocked_until_ms });
        }
        let target = self.policy.max_jobs.min(remaining);
        if obs.active_workers >= target {
            return Decision::Wait(WaitReason::Enough);
        }
        while self.recent.front().is_some_and(|&t| t + 60_000 <= obs.now_ms) {
            self.recent.pop_front();
        }
        if self.recent.len() >= self.policy.max_submissions_per_minute as usize {
            return Decision::Wait(WaitReason::RateLimited);
        }
        let workers = (target - obs.active_workers).min(self.policy.max_array_size.max(1));
        Decision::Submit { workers }
    }

    /// The outcome of the submission [`Autoscaler::decide`] asked for.
    pub fn submitted(&mut self, now_ms: u64, ok: bool) {
        self.recent.push_back(now_ms);
        if ok {
            self.consecutive_failures = 0;
        } else {
            self.fail(now_ms, 1);
        }
    }
}

/// How many array elements a queue record stands for.
fn elements(q: &QueueEntry) -> u64 {
    match &q.job.array {
        ArrayPart::Whole | ArrayPart::Task(_) => 1,
        ArrayPart::Pending { ranges, .. } => ranges.iter().map(|(a, b)| b - a + 1).sum(),
    }
}

fn failed_state(s: &JobState) -> bool {
    matches!(s, JobState::Failed | JobState::NodeFail | JobState::OutOfMemory)
        || matches!(s, JobState::Unknown(x) if x == "BOOT_FAIL")
}

/// Active worker elements, and failed ones not seen before (remembered in `seen_failed`).
pub fn count_workers(entries: &[QueueEntry], seen_failed: &mut HashSet<String>) -> (u64, u64) {
    let mut active = 0;
    let mut failed = 0;
    for q in entries {
        if q.state.is_active() {
            active += elements(q);
        } else if failed_state(&q.state) && seen_failed.insert(q.job.to_string()) {
            failed += 1;
        }
    }
    (active, failed)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fake::queue_entry as entry;

    fn policy() -> AutoscalePolicy {
        crate::fake::autoscale_policy(4)
    }

    fn obs(now_s: u64, queued: u64, running: u64, active: u64) -> Observation {
        Observation {
            now_ms: now_s * 1000,
            queued_tasks: queued,
            running_tasks: running,
            active_workers: active,
            newly_failed_workers: 0,
        }
    }

    #[test]
    fn submits_up_to_the_maximum_and_no_more_than_the_work() {
        let mut a = Autoscaler::new(policy());
        assert_eq!(a.decide(&obs(0, 10, 0, 0)), Decision::Submit { workers: 4 });
        a.submitted(0, true);
        assert_eq!(a.decide(&obs(1, 10, 0, 4)), Decision::Wait(WaitReason::Enough));
        // Two tasks left: two workers are enough.
        let mut b = Autoscaler::new(policy());
        assert_eq!(b.decide(&obs(0, 1, 1, 0)), Decision::Submit { workers: 2 });
        assert_eq!(b.decide(&obs(0, 1, 1, 1)), Decision::Submit { workers: 1 });
        // More active than useful: wait, never cancel.
        assert_eq!(b.decide(&obs(0, 0, 1, 3)), Decision::Wait(WaitReason::Enough));
        // Arrays are capped at MaxArraySize.
        let mut c = Autoscaler::new(AutoscalePolicy { max_jobs: 5000, max_array_size: 1001, ..policy() });
        assert_eq!(c.decide(&obs(0, 9000, 0, 0)), Decision::Submit { workers: 1001 });
    }

    #[test]
    fn decisions_are_logged_in_words() {
        let said = |d: Decision| d.describe(1_000);
        assert_eq!(said(Decision::Submit { workers: 1 }), "submitting 1 worker");
        assert_eq!(said(Decision::Submit { workers: 3 }), "submitting 3 workers");
        assert!(said(Decision::Wait(WaitReason::Enough)).starts_with("enough workers"));
        assert!(said(Decision::Wait(WaitReason::RateLimited)).contains("--max-submit-rate"));
        let b = said(Decision::Wait(WaitReason::BackingOff { until_ms: 25_500 }));
        assert_eq!(b, "backing off after failed submissions or worker jobs, 25 s more");
        assert!(said(Decision::Wait(WaitReason::NoCoordinator)).contains("no coordinator"));
        assert!(said(Decision::Finished).contains("stopping"));
        for d in [Decision::Submit { workers: 2 }, Decision::Wait(WaitReason::Enough), Decision::Finished] {
            assert!(!said(d).contains('{') && !said(d).contains("Wait("), "{}", said(d));
        }
    }

    #[test]
    fn finished_when_nothing_is_queued_or_running() {
        let mut a = Autoscaler::new(policy());
        assert_eq!(a.decide(&obs(0, 0, 0, 3)), Decision::Finished);
    }

    #[test]
    fn rate_limit_is_a_sliding_minute() {
        let mut a = Autoscaler::new(AutoscalePolicy { max_jobs: 100, ..policy() });
        for t in [0, 10] {
            assert!(matches!(a.decide(&obs(t, 100, 0, 0)), Decision::Submit { .. }));
            a.submitted(t * 1000, true);
        }
        assert_eq!(a.decide(&obs(30, 100, 0, 0)), Decision::Wait(WaitReason::RateLimited));
        assert_eq!(a.decide(&obs(59, 100, 0, 0)), Decision::Wait(WaitReason::RateLimited));
        // The first submission leaves the window at 60 s.
        assert!(matches!(a.decide(&obs(60, 100, 0, 0)), Decision::Submit { .. }));
    }

    #[test]
    fn exponential_back_off_after_failures_and_reset_on_success() {
        let mut a = Autoscaler::new(AutoscalePolicy { max_submissions_per_minute: 100, ..policy() });
        assert!(matches!(a.decide(&obs(0, 10, 0, 0)), Decision::Submit { .. }));
        a.submitted(0, false);
        assert_eq!(a.decide(&obs(5, 10, 0, 0)), Decision::Wait(WaitReason::BackingOff { until_ms: 10_000 }));
        assert!(matches!(a.decide(&obs(10, 10, 0, 0)), Decision::Submit { .. }));
        a.submitted(10_000, false);
        assert_eq!(a.decide(&obs(11, 10, 0, 0)), Decision::Wait(WaitReason::BackingOff { until_ms: 30_000 }));
        a.submitted(30_000, false);
        assert_eq!(a.decide(&obs(31, 10, 0, 0)), Decision::Wait(WaitReason::BackingOff { until_ms: 70_000 }));
        a.submitted(70_000, false);
        // Capped at the maximum back-off (60 s).
        assert_eq!(a.decide(&obs(71, 10, 0, 0)), Decision::Wait(WaitReason::BackingOff { until_ms: 130_000 }));
        assert_eq!(a.consecutive_failures(), 4);
        a.submitted(130_000, true);
        assert_eq!(a.consecutive_failures(), 0);
        assert!(matches!(a.decide(&obs(131, 10, 0, 1)), Decision::Submit { .. }));
    }

    #[test]
    fn failed_worker_jobs_cause_back_off() {
        let mut a = Autoscaler::new(policy());
        let mut o = obs(0, 10, 0, 0);
        o.newly_failed_workers = 2;
        // Two failures: 10 s, doubled once.
        assert_eq!(a.decide(&o), Decision::Wait(WaitReason::BackingOff { until_ms: 20_000 }));
        assert!(matches!(a.decide(&obs(20, 10, 0, 0)), Decision::Submit { .. }));
    }

    #[test]
    fn counting_workers_from_squeue() {
        let entries = vec![
            entry("100_0", "RUNNING"),
            entry("100_1", "COMPLETED"),
            entry("100_[2-5%2]", "PENDING"),
            entry("101_0", "FAILED"),
            entry("101_1", "TIMEOUT"),
            entry("102", "COMPLETING"),
        ];
        let mut seen = HashSet::new();
        assert_eq!(count_workers(&entries, &mut seen), (6, 1));
        // The same failure is not counted twice.
        assert_eq!(count_workers(&entries, &mut seen), (6, 0));
    }
}
