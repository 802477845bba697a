//! How the commands other than `meander serve` reach a campaign's state: through the
//! coordinator's HTTP API while one serves the folder, else by opening campaign.db
//! directly (nothing else has it open then).
//!
//! This keeps DESIGN.md's rule that only the coordinator opens the SQLite file while
//! it runs: it may be a SLURM job on another node with the folder on NFS or Lustre,
//! where SQLite's locks (and the shared memory of its WAL) do not reach across hosts,
//! so a `meander slurm submit` or `meander status` on the login node must not open
//! the file beside it.

use crate::db;
use crate::folder;
use crate::slurm_cmd::{RecordedJob, SlurmJobRecord};
use crate::status_cmd::{ResultsDoc, StatusDoc, TaskCounts};
use anyhow::{Context, Result, bail};
use serde::Serialize;
use serde::de::DeserializeOwned;
use sqlx::Connection;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// How long `GET /health` may take: the route does no work, so a live coordinator
/// answers within milliseconds; one that accepts the connection and is still silent
/// after this is stopped or stuck.
const HEALTH_WAIT: Duration = Duration::from_secs(10);
/// How long any read of an answer may wait for bytes: the other routes' answers
/// start only once the whole document is built, which for a large campaign's
/// results takes a while (and ureq's per-read limit also bounds the wait for the
/// headers). There is no limit on the whole, so a large answer that keeps arriving
/// is never cut short; a coordinator that is silent altogether is caught by
/// [`HEALTH_WAIT`] first.
const READ_WAIT: Duration = Duration::from_secs(300);
/// How long sending a request may stall.
const WRITE_WAIT: Duration = Duration::from_secs(60);
/// How long a command waits for the holder of the folder's lock to answer or let go:
/// a coordinator starting up (migrations, its URL not yet written), an `init
/// --extend` or a `retry`.
const LOCK_HOLDER_WAIT: Duration = Duration::from_secs(30);

/// A client of a running coordinator (blocking; for the CLI).
pub struct CoordinatorClient {
    agent: ureq::Agent,
    base: String,
    auth: String,
}

/// What answers at a coordinator's URL.
enum Probe {
    /// A coordinator: `GET /health` answered 200.
    Answering,
    /// Nothing listens there (refused, unreachable, no such host), or something
    /// other than a coordinator answered.
    Nobody,
    /// The connection was accepted and no answer came in time: a coordinator that is
    /// stopped (SIGSTOP, a suspended job or laptop) or stuck.
    Silent(String),
}

impl CoordinatorClient {
    /// A client of the coordinator at `url` (with or without `http://`).
    pub fn new(url: &str, token: &str) -> CoordinatorClient {
        Self::with_waits(url, token, READ_WAIT, WRITE_WAIT)
    }

    /// As [`CoordinatorClient::new`], with the waits for each read (the answer's
    /// start included) and each write given (for tests).
    fn with_waits(url: &str, token: &str, read: Duration, write: Duration) -> CoordinatorClient {
        let base = url.trim().trim_end_matches('/');
        let base = if base.contains("://") { base.to_string() } else { format!("http://{base}") };
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_connect(Some(Duration::from_secs(3)))
            .timeout_send_request(Some(write))
            .timeout_per_write(Some(write))
            .timeout_recv_response(Some(read))
            .timeout_per_read(Some(read))
            .build()
            .into();
        CoordinatorClient { agent, base, auth: format!("Bearer {}", token.trim()) }
    }

