//! `meander serve --dir D`: the coordinator. The HTTP handlers check what needs no
//! shared state (token, body, a report's checkpoint and snapshot) in parallel, then
//! hand each request that changes the campaign to the single writer
//! ([`crate::writer`]), which owns the lease core and the SQLite connection: requests
//! that arrive together are decided in order and persisted in one transaction, and
//! each is answered only once that committed. The `GET` routes (status, task counts,
//! results, SLURM jobs) read on a second, read-only connection.

use crate::folder;
use crate::lease_core::Refusal;
use crate::merge::long_time_d;
use crate::queue;
use crate::queue::status_doc;
use crate::report_body;
use crate::writer::{self, Answer, Job, JobError, PreparedReport, Request};
use anyhow::{Context, Result};
use axum::Router;
use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use host::refuse;
use http_body_util::BodyExt;
use schemas::{
    CAMPAIGN_HEADER, CampaignSpec, ErrorResponse, FailRequest, GridPoint, HeartbeatRequest, HeartbeatResponse,
    LeaseRequest, LeaseResponse, MAX_BODY_BYTES, OkResponse, ReleaseRequest, ReportResponse, TaskCheckpoint,
    TaskSnapshot, TaskSpec,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use sqlx::SqliteConnection;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Mutex;
use tokio::sync::{mpsc, oneshot};

/// How `meander serve` runs: the folder, where it listens, the lease timing and
/// when commits reach the disk.
#[derive(Clone, Debug)]
pub struct ServeConfig {
    /// The campaign folder (made by `meander init`).
    pub dir: PathBuf,
    /// The address to listen on; `None`: the last run's address if it is free,
    /// else 127.0.0.1 on a free port.
    pub bind: Option<String>,
    pub lease_timeout_ms: u64,
    pub heartbeat_ms: u64,
    /// fsync at every commit (survives power loss), not only at checkpoints of the
    /// WAL (survives a crash of the process).
    pub full_sync: bool,
    /// The program that serves, for the `provenance` of the documents it gives.
    pub build: schemas::Build,
}

struct Shared {
    /// The writer's queue: every request that changes the campaign.
    jobs: mpsc::Sender<Job>,
    /// A second, read-only connection for the `GET` routes (WAL: it reads beside
    /// the writer without holding up reports).
    reader: Mutex<SqliteConnection>,
    /// campaign.db, for the connection of each streamed `GET /v1/results`.
    db_path: PathBuf,
    token: String,
    spec: CampaignSpec,
    points: Vec<GridPoint>,
    /// (point id, seed index) of each task, fixed while serving.
    tasks: Vec<(u32, u32)>,
    heartbeat_ms: u64,
    lease_timeout_ms: u64,
    /// `POST /v1/stop`'s way to the stop of [`serve`]: drain first, or not.
    stop: mpsc::Sender<bool>,
    /// The `provenance` of the status and results documents.
    provenance: schemas::Provenance,
}

impl Shared {
    fn task_spec(&self, task_id: u64) -> Option<TaskSpec> {
        let &(point, seed) = self.tasks.get(task_id as usize)?;
        Some(self.spec.task_spec(task_id, *self.points.get(point as usize)?, seed))
    }

    /// Hands a request to the writer and waits for its answer, which comes only once
    /// the transaction holding it committed (or failed: nothing kept, 500).
    async fn submit(&self, req: Request) -> Result<Answer, ApiError> {
        let (reply, answer) = oneshot::channel();
        self.jobs.send(Job::Do(req, Some(reply))).await.map_err(|_| ApiError::writer_gone())?;
        match answer.await {
            Ok(Ok(a)) => Ok(a),
            Ok(Err(JobError::Refused(r))) => Err(ApiError::conflict(r)),
            // Already logged once for the whole batch by the writer.
            Ok(Err(e @ JobError::NotPersisted(_))) => Err(ApiError(StatusCode::INTERNAL_SERVER_ERROR, e.to_string())),
            Err(_) => Err(ApiError::writer_gone()),
        }
    }
}

/// An answer other than 200.
struct ApiError(StatusCode, String);

impl ApiError {
    fn bad(msg: impl Into<String>) -> ApiError {
        ApiError(StatusCode::BAD_REQUEST, msg.into())
    }
    fn conflict(r: Refusal) -> ApiError {
        ApiError(StatusCode::CONFLICT, r.to_string())
    }
    fn internal(e: anyhow::Error) -> ApiError {
        tracing::error!("internal error: {e:#}");
        ApiError(StatusCode::INTERNAL_SERVER_ERROR, format!("internal error: {e:#}"))
    }
    /// The writer stopped (the coordinator is shutting down): whether a request it
    /// had taken was persisted is unknown, as with a lost connection.
    fn writer_gone() -> ApiError {
        ApiError(StatusCode::SERVICE_UNAVAILABLE, "the coordinator is stopping; retry".into())
    }
    fn unexpected(a: Answer) -> ApiError {
        ApiError::internal(anyhow::anyhow!("the writer gave an answer of another request: {a:?}"))
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, axum::Json(ErrorResponse { error: self.1 })).into_response()
    }
}

type ApiResult = Result<Response, ApiError>;

