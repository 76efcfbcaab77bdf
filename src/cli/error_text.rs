//! The one line `main` prints for an error. `{:#}` on an `anyhow::Error` joins every
//! cause with ": ", and an error whose own text already quotes its source (a thiserror
//! `#[error("bad reply: {0}")]` over a `#[from]` field, a context line that formats
//! the error it wraps) would say that cause twice. [`one_line`] walks the chain and
//! leaves out a cause whose text the line already holds, so each cause is said once,
//! whichever way an error type was written.

/// The error and its causes on one line, each cause once.
pub fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        let text = text.trim();
        if text.is_empty() || line.contains(text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(text);
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[derive(Debug, thiserror::Error)]
    #[error("frame length 3 is too short")]
    struct Inner;

    /// Quotes its source in its own text and also returns it as `source()`.
    #[derive(Debug, thiserror::Error)]
    enum Outer {
        #[error("bad reply: {0}")]
        Decode(#[from] Inner),
    }

    #[test]
    fn a_cause_quoted_by_its_error_is_said_once() {
        let e = anyhow::Error::from(Outer::from(Inner)).context("b-CAP controller 10.0.0.2");
        // What `{:#}` says: the inner text twice.
        let chained = format!("{e:#}");
        assert_eq!(chained.matches("frame length 3").count(), 2, "{chained}");
        assert_eq!(
            one_line(&e),
            "b-CAP controller 10.0.0.2: bad reply: frame length 3 is too short"
        );
    }

    #[test]
    fn an_io_error_under_a_context_that_formats_it_is_said_once() {
        let io = std::io::Error::from(std::io::ErrorKind::NotFound);
        let text = io.to_string();
        let r: Result<(), std::io::Error> = Err(io);
        let e = r
            .with_context(|| format!("/x: cannot read: {text}"))
            .unwrap_err();
        assert_eq!(one_line(&e).matches(&text).count(), 1, "{}", one_line(&e));
    }

    #[test]
    fn distinct_causes_are_all_kept() {
        let r: Result<(), Inner> = Err(Inner);
        let e = r.context("reading scene.json").unwrap_err();
        assert_eq!(
            one_line(&e),
            "reading scene.json: frame length 3 is too short"
        );
    }
}
