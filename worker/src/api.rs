//! The coordinator's HTTP API behind a small trait, so the run loop can be tested
//! against a fake, and its ureq implementation.

use crate::protocol::{
    CAMPAIGN_HEADER, FailRequest, HeartbeatRequest, LeaseRequest, LeaseResponse, ReleaseRequest, ReportRequest,
    ReportResponse,
};
use std::path::PathBuf;
use std::time::Duration;

/// What went wrong with a call.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ApiError {
    /// The coordinator could not be reached or answered 5xx: retry later.
    #[error("{0}")]
    Transient(String),
    /// 401/403: the token is wrong. Retrying will not help.
    #[error("the coordinator refused the token ({0}): check --token-file")]
    Unauthorized(String),
    /// Another 4xx: the request was refused.
    #[error("the coordinator refused the request: HTTP {status}: {body}")]
    Refused { status: u16, body: String },
}

/// The answer to a lease request.
#[derive(Debug, Clone)]
pub enum LeaseOutcome {
    Leased(Box<LeaseResponse>),
    /// Nothing leasable now; `pending` when tasks still run elsewhere and may come back.
    Nothing {
        pending: bool,
    },
}

/// The answer to a report or heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ack {
    Accepted,
    /// 409: the lease is no longer ours; drop the task.
    Stale,
}

/// The coordinator, as the worker uses it.
pub trait Api: Send + Sync {
    fn lease(&self, req: &LeaseRequest) -> Result<LeaseOutcome, ApiError>;
    fn report(&self, req: &ReportRequest) -> Result<Ack, ApiError>;
    fn heartbeat(&self, req: &HeartbeatRequest) -> Result<Ack, ApiError>;
    fn release(&self, req: &ReleaseRequest) -> Result<Ack, ApiError>;
    fn fail(&self, req: &FailRequest) -> Result<Ack, ApiError>;
}

/// Where the coordinator's URL comes from.
#[derive(Debug, Clone)]
pub enum Server {
    Url(String),
    /// Re-read at every call (the coordinator rewrites it when it restarts on a new port).
    File(PathBuf),
}

impl Server {
    pub fn base_url(&self) -> Result<String, ApiError> {
        let raw = match self {
            Server::Url(u) => u.clone(),
            Server::File(p) => std::fs::read_to_string(p)
                .map_err(|e| ApiError::Transient(format!("cannot read the server URL from {}: {e}", p.display())))?,
        };
        let url = raw.trim().trim_end_matches('/').to_string();
        if url.is_empty() {
            return Err(ApiError::Transient("the server URL file is empty".into()));
        }
        if url.contains("://") { Ok(url) } else { Ok(format!("http://{url}")) }
    }
}

/// The real coordinator over HTTP (ureq, blocking: it suits the rayon worker).
pub struct HttpApi {
    agent: ureq::Agent,
    server: Server,
    auth: String,
}

impl HttpApi {
    pub fn new(server: Server, token: &str) -> HttpApi {
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(60)))
            .timeout_connect(Some(Duration::from_secs(10)))
            .build()
            .into();
        HttpApi { agent, server, auth: format!("Bearer {}", token.trim()) }
    }

    fn post<B: serde::Serialize>(&self, path: &str, body: &B) -> Result<ureq::http::Response<ureq::Body>, ApiError> {
        let url = format!("{}{path}", self.server.base_url()?);
        self.agent
            .post(&url)
            .header("Authorization", &self.auth)
            .send_json(body)
            .map_err(|e| ApiError::Transient(format!("POST {url}: {e}")))
    }

    fn classify(mut resp: ureq::http::Response<ureq::Body>) -> Result<Response, ApiError> {
        let status = resp.status().as_u16();
        match status {
            200..=299 => Ok(Response(resp)),
            409 => Err(ApiError::Refused { status, body: String::new() }),
            401 | 403 => Err(ApiError::Unauthorized(body_text(&mut resp))),
            400..=499 => Err(ApiError::Refused { status, body: body_text(&mut resp) }),
            _ => Err(ApiError::Transient(format!("HTTP {status}: {}", body_text(&mut resp)))),
        }
    }

    fn ack(&self, path: &str, body: &impl serde::Serialize) -> Result<Ack, ApiError> {
        match Self::classify(self.post(path, body)?) {
            Ok(_) => Ok(Ack::Accepted),
            Err(ApiError::Refused { status: 409, .. }) => Ok(Ack::Stale),
            Err(e) => Err(e),
        }
    }
}

struct Response(ureq::http::Response<ureq::Body>);

fn body_text(resp: &mut ureq::http::Response<ureq::Body>) -> String {
    let text = resp.body_mut().with_config().limit(4096).read_to_string().unwrap_or_default();
    text.trim().chars().take(500).collect()
}

impl Api for HttpApi {
    fn lease(&self, req: &LeaseRequest) -> Result<LeaseOutcome, ApiError> {
        let Response(mut resp) = Self::classify(self.post("/v1/lease", req)?)?;
        if resp.status().as_u16() == 204 {
            let pending = resp
                .headers()
                .get(CAMPAIGN_HEADER)
                .and_then(|v| v.to_str().ok())
                .is_none_or(|v| !v.trim().eq_ignore_ascii_case("done"));
            return Ok(LeaseOutcome::Nothing { pending });
        }
        let lease: LeaseResponse = resp
            .body_mut()
            .with_config()
            .limit(1 << 30)
            .read_json()
            .map_err(|e| ApiError::Transient(format!("unreadable lease answer: {e}")))?;
        Ok(LeaseOutcome::Leased(Box::new(lease)))
    }

    fn report(&self, req: &ReportRequest) -> Result<Ack, ApiError> {
        let Response(mut resp) = match Self::classify(self.post("/v1/report", req)?) {
            Ok(r) => r,
            Err(ApiError::Refused { status: 409, .. }) => return Ok(Ack::Stale),
            Err(e) => return Err(e),
        };
        // An answer that does not say accepted is treated as stale.
        match resp.body_mut().read_json::<ReportResponse>() {
            Ok(r) if !r.accepted => Ok(Ack::Stale),
            _ => Ok(Ack::Accepted),
        }
    }

    fn heartbeat(&self, req: &HeartbeatRequest) -> Result<Ack, ApiError> {
        self.ack("/v1/heartbeat", req)
    }

    fn release(&self, req: &ReleaseRequest) -> Result<Ack, ApiError> {
        self.ack("/v1/release", req)
    }

    fn fail(&self, req: &FailRequest) -> Result<Ack, ApiError> {
        self.ack("/v1/fail", req)
    }
}