    /// How the campaign in `dir` must be reached: through the coordinator its URL
    /// file names if that one answers; else, if nothing listens there and no process
    /// holds the folder's lock, through its database. A coordinator that accepts
    /// connections but does not answer, or a lock holder that neither answers nor
    /// lets go within [`LOCK_HOLDER_WAIT`], is an error: the database is never opened
    /// beside a live coordinator (DESIGN.md), which on NFS or Lustre could be on
    /// another host.
    pub fn serving(dir: &Path) -> Result<Option<CoordinatorClient>> {
        let started = std::time::Instant::now();
        let mut told = false;
        loop {
            let client = match std::fs::read_to_string(dir.join(folder::URL_FILE)) {
                Ok(url) if !url.trim().is_empty() => Some(CoordinatorClient::new(&url, &folder::read_token(dir)?)),
                _ => None,
            };
            let probe = client.as_ref().map_or(Probe::Nobody, |c| c.probe());
            match (probe, client) {
                (Probe::Answering, Some(c)) => return Ok(Some(c)),
                // A coordinator that runs has its pid file (removed when it stops) or
                // its lock: a silent program on a stale URL's port without either is
                // not one.
                (Probe::Silent(why), Some(c)) if dir.join(folder::PID_FILE).exists() || folder::lock_is_held(dir) => {
                    bail!(
                        "the coordinator at {} ({}) accepted the connection but did not answer within {} s ({why}): \
                     it is stopped (SIGSTOP, a suspended job or laptop) or stuck, and campaign.db is not read beside \
                     a live coordinator. Try again; resume it (kill -CONT) or stop it (kill) first; if no coordinator \
                     runs there, delete {}",
                        c.base,
                        pid_note(dir),
                        HEALTH_WAIT.as_secs(),
                        dir.join(folder::URL_FILE).display()
                    )
                }
                _ if !folder::lock_is_held(dir) => return Ok(None),
                _ if started.elapsed() >= LOCK_HOLDER_WAIT => bail!(
                    "a process holds {} ({}) but no coordinator answers at its URL: a coordinator still starting, or \
                     an `init --extend` or a `retry` still running, after {} s; campaign.db is not opened beside it. \
                     Try again once it has started or finished",
                    dir.join(folder::LOCK_FILE).display(),
                    pid_note(dir),
                    LOCK_HOLDER_WAIT.as_secs()
                ),
                _ => {
                    if !told {
                        eprintln!(
                            "meander: waiting (at most {} s) for the process holding {} to answer or finish",
                            LOCK_HOLDER_WAIT.as_secs(),
                            dir.join(folder::LOCK_FILE).display()
                        );
                        told = true;
                    }
                    std::thread::sleep(Duration::from_millis(250));
                }
            }
        }
    }

    pub fn base(&self) -> &str {
        &self.base
    }

    /// Whether a coordinator answers `GET /health` (within [`HEALTH_WAIT`]).
    pub fn health(&self) -> bool {
        matches!(self.probe(), Probe::Answering)
    }

    fn probe(&self) -> Probe {
        let wait = Some(HEALTH_WAIT);
        let resp = self
            .agent
            .get(format!("{}/health", self.base))
            .config()
            .timeout_send_request(wait)
            .timeout_recv_response(wait)
            .timeout_recv_body(wait)
            .build()
            .call();
        use ureq::Timeout as T;
        match resp {
            Ok(r) if r.status().as_u16() == 200 => Probe::Answering,
            Err(ureq::Error::Timeout(
                t @ (T::SendRequest | T::SendBody | T::RecvResponse | T::RecvBody | T::PerRead | T::PerWrite),
            )) => Probe::Silent(format!("{t:?} timed out")),
            _ => Probe::Nobody,
        }
    }

    pub fn get_json<T: DeserializeOwned>(&self, path: &str) -> Result<T> {
        let url = format!("{}{path}", self.base);
        let resp = self.agent.get(&url).header("Authorization", &self.auth).call();
        answer(resp, &format!("GET {url}"))
    }

    pub fn post_json<B: Serialize, T: DeserializeOwned>(&self, path: &str, body: &B) -> Result<T> {
        let url = format!("{}{path}", self.base);
        let resp = self.agent.post(&url).header("Authorization", &self.auth).send_json(body);
        answer(resp, &format!("POST {url}"))
    }
}

/// "pid N" from the folder's pid file, for messages.
fn pid_note(dir: &Path) -> String {
    match folder::recorded_pid(dir) {
        Some(pid) => format!("pid {pid} in {}", dir.join(folder::PID_FILE).display()),
        None => "no pid file".to_owned(),
    }
}

