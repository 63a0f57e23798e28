//! How every stride client reaches a service: its address (an `https://` one
//! verified against a CA, `auth::client_endpoint`), and its bearer token on
//! every call by an interceptor, so no call site can forget it. And the one
//! blocking wrapper the command line's one-shot calls use.
//!
//! # Layout
//! - [`Authed`] — a channel whose every request carries the token;
//!   [`authed`] wraps a connected channel. Any generated client takes it:
//!   `ReplayServiceClient::new(authed(channel, token))`.
//! - [`Blocking`] — a current-thread runtime for a command's calls, each
//!   bounded by a deadline.

use std::future::Future;
use std::time::Duration;

use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use crate::auth::{BearerToken, TokenInterceptor};

/// A channel that attaches a bearer token (if any) to every request.
pub type Authed = InterceptedService<Channel, TokenInterceptor>;

/// `channel` with `token` on every request (`None`: none).
pub fn authed(channel: Channel, token: Option<BearerToken>) -> Authed {
    InterceptedService::new(channel, TokenInterceptor::new(token))
}

/// A call that ran past its deadline.
#[derive(Debug, thiserror::Error)]
#[error("{what}: no answer within {deadline:?}")]
pub struct DeadlinePassed {
    /// The call.
    pub what: String,
    /// Its bound.
    pub deadline: Duration,
}

/// A current-thread runtime for the blocking side of a command: connect,
/// call, wait, each bounded.
pub struct Blocking {
    runtime: tokio::runtime::Runtime,
}

impl Blocking {
    /// A runtime on this thread.
    pub fn new() -> std::io::Result<Self> {
        Ok(Self { runtime: tokio::runtime::Builder::new_current_thread().enable_all().build()? })
    }

    /// Runs `call` to completion, or fails after `deadline` naming `what`.
    /// `call` is polled on this runtime: pass it unstarted (an `async` block
    /// or a call of an `async fn`), not a timer made outside a runtime.
    pub fn within<F: Future>(&self, what: &str, deadline: Duration, call: F) -> Result<F::Output, DeadlinePassed> {
        self.runtime
            .block_on(async { tokio::time::timeout(deadline, call).await })
            .map_err(|_| DeadlinePassed { what: what.to_owned(), deadline })
    }

    /// Runs `call` to completion, however long it takes (its own deadlines bound it).
    pub fn run<F: Future>(&self, call: F) -> F::Output {
        self.runtime.block_on(call)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_call_past_its_deadline_is_named() {
        let blocking = Blocking::new().expect("runtime");
        assert_eq!(blocking.within("quick", Duration::from_secs(5), async { 7 }).expect("in time"), 7);
        let slow = blocking.within("GetPolicy", Duration::from_millis(10), async {
            tokio::time::sleep(Duration::from_secs(5)).await;
        });
        assert!(slow.unwrap_err().to_string().starts_with("GetPolicy: no answer within"));
    }
}
