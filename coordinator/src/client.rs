//! A blocking HTTP client of a running coordinator, for the CLI: the waits that
//! tell a live, a stopped and an absent coordinator apart, and the folder's URL
//! file as the way to find one.
//!
//! It never opens the database and decides nothing for its caller: it asks the
//! coordinator and says what it found.

use crate::folder;
use anyhow::{Context, Result, bail};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::Path;
use std::time::Duration;

/// How long `GET /health` may take: the route does no work, so a live coordinator
/// answers within milliseconds; one that accepts the connection and is still silent
/// after this is stopped or stuck.
const HEALTH_WAIT: Duration = Duration::from_secs(10);
/// How long any read of an answer may wait for bytes: the status document starts
/// only once it is built, which for a large campaign takes a while (and ureq's
/// per-read limit also bounds the wait for the headers). There is no limit on the whole, so a large answer that keeps arriving
/// is never cut short; a coordinator that is silent altogether is caught by
/// [`HEALTH_WAIT`] first.
const READ_WAIT: Duration = Duration::from_secs(300);
/// How long sending a request may stall.
const WRITE_WAIT: Duration = Duration::from_secs(60);
/// How long a command waits for the holder of the folder's lock to answer or let go:
/// a coordinator starting up (migrations, its URL not yet written), an `init
/// --extend` or a `retry`.
pub const LOCK_HOLDER_WAIT: Duration = Duration::from_secs(30);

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
                        tracing::info!(
                            "waiting (at most {} s) for the process holding {} to answer or finish",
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

    /// `GET /v1/results`, read point by point as it arrives ([`schemas::read_results_stream`]):
    /// each point to `on_point`, then the document's head. A document cut short
    /// (the coordinator failed or stopped mid-way) is an error after the points read.
    pub fn results_stream(
        &self,
        on_point: impl FnMut(&schemas::ResultsHead, schemas::ResultPoint) -> Result<()>,
    ) -> Result<schemas::ResultsHead> {
        let url = format!("{}/v1/results", self.base);
        let what = format!("GET {url}");
        let resp = self.agent.get(&url).header("Authorization", &self.auth).call();
        let body = ok_body(resp, &what)?;
        schemas::read_results_stream(body_reader(body), on_point).map_err(|e| match e {
            schemas::ResultsStreamError::Sink(e) => e,
            json => anyhow::Error::new(json).context(format!("{what}: unexpected answer")),
        })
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
    let body = ok_body(resp, what)?;
    serde_json::from_reader(std::io::BufReader::with_capacity(1 << 16, body_reader(body)))
        .with_context(|| format!("{what}: unexpected answer"))
}

/// A body read as it arrives, of any length: ureq's own readers stop at 10 MB, less
/// than a large campaign's documents.
fn body_reader(body: ureq::Body) -> impl std::io::Read {
    body.into_with_config().limit(u64::MAX).reader()
}

/// The body of a 200, or why there is none: no answer, or the coordinator's message.
fn ok_body(resp: Result<ureq::http::Response<ureq::Body>, ureq::Error>, what: &str) -> Result<ureq::Body> {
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
    Ok(resp.into_body())
}

#[cfg(test)]
mod tests {
    use super::*;
    use schemas::TaskCounts;
    use std::io::{BufRead, BufReader, Write};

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