/// An answer of the coordinator other than 200 (so that callers can tell a route it
/// does not have, 404, from other failures).
#[derive(Debug, thiserror::Error)]
#[error("{what}: HTTP {status}: {message}")]
pub struct HttpError {
    pub what: String,
    pub status: u16,
    pub message: String,
}

/// The body of a 200 as `T`, or why not: no answer, or the coordinator's message.
fn answer<T: DeserializeOwned>(resp: Result<ureq::http::Response<ureq::Body>, ureq::Error>, what: &str) -> Result<T> {
    let mut resp = resp.with_context(|| what.to_owned())?;
    let status = resp.status().as_u16();
    if status != 200 {
        let text = resp.body_mut().read_to_string().unwrap_or_default();
        let mut message = serde_json::from_str::<schemas::ErrorResponse>(&text).map(|e| e.error).unwrap_or(text);
        if status == 401 {
            // The folder's URL file led here and its token was refused: most likely
            // another campaign's coordinator now has the port of this one's last run.
            message = format!(
                "the coordinator there refused this campaign's token ({message}): it serves another campaign \
                 (coordinator.url is stale: delete it if no coordinator serves this campaign), or the token file \
                 changed since it started"
            );
        }
        return Err(HttpError { what: what.to_owned(), status, message }.into());
    }
    resp.body_mut().read_json().with_context(|| format!("{what}: unexpected answer"))
}

/// Where a command reads and records a campaign's state.
pub enum CampaignAccess {
    /// A coordinator serves the folder: everything goes through its API.
    Coordinator(CoordinatorClient),
    /// None does: campaign.db is opened directly, with the folder's lock held shared
    /// while this value lives, so that no coordinator starts on the database beside it.
    Database { path: PathBuf, _lock: Option<folder::FolderLock> },
}

impl CampaignAccess {
    /// Through the coordinator if one serves `dir`, else its database, which no
    /// coordinator can then open until this value is dropped: so drop it as soon as
    /// the campaign's state is read or recorded (before calling SLURM or printing).
    pub fn for_folder(dir: &Path) -> Result<CampaignAccess> {
        db::require_campaign(dir)?;
        let started = std::time::Instant::now();
        let limit = folder::READERS_WAIT + LOCK_HOLDER_WAIT;
        let mut told = false;
        loop {
            if let Some(c) = CoordinatorClient::serving(dir)? {
                return Ok(CampaignAccess::Coordinator(c));
            }
            if let Some(lock) = folder::lock_shared(dir)? {
                return Ok(CampaignAccess::Database { path: dir.join(db::DB_FILE), _lock: Some(lock) });
            }
            // A coordinator (or an `init --extend`, a `retry`) waits for the readers
            // to finish, which takes it at most `READERS_WAIT`, or took the lock since
            // the look: look again until it answers.
            if started.elapsed() >= limit {
                bail!(
                    "a coordinator, an `init --extend` or a `retry` has waited to start on {} for {} s (it holds \
                     {}, waiting for other commands reading campaign.db), and no coordinator answers; campaign.db \
                     is not opened beside it. `fuser {}` lists it on this host (stopped, by Ctrl-Z or a suspended \
                     job?); try again once it has started or gone",
                    dir.display(),
                    limit.as_secs(),
                    dir.join(folder::GATE_FILE).display(),
                    dir.join(folder::GATE_FILE).display()
                );
            }
            if !told && folder::gate_is_closed(dir) {
                eprintln!(
                    "meander: a coordinator is about to start on {} once other commands reading campaign.db are \
                     done: waiting for it (at most {} s)",
                    dir.display(),
                    limit.as_secs()
                );
                told = true;
            }
            std::thread::sleep(Duration::from_millis(250));
        }
    }