fn ok<T: Serialize>(body: &T) -> Response {
    axum::Json(body).into_response()
}

/// Checks the bearer token and parses the body as `T`.
async fn parse<T: DeserializeOwned>(s: &Shared, headers: &HeaderMap, body: Body) -> Result<T, ApiError> {
    authorise(s, headers)?;
    let body = read_body(headers, body, BODY_STALL).await?;
    serde_json::from_slice(&body).map_err(|e| ApiError::bad(format!("bad request body: {e}")))
}

/// How long a request's body may stop arriving (no byte for that long) before it is
/// refused (408) and its connection closed: a worker gives up on a body that stops
/// moving after as long. A body that keeps arriving is read however long it takes.
pub const BODY_STALL: Duration = Duration::from_secs(60);

/// The request's whole body: 413 when it is, or says in its `Content-Length` that it
/// will be, larger than [`MAX_BODY_BYTES`] (said before any of it is read); 408 when
/// it stops arriving for `stall` ([`BODY_STALL`]); 400 when the connection breaks off
/// in it.
async fn read_body(headers: &HeaderMap, mut body: Body, stall: Duration) -> Result<Vec<u8>, ApiError> {
    let too_large =
        || ApiError(StatusCode::PAYLOAD_TOO_LARGE, format!("request body larger than {MAX_BODY_BYTES} bytes"));
    let declared = headers.get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
    if declared.is_some_and(|n| n > MAX_BODY_BYTES as u64) {
        return Err(too_large());
    }
    let mut out = Vec::new();
    loop {
        let frame = match tokio::time::timeout(stall, body.frame()).await {
            Ok(Some(Ok(frame))) => frame,
            Ok(None) => return Ok(out),
            Ok(Some(Err(e))) => return Err(ApiError::bad(format!("cannot read the request body: {e}"))),
            Err(_) => {
                return Err(ApiError(
                    StatusCode::REQUEST_TIMEOUT,
                    format!("the request body stopped arriving for {stall:?}; send it again"),
                ));
            }
        };
        if let Ok(data) = frame.into_data() {
            if out.len() + data.len() > MAX_BODY_BYTES {
                return Err(too_large());
            }
            out.extend_from_slice(&data);
        }
    }
}

fn authorise(s: &Shared, headers: &HeaderMap) -> Result<(), ApiError> {
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .unwrap_or("");
    // Constant time in the token's length.
    let (a, b) = (given.as_bytes(), s.token.as_bytes());
    let same = a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0;
    if same {
        Ok(())
    } else {
        Err(ApiError(
            StatusCode::UNAUTHORIZED,
            "missing or wrong bearer token (see the campaign folder's token file)".into(),
        ))
    }
}

fn with_campaign_header(mut r: Response, done: bool) -> Response {
    r.headers_mut().insert(CAMPAIGN_HEADER, HeaderValue::from_static(if done { "done" } else { "pending" }));
    r
}

async fn health() -> Response {
    ok(&OkResponse { ok: true })
}

/// The longest worker name a lease takes: the coordinator keeps it with the lease,
/// so names of the body's size (32 MiB) on every task would fill its memory.
pub const MAX_WORKER_NAME_BYTES: usize = 256;
/// How much of a failure's reason is kept (with the failed task, in memory too):
/// the rest is cut, and said to be.
pub const MAX_REASON_BYTES: usize = 4096;

/// `reason` cut to [`MAX_REASON_BYTES`] (at a character's boundary), saying how much
/// was cut.
fn kept_reason(mut reason: String) -> String {
    if reason.len() > MAX_REASON_BYTES {
        let end = reason.floor_char_boundary(MAX_REASON_BYTES);
        let cut = reason.len() - end;
        reason.truncate(end);
        reason.push_str(&format!(" ... ({cut} more bytes not kept)"));
    }
    reason
}

async fn lease(State(s): State<Arc<Shared>>, headers: HeaderMap, body: Body) -> ApiResult {
    let req: LeaseRequest = parse(&s, &headers, body).await?;
    if req.worker.len() > MAX_WORKER_NAME_BYTES {
        return Err(ApiError::bad(format!(
            "worker: a name of {} bytes; at most {MAX_WORKER_NAME_BYTES} (a host name and pid, or a job id)",
            req.worker.len()
        )));
    }
    let lease_id = host::token::random_hex(16).map_err(ApiError::internal)?;
    let (leased, done) = match s.submit(Request::Lease { worker: req.worker, lease_id: lease_id.clone() }).await? {
        Answer::Lease { leased, campaign_done } => (leased, campaign_done),
        other => return Err(ApiError::unexpected(other)),
    };
    let Some((task_id, checkpoint)) = leased else {
        return Ok(with_campaign_header(StatusCode::NO_CONTENT.into_response(), done));
    };
    let task = s
        .task_spec(task_id)
        .ok_or_else(|| ApiError::internal(anyhow::anyhow!("task {task_id} was leased but is not in the campaign")))?;
    let resp = LeaseResponse {
        lease_id,
        task,
        checkpoint,
        lease_timeout_ms: s.lease_timeout_ms,
        heartbeat_ms: s.heartbeat_ms,
    };
    Ok(with_campaign_header(ok(&resp), done))
}

