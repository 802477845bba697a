//! The coordinator's HTTP API behind a small trait, so the run loop can be tested
//! against a fake, and its ureq implementation. It sends and classifies calls; it
//! does not retry them (that is [`crate::retry`]'s) or decide what they mean for a task.

use crate::protocol::{
    CAMPAIGN_HEADER, FailRequest, HeartbeatRequest, LeaseRequest, LeaseResponse, MAX_BODY_BYTES, ReleaseRequest,
    ReportRequest, ReportResponse,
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
///
/// `wait` bounds how long one call waits on a coordinator that does not answer: to
/// connect, for its answer once the request is sent, and for each read or write of a
/// body to make progress (so a large report on a slow link is not cut short while it
/// moves). [`crate::retry::retry`] passes the time left before `--unreachable-timeout`.
pub trait Api: Send + Sync {
    fn lease(&self, req: &LeaseRequest, wait: Duration) -> Result<LeaseOutcome, ApiError>;
    fn report(&self, req: &ReportRequest, wait: Duration) -> Result<Ack, ApiError>;
    fn heartbeat(&self, req: &HeartbeatRequest, wait: Duration) -> Result<Ack, ApiError>;
    fn release(&self, req: &ReleaseRequest, wait: Duration) -> Result<Ack, ApiError>;
    fn fail(&self, req: &FailRequest, wait: Duration) -> Result<Ack, ApiError>;
}

/// Where the coordinator's URL comes from.
#[derive(Debug, Clone)]
pub enum Server {
    Url(String),
    /// Re-read at every call (the coordinator rewrites it when it restarts on a new port).
    File(PathBuf),
}

/// What a coordinator URL must look like, for the messages that refuse one.
const URL_EXPECTED: &str = "expected e.g. http://host:port";

/// Checks and normalises a coordinator URL: `http://host[:port][/prefix]`, or a bare
/// `host:port` (http:// is then assumed). Anything else can never work (another
/// scheme, https, which this build cannot speak, no host, port 0, a malformed
/// authority, a user name or password, which the coordinator never checks: it
/// checks the token); the error says what is wrong, for a message that names `raw`.
pub fn parse_server_url(raw: &str) -> Result<String, String> {
    let url = raw.trim();
    if url.is_empty() {
        return Err(format!("empty ({URL_EXPECTED})"));
    }
    let bare = !url.contains("://");
    let full = match url.split_once("://") {
        Some((scheme, rest)) if scheme.eq_ignore_ascii_case("http") => {
            format!("{scheme}://{}", rest.trim_end_matches('/'))
        }
        Some((scheme, _)) if scheme.eq_ignore_ascii_case("https") => {
            return Err(format!("https is not supported: the worker speaks plain HTTP ({URL_EXPECTED})"));
        }
        Some(_) => return Err(format!("not an http:// URL ({URL_EXPECTED})")),
        None => format!("http://{}", url.trim_end_matches('/')),
    };
    let uri: ureq::http::Uri = full.parse().map_err(|e| format!("not a valid URL: {e} ({URL_EXPECTED})"))?;
    let authority = uri.authority().map(|a| a.as_str()).unwrap_or_default();
    let host = uri.host().unwrap_or_default();
    if host.is_empty() || host == "[]" {
        return Err(format!("no host in the URL ({URL_EXPECTED})"));
    }
    if authority.contains('@') {
        return Err(format!(
            "a user name or password in the URL is never checked: the coordinator checks the \
             campaign's token (--token-file); leave them out ({URL_EXPECTED})"
        ));
    }
    // The port: after the authority's last colon, unless that one is in an IPv6
    // address.
    let port = authority.rsplit_once(':').map(|(_, p)| p).filter(|p| !p.contains(']'));
    if let Some(p) = port
        && !matches!(p.parse::<u16>(), Ok(1..))
    {
        return Err(format!("port {p:?} is not a number from 1 to 65535 ({URL_EXPECTED})"));
    }
    if bare && port.is_none() {
        // `notaurl` would become http://notaurl/: almost surely not what was meant.
        return Err(format!("not an http:// URL, nor host:port ({URL_EXPECTED})"));
    }
    if uri.query().is_some() || url.contains('#') {
        return Err(format!("a query or fragment cannot prefix the API's paths ({URL_EXPECTED})"));
    }
    Ok(full)
}

/// A file's text for a message: trimmed, quoted, at most 100 characters.
fn quoted(raw: &str) -> String {
    let t = raw.trim();
    let short: String = t.chars().take(100).collect();
    if short.len() < t.len() { format!("{short:?}...") } else { format!("{short:?}") }
}

impl Server {
    /// The base URL for a call. A file that is missing or empty is transient (the
    /// coordinator rewrites it when it restarts); so is one whose URL is malformed, as
    /// it is re-read on every call and may be fixed in time (but see [`Server::check`]).
    pub fn base_url(&self) -> Result<String, ApiError> {
        match self {
            Server::Url(u) => parse_server_url(u).map_err(|e| ApiError::Transient(format!("--server {u}: {e}"))),
            Server::File(p) => {
                let raw = std::fs::read_to_string(p).map_err(|e| {
                    ApiError::Transient(format!("cannot read the server URL from {}: {e}", p.display()))
                })?;
                if raw.trim().is_empty() {
                    return Err(ApiError::Transient(format!("the server URL file {} is empty", p.display())));
                }
                parse_server_url(&raw).map_err(|e| {
                    ApiError::Transient(format!("--server-file {} holds {}: {e}", p.display(), quoted(&raw)))
                })
            }
        }
    }

    /// At start: refuses a URL that can never work, given with `--server` or present
    /// in the `--server-file`. A missing or empty file is fine: the coordinator may be
    /// restarting, and the calls wait for it.
    pub fn check(&self) -> Result<(), String> {
        if let Server::File(p) = self
            && std::fs::read_to_string(p).map_or(true, |raw| raw.trim().is_empty())
        {
            return Ok(());
        }
        self.base_url().map(drop).map_err(|e| e.to_string())
    }
}

/// The real coordinator over HTTP (ureq, blocking: it suits the rayon worker).
pub struct HttpApi {
    agent: ureq::Agent,
    server: Server,
    auth: String,
}

/// The longest one call waits on a coordinator that does not answer (and that a read
/// or write of a body may go without progress); [`Api`]'s `wait` can shorten it.
pub const MAX_WAIT: Duration = Duration::from_secs(60);
/// The longest one call waits for its TCP connection.
pub const MAX_CONNECT_WAIT: Duration = Duration::from_secs(10);

impl HttpApi {
    pub fn new(server: Server, token: &str) -> HttpApi {
        // No total limit on a call: the per-call limits in `post` bound each wait on
        // the coordinator, and a body that keeps moving may take as long as it needs.
        let agent: ureq::Agent = ureq::Agent::config_builder().http_status_as_error(false).build().into();
        HttpApi { agent, server, auth: format!("Bearer {}", token.trim()) }
    }

    fn post<B: serde::Serialize>(
        &self,
        path: &str,
        body: &B,
        wait: Duration,
    ) -> Result<ureq::http::Response<ureq::Body>, ApiError> {
        // A body the coordinator cannot take is not sent: it would read none of it
        // and answer 413 while this is still writing, and the write would fail as a
        // broken pipe, indistinguishable from an unreachable coordinator.
        let body = serde_json::to_vec(body)
            .map_err(|e| ApiError::Refused { status: 400, body: format!("cannot write the request: {e}") })?;
        if body.len() > MAX_BODY_BYTES {
            return Err(ApiError::Refused {
                status: 413,
                body: format!(
                    "not sent: its body of {} bytes is larger than the coordinator takes ({MAX_BODY_BYTES} bytes); a \
                     task whose checkpoint is that large cannot be run: give the campaign fewer tracers_per_task \
                     (or fewer lags_per_decade)",
                    body.len()
                ),
            });
        }
        let url = format!("{}{path}", self.server.base_url()?);
        // A zero timeout would fail at once, before any I/O.
        let wait = Some(wait.clamp(Duration::from_millis(100), MAX_WAIT));
        self.agent
            .post(&url)
            .config()
            .timeout_resolve(wait)
            .timeout_connect(wait.min(Some(MAX_CONNECT_WAIT)))
            .timeout_send_request(wait)
            .timeout_recv_response(wait)
            .timeout_per_write(wait)
            .timeout_per_read(wait)
            .build()
            .header("Authorization", &self.auth)
            .header("Content-Type", "application/json")
            .send(&body[..])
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

    fn ack(&self, path: &str, body: &impl serde::Serialize, wait: Duration) -> Result<Ack, ApiError> {
        match Self::classify(self.post(path, body, wait)?) {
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
    fn lease(&self, req: &LeaseRequest, wait: Duration) -> Result<LeaseOutcome, ApiError> {
        let Response(mut resp) = Self::classify(self.post("/v1/lease", req, wait)?)?;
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

    fn report(&self, req: &ReportRequest, wait: Duration) -> Result<Ack, ApiError> {
        let Response(mut resp) = match Self::classify(self.post("/v1/report", req, wait)?) {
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

    fn heartbeat(&self, req: &HeartbeatRequest, wait: Duration) -> Result<Ack, ApiError> {
        self.ack("/v1/heartbeat", req, wait)
    }

    fn release(&self, req: &ReleaseRequest, wait: Duration) -> Result<Ack, ApiError> {
        self.ack("/v1/release", req, wait)
    }

    fn fail(&self, req: &FailRequest, wait: Duration) -> Result<Ack, ApiError> {
        self.ack("/v1/fail", req, wait)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_urls() {
        for (raw, want) in [
            ("http://127.0.0.1:8787", "http://127.0.0.1:8787"),
            (" http://10.0.0.5:8787/\n", "http://10.0.0.5:8787"),
            ("HTTP://node7:8787", "HTTP://node7:8787"),
            ("http://node7", "http://node7"),
            ("http://[::1]:8787", "http://[::1]:8787"),
            ("http://[::1]", "http://[::1]"),
            ("http://node7:8787/meander/", "http://node7:8787/meander"),
            ("10.0.0.5:8787", "http://10.0.0.5:8787"),
            ("localhost:65535", "http://localhost:65535"),
        ] {
            assert_eq!(parse_server_url(raw).as_deref(), Ok(want), "{raw:?}");
        }
        for (raw, why) in [
            ("ftp://127.0.0.1:1", "not an http:// URL"),
            ("https://127.0.0.1:1", "https is not supported"),
            ("http://[::1", "not a valid URL"),
            ("http://a b:1", "not a valid URL"),
            ("http://h:1:2", "not a valid URL"),
            ("notaurl", "nor host:port"),
            ("http://", "not a valid URL"),
            ("http://:8787", "no host"),
            ("http://h:0", "port \"0\""),
            ("http://h:65536", "port \"65536\""),
            ("http://h:x", "port \"x\""),
            ("h:", "port \"\""),
            ("http://h:1/?a=1", "query or fragment"),
            ("http://h:1/#a", "query or fragment"),
            ("", "empty"),
            ("http://user@127.0.0.1:8787", "user name or password"),
            ("http://user:pw@h:1", "user name or password"),
        ] {
            let e = parse_server_url(raw).expect_err(raw);
            assert!(e.contains(why) && e.ends_with("(expected e.g. http://host:port)"), "{raw:?}: {e}");
        }
    }

    #[test]
    fn a_server_file_missing_or_empty_is_waited_for_and_malformed_is_refused_at_start() {
        let dir = std::env::temp_dir().join(format!("meander-worker-api-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("coordinator.url");
        let file = Server::File(path.clone());
        let _ = std::fs::remove_file(&path);
        assert!(file.check().is_ok());
        assert!(matches!(file.base_url(), Err(ApiError::Transient(m)) if m.contains("cannot read")));
        std::fs::write(&path, "\n").unwrap();
        assert!(file.check().is_ok());
        assert!(matches!(file.base_url(), Err(ApiError::Transient(m)) if m.contains("is empty")));
        std::fs::write(&path, "ftp://127.0.0.1:1\n").unwrap();
        let e = file.check().unwrap_err();
        assert!(e.contains("holds \"ftp://127.0.0.1:1\": not an http:// URL"), "{e}");
        // Re-read on every call, so malformed content found later is retried (it may be
        // fixed), with the same message.
        assert!(matches!(file.base_url(), Err(ApiError::Transient(m)) if m.contains("not an http:// URL")));
        std::fs::write(&path, "x".repeat(1000)).unwrap();
        assert!(file.check().unwrap_err().len() < 300);
        std::fs::write(&path, "http://127.0.0.1:8787\n").unwrap();
        assert!(file.check().is_ok());
        assert_eq!(file.base_url(), Ok("http://127.0.0.1:8787".into()));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
