//! `meander bench-farm`: a bounded load test of the coordinator on loopback. It
//! creates a scratch campaign, starts a real `meander serve` process, and runs many
//! simulated workers (tokio tasks with a small HTTP client) that lease tasks and
//! report real snapshots and checkpoints (tiny tracers, so the load is the
//! coordinator's, not the simulator's). Prints report throughput, latency
//! percentiles and the coordinator's CPU per report.
//!
//! Every report body (snapshot and checkpoint of real tracers at each step) is
//! prepared before the clock starts, as a load generator prepares its requests: the
//! simulated workers then only send, so the two shared cores measure the coordinator
//! rather than the generator's own simulation and JSON encoding.

use crate::output::outln;
use anyhow::{Context, Result, bail};
use coordinator::campaign;
use coordinator::folder;
use host::refuse;
use http_body_util::{BodyExt, Full};
use hyper::body::Bytes;
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::TokioExecutor;
use schemas::{CAMPAIGN_HEADER, CampaignSpec, LeaseResponse, TaskCheckpoint, TaskSnapshot};
use sim_core::{NoObserver, RunLimit};
use std::io::{BufRead, Read};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct BenchFarmArgs {
    /// Simulated workers (concurrent HTTP clients).
    #[arg(short, long, default_value_t = 1000)]
    pub workers: u32,
    /// Tasks in the scratch campaign.
    #[arg(long, default_value_t = 4000)]
    pub tasks: u32,
    /// Reports per task (the last one completes it).
    #[arg(long, default_value_t = 5)]
    pub reports_per_task: u32,
    /// Stop after this many seconds even if tasks remain.
    #[arg(long, default_value_t = 60)]
    pub max_seconds: u64,
    /// Scratch folder (default: a new one under the system temp folder, removed after).
    #[arg(long)]
    pub dir: Option<PathBuf>,
}

type HttpClient = Client<HttpConnector, Full<Bytes>>;

/// One prepared report: the body around the lease id, which is known only at lease time.
struct PreparedReport {
    /// `"snapshot":...,"checkpoint":"...","done":...` with the task id and seq.
    rest: String,
}

struct Ctx {
    client: HttpClient,
    /// Per task id, its reports in order.
    prepared: std::collections::HashMap<u64, Vec<PreparedReport>>,
    url: String,
    token: String,
    deadline: Instant,
    reports: AtomicU64,
    refused: AtomicU64,
    leases: AtomicU64,
    done: AtomicU64,
    bytes: AtomicU64,
}

struct Answer {
    status: u16,
    campaign_done: bool,
    body: Bytes,
}

async fn post(ctx: &Ctx, path: &str, body: String) -> Result<Answer> {
    let req = hyper::Request::post(format!("{}{path}", ctx.url))
        .header("authorization", format!("Bearer {}", ctx.token))
        .header("content-type", "application/json")
        .body(Full::new(Bytes::from(body)))?;
    let resp = ctx.client.request(req).await?;
    let status = resp.status().as_u16();
    let campaign_done = resp.headers().get(CAMPAIGN_HEADER).is_some_and(|v| v.as_bytes() == b"done");
    let body = resp.into_body().collect().await?.to_bytes();
    Ok(Answer { status, campaign_done, body })
}

