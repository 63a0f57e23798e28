//! Process lifecycle for the services: SIGINT and SIGTERM delivered as a flag
//! (for the synchronous actor loop) and as a future (for the async services),
//! and the ready file a launcher waits on. Libraries take shutdown and
//! readiness as parameters; only the binary touches signals and files.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;

/// A flag set by SIGINT or SIGTERM.
pub fn signal_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&flag)).context("registering a signal handler")?;
    }
    Ok(flag)
}

/// Resolves once `flag` is set.
pub async fn flag_set(flag: Arc<AtomicBool>) {
    while !flag.load(Ordering::Relaxed) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// An `on_ready` callback for a service: writes the bound address to `path`
/// (write, then rename, so a reader never sees a half-written address).
pub fn ready_file_writer(path: Option<std::path::PathBuf>) -> impl FnOnce(std::net::SocketAddr) + Send {
    move |addr| {
        let Some(path) = path else { return };
        let tmp = path.with_extension("tmp");
        if let Err(e) = std::fs::write(&tmp, addr.to_string()).and_then(|()| std::fs::rename(&tmp, &path)) {
            tracing::error!(error = %e, path = %path.display(), "cannot write the ready file");
        }
    }
}
