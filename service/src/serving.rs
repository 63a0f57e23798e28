//! How every stride gRPC service stops: the server's graceful shutdown starts
//! when the service's shutdown future resolves, and connections that stay open
//! (a learner's sample stream, an actor's policy watch) get a bounded grace
//! period, after which the server is dropped anyway. Without the bound, one
//! connected client would keep a stopped service alive forever.
//!
//! # Layout
//! - [`serve_with_grace`] — the wrapper both servers use.

use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

/// The signal handed to tonic's `serve_with_incoming_shutdown`.
pub type ShutdownSignal = Pin<Box<dyn Future<Output = ()> + Send>>;

/// Runs `serve(signal)`; `signal` resolves with `shutdown`. Once it has, the
/// server gets `grace` to finish before it is dropped (with a warning).
pub async fn serve_with_grace<S, Fut, E>(
    shutdown: impl Future<Output = ()> + Send + 'static,
    grace: Duration,
    serve: S,
) -> Result<(), E>
where
    S: FnOnce(ShutdownSignal) -> Fut,
    Fut: Future<Output = Result<(), E>>,
{
    let (stopping_tx, stopping_rx) = tokio::sync::oneshot::channel::<()>();
    let signal: ShutdownSignal = Box::pin(async move {
        shutdown.await;
        let _ = stopping_tx.send(());
    });
    let served = serve(signal);
    let bounded = async {
        if stopping_rx.await.is_ok() {
            tokio::time::sleep(grace).await;
        } else {
            std::future::pending::<()>().await;
        }
    };
    tokio::select! {
        served = served => served,
        () = bounded => {
            tracing::warn!(?grace, "connections still open after shutdown; closing them");
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_server_that_never_finishes_is_dropped_after_the_grace() {
        let start = std::time::Instant::now();
        let serve = serve_with_grace(async {}, Duration::from_millis(50), |signal| async {
            signal.await;
            // A connection that never closes.
            std::future::pending::<()>().await;
            Ok::<(), std::io::Error>(())
        });
        let result = tokio::time::timeout(Duration::from_secs(10), serve).await.expect("the grace bounds the stop");
        assert!(result.is_ok());
        assert!(start.elapsed() >= Duration::from_millis(50));
    }

    #[tokio::test]
    async fn a_server_that_finishes_returns_its_result() {
        let serve =
            serve_with_grace(std::future::pending(), Duration::from_secs(60), |_signal| async { Err("failed") });
        let result: Result<(), &str> =
            tokio::time::timeout(Duration::from_secs(10), serve).await.expect("a failed server returns at once");
        assert_eq!(result, Err("failed"));
    }
}
