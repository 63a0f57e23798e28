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

/// Runs a gRPC service binary's body: a tokio runtime, the listener bound on
/// `listen`, the ready file, and SIGINT/SIGTERM as its shutdown future.
pub fn serve<T, E, F, Fut>(listen: &str, ready_file: Option<std::path::PathBuf>, service: F) -> anyhow::Result<T>
where
    F: FnOnce(tokio::net::TcpListener, Box<dyn FnOnce(std::net::SocketAddr) + Send>, BoxedShutdown) -> Fut,
    Fut: std::future::Future<Output = Result<T, E>>,
    E: std::error::Error + Send + Sync + 'static,
{
    let flag = signal_flag()?;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting tokio")?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(listen).await.with_context(|| format!("binding {listen}"))?;
        let shutdown: BoxedShutdown = Box::pin(flag_set(flag));
        Ok(service(listener, Box::new(ready_file_writer(ready_file)), shutdown).await?)
    })
}

/// The shutdown future handed to a service.
pub type BoxedShutdown = std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>;