/// Parses a checkpoint for a task off the async threads when it is large.
async fn checked_checkpoint(task: TaskSpec, text: String) -> Result<(TaskCheckpoint, String), ApiError> {
    let small = text.len() < 256 * 1024;
    let work = move || {
        TaskCheckpoint::from_json_for(&text, &task).map(|c| (c, text)).map_err(|e| ApiError::bad(e.to_string()))
    };
    if small { work() } else { tokio::task::spawn_blocking(work).await.map_err(|e| ApiError::internal(e.into()))? }
}

/// The snapshot to store if `raw` is exactly `ours` (`TaskSnapshot::of` the
/// checkpoint's tracers), else a 400.
fn matching_snapshot(raw: &[u8], ours: &TaskSnapshot, task_id: u64) -> Result<String, ApiError> {
    let ours_json = serde_json::to_string(ours).map_err(|e| ApiError::internal(e.into()))?;
    // Workers send what `TaskSnapshot::of` serialises to, and equal bytes parse back
    // to exactly `ours` (float_roundtrip), so one comparison stands for the typed
    // parse of the snapshot. serde_json writes a non-finite float as `null`, which
    // the typed parse refuses: such a snapshot takes the slow path and is refused.
    if raw == ours_json.as_bytes() && !ours_json.contains("null") {
        return Ok(ours_json);
    }
    // Other formatting (spaces, key order, another float spelling) is allowed.
    let theirs: TaskSnapshot = serde_json::from_slice(raw).map_err(|e| ApiError::bad(format!("bad snapshot: {e}")))?;
    if theirs.task_id != task_id {
        return Err(ApiError::bad(format!(
            "the snapshot is for task {}, the report for task {task_id}",
            theirs.task_id
        )));
    }
    if theirs != *ours {
        return Err(ApiError::bad(
            "the snapshot does not match the checkpoint's tracers (build it with TaskSnapshot::of)",
        ));
    }
    // It parsed, so it is UTF-8.
    String::from_utf8(raw.to_vec()).map_err(|e| ApiError::bad(format!("bad snapshot: {e}")))
}

/// Every check of a report that needs no shared state: the body's shape, the
/// checkpoint (this task's, whole), the snapshot (exactly the checkpoint's), `done`.
async fn prepare_report(s: &Shared, body: &[u8]) -> Result<PreparedReport, ApiError> {
    let req = report_body::read(body).map_err(|e| ApiError::bad(format!("bad request body: {e}")))?;
    let task = s.task_spec(req.task_id).ok_or_else(|| ApiError::conflict(Refusal::WrongTask(req.task_id)))?;
    let (cp, checkpoint) = checked_checkpoint(task, req.checkpoint).await?;
    if req.done && !cp.all_finished() {
        return Err(ApiError::bad("done = true but some tracers have not finished"));
    }
    // The snapshot must be the checkpoint's own: what is merged is what resumes.
    let ours = TaskSnapshot::of(req.task_id, &cp.tracers).map_err(|e| ApiError::bad(format!("checkpoint: {e}")))?;
    let snapshot = matching_snapshot(req.snapshot, &ours, req.task_id)?;
    Ok(PreparedReport {
        lease_id: req.lease_id,
        task_id: req.task_id,
        seq: req.seq,
        done: req.done,
        simulated_time: ours.simulated_time,
        events: ours.events,
        d_estimate: long_time_d(&ours.ta),
        snapshot,
        checkpoint,
    })
}

async fn report(State(s): State<Arc<Shared>>, headers: HeaderMap, body: Body) -> ApiResult {
    authorise(&s, &headers)?;
    let body = read_body(&headers, body, BODY_STALL).await?;
    let prepared = prepare_report(&s, &body).await?;
    // Not held while the report waits for its batch.
    drop(body);
    match s.submit(Request::Report(prepared)).await? {
        Answer::Report { done } => {
            Ok(ok(&ReportResponse { accepted: true, lease_expires_ms: if done { 0 } else { s.lease_timeout_ms } }))
        }
        other => Err(ApiError::unexpected(other)),
    }
}

async fn heartbeat(State(s): State<Arc<Shared>>, headers: HeaderMap, body: Body) -> ApiResult {
    let req: HeartbeatRequest = parse(&s, &headers, body).await?;
    match s.submit(Request::Heartbeat { lease_id: req.lease_id }).await? {
        Answer::Ok => Ok(ok(&HeartbeatResponse { lease_expires_ms: s.lease_timeout_ms })),
        other => Err(ApiError::unexpected(other)),
    }
}

async fn release(State(s): State<Arc<Shared>>, headers: HeaderMap, body: Body) -> ApiResult {
    let req: ReleaseRequest = parse(&s, &headers, body).await?;
    let checkpoint = match req.checkpoint {
        Some(text) => {
            let task = s.task_spec(req.task_id).ok_or_else(|| ApiError::conflict(Refusal::WrongTask(req.task_id)))?;
            Some(checked_checkpoint(task, text).await?.1)
        }
        None => None,
    };
    let req = Request::Release { lease_id: req.lease_id, task_id: req.task_id, seq: req.seq, checkpoint };
    match s.submit(req).await? {
        Answer::Ok => Ok(ok(&OkResponse { ok: true })),
        other => Err(ApiError::unexpected(other)),
    }
}

