//! SIGINT and SIGTERM, delivered as a flag (for the synchronous actor loop) and
//! as a future (for the async replay). Libraries take shutdown as a parameter;
//! only the binary touches signals.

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
