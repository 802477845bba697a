//! The run loop against an in-memory fake coordinator: completion, stop + release +
//! resume with the same bits, and a stale lease dropped.

use sim_core::{Params, Radius, Rule};
use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use worker::api::{Ack, Api, ApiError, LeaseOutcome};
use worker::protocol::*;
use worker::run::{Config, Control, Exit, run};

#[derive(Default)]
struct State {
    queue: VecDeque<(TaskSpec, Option<String>)>,
    running: BTreeMap<String, (TaskSpec, Option<String>, u64)>,
    done: BTreeMap<u64, String>,
    next_lease: i64,
    reports: u64,
    /// Set `stop` once this many reports were accepted.
    stop_after: Option<(u64, Arc<AtomicBool>)>,
    /// Answer the first report 409 and re-queue the task.
    stale_once: bool,
    releases: u64,
    transient_failures: u32,
}

struct Fake(Mutex<State>);

impl Api for Fake {
    fn lease(&self, _req: &LeaseRequest, _wait: Duration) -> Result<LeaseOutcome, ApiError> {
        let mut s = self.0.lock().unwrap();
        if s.transient_failures > 0 {
            s.transient_failures -= 1;
            return Err(ApiError::Transient("connection refused (fake)".into()));
        }
        match s.queue.pop_front() {
            Some((task, checkpoint)) => {
                s.next_lease += 1;
                let id = format!("lease-{}", s.next_lease);
                s.running.insert(id.clone(), (task.clone(), checkpoint.clone(), 0));
                Ok(LeaseOutcome::Leased(Box::new(LeaseResponse {
                    lease_id: id,
                    task,
                    checkpoint,
                    lease_timeout_ms: 30_000,
                    heartbeat_ms: 200,
                })))
            }
            None => Ok(LeaseOutcome::Nothing { pending: !s.running.is_empty() }),
        }
    }
    fn report(&self, req: &ReportRequest, _wait: Duration) -> Result<Ack, ApiError> {
        let mut s = self.0.lock().unwrap();
        if s.stale_once {
            s.stale_once = false;
            let (task, cp, _) = s.running.remove(&req.lease_id).unwrap();
            s.queue.push_back((task, cp));
            return Ok(Ack::Stale);
        }
        let Some(entry) = s.running.get_mut(&req.lease_id) else {
            return Ok(Ack::Stale);
        };
        assert!(req.seq > entry.2, "seq must increase");
        entry.2 = req.seq;
        entry.1 = Some(req.checkpoint.clone());
        if req.done {
            s.running.remove(&req.lease_id);
            let snap = serde_json::to_string(&req.snapshot).unwrap();
            s.done.insert(req.task_id, snap);
        }
        s.reports += 1;
        if let Some((n, flag)) = &s.stop_after
            && s.reports >= *n
        {
            flag.store(true, Ordering::Relaxed);
        }
        Ok(Ack::Accepted)
    }
    fn heartbeat(&self, req: &HeartbeatRequest, _wait: Duration) -> Result<Ack, ApiError> {
        let s = self.0.lock().unwrap();
        Ok(if s.running.contains_key(&req.lease_id) { Ack::Accepted } else { Ack::Stale })
    }
    fn release(&self, req: &ReleaseRequest, _wait: Duration) -> Result<Ack, ApiError> {
        let mut s = self.0.lock().unwrap();
        let (task, cp, seq) = s.running.remove(&req.lease_id).unwrap();
        assert!(req.seq > seq, "release seq must advance");
        s.queue.push_front((task, req.checkpoint.clone().or(cp)));
        s.releases += 1;
        Ok(Ack::Accepted)
    }
    fn fail(&self, req: &FailRequest, _wait: Duration) -> Result<Ack, ApiError> {
        panic!("task {} failed: {}", req.task_id, req.reason);
    }
}

fn task(id: u64, density: f64) -> TaskSpec {
    // Long enough that a task spans many 20 ms slices even on a fast core, so the stop
    // after the first report always lands mid-task.
    let params = Params::new(Rule::WallFollow, density, Radius::Finite(2.0), 2e6);
    TaskSpec {
        task_id: id,
        density,
        radius: params.radius,
        seed_index: id as u32,
        params,
        tracers: 3,
        disorder_seed: 1000 + id,
        checkpoint_every_ms: 10,
    }
}

fn config() -> Config {
    Config {
        name: "test".into(),
        threads: 2,
        max_idle: Some(Duration::from_secs(5)),
        unreachable_timeout: Duration::from_secs(10),
        job_end_unix: None,
        walltime_margin: Duration::from_secs(120),
        slice: Duration::from_millis(20),
    }
}

fn fake(tasks: Vec<TaskSpec>) -> Arc<Fake> {
    let s = State { queue: tasks.into_iter().map(|t| (t, None)).collect(), ..State::default() };
    Arc::new(Fake(Mutex::new(s)))
}

fn pool() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap()
}

fn tasks() -> Vec<TaskSpec> {
    vec![task(1, 0.1), task(2, 0.3)]
}

fn uninterrupted() -> BTreeMap<u64, String> {
    let f = fake(tasks());
    let (exit, stats) = run(f.clone(), &config(), &Control::new(), &pool()).unwrap();
    assert_eq!(exit, Exit::CampaignDone);
    assert_eq!(stats.tasks_done, 2);
    let s = f.0.lock().unwrap();
    s.done.clone()
}

#[test]
fn stop_release_and_resume_give_the_same_bits() {
    let reference = uninterrupted();
    assert_eq!(reference.len(), 2);

    let f = fake(tasks());
    let ctl = Control::new();
    f.0.lock().unwrap().stop_after = Some((1, ctl.stop.clone()));
    let (exit, stats) = run(f.clone(), &config(), &ctl, &pool()).unwrap();
    assert_eq!(exit, Exit::Signal);
    assert_eq!(stats.tasks_released, 1);
    assert_eq!(f.0.lock().unwrap().releases, 1);
    // A new worker (new process) resumes from the released checkpoint.
    f.0.lock().unwrap().stop_after = None;
    let (exit, _) = run(f.clone(), &config(), &Control::new(), &pool()).unwrap();
    assert_eq!(exit, Exit::CampaignDone);
    let done = f.0.lock().unwrap().done.clone();
    assert_eq!(done, reference);
}

#[test]
fn a_stale_report_drops_the_task_and_the_campaign_still_completes() {
    let reference = uninterrupted();
    let f = fake(tasks());
    {
        let mut s = f.0.lock().unwrap();
        s.stale_once = true;
        s.transient_failures = 2;
    }
    let (exit, stats) = run(f.clone(), &config(), &Control::new(), &pool()).unwrap();
    assert_eq!(exit, Exit::CampaignDone);
    assert_eq!(stats.tasks_dropped, 1);
    assert_eq!(f.0.lock().unwrap().done, reference);
}

#[test]
fn a_stop_while_idle_exits_at_once() {
    let f = fake(vec![]);
    let ctl = Control::new();
    ctl.stop.store(true, Ordering::Relaxed);
    let (exit, _) = run(f, &config(), &ctl, &pool()).unwrap();
    assert_eq!(exit, Exit::Signal);
}

#[test]
fn near_the_walltime_no_work_is_taken() {
    let f = fake(tasks());
    let mut cfg = config();
    cfg.job_end_unix =
        Some(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs() as i64 + 60);
    let (exit, stats) = run(f, &cfg, &Control::new(), &pool()).unwrap();
    assert_eq!(exit, Exit::Walltime);
    assert_eq!(stats.tasks_done, 0);
}