    /// campaign.db at `path`, opened directly without the folder's lock (for tests).
    #[cfg(test)]
    pub fn unlocked_database(path: PathBuf) -> CampaignAccess {
        CampaignAccess::Database { path, _lock: None }
    }

    pub fn status_doc(&self) -> Result<StatusDoc> {
        match self {
            CampaignAccess::Coordinator(c) => c.get_json("/v1/status"),
            CampaignAccess::Database { path, .. } => {
                read_database(path, async |c| crate::status_cmd::status_doc(c).await)
            }
        }
    }

    /// The tasks by state alone: `GET /v1/task-counts`, or one `GROUP BY` on the
    /// database. A coordinator older than that route (404) is asked for its status
    /// document instead.
    pub fn task_counts(&self) -> Result<TaskCounts> {
        match self {
            CampaignAccess::Coordinator(c) => match c.get_json("/v1/task-counts") {
                Err(e) if e.downcast_ref::<HttpError>().is_some_and(|h| h.status == 404) => {
                    Ok(c.get_json::<StatusDoc>("/v1/status")?.tasks)
                }
                counts => counts,
            },
            CampaignAccess::Database { path, .. } => {
                read_database(path, async |c| crate::status_cmd::task_counts(c).await)
            }
        }
    }

    pub fn results_doc(&self) -> Result<ResultsDoc> {
        match self {
            CampaignAccess::Coordinator(c) => c.get_json("/v1/results"),
            CampaignAccess::Database { path, .. } => {
                read_database(path, async |c| crate::status_cmd::results_doc(c).await)
            }
        }
    }

    /// The campaign's recorded SLURM jobs, oldest first.
    pub fn recorded_jobs(&self) -> Result<Vec<RecordedJob>> {
        match self {
            CampaignAccess::Coordinator(c) => c.get_json("/v1/slurm-jobs"),
            CampaignAccess::Database { path, .. } => {
                read_database(path, async |c| crate::slurm_cmd::recorded_jobs(c).await)
            }
        }
    }

    /// Records a submitted SLURM job.
    pub fn record_job(&self, job: &SlurmJobRecord) -> Result<()> {
        match self {
            CampaignAccess::Coordinator(c) => c.post_json::<_, schemas::OkResponse>("/v1/slurm-jobs", job).map(|_| ()),
            CampaignAccess::Database { path, .. } => runtime()?.block_on(async {
                let mut conn = db::open_rw(path, false, true).await?;
                crate::slurm_cmd::record_job(&mut conn, job, db::now_ms()).await?;
                conn.close().await?;
                anyhow::Ok(())
            }),
        }
    }
}

/// Runs `f` on a read-only connection to the database at `path`.
pub fn read_database<T>(path: &Path, f: impl AsyncFnOnce(&mut sqlx::SqliteConnection) -> Result<T>) -> Result<T> {
    runtime()?.block_on(async {
        let mut conn = db::open_ro(path).await?;
        let out = f(&mut conn).await?;
        conn.close().await?;
        Ok(out)
    })
}