async fn fail(State(s): State<Arc<Shared>>, headers: HeaderMap, body: Body) -> ApiResult {
    let req: FailRequest = parse(&s, &headers, body).await?;
    let reason = kept_reason(req.reason);
    match s.submit(Request::Fail { lease_id: req.lease_id, task_id: req.task_id, reason }).await? {
        Answer::Ok => Ok(ok(&OkResponse { ok: true })),
        other => Err(ApiError::unexpected(other)),
    }
}

async fn status(State(s): State<Arc<Shared>>, headers: HeaderMap) -> ApiResult {
    authorise(&s, &headers)?;
    let mut r = s.reader.lock().await;
    let mut doc = status_doc(&mut r).await.map_err(ApiError::internal)?;
    doc.provenance = Some(s.provenance.clone());
    Ok(ok(&doc))
}

/// `GET /v1/task-counts`: the tasks by state alone (the status document's `tasks`),
/// one `GROUP BY`, for `meander slurm autoscale`'s looks.
async fn task_counts(State(s): State<Arc<Shared>>, headers: HeaderMap) -> ApiResult {
    authorise(&s, &headers)?;
    let mut r = s.reader.lock().await;
    let counts = queue::task_counts(&mut r).await.map_err(ApiError::internal)?;
    Ok(ok(&counts))
}

/// `GET /v1/results`: the merged results, as `meander results --format json` prints
/// them, streamed point by point ([`stream_results`]) on a read-only connection of
/// its own, so that neither the whole document nor the other `GET` routes wait for
/// it. An error before the first byte is answered with its status; one later cuts
/// the body short (the client's parse fails).
async fn results(State(s): State<Arc<Shared>>, headers: HeaderMap) -> ApiResult {
    authorise(&s, &headers)?;
    let (conn, points) = queue::begin_results_read(&s.db_path).await.map_err(ApiError::internal)?;
    let (tx, body) = http_body_util::channel::Channel::<axum::body::Bytes, std::io::Error>::new(RESULTS_CHUNKS);
    tokio::spawn(stream_results(conn, points, s.provenance.clone(), tx));
    let mut r = Response::new(Body::new(body));
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    Ok(r)
}

/// About how many bytes of the results document go in one piece of the body.
const RESULTS_CHUNK_BYTES: usize = 1 << 16;
/// How many pieces wait for a slow client before the merge waits too: the memory
/// a results request holds is about this many chunks and one grid point.
const RESULTS_CHUNKS: usize = 4;

/// Writes the results document into `tx` a chunk at a time; stops when the client
/// has gone, and aborts the body on an error (logged).
async fn stream_results(
    mut conn: SqliteConnection,
    mut points: queue::PointReader,
    provenance: schemas::Provenance,
    mut tx: http_body_util::channel::Sender<axum::body::Bytes, std::io::Error>,
) {
    let written = async {
        let mut doc = schemas::ResultsJsonWriter::start(Vec::new(), &points.campaign)?;
        while let Some(p) = points.next_point(&mut conn).await? {
            doc.point(&p)?;
            if doc.get_mut().len() >= RESULTS_CHUNK_BYTES {
                let piece = std::mem::take(doc.get_mut());
                if tx.send_data(piece.into()).await.is_err() {
                    return Ok(false);
                }
            }
        }
        let rest = doc.finish(Some(&provenance))?;
        anyhow::Ok(tx.send_data(rest.into()).await.is_ok())
    }
    .await;
    match written {
        Ok(true) => {}
        Ok(false) => tracing::info!("a client went away while its results were being sent"),
        Err(e) => {
            tracing::error!("cannot send the results: {e:#}");
            tx.abort(std::io::Error::other(format!("{e:#}")));
        }
    }
    queue::end_results_read(conn).await;
}

/// `GET /v1/slurm-jobs`: the campaign's recorded SLURM jobs, oldest first.
async fn slurm_jobs(State(s): State<Arc<Shared>>, headers: HeaderMap) -> ApiResult {
    authorise(&s, &headers)?;
    let mut r = s.reader.lock().await;
    let jobs = queue::recorded_jobs(&mut r).await.map_err(ApiError::internal)?;
    Ok(ok(&jobs))
}

/// `POST /v1/slurm-jobs`: records a job `meander slurm` submitted, so that the
/// command never opens the database beside the coordinator.
async fn record_slurm_job(State(s): State<Arc<Shared>>, headers: HeaderMap, body: Body) -> ApiResult {
    let job: schemas::SlurmJobRecord = parse(&s, &headers, body).await?;
    if let Some(why) = job.invalid() {
        return Err(ApiError::bad(why));
    }
    match s.submit(Request::RecordSlurmJob(job)).await? {
        Answer::Ok => Ok(ok(&OkResponse { ok: true })),
        other => Err(ApiError::unexpected(other)),
    }
}

/// `POST /v1/stop`: the same stop as SIGUSR2 (`drain`) or SIGTERM, asked over the
/// API by `meander stop`, which may run on another host than the coordinator.
async fn stop(State(s): State<Arc<Shared>>, headers: HeaderMap, body: Body) -> ApiResult {
    let req: schemas::StopRequest = parse(&s, &headers, body).await?;
    // A stop already asked for (the channel full) is the same stop.
    let _ = s.stop.try_send(req.drain);
    Ok(ok(&OkResponse { ok: true }))
}

