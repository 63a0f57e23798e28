//! A command's output on stdout (its result, not a log line: logs go to stderr
//! through `tracing`).

/// Writes text to stdout and flushes it.
pub(crate) fn emit(text: &str) -> anyhow::Result<()> {
    use std::io::Write as _;
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()?;
    Ok(())
}
