//! What the commands print on stdout. A reader that stops early (`| head -c 300`)
//! closes the pipe: `println!` would panic there, so the commands write through
//! [`print_out`], which reports a closed stdout as [`StdoutClosed`]. The command then
//! finishes its other work (the Rerun recording is still written and closed) and
//! `main` ends quietly with status 0: the reader took what it wanted.

use std::io::Write;

/// Stdout was closed before all of the command's output was written.
#[derive(Debug, thiserror::Error)]
#[error("stdout was closed before the output was written")]
pub struct StdoutClosed;

/// Writes `text` to stdout and flushes it. A broken pipe is [`StdoutClosed`]; any other
/// write error is reported as such.
pub fn print_out(text: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Err(StdoutClosed.into()),
        Err(e) => Err(anyhow::anyhow!("cannot write to stdout: {e}")),
    }
}

/// Whether the error is (or was caused by) a closed stdout.
pub fn is_stdout_closed(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.is::<StdoutClosed>())
}