/// One simulated worker: lease, report `reports` times, repeat. Returns report latencies (µs).
async fn worker(ctx: Arc<Ctx>, id: u32) -> Result<Vec<u32>> {
    let mut lat = Vec::new();
    let lease_body = format!(r#"{{"worker":"bench-{id}","threads":1}}"#);
    while Instant::now() < ctx.deadline {
        let a = post(&ctx, "/v1/lease", lease_body.clone()).await?;
        if a.status == 204 {
            if a.campaign_done {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        }
        if a.status != 200 {
            bail!("lease answered {}: {}", a.status, String::from_utf8_lossy(&a.body));
        }
        ctx.leases.fetch_add(1, Ordering::Relaxed);
        let lease: LeaseResponse = serde_json::from_slice(&a.body)?;
        let steps = ctx.prepared.get(&lease.task.task_id).context("leased a task that was not prepared")?;
        let lease_id = serde_json::to_string(&lease.lease_id)?;
        for (seq, step) in steps.iter().enumerate() {
            let done = seq + 1 == steps.len();
            let body = format!("{{\"lease_id\":{lease_id},{}}}", step.rest);
            ctx.bytes.fetch_add(body.len() as u64, Ordering::Relaxed);
            let t0 = Instant::now();
            let a = post(&ctx, "/v1/report", body).await?;
            lat.push(t0.elapsed().as_micros().min(u32::MAX as u128) as u32);
            if a.status == 200 {
                ctx.reports.fetch_add(1, Ordering::Relaxed);
            } else {
                ctx.refused.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("report refused ({}): {}", a.status, String::from_utf8_lossy(&a.body));
                break;
            }
            if done {
                ctx.done.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
    Ok(lat)
}

/// CPU seconds (user + system) of a process so far (0 where the OS does not say).
fn process_cpu(pid: u32) -> Option<f64> {
    if pid == std::process::id() {
        return Some(host::platform::own_cpu_seconds());
    }
    host::platform::process_cpu_seconds(pid)
}

/// CPU seconds of a process's threads, summed by thread name (empty where the OS
/// does not say).
fn threads_cpu(pid: u32) -> std::collections::BTreeMap<String, f64> {
    host::platform::thread_cpu_seconds(pid)
}

fn percentile(sorted: &[u32], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i] as f64 / 1000.0
}

pub fn run(a: BenchFarmArgs) -> Result<()> {
    for (flag, value) in
        [("--workers", u64::from(a.workers)), ("--tasks", u64::from(a.tasks)), ("--max-seconds", a.max_seconds)]
    {
        if value == 0 {
            refuse!("{flag}: at least 1");
        }
    }
    if a.reports_per_task == 0 {
        refuse!("--reports-per-task: at least 1 (the last one completes the task)");
    }
    host::platform::raise_open_files_limit();
    let scratch = a.dir.is_none();
    let dir = a
        .dir
        .clone()
        .unwrap_or_else(|| std::env::temp_dir().join(format!("meander-bench-farm-{}", std::process::id())));
    let points = 20u32;
    let seeds = a.tasks.div_ceil(points).max(1);
    let spec = CampaignSpec::from_toml(&format!(
        "name = \"bench-farm\"\nrule = \"wall-follow\"\ntime = 10\n[grid]\ndensity = {{ from = 0.05, to = 0.3, steps = {points} }}\nradius = [1.0]\nseeds = {seeds}\n[run]\ntracers_per_task = 1\ncheckpoint_every = \"60s\"\n"
    ))?;
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    outln!("{}", rt.block_on(campaign::init(&spec, &dir, false))?);
    let mut child = Command::new(std::env::current_exe()?)
        .args(["serve", "--dir", dir.to_str().context("non-UTF-8 folder")?, "--bind", "127.0.0.1:0"])
        .args(["--lease-timeout", "60s"])
        .stdout(Stdio::piped())
        .spawn()
        .context("cannot start meander serve")?;
    let mut line = String::new();
    let mut out = std::io::BufReader::new(child.stdout.take().context("no stdout")?);
    out.read_line(&mut line)?;
    let url = line.split_whitespace().find(|w| w.starts_with("http://")).context("serve printed no URL")?.to_string();
    let token = folder::read_token(&dir)?;
    let pid = child.id();
    let prepared = prepare(&spec, a.reports_per_task)?;
    let result = rt.block_on(drive(&a, url, token, pid, prepared));
    host::platform::send_signal(pid, host::platform::Signal::Term);
    let _ = child.wait();
    // Its last line tells how the writes were grouped into transactions.
    let mut rest = String::new();
    let _ = out.read_to_string(&mut rest);
    if let Some(stats) = rest.lines().find_map(|l| l.strip_prefix("meander serve: stopped; ")) {
        outln!("coordinator: {stats}");
    }
    if scratch {
        let _ = std::fs::remove_dir_all(&dir);
    }
    result
}

/// Runs every task's tracers through `reports` steps and encodes each step's report
/// (all but the lease id), on all cores, before the clock starts.
fn prepare(spec: &CampaignSpec, reports: u32) -> Result<std::collections::HashMap<u64, Vec<PreparedReport>>> {
    use rayon::prelude::*;
    let points = spec.points();
    let reports = reports.max(1);
    let started = Instant::now();
    let prepared = schemas::enumerate_tasks(spec)
        .par_iter()
        .map(|k| -> Result<(u64, Vec<PreparedReport>)> {
            let task = spec.task_spec(k.task_id, points[k.point], k.seed_index);
            let mut run: Vec<_> = (0..task.tracers).map(|j| task.new_tracer(j)).collect::<Result<_, _>>()?;
            let mut steps = Vec::with_capacity(reports as usize);
            for seq in 1..=reports {
                let done = seq == reports;
                let until = task.params.time * seq as f64 / reports as f64;
                for (t, c) in run.iter_mut() {
                    t.run(c, RunLimit { until: (!done).then_some(until), max_events: None }, &mut NoObserver);
                }
                let tracers: Vec<_> = run.iter().map(|(t, _)| t.clone()).collect();
                let snapshot = serde_json::to_string(&TaskSnapshot::of(task.task_id, &tracers)?)?;
                let checkpoint = serde_json::to_string(&TaskCheckpoint::new(task.task_id, tracers).to_json())?;
                let rest = format!(
                    "\"task_id\":{},\"seq\":{seq},\"snapshot\":{snapshot},\"checkpoint\":{checkpoint},\"done\":{done}",
                    task.task_id
                );
                steps.push(PreparedReport { rest });
            }
            Ok((task.task_id, steps))
        })
        .collect::<Result<std::collections::HashMap<_, _>>>()?;
    outln!(
        "prepared {} reports in {:.1} s (not timed)",
        prepared.len() as u64 * reports as u64,
        started.elapsed().as_secs_f64()
    );
    Ok(prepared)
}

async fn drive(
    a: &BenchFarmArgs,
    url: String,
    token: String,
    pid: u32,
    prepared: std::collections::HashMap<u64, Vec<PreparedReport>>,
) -> Result<()> {
    let client: HttpClient =
        Client::builder(TokioExecutor::new()).pool_max_idle_per_host(a.workers as usize + 16).build_http();
    let ctx = Arc::new(Ctx {
        client,
        prepared,
        url,
        token,
        deadline: Instant::now() + Duration::from_secs(a.max_seconds),
        reports: AtomicU64::new(0),
        refused: AtomicU64::new(0),
        leases: AtomicU64::new(0),
        done: AtomicU64::new(0),
        bytes: AtomicU64::new(0),
    });
    let cpu0 = process_cpu(pid).unwrap_or(0.0);
    let threads0 = threads_cpu(pid);
    let self0 = process_cpu(std::process::id()).unwrap_or(0.0);
    let t0 = Instant::now();
    let handles: Vec<_> = (0..a.workers).map(|i| tokio::spawn(worker(ctx.clone(), i))).collect();
    let mut lat = Vec::new();
    let mut errors = 0;
    for h in handles {
        match h.await? {
            Ok(l) => lat.extend(l),
            Err(e) => {
                errors += 1;
                if errors <= 3 {
                    tracing::warn!("a simulated worker stopped: {e:#}");
                }
            }
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let server_cpu = process_cpu(pid).unwrap_or(0.0) - cpu0;
    let threads: Vec<String> = threads_cpu(pid)
        .into_iter()
        .map(|(name, cpu)| format!("{name} {:.2} s", cpu - threads0.get(&name).copied().unwrap_or(0.0)))
        .collect();
    let client_cpu = process_cpu(std::process::id()).unwrap_or(0.0) - self0;
    lat.sort_unstable();
    print_summary(a, &ctx, &lat, errors, Cpu { wall, server: server_cpu, client: client_cpu, threads })?;
    if ctx.refused.load(Ordering::Relaxed) > 0 || errors > 0 {
        bail!("some reports were refused or workers failed");
    }
    Ok(())
}

/// The wall time of the load and the CPU seconds spent meanwhile.
struct Cpu {
    wall: f64,
    server: f64,
    client: f64,
    /// The coordinator's threads, "name N s".
    threads: Vec<String>,
}

/// The load test's result lines.
fn print_summary(a: &BenchFarmArgs, ctx: &Ctx, lat: &[u32], errors: usize, cpu: Cpu) -> Result<()> {
    let Cpu { wall, server: server_cpu, client: client_cpu, threads } = cpu;
    let reports = ctx.reports.load(Ordering::Relaxed);
    let per_report_ms = server_cpu / reports.max(1) as f64 * 1000.0;
    outln!(
        "workers {}  leases {}  tasks completed {}  reports accepted {}  refused {}  worker errors {errors}",
        a.workers,
        ctx.leases.load(Ordering::Relaxed),
        ctx.done.load(Ordering::Relaxed),
        reports,
        ctx.refused.load(Ordering::Relaxed)
    );
    outln!(
        "wall {wall:.2} s  throughput {:.0} reports/s  mean report body {:.1} kB",
        reports as f64 / wall,
        ctx.bytes.load(Ordering::Relaxed) as f64 / (reports + ctx.refused.load(Ordering::Relaxed)).max(1) as f64 / 1e3
    );
    outln!(
        "report latency ms: p50 {:.2}  p90 {:.2}  p99 {:.2}  max {:.2}",
        percentile(lat, 0.5),
        percentile(lat, 0.9),
        percentile(lat, 0.99),
        percentile(lat, 1.0)
    );
    outln!(
        "coordinator CPU {server_cpu:.2} s ({per_report_ms:.3} ms per report); load generator CPU {client_cpu:.2} s"
    );
    outln!("coordinator CPU by thread: {}", threads.join(", "));
    outln!(
        "at one report per task per 60 s of one worker core, the coordinator's CPU is {:.4}% of the workers'",
        per_report_ms / 60_000.0 * 100.0
    );
    Ok(())
}