async fn not_found() -> ApiError {
    ApiError(StatusCode::NOT_FOUND, "no such route (see schemas::wire for the API)".into())
}

fn router(s: Arc<Shared>) -> Router {
    Router::new()
        .route("/health", get(health))
        .route("/v1/lease", post(lease))
        .route("/v1/report", post(report))
        .route("/v1/heartbeat", post(heartbeat))
        .route("/v1/release", post(release))
        .route("/v1/fail", post(fail))
        .route("/v1/status", get(status))
        .route("/v1/task-counts", get(task_counts))
        .route("/v1/results", get(results))
        .route("/v1/slurm-jobs", get(slurm_jobs).post(record_slurm_job))
        .route("/v1/stop", post(stop))
        .fallback(not_found)
        .with_state(s)
}

/// How long a connection may take to send a request's head, from when it opens and,
/// kept alive, from the end of each answer; then it is closed (a client that comes
/// back opens another). Without it a connection that never sends a whole head
/// (a client stopped or cut off mid-request, a node that died) held a file descriptor
/// for good, and enough of them left the coordinator unable to accept any.
pub const HEAD_WAIT: Duration = Duration::from_secs(30);

/// How long a stop waits for the requests being served to be answered. Those not
/// answered by then (a head or body that stalls: a client stopped or cut off) get no
/// answer, or a 503 once the writer has stopped, so none is acknowledged and its client
/// sends it again; the stop waited for them up to [`HEAD_WAIT`], or a minute for a
/// stalled body. Nothing is leased once a stop begins; a lease granted just before,
/// whose answer is still being written to a stalled client after this, is lost with
/// it: its task waits out the lease timeout, as when a worker dies just after leasing.
pub const STOP_WAIT: Duration = Duration::from_secs(5);

/// Serves `app` on `listener` (HTTP/1.1) until `stop` completes, then stops accepting,
/// closes idle connections and waits up to [`STOP_WAIT`] for every request being
/// served to be answered.
async fn serve_http(listener: tokio::net::TcpListener, app: Router, stop: impl Future<Output = ()>) {
    use hyper_util::rt::{TokioIo, TokioTimer};
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new()).header_read_timeout(HEAD_WAIT);
    let mut said_accept_error = false;
    tokio::pin!(stop);
    loop {
        let stream = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => {
                    said_accept_error = false;
                    stream
                }
                Err(e) => {
                    accept_failed(e, &mut said_accept_error).await;
                    continue;
                }
            },
            () = &mut stop => break,
        };
        let service = hyper_util::service::TowerToHyperService::new(app.clone());
        let connection = graceful.watch(http.serve_connection(TokioIo::new(stream), service));
        // Its error (a client gone, a head too slow or malformed) ends only it.
        tokio::spawn(async move {
            let _ = connection.await;
        });
    }
    drop(listener);
    if tokio::time::timeout(STOP_WAIT, graceful.shutdown()).await.is_err() {
        tracing::warn!(
            "stopping with requests still unanswered {STOP_WAIT:?} after the stop (stalled clients; they send them again)"
        );
    }
}

/// After a failed `accept`: nothing to do for a connection that broke off before it
/// was taken; otherwise (out of file descriptors, say) says so once and waits a
/// moment, as connections close, instead of spinning.
async fn accept_failed(e: std::io::Error, said: &mut bool) {
    use std::io::ErrorKind::{ConnectionAborted, ConnectionRefused, ConnectionReset};
    if matches!(e.kind(), ConnectionAborted | ConnectionRefused | ConnectionReset) {
        return;
    }
    if !*said {
        tracing::error!("cannot accept connections ({e}); retrying every 100 ms");
        *said = true;
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
}

/// Asks the writer once a second to re-queue expired leases (it logs them).
async fn expiry_tick(jobs: mpsc::Sender<Job>) {
    let mut every = tokio::time::interval(Duration::from_secs(1));
    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        every.tick().await;
        if jobs.send(Job::Do(Request::Expire, None)).await.is_err() {
            return;
        }
    }
}

/// SIGTERM and SIGINT, caught from the moment they are registered: before the
/// coordinator writes its pid and says where it listens, so that a stop sent as soon
/// as those are known (by a script, a test) is a clean stop, not the signal's
/// default action.
struct StopSignals {
    term: tokio::signal::unix::Signal,
    int: tokio::signal::unix::Signal,
}

impl StopSignals {
    fn register() -> Result<StopSignals> {
        use tokio::signal::unix::{SignalKind, signal};
        Ok(StopSignals {
            term: signal(SignalKind::terminate()).context("cannot handle SIGTERM")?,
            int: signal(SignalKind::interrupt()).context("cannot handle SIGINT")?,
        })
    }

    /// Until either arrives.
    async fn recv(&mut self) {
        tokio::select! {
            _ = self.term.recv() => {},
            _ = self.int.recv() => {},
        }
    }
}

