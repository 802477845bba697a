//! `HttpApi` against small local servers: a call's `wait` bounds how long it waits on
//! a coordinator that does not answer, but not a large body that keeps moving.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};
use worker::api::{Ack, Api, ApiError, HttpApi, Server};
use worker::protocol::{LeaseRequest, ReleaseRequest};

/// Reads one request's head; returns it and the body bytes read with it.
fn read_head(conn: &mut TcpStream) -> (String, Vec<u8>) {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let n = conn.read(&mut chunk).unwrap();
        assert!(n > 0, "connection closed in the request head");
        buf.extend_from_slice(&chunk[..n]);
        if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let head = String::from_utf8_lossy(&buf[..i]).into_owned();
            return (head, buf[i + 4..].to_vec());
        }
    }
}

/// A release carrying a 28 MiB checkpoint to a server that reads its first 12 MiB
/// slowly (about 6 MB/s, so the upload takes 2 s or more, well over the 1 s `wait`),
/// then the rest at once, and answers: the call succeeds, as every write progresses.
#[test]
fn a_large_body_that_keeps_moving_is_not_cut_short_by_the_wait() {
    const BODY: usize = 28 << 20;
    const SLOW: usize = 12 << 20;
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let server = std::thread::spawn(move || {
        let (mut conn, _) = listener.accept().unwrap();
        let (head, mut body) = read_head(&mut conn);
        let len: usize = head
            .lines()
            .find_map(|l| l.split_once(':').filter(|(k, _)| k.trim().eq_ignore_ascii_case("content-length")))
            .map(|(_, v)| v.trim().parse().unwrap())
            .expect("a Content-Length");
        let mut chunk = vec![0u8; 64 << 10];
        while body.len() < len {
            if body.len() < SLOW {
                std::thread::sleep(Duration::from_millis(10));
            }
            let want = chunk.len().min(len - body.len());
            let n = conn.read(&mut chunk[..want]).unwrap();
            assert!(n > 0, "connection closed after {} of {len} body bytes", body.len());
            body.extend_from_slice(&chunk[..n]);
        }
        let answer = b"{\"ok\":true}";
        write!(conn, "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n", answer.len())
            .unwrap();
        conn.write_all(answer).unwrap();
        len
    });
    let api = HttpApi::new(Server::Url(url), "test-token");
    let req = ReleaseRequest { lease_id: "l".into(), task_id: 1, checkpoint: Some("x".repeat(BODY)), seq: 2 };
    let started = Instant::now();
    let r = api.release(&req, Duration::from_secs(1));
    let elapsed = started.elapsed();
    assert_eq!(r, Ok(Ack::Accepted), "after {elapsed:?}");
    assert!(server.join().unwrap() > BODY);
    // The upload did outlast the wait, or the test shows nothing.
    assert!(elapsed > Duration::from_millis(1500), "the upload took only {elapsed:?}");
}

/// A server that accepts the connection but never answers: the call gives up after
/// about its `wait`.
#[test]
fn a_call_to_a_silent_server_gives_up_after_its_wait() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let api = HttpApi::new(Server::Url(format!("http://{}", listener.local_addr().unwrap())), "test-token");
    let started = Instant::now();
    let r = api.lease(&LeaseRequest { worker: "w".into(), threads: 1 }, Duration::from_secs(2));
    let elapsed = started.elapsed();
    drop(listener);
    assert!(matches!(&r, Err(ApiError::Transient(m)) if m.contains("timeout")), "{r:?}");
    assert!(elapsed >= Duration::from_millis(1900) && elapsed < Duration::from_secs(20), "gave up after {elapsed:?}");
}

/// A request larger than the coordinator takes is refused (413) without being sent:
/// the coordinator would answer 413 before reading it, and the upload would fail as a
/// broken pipe, to be retried as an unreachable coordinator for the whole
/// `--unreachable-timeout`.
#[test]
fn a_body_larger_than_the_coordinator_takes_is_not_sent() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let api = HttpApi::new(Server::Url(format!("http://{}", listener.local_addr().unwrap())), "test-token");
    let checkpoint = Some("x".repeat(schemas::MAX_BODY_BYTES));
    let r =
        api.release(&ReleaseRequest { lease_id: "l".into(), task_id: 1, checkpoint, seq: 2 }, Duration::from_secs(5));
    assert!(
        matches!(&r, Err(ApiError::Refused { status: 413, body }) if body.contains("fewer tracers_per_task")),
        "{r:?}"
    );
    assert!(listener.accept().is_err(), "the request was sent");
}
