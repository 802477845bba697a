//! A real coordinator (`meander serve`) for the tests: started to be talked to over
//! HTTP ([`Server`], with the lease reports a worker would send), or started with its
//! log in a file for real workers to find through its URL file ([`serve_logged`]).
//! The HTTP client is a tiny blocking HTTP/1.1 one, so that malformed requests can be
//! sent as well.

use crate::process::{Guard, Stop, bin};
use schemas::{LeaseResponse, ReportRequest, TaskCheckpoint, TaskSnapshot, TaskSpec};
use sim_core::{NoObserver, RunLimit};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::Duration;

/// How long [`serve_logged`] waits for the coordinator to write its URL file.
const URL_WAIT: Duration = Duration::from_secs(30);

/// `meander serve --dir DIR ARGS` with its stderr in `log`, returned once it has
/// written its URL file (removed first, so that the URL there is its own). Its
/// workers find it through that file.
pub fn serve_logged(dir: &Path, args: &[&str], log: &Path) -> Child {
    let url = dir.join("coordinator.url");
    let _ = std::fs::remove_file(&url);
    let mut child = Command::new(bin("meander"))
        .arg("serve")
        .arg("--dir")
        .arg(dir)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap_or_else(|e| panic!("cannot create {}: {e}", log.display())))
        .spawn()
        .expect("spawn meander serve");
    let written = || std::fs::read_to_string(&url).is_ok_and(|u| !u.trim().is_empty());
    if !crate::process::wait_until(URL_WAIT, Duration::from_millis(50), written) {
        let _ = child.kill();
        let _ = child.wait();
        let said = std::fs::read_to_string(log).unwrap_or_default();
        panic!("the coordinator did not write {} within {URL_WAIT:?}:\n{said}", url.display());
    }
    child
}

/// A running coordinator, spoken to over HTTP with its token; SIGKILLed when dropped
/// unless stopped.
pub struct Server {
    pub child: Guard,
    pub url: String,
    pub addr: String,
    pub token: String,
    /// The rest of its stdout (read by [`Server::stop`]).
    out: BufReader<ChildStdout>,
}

impl Server {
    pub fn start(camp: &Path, extra: &[&str]) -> Server {
        Self::start_with_open_files(camp, extra, None)
    }

    /// As [`Server::start`], with RLIMIT_NOFILE's (soft, hard) limits of open files
    /// if given (a login node's soft limit is often 1024).
    pub fn start_with_open_files(camp: &Path, extra: &[&str], open_files: Option<(u64, u64)>) -> Server {
        let mut args = vec!["serve", "--dir", camp.to_str().unwrap()];
        args.extend_from_slice(extra);
        let mut command = Command::new(bin("meander"));
        command.args(&args).stdout(Stdio::piped()).stderr(Stdio::inherit());
        if let Some((soft, hard)) = open_files {
            use std::os::unix::process::CommandExt;
            // SAFETY: only setrlimit, async-signal-safe, between fork and exec.
            unsafe {
                command.pre_exec(move || {
                    let limit = libc::rlimit { rlim_cur: soft, rlim_max: hard };
                    if libc::setrlimit(libc::RLIMIT_NOFILE, &limit) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    Ok(())
                });
            }
        }
        let mut child = Guard::new(command.spawn().expect("spawn meander serve"), Stop::Kill);
        let mut line = String::new();
        let mut out = BufReader::new(child.stdout.take().unwrap());
        out.read_line(&mut line).unwrap();
        let url = line
            .split_whitespace()
            .find(|w| w.starts_with("http://"))
            .unwrap_or_else(|| panic!("no URL in {line:?}"))
            .to_string();
        let written = std::fs::read_to_string(camp.join("coordinator.url")).unwrap();
        assert_eq!(written.trim(), url);
        let token = std::fs::read_to_string(camp.join("token")).unwrap().trim().to_string();
        let addr = url.trim_start_matches("http://").to_string();
        Server { child, url, addr, token, out }
    }

    /// SIGTERM, and what it printed until it stopped (it must stop cleanly).
    pub fn stop(mut self) -> String {
        crate::process::signal(self.child.id(), libc::SIGTERM);
        let status = self.child.wait().unwrap();
        assert!(status.success(), "{status:?}");
        let mut rest = String::new();
        self.out.read_to_string(&mut rest).unwrap();
        rest
    }

    pub fn kill9(&mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }

    pub fn post(&self, path: &str, body: &[u8]) -> Resp {
        http(&self.addr, "POST", path, Some(&self.token), body)
    }

    pub fn get(&self, path: &str) -> Resp {
        http(&self.addr, "GET", path, Some(&self.token), b"")
    }

    pub fn post_json<T: serde::Serialize>(&self, path: &str, body: &T) -> Resp {
        self.post(path, serde_json::to_string(body).unwrap().as_bytes())
    }

    pub fn lease(&self) -> LeaseResponse {
        let r = self.post("/v1/lease", br#"{"worker":"test","threads":1}"#);
        assert_eq!(r.status, 200, "{}", r.body);
        serde_json::from_str(&r.body).unwrap()
    }
}

pub struct Resp {
    pub status: u16,
    pub head: String,
    pub body: String,
}

impl Resp {
    pub fn header(&self, name: &str) -> Option<String> {
        self.head.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.trim().eq_ignore_ascii_case(name).then(|| v.trim().to_string())
        })
    }
}

/// One request on a fresh connection.
pub fn http(addr: &str, method: &str, path: &str, token: Option<&str>, body: &[u8]) -> Resp {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n",
        body.len()
    );
    if let Some(t) = token {
        req.push_str(&format!("Authorization: Bearer {t}\r\n"));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    // The server may answer (413) and close before reading a large body.
    let _ = s.write_all(body);
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    Resp { status, head: head.to_string(), body: body.to_string() }
}

/// The task's tracers run to `until`: its checkpoint and snapshot.
pub fn progress(task: &TaskSpec, until: f64) -> (String, TaskSnapshot) {
    let tracers: Vec<_> = (0..task.tracers)
        .map(|j| {
            let (mut t, mut c) = task.new_tracer(j).unwrap();
            t.run(&mut c, RunLimit { until: Some(until), max_events: None }, &mut NoObserver);
            t
        })
        .collect();
    (
        TaskCheckpoint::new(task.task_id, tracers.clone()).to_json(),
        TaskSnapshot::of(task.task_id, &tracers).expect("snapshot"),
    )
}

/// The report of `lease` at `seq` with its task's tracers run to `until`, `done` or not.
pub fn report(lease: &LeaseResponse, seq: u64, until: f64, done: bool) -> ReportRequest {
    let (checkpoint, snapshot) = progress(&lease.task, until);
    ReportRequest { lease_id: lease.lease_id.clone(), task_id: lease.task.task_id, seq, snapshot, checkpoint, done }
}
