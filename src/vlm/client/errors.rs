//! Error texts: the server's reason in one line with a hint at what to do, the causes
//! of a connection failure, and the API key scrubbed out of all of them.

use serde_json::Value;

use super::piece::server_message;

/// Longest server-provided text kept in an error reason, characters.
pub(super) const MAX_REASON_CHARS: usize = 200;
/// Stands in for the API key wherever a server echoes it back.
pub(super) const REDACTED: &str = "[redacted]";

/// The causes of a reqwest error, innermost last, without the URL-bearing top line
/// when there is anything more specific.
pub(super) fn error_chain(e: &reqwest::Error) -> String {
    let mut parts: Vec<String> = Vec::new();
    let mut source = std::error::Error::source(e);
    while let Some(cause) = source {
        let text = cause.to_string();
        if !parts.iter().any(|p| p.contains(&text)) {
            parts.push(text);
        }
        source = cause.source();
    }
    if parts.is_empty() {
        e.to_string()
    } else {
        parts.join(": ")
    }
}

/// One line naming the server's message plus what to do about it.
pub(crate) fn error_reason(
    status: u16,
    canonical: Option<&str>,
    content_type: &str,
    body: &[u8],
    api_key_env: Option<&str>,
) -> String {
    let text = String::from_utf8_lossy(body);
    let text = text.trim();
    let message = serde_json::from_str::<Value>(text)
        .ok()
        .and_then(|v| server_message(&v))
        .unwrap_or_else(|| {
            if content_type.contains("html") || text.starts_with('<') {
                html_text(text)
            } else {
                text.to_string()
            }
        });
    let mut message = one_line(&message, MAX_REASON_CHARS - 60);
    if message.is_empty() {
        message = canonical.unwrap_or("no reason given").to_string();
    }
    match hint(status, &message, api_key_env) {
        Some(hint) => format!("{message}; {hint}"),
        None => message,
    }
}

fn hint(status: u16, message: &str, api_key_env: Option<&str>) -> Option<String> {
    let lower = message.to_ascii_lowercase();
    Some(match status {
        401 | 403 => match api_key_env {
            Some(var) => format!("check the API key in ${var}"),
            None => {
                "the server wants an API key: set api_key_env to the variable holding it".into()
            }
        },
        404 => {
            "check the model name and the endpoint (the OpenAI dialect wants the base URL with /v1)"
                .into()
        }
        413 => "the image is too large: lower image.max_pixels".into(),
        429 => "rate limited: wait a little and try again".into(),
        400 if lower.contains("context length")
            || lower.contains("context size")
            || lower.contains("context_size")
            || lower.contains("context window") =>
        {
            "the conversation is too long: /reset".into()
        }
        503 => "the server is busy or still loading the model: try again shortly".into(),
        502 | 504 => "a proxy in front of the model server got no answer from it".into(),
        500..=599 => "the server failed: see its log".into(),
        _ => return None,
    })
}

/// The `<title>` of an HTML page, else its text without tags.
fn html_text(html: &str) -> String {
    let lower = html.to_ascii_lowercase();
    if let (Some(start), Some(end)) = (lower.find("<title>"), lower.find("</title>")) {
        let start = start + "<title>".len();
        if start < end && html.is_char_boundary(start) && html.is_char_boundary(end) {
            return html[start..end].to_string();
        }
    }
    let mut out = String::new();
    let mut in_tag = false;
    for c in html.chars() {
        match c {
            '<' => {
                in_tag = true;
                out.push(' ');
            }
            '>' => in_tag = false,
            c if !in_tag => out.push(c),
            _ => {}
        }
    }
    out
}

/// Collapses all whitespace (newlines included) and control characters to single
/// spaces and cuts to `max` characters.
pub(super) fn one_line(text: &str, max: usize) -> String {
    let joined = text
        .split(|c: char| c.is_whitespace() || c.is_control())
        .filter(|w| !w.is_empty())
        .collect::<Vec<_>>()
        .join(" ");
    if joined.chars().count() <= max {
        return joined;
    }
    let mut cut: String = joined.chars().take(max.saturating_sub(1)).collect();
    cut.push('…');
    cut
}

pub(super) fn scrub(text: &str, key: &str) -> String {
    if key.is_empty() {
        text.to_string()
    } else {
        text.replace(key, REDACTED)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_reasons_are_one_line_with_hints() {
        let r = error_reason(
            401,
            Some("Unauthorized"),
            "application/json",
            br#"{"error":"Unauthorized"}"#,
            Some("MY_KEY"),
        );
        assert_eq!(r, "Unauthorized; check the API key in $MY_KEY");
        let r = error_reason(400, None, "application/json", br#"{"object":"error","message":"This model's maximum context length is 32768 tokens.\nPlease reduce","type":"BadRequestError","param":null,"code":400}"#, None);
        assert!(r.contains("maximum context length is 32768 tokens. Please reduce"));
        assert!(r.ends_with("/reset"));
        assert!(!r.contains('\n'));
        let r = error_reason(
            502,
            Some("Bad Gateway"),
            "text/html",
            b"<html><head><title>502 Bad Gateway</title></head>\n<body>nginx</body></html>",
            None,
        );
        assert!(r.starts_with("502 Bad Gateway;"));
        let r = error_reason(500, Some("Internal Server Error"), "", b"", None);
        assert!(r.starts_with("Internal Server Error"));
        let long = "x".repeat(5000);
        assert!(
            error_reason(500, None, "text/plain", long.as_bytes(), None)
                .chars()
                .count()
                <= MAX_REASON_CHARS
        );
    }

    #[test]
    fn scrub_replaces_the_key() {
        assert_eq!(
            scrub("bad key sk-123 given", "sk-123"),
            "bad key [redacted] given"
        );
    }
}