/// What stops a serving coordinator: SIGTERM or SIGINT, SIGUSR2, `POST /v1/stop`.
struct Stops {
    signals: StopSignals,
    usr2: tokio::signal::unix::Signal,
    /// `POST /v1/stop`'s: drain first, or not.
    requests: mpsc::Receiver<bool>,
}

/// Until the coordinator is to stop, drained first when so asked ([`drain`]; a stop
/// at once meanwhile cuts the drain short), and then with nothing leased any more: a
/// lease granted to a request that is still arriving could be lost with it (cut
/// after STOP_WAIT), and would then cost its task a lease timeout and an attempt.
async fn until_stopped(mut stop: Stops, jobs: mpsc::Sender<Job>) {
    let stop_now = stop.signals.recv();
    tokio::pin!(stop_now);
    let why = tokio::select! {
        _ = &mut stop_now => None,
        _ = stop.usr2.recv() => Some("SIGUSR2"),
        asked = stop.requests.recv() => match asked {
            Some(true) => Some("meander stop"),
            _ => {
                tracing::info!("meander stop --now: stopping");
                None
            }
        },
        // Without its writer the coordinator can only answer 503: stop.
        _ = jobs.closed() => {
            tracing::error!("the writer stopped");
            None
        }
    };
    if let Some(why) = why {
        tokio::select! {
            _ = drain(&jobs, why) => {},
            _ = &mut stop_now => {},
            Some(false) = stop.requests.recv() => tracing::info!("meander stop --now: stopping"),
        }
    }
    let _ = jobs.send(Job::Do(Request::Drain, None)).await;
}

/// The longest a draining coordinator (SIGUSR2) waits for the leases it granted.
/// A stopping worker gives each of its last calls (report, release) at most 20 s.
pub const DRAIN_LIMIT: Duration = Duration::from_secs(30);