/// A runtime for the CLI's database work (sqlx is async).
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_current_thread().enable_all().build()?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader, Write};

    /// A coordinator from before `GET /v1/task-counts`: 404 for every route but
    /// `/v1/status`, which answers `status`. Serves `n` requests, one per connection,
    /// and returns the paths asked for.
    fn old_coordinator(status: String, n: usize) -> (String, std::thread::JoinHandle<Vec<String>>) {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let addr = listener.local_addr().expect("address");
        let serve = std::thread::spawn(move || {
            let mut paths = Vec::new();
            for _ in 0..n {
                let (mut stream, _) = listener.accept().expect("accept");
                let mut reader = BufReader::new(stream.try_clone().expect("clone"));
                let mut line = String::new();
                reader.read_line(&mut line).expect("request line");
                loop {
                    let mut header = String::new();
                    if reader.read_line(&mut header).expect("header") == 0 || header == "\r\n" {
                        break;
                    }
                }
                let path = line.split_whitespace().nth(1).unwrap_or("").to_owned();
                let (code, body) = if path == "/v1/status" {
                    ("200 OK", status.clone())
                } else {
                    ("404 Not Found", r#"{"error":"no such route (see schemas::wire for the API)"}"#.to_owned())
                };
                write!(
                    stream,
                    "HTTP/1.1 {code}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                    body.len()
                )
                .expect("answer");
                paths.push(path);
            }
            paths
        });
        (format!("http://{addr}"), serve)
    }

    #[test]
    fn a_command_waits_behind_a_coordinator_that_waits_for_readers_and_reads_once_it_is_gone() {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, Ordering};
        let dir = folder::tests::scratch("access-gate");
        // A file by the database\'s name: these tests are about the lock, not its content.
        std::fs::write(dir.join(db::DB_FILE), b"").unwrap();
        let first_reader = CampaignAccess::for_folder(&dir).expect("no coordinator: the database");
        let (first_done, coordinator_done) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
        let coordinator = {
            let (dir, first_done, coordinator_done) = (dir.clone(), first_done.clone(), coordinator_done.clone());
            std::thread::spawn(move || {
                let lock = folder::lock(&dir).map_err(|e| e.to_string());
                let after_the_reader = first_done.load(Ordering::SeqCst);
                std::thread::sleep(Duration::from_millis(800));
                coordinator_done.store(true, Ordering::SeqCst);
                drop(lock);
                after_the_reader
            })
        };
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while !folder::gate_is_closed(&dir) {
            assert!(std::time::Instant::now() < deadline, "the waiting coordinator never closed the gate");
            std::thread::sleep(Duration::from_millis(20));
        }
        let second_reader = {
            let (dir, coordinator_done) = (dir.clone(), coordinator_done.clone());
            std::thread::spawn(move || {
                let access = CampaignAccess::for_folder(&dir).map(|a| matches!(a, CampaignAccess::Database { .. }));
                (access.map_err(|e| e.to_string()), coordinator_done.load(Ordering::SeqCst))
            })
        };
        std::thread::sleep(Duration::from_millis(500));
        first_done.store(true, Ordering::SeqCst);
        drop(first_reader);
        assert!(coordinator.join().expect("coordinator thread"), "the coordinator got in beside the first reader");
        let (database, after_the_coordinator) = second_reader.join().expect("second reader thread");
        assert_eq!(database, Ok(true), "the second command did not read the database");
        assert!(after_the_coordinator, "the second command read the database beside the coordinator");
    }

    #[test]
    fn a_command_that_reads_the_database_holds_a_starting_coordinator_off_until_it_is_done() {
        use std::sync::atomic::{AtomicBool, Ordering};
        let dir = folder::tests::scratch("access-reader");
        // A file by the database\'s name: these tests are about the lock, not its content.
        std::fs::write(dir.join(db::DB_FILE), b"").unwrap();
        let access = CampaignAccess::for_folder(&dir).expect("no coordinator: the database");
        assert!(matches!(access, CampaignAccess::Database { _lock: Some(_), .. }), "the database without the lock");
        let done_reading = std::sync::Arc::new(AtomicBool::new(false));
        let coordinator = {
            let (dir, done_reading) = (dir.clone(), done_reading.clone());
            std::thread::spawn(move || {
                let lock = folder::lock(&dir).map_err(|e| e.to_string());
                (done_reading.load(Ordering::SeqCst), lock)
            })
        };
        std::thread::sleep(Duration::from_millis(1000));
        done_reading.store(true, Ordering::SeqCst);
        drop(access);
        let (after_reading, lock) = coordinator.join().expect("coordinator thread");
        let lock = lock.expect("the coordinator was refused beside a reader instead of waiting");
        assert!(after_reading, "the coordinator started beside the reader");
        // And with the coordinator's lock held, the next command does not take the
        // database: it waits for the coordinator to answer (tested in tests/farm.rs).
        assert!(folder::lock_shared(&dir).expect("lock file").is_none());
        drop(lock);
    }

    #[test]
    fn an_older_coordinator_without_the_counts_route_is_asked_for_its_status() {
        let tasks = TaskCounts { queued: 3, running: 2, done: 7, failed: 1 };
        let doc = StatusDoc {
            schema: "meander.status/1".into(),
            campaign: "old".into(),
            tasks,
            events: 0,
            points: Vec::new(),
            slurm_jobs: None,
        };
        let (url, serve) = old_coordinator(serde_json::to_string(&doc).expect("json"), 2);
        let access = CampaignAccess::Coordinator(CoordinatorClient::new(&url, "t"));
        assert_eq!(access.task_counts().expect("counts"), tasks);
        assert_eq!(serve.join().expect("server"), ["/v1/task-counts", "/v1/status"]);
        // Any other route it lacks is an error that names the route and the status.
        let (url, serve) = old_coordinator(String::new(), 1);
        let e = CoordinatorClient::new(&url, "t").get_json::<TaskCounts>("/v1/results").expect_err("404");
        assert_eq!(e.downcast_ref::<HttpError>().map(|h| h.status), Some(404));
        assert_eq!(
            e.to_string(),
            format!("GET {url}/v1/results: HTTP 404: no such route (see schemas::wire for the API)")
        );
        serve.join().expect("server");
    }

    /// A server that answers one request with `body`, sending its bytes in `pieces`
    /// parts `gap` apart, and waits `stall` before the last part.
    fn trickling_server(body: String, pieces: usize, gap: Duration, stall: Duration) -> String {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        let addr = listener.local_addr().expect("address");
        std::thread::spawn(move || {
            let (mut stream, _) = listener.accept().expect("accept");
            let mut reader = BufReader::new(stream.try_clone().expect("clone"));
            let mut line = String::new();
            while reader.read_line(&mut line).expect("request") > 0 && line != "\r\n" {
                line.clear();
            }
            let head =
                format!("HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n", body.len());
            let _ = stream.write_all(head.as_bytes());
            let parts: Vec<&[u8]> = body.as_bytes().chunks(body.len().div_ceil(pieces)).collect();
            assert_eq!(parts.len(), pieces, "a body of {} bytes in {pieces} parts", body.len());
            for (k, part) in parts.iter().enumerate() {
                std::thread::sleep(if k + 1 == parts.len() { stall } else { gap });
                if stream.write_all(part).and_then(|()| stream.flush()).is_err() {
                    return;
                }
            }
        });
        format!("http://{addr}")
    }

    #[test]
    fn an_answer_that_keeps_arriving_is_not_cut_and_one_that_stalls_is() {
        // Waits of 1 s: a document sent in 8 parts 0.5 s apart (4 s in all, four
        // times the waits) arrives whole; one whose last part stalls for 5 s fails,
        // one wait into the stall.
        let tasks = TaskCounts { queued: 3, running: 2, done: 7, failed: 1 };
        let body = serde_json::to_string(&tasks).expect("json");
        let wait = Duration::from_secs(1);
        let gap = Duration::from_millis(500);
        let url = trickling_server(body.clone(), 8, gap, gap);
        let started = std::time::Instant::now();
        let got = CoordinatorClient::with_waits(&url, "t", wait, wait).get_json::<TaskCounts>("/v1/task-counts");
        assert_eq!(got.expect("a slow but moving answer"), tasks);
        assert!(started.elapsed() >= Duration::from_millis(3500), "{:?}", started.elapsed());
        let url = trickling_server(body, 8, gap, Duration::from_secs(5));
        let started = std::time::Instant::now();
        let e = CoordinatorClient::with_waits(&url, "t", wait, wait).get_json::<TaskCounts>("/v1/task-counts");
        assert!(e.is_err(), "a stalled answer was accepted");
        // It fails one wait into the stall (3.5 s + 1 s), not when the stall ends (8.5 s).
        let took = started.elapsed();
        assert!(took >= Duration::from_millis(4000) && took < Duration::from_millis(7000), "{took:?}");
    }
}
