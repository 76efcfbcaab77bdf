//! Time limits of one call: the whole-request deadline and the stall limit around
//! every await, bounded body reads, and the waits between retries.

use std::pin::Pin;
use std::time::{Duration, Instant};

use bytes::Bytes;
use futures_util::{Stream, StreamExt};
use tokio_util::sync::CancellationToken;

use super::Failure;
use super::errors::error_chain;
use super::piece::stream_error;
use crate::vlm::VlmError;

/// First retry wait without `Retry-After`; doubled on each further retry.
const BACKOFF_START: Duration = Duration::from_millis(500);

/// Whole-request deadline plus the stall limit, applied to every await of an attempt.
pub(super) struct Clock {
    pub(super) deadline: Instant,
    pub(super) total: Duration,
    pub(super) stall: Duration,
}

impl Clock {
    /// Awaits `fut` unless `cancel` fires or the nearer of the stall limit and the
    /// deadline passes first. Dropping `fut` on the way out drops the connection.
    pub(super) async fn guard<F: std::future::Future>(
        &self,
        cancel: &CancellationToken,
        fut: F,
    ) -> Result<F::Output, Failure> {
        let left = self.deadline.saturating_duration_since(Instant::now());
        let (limit, error) = if left < self.stall {
            (left, VlmError::Timeout(self.total))
        } else {
            (self.stall, VlmError::Timeout(self.stall))
        };
        tokio::select! {
            biased;
            _ = cancel.cancelled() => Err(Failure::from(VlmError::Cancelled)),
            out = fut => Ok(out),
            _ = tokio::time::sleep(limit) => Err(Failure::from(error)),
        }
    }
}

/// Reads a whole (bounded) body under the clock. With `lenient`, a body that breaks off
/// or grows too large yields what arrived (an error body is only a hint).
pub(super) async fn read_all<S>(
    stream: &mut Pin<Box<S>>,
    cancel: &CancellationToken,
    clock: &Clock,
    max: usize,
    lenient: bool,
) -> Result<Vec<u8>, Failure>
where
    S: Stream<Item = reqwest::Result<Bytes>> + ?Sized,
{
    let mut raw = Vec::new();
    loop {
        match clock.guard(cancel, stream.next()).await {
            Err(f) if lenient && !matches!(f.error, VlmError::Cancelled) => return Ok(raw),
            Err(f) => return Err(f),
            Ok(None) => return Ok(raw),
            Ok(Some(Ok(chunk))) => {
                raw.extend_from_slice(&chunk);
                if raw.len() > max {
                    if lenient {
                        raw.truncate(max);
                        return Ok(raw);
                    }
                    return Err(Failure::from(VlmError::BadResponse {
                        detail: format!("the reply is larger than {} MiB", max >> 20),
                    }));
                }
            }
            Ok(Some(Err(_))) if lenient => return Ok(raw),
            Ok(Some(Err(e))) => return Err(Failure::from(body_error(&e, clock))),
        }
    }
}

pub(super) fn body_error(e: &reqwest::Error, clock: &Clock) -> VlmError {
    if e.is_timeout() {
        VlmError::Timeout(clock.stall)
    } else {
        stream_error(format!("the connection broke: {}", error_chain(e)))
    }
}

/// `Retry-After` as delta-seconds; an HTTP-date is treated as unknown.
pub(super) fn parse_retry_after(value: &str) -> Option<Duration> {
    value.trim().parse::<u64>().ok().map(Duration::from_secs)
}

/// 0.5 s, 1 s, 2 s, ... for retries 0, 1, 2, ...
pub(super) fn backoff(attempt: u32) -> Duration {
    BACKOFF_START.saturating_mul(1u32 << attempt.min(16))
}

/// Up to 50 ms, so clients that failed together do not retry together.
pub(super) fn jitter() -> Duration {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    Duration::from_millis(u64::from(nanos % 50))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retry_after_and_backoff() {
        assert_eq!(parse_retry_after(" 3 "), Some(Duration::from_secs(3)));
        assert_eq!(parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT"), None);
        assert_eq!(backoff(0), Duration::from_millis(500));
        assert_eq!(backoff(2), Duration::from_secs(2));
    }
}