/// On SIGUSR2 (`meander run` makes it its coordinator's parent-death signal, while
/// its workers get SIGTERM at the same moment) or `meander stop`, said in the log as
/// `why`: leases nothing more, and serves reports and releases until every lease
/// this coordinator granted has ended (released, done, failed or expired) or
/// [`DRAIN_LIMIT`] has passed, so that the workers' last report and release reach it
/// (a lease they could not release would expire later and cost its task an attempt).
async fn drain(jobs: &mpsc::Sender<Job>, why: &str) {
    let started = tokio::time::Instant::now();
    let mut said = false;
    loop {
        let (reply, answer) = oneshot::channel();
        if jobs.send(Job::Do(Request::Drain, Some(reply))).await.is_err() {
            return;
        }
        let running = match answer.await {
            Ok(Ok(Answer::Draining { running })) => running,
            _ => return,
        };
        if running == 0 {
            if said {
                tracing::info!("every lease granted since the start has ended: stopping");
            } else {
                tracing::info!("{why}: no lease is running: stopping");
            }
            return;
        }
        if !said {
            tracing::info!(
                "{why}: leasing nothing more; waiting (at most {} s) for the {running} task(s) leased since the \
                 start to be reported and released",
                DRAIN_LIMIT.as_secs()
            );
            said = true;
        }
        if started.elapsed() >= DRAIN_LIMIT {
            tracing::warn!(
                "{running} lease(s) still running after {} s: stopping anyway (they expire later)",
                DRAIN_LIMIT.as_secs()
            );
            return;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// A line on stdout that never panics (the reader, e.g. `meander run`, may be gone).
fn say(line: std::fmt::Arguments) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
    let _ = out.flush();
}

fn previous_address(dir: &Path) -> Option<String> {
    let url = std::fs::read_to_string(dir.join(folder::URL_FILE)).ok()?;
    let addr = url.trim().strip_prefix("http://")?.trim_end_matches('/');
    // Only reuse an address this machine can bind (a loopback or numeric one).
    addr.parse::<SocketAddr>().ok().map(|a| a.to_string())
}

/// `--lease-timeout` unless told otherwise (also `meander run`'s).
pub const DEFAULT_LEASE_TIMEOUT: &str = "30s";

/// Checks `--lease-timeout` and `--heartbeat` (also for `meander run`, before it
/// creates anything); returns them in ms.
pub fn check_timeouts(lease_timeout: Duration, heartbeat: Option<Duration>) -> Result<(u64, u64)> {
    let ms = |d: Duration| u64::try_from(d.as_millis()).unwrap_or(u64::MAX);
    let lease_timeout_ms = ms(lease_timeout);
    let heartbeat_ms = heartbeat.map_or((lease_timeout_ms / 3).min(5000), ms);
    if lease_timeout_ms < 1000 {
        refuse!("--lease-timeout: at least 1s");
    }
    if heartbeat_ms == 0 {
        refuse!("--heartbeat: must be longer than 0");
    }
    if heartbeat_ms >= lease_timeout_ms {
        refuse!("--heartbeat: must be shorter than --lease-timeout ({lease_timeout:?})");
    }
    Ok((lease_timeout_ms, heartbeat_ms))
}

/// Listens on `bind`, else on the folder's last address if it is free, else on a
/// free loopback port; returns the listener and the URL workers reach it at.
async fn listen(bind: Option<&str>, dir: &Path) -> Result<(tokio::net::TcpListener, String)> {
    let listener = match bind.map(str::to_string).or_else(|| previous_address(dir)) {
        Some(addr) => match tokio::net::TcpListener::bind(&addr).await {
            Ok(l) => l,
            Err(e) if bind.is_none() => {
                tracing::warn!("the last address {addr} is taken ({e}); picking a free port");
                tokio::net::TcpListener::bind("127.0.0.1:0").await?
            }
            Err(e) => return Err(e).with_context(|| format!("cannot listen on {addr}")),
        },
        None => tokio::net::TcpListener::bind("127.0.0.1:0").await?,
    };
    let local = listener.local_addr()?;
    let url = if local.ip().is_unspecified() {
        format!("http://{}:{}", host::platform::hostname(), local.port())
    } else {
        format!("http://{local}")
    };
    Ok((listener, url))
}

/// Serves the campaign until it is stopped: by SIGTERM, SIGINT or `POST /v1/stop`
/// with `drain: false` at once; by SIGUSR2 or `POST /v1/stop` with `drain: true`
/// once the leases granted since the start have ended.
pub fn run(cfg: ServeConfig) -> Result<()> {
    host::platform::raise_open_files_limit();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(serve(cfg))
}

async fn serve(a: ServeConfig) -> Result<()> {
    let ServeConfig { dir, lease_timeout_ms, heartbeat_ms, .. } = a.clone();
    queue::require_campaign(&dir)?;
    let db_path = dir.join(queue::DB_FILE);
    // Registered first, so that `meander run`'s death during the start-up is a
    // drain (of nothing yet) and not the signal's default action.
    let usr2 = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::user_defined2())
        .context("cannot handle SIGUSR2")?;
    let _lock = folder::lock(&dir)?;
    let token = folder::read_token(&dir)?;
    let mut conn = queue::open_serving(&db_path, a.full_sync).await?;
    let spec = queue::load_spec(&mut conn).await?;
    let points = queue::load_points(&mut conn).await?;
    let mut core = queue::load_core(&mut conn, spec.run.max_attempts, lease_timeout_ms).await?;
    let now = queue::now_ms();
    core.grace(now);
    let tasks = (0..core.len() as u64)
        .map(|id| {
            let t = core.task(id).expect("in range");
            (t.point, t.seed_index)
        })
        .collect();
    let counts = core.counts();

    let (listener, url) = listen(a.bind.as_deref(), &dir).await?;
    let (jobs, queue) = mpsc::channel(4 * writer::MAX_BATCH);
    // A live worker's last heartbeat can be up to `heartbeat_ms` old when the
    // coordinator goes away, so an absence longer than the rest of the timeout could
    // expire its lease; the expiry tick makes gaps of ~1 s normal.
    let allowed_gap_ms = lease_timeout_ms.saturating_sub(heartbeat_ms).clamp(1_500, 5_000);
    let store = writer::SqliteStore::new(conn);
    let writer = writer::spawn(core, store, queue, allowed_gap_ms).context("cannot start the writer thread")?;
    let (stop_asked, stop_requests) = mpsc::channel::<bool>(1);
    let provenance = schemas::Provenance::of_campaign(&spec, a.build);
    let shared = Arc::new(Shared {
        jobs: jobs.clone(),
        reader: Mutex::new(queue::open_ro(&db_path).await?),
        db_path: db_path.clone(),
        token,
        spec,
        points,
        tasks,
        heartbeat_ms,
        lease_timeout_ms,
        stop: stop_asked,
        provenance,
    });
    // Not before: a Ctrl-C while the start-up waits (for the folder's lock, say)
    // should still end it at once.
    let stop_signals = StopSignals::register()?;
    folder::write_atomic(&dir.join(folder::PID_FILE), format!("{}\n", std::process::id()).as_bytes())?;
    folder::write_atomic(&dir.join(folder::URL_FILE), format!("{url}\n").as_bytes())?;
    say(format_args!(
        "meander serve: campaign {:?} at {url} ({} done, {} running, {} queued, {} failed)",
        shared.spec.name, counts.done, counts.running, counts.queued, counts.failed
    ));
    let tick = tokio::spawn(expiry_tick(jobs.clone()));
    let stop = Stops { signals: stop_signals, usr2, requests: stop_requests };
    serve_http(listener, router(shared), until_stopped(stop, jobs.clone())).await;
    tick.abort();
    let _ = tick.await;
    // Every handler has answered, or been given up on after STOP_WAIT (it can only
    // get a 503 from here on); the writer finishes what is queued and stops.
    let _ = jobs.send(Job::Stop).await;
    let stats = tokio::task::spawn_blocking(move || writer.join())
        .await?
        .map_err(|_| anyhow::anyhow!("the coordinator's writer panicked"))?
        .context("the coordinator's writer failed")?;
    let _ = std::fs::remove_file(dir.join(folder::PID_FILE));
    say(format_args!("meander serve: stopped; {stats}"));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report_body::tests::tracers;

    fn snapshot() -> TaskSnapshot {
        TaskSnapshot::of(0, &tracers(2, 20.0)).expect("snapshot")
    }

    fn refusal(r: Result<String, ApiError>) -> Option<(StatusCode, String)> {
        r.err().map(|e| (e.0, e.1))
    }

    #[tokio::test]
    async fn a_body_is_read_whole_and_refused_when_too_large_or_when_it_stops_arriving() {
        use axum::body::Bytes;
        use http_body_util::channel::Channel;
        use std::time::Instant;
        let stall = Duration::from_millis(300);
        let status = |r: Result<Vec<u8>, ApiError>| r.err().map(|e| (e.0, e.1));
        let none = HeaderMap::new();
        assert_eq!(read_body(&none, Body::from("abc"), stall).await.ok(), Some(b"abc".to_vec()));
        // Said to be too large: refused before any of it is read, so at once even
        // when none of it ever comes.
        let mut declared = HeaderMap::new();
        declared.insert(header::CONTENT_LENGTH, HeaderValue::from(MAX_BODY_BYTES as u64 + 1));
        let (_sender, never) = Channel::<Bytes>::new(1);
        let started = Instant::now();
        let r = status(read_body(&declared, Body::new(never), stall).await);
        assert!(matches!(&r, Some((StatusCode::PAYLOAD_TOO_LARGE, _))), "{r:?}");
        assert!(started.elapsed() < stall, "{:?}", started.elapsed());
        // Larger than said (or than allowed, unsaid): refused once it is.
        let big = vec![b' '; MAX_BODY_BYTES + 1];
        let r = status(read_body(&none, Body::from(big), stall).await);
        assert!(matches!(&r, Some((StatusCode::PAYLOAD_TOO_LARGE, _))), "{r:?}");
        // A body that stops arriving: 408 one stall after its last byte.
        let (mut sender, stalled) = Channel::<Bytes>::new(4);
        sender.send_data(Bytes::from_static(b"{\"worker\":")).await.unwrap();
        let started = Instant::now();
        let r = status(read_body(&none, Body::new(stalled), stall).await);
        assert!(matches!(&r, Some((StatusCode::REQUEST_TIMEOUT, m)) if m.contains("stopped arriving")), "{r:?}");
        assert!(started.elapsed() >= stall && started.elapsed() < 3 * stall, "{:?}", started.elapsed());
        // One that keeps arriving is read whole, however long it takes in all.
        let (mut sender, slow) = Channel::<Bytes>::new(1);
        let send = tokio::spawn(async move {
            for part in [&b"a"[..], b"b", b"c", b"d", b"e"] {
                tokio::time::sleep(stall / 2).await;
                sender.send_data(Bytes::from_static(part)).await.unwrap();
            }
        });
        assert_eq!(read_body(&none, Body::new(slow), stall).await.ok(), Some(b"abcde".to_vec()));
        send.await.unwrap();
    }

    #[test]
    fn a_long_reason_is_cut_at_a_character_and_says_so() {
        assert_eq!(kept_reason("boom".into()), "boom");
        let long = format!("{}\u{e9}{}", "x".repeat(MAX_REASON_BYTES - 1), "y".repeat(100));
        let kept = kept_reason(long);
        assert!(kept.starts_with(&"x".repeat(MAX_REASON_BYTES - 1)), "{kept}");
        assert!(kept.ends_with(" ... (102 more bytes not kept)"), "{kept}");
    }

    #[test]
    fn a_snapshot_is_checked_by_its_bytes_or_else_by_its_value() {
        let ours = snapshot();
        let plain = serde_json::to_string(&ours).unwrap();
        assert_eq!(matching_snapshot(plain.as_bytes(), &ours, 0).ok(), Some(plain.clone()));
        // Equal but formatted otherwise: accepted, and stored as sent.
        let pretty = serde_json::to_string_pretty(&ours).unwrap();
        assert_eq!(matching_snapshot(pretty.as_bytes(), &ours, 0).ok(), Some(pretty));
        let mut forged = ours.clone();
        forged.events += 1;
        let r = refusal(matching_snapshot(serde_json::to_string(&forged).unwrap().as_bytes(), &ours, 0));
        assert!(matches!(&r, Some((StatusCode::BAD_REQUEST, m)) if m.contains("does not match")), "{r:?}");
        let mut other = ours.clone();
        other.task_id = 3;
        let r = refusal(matching_snapshot(serde_json::to_string(&other).unwrap().as_bytes(), &ours, 0));
        assert!(matches!(&r, Some((StatusCode::BAD_REQUEST, m)) if m.contains("is for task 3")), "{r:?}");
        let r = refusal(matching_snapshot(&plain.as_bytes()[..plain.len() - 1], &ours, 0));
        assert!(matches!(&r, Some((StatusCode::BAD_REQUEST, m)) if m.contains("bad snapshot")), "{r:?}");
        // A sum that overflowed is written as null: refused even byte for byte, as
        // the typed parse (and every later reader) refuses it.
        let mut overflowed = ours.clone();
        overflowed.counters.wall_time = f64::INFINITY;
        let text = serde_json::to_string(&overflowed).unwrap();
        assert!(text.contains("null"));
        let r = refusal(matching_snapshot(text.as_bytes(), &overflowed, 0));
        assert!(matches!(&r, Some((StatusCode::BAD_REQUEST, m)) if m.contains("bad snapshot")), "{r:?}");
    }
}
