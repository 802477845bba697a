//! Retrying calls to the coordinator: exponential backoff with jitter, and a limit on
//! how long it may stay unreachable.

use crate::api::ApiError;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The coordinator stayed unreachable for longer than the limit.
#[derive(Debug, thiserror::Error)]
#[error(
    "the coordinator has been unreachable for {:.0} s (limit {}) while trying to {what}; last error: {last}",
    .waited.as_secs_f64(), limit_text(.limit, .capped_by)
)]
pub struct Unreachable {
    pub what: String,
    pub waited: Duration,
    pub limit: Duration,
    pub last: String,
    /// Where `limit` came from, if not `--unreachable-timeout` (e.g. the cap on
    /// the calls of a stop): said in the message.
    pub capped_by: Option<&'static str>,
}

fn limit_text(limit: &Duration, capped_by: &Option<&'static str>) -> String {
    match capped_by {
        None => format!("--unreachable-timeout {:.0} s", limit.as_secs_f64()),
        Some(why) => format!("{:.0} s, {why}", limit.as_secs_f64()),
    }
}

/// Backoff delays: `base * 2^k`, capped, with up to 50% random jitter.
#[derive(Debug, Clone)]
pub struct Backoff {
    pub base: Duration,
    pub cap: Duration,
    attempt: u32,
}

impl Backoff {
    pub fn new(base: Duration, cap: Duration) -> Backoff {
        Backoff { base, cap, attempt: 0 }
    }
    pub fn reset(&mut self) {
        self.attempt = 0;
    }
    pub fn next_delay(&mut self) -> Duration {
        let exp = self.base.as_secs_f64() * 2f64.powi(self.attempt.min(30) as i32);
        self.attempt += 1;
        let d = exp.min(self.cap.as_secs_f64());
        Duration::from_secs_f64(d * (0.5 + 0.5 * jitter()))
    }
}

/// A number in [0, 1) that differs between processes and calls.
fn jitter() -> f64 {
    let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0);
    let mut z = nanos ^ (u64::from(std::process::id()) << 32);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// Sleeps up to `d`, waking early when `stop` is set. True if it was woken by `stop`.
pub fn sleep_unless(d: Duration, stop: Option<&AtomicBool>) -> bool {
    let end = Instant::now() + d;
    loop {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            return true;
        }
        let now = Instant::now();
        if now >= end {
            return false;
        }
        std::thread::sleep((end - now).min(Duration::from_millis(50)));
    }
}

/// Why [`retry`] gave up.
#[derive(Debug, thiserror::Error)]
pub enum RetryError {
    #[error(transparent)]
    Unreachable(#[from] Unreachable),
    #[error(transparent)]
    Api(ApiError),
    /// `stop` was set while waiting to retry.
    #[error("stopped while waiting for the coordinator")]
    Stopped,
}

/// The least time an attempt is given, even when less than that is left of the limit.
pub const MIN_ATTEMPT: Duration = Duration::from_secs(1);

/// Calls `f` until it succeeds or fails for a reason other than a transient one,
/// waiting with backoff in between; gives up after `limit` of failures in a row,
/// counted from the start of the first failed attempt. `f` gets the time left of
/// `limit` (at least [`MIN_ATTEMPT`]), the longest its call should wait on the
/// coordinator, so a coordinator that never answers is given up on close to `limit`.
/// When `stop` is set, stops waiting (without it, waits the whole `limit`).
pub fn retry<T>(
    what: &str,
    limit: Duration,
    stop: Option<&AtomicBool>,
    mut f: impl FnMut(Duration) -> Result<T, ApiError>,
) -> Result<T, RetryError> {
    let mut backoff = Backoff::new(Duration::from_millis(200), Duration::from_secs(10));
    let mut first_failure: Option<Instant> = None;
    loop {
        let attempt = Instant::now();
        let left = first_failure.map_or(limit, |t| limit.saturating_sub(t.elapsed()));
        match f(left.max(MIN_ATTEMPT)) {
            Ok(v) => {
                if let Some(t) = first_failure {
                    tracing::info!("the coordinator answers again (after {:.1} s)", t.elapsed().as_secs_f64());
                }
                return Ok(v);
            }
            Err(ApiError::Transient(msg)) => {
                let since = *first_failure.get_or_insert(attempt);
                let waited = since.elapsed();
                if waited >= limit {
                    return Err(
                        Unreachable { what: what.to_string(), waited, limit, last: msg, capped_by: None }.into()
                    );
                }
                let delay = backoff.next_delay().min(limit - waited);
                tracing::warn!("cannot {what}: {msg}; retrying in {:.1} s", delay.as_secs_f64());
                if sleep_unless(delay, stop) {
                    return Err(RetryError::Stopped);
                }
            }
            Err(e) => return Err(RetryError::Api(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_grows_and_caps() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_secs(1));
        let d: Vec<f64> = (0..8).map(|_| b.next_delay().as_secs_f64()).collect();
        assert!(d[0] >= 0.05 && d[0] < 0.1 + 1e-9, "{d:?}");
        assert!(d[3] >= 0.4 && d[3] <= 0.8 + 1e-9, "{d:?}");
        assert!(d.iter().all(|&x| x <= 1.0 + 1e-9), "{d:?}");
        b.reset();
        assert!(b.next_delay() <= Duration::from_millis(100));
    }

    #[test]
    fn retry_gives_up_after_the_limit() {
        let started = Instant::now();
        let r: Result<(), _> =
            retry("lease", Duration::from_millis(300), None, |_| Err(ApiError::Transient("connection refused".into())));
        assert!(matches!(r, Err(RetryError::Unreachable(_))), "{r:?}");
        assert!(started.elapsed() < Duration::from_secs(2));
    }

    /// A coordinator that takes 600 ms to fail each call: the limit counts from the
    /// start of the first call (not its end), and each call gets the time left of it.
    #[test]
    fn retry_counts_the_limit_from_the_start_of_the_first_failed_call() {
        let limit = Duration::from_millis(1500);
        let mut waits = Vec::new();
        let r: Result<(), _> = retry("lease", limit, None, |wait| {
            waits.push(wait);
            std::thread::sleep(Duration::from_millis(600));
            Err(ApiError::Transient("timeout: receive response".into()))
        });
        let Err(RetryError::Unreachable(u)) = r else { panic!("{r:?}") };
        assert!(u.waited >= limit, "{u}");
        assert_eq!(waits[0], limit, "{waits:?}");
        // 600 ms and a backoff were gone of the 1.5 s: less than 1 s left, so the floor.
        assert_eq!(waits[1], MIN_ATTEMPT, "{waits:?}");
        assert!(waits.len() <= 3, "{waits:?}");
    }

    #[test]
    fn retry_succeeds_after_transient_errors() {
        let mut n = 0;
        let r = retry("lease", Duration::from_secs(5), None, |_| {
            n += 1;
            if n < 3 { Err(ApiError::Transient("down".into())) } else { Ok(n) }
        });
        assert_eq!(r.unwrap(), 3);
    }
}
