//! Process lifecycle for the services: SIGINT and SIGTERM delivered as a flag
//! (signal-hook, for the synchronous actor and launcher loops) and as a future
//! (`tokio::signal`, for the async services), and the ready file a launcher
//! waits on. Libraries take shutdown and readiness as parameters; only the
//! binary touches signals and files.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use tokio::signal::unix::{SignalKind, signal};

/// A flag set by SIGINT or SIGTERM.
pub fn signal_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&flag)).context("registering a signal handler")?;
    }
    Ok(flag)
}

/// A future that resolves on the first SIGINT or SIGTERM. The handlers are
/// installed when this is called (inside a runtime), so a signal that arrives
/// before the future is first polled is not lost.
pub fn terminated() -> anyhow::Result<BoxedShutdown> {
    let mut interrupt = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
    let mut terminate = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
    Ok(Box::pin(async move {
        tokio::select! {
            _ = interrupt.recv() => {}
            _ = terminate.recv() => {}
        }
    }))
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
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting tokio")?;
    runtime.block_on(async move {
        let shutdown = terminated()?;
        let listener = tokio::net::TcpListener::bind(listen).await.with_context(|| format!("binding {listen}"))?;
        Ok(service(listener, Box::new(ready_file_writer(ready_file)), shutdown).await?)
    })
}

/// The shutdown future handed to a service.
pub type BoxedShutdown = std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>;
