//! Who may write data and read weights, and who can listen in: a bearer
//! token in the gRPC metadata (`authorization: Bearer <token>`), checked by
//! the replay's `Insert` and by every learner RPC that exposes weights
//! (`WatchPolicy`, `GetPolicy`, `Act`); TLS (rustls, through tonic) on the
//! servers and the clients; and where a service may listen.
//!
//! The token is a shared secret read from a file, and so are the certificate,
//! key and CA (a Kubernetes Secret mounts as files). A replay or learner
//! refuses a non-loopback listen address unless it has both TLS and a token,
//! or is told `--insecure` ([`check_exposure`]).
//!
//! # Layout
//! - [`BearerToken`] — the secret: read, attach to a request, check a request.
//! - [`TokenInterceptor`] — a client interceptor that attaches a token to every call.
//! - [`ReadAccess`] — who may read a service's data: a read token, or the write token.
//! - [`server_tls`], [`client_endpoint`] — TLS for servers and clients.
//! - [`Exposure`], [`server_builder`] — a service's server, TLS and listen rule applied.
//! - [`check_exposure`] — the listen-address rule.

use std::net::SocketAddr;
use std::path::Path;

use subtle::ConstantTimeEq;
use tonic::metadata::{MetadataMap, MetadataValue};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity, ServerTlsConfig};
use tonic::{Request, Status};

/// The metadata key carrying the token.
pub const METADATA_KEY: &str = "authorization";
/// Shortest token accepted (a guessable token protects nothing).
pub const MIN_TOKEN_BYTES: usize = 16;

/// Why a token cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum AuthError {
    /// The token file could not be read.
    #[error("token file {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A TLS file could not be read, or a TLS setting is incomplete.
    #[error("tls: {0}")]
    Tls(String),
    /// The token is too short or not printable ASCII.
    #[error("token file {path}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
}

/// A shared secret that authorizes writes and weight reads.
#[derive(Clone)]
pub struct BearerToken {
    header: MetadataValue<tonic::metadata::Ascii>,
    secret: Vec<u8>,
}

impl std::fmt::Debug for BearerToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("BearerToken(<redacted>)")
    }
}

impl BearerToken {
    /// The token in `path` if a path is configured (a config's optional
    /// `*token_file` field); `None` when none is.
    pub fn from_optional_file(path: Option<&Path>) -> Result<Option<Self>, AuthError> {
        path.map(Self::from_file).transpose()
    }

    /// The token in `path` (surrounding whitespace ignored).
    pub fn from_file(path: &Path) -> Result<Self, AuthError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| AuthError::Read { path: path.display().to_string(), source })?;
        Self::new(text.trim()).map_err(|reason| AuthError::Invalid { path: path.display().to_string(), reason })
    }

    /// A token from its text.
    pub fn new(token: &str) -> Result<Self, String> {
        if token.len() < MIN_TOKEN_BYTES {
            return Err(format!("the token has {} bytes, at least {MIN_TOKEN_BYTES} are needed", token.len()));
        }
        if !token.bytes().all(|b| b.is_ascii_graphic()) {
            return Err("the token must be printable ASCII without spaces".into());
        }
        let header = format!("Bearer {token}").parse().map_err(|_| "the token is not valid metadata".to_owned())?;
        Ok(Self { header, secret: token.as_bytes().to_vec() })
    }

    /// Adds the token to an outgoing request.
    pub fn attach<T>(&self, request: &mut Request<T>) {
        request.metadata_mut().insert(METADATA_KEY, self.header.clone());
    }

    /// UNAUTHENTICATED unless `metadata` carries this token.
    pub fn check(&self, metadata: &MetadataMap) -> Result<(), Status> {
        let Some(value) = metadata.get(METADATA_KEY) else {
            return Err(Status::unauthenticated("missing bearer token: send metadata `authorization: Bearer <token>`"));
        };
        let presented = value.as_bytes().strip_prefix(b"Bearer ").unwrap_or_default();
        if bool::from(presented.ct_eq(&self.secret)) {
            Ok(())
        } else {
            Err(Status::unauthenticated("invalid bearer token"))
        }
    }
}

/// Checks `metadata` against `token` if one is configured.
pub fn check_optional(token: Option<&BearerToken>, metadata: &MetadataMap) -> Result<(), Status> {
    token.map_or(Ok(()), |t| t.check(metadata))
}

/// Attaches a token (if any) to every request of a client, so no call site
/// can forget it.
#[derive(Debug, Clone, Default)]
pub struct TokenInterceptor(Option<BearerToken>);

impl TokenInterceptor {
    /// Attaches `token`; `None` attaches nothing.
    pub fn new(token: Option<BearerToken>) -> Self {
        Self(token)
    }
}

impl tonic::service::Interceptor for TokenInterceptor {
    fn call(&mut self, mut request: Request<()>) -> Result<Request<()>, Status> {
        if let Some(token) = &self.0 {
            token.attach(&mut request);
        }
        Ok(request)
    }
}

/// Who may read data: with a read token, its holders and the write token's
/// (a writer may read what it wrote); with only a write token, its holders;
/// with neither, anyone who reaches the port.
#[derive(Debug, Clone, Default)]
pub struct ReadAccess {
    read: Option<BearerToken>,
    write: Option<BearerToken>,
}

impl ReadAccess {
    /// Reads need `read` (or `write`); with no read token, `write`.
    pub fn new(read: Option<BearerToken>, write: Option<BearerToken>) -> Self {
        Self { read, write }
    }

    /// Some token guards reads.
    pub fn guarded(&self) -> bool {
        self.read.is_some() || self.write.is_some()
    }

    /// UNAUTHENTICATED unless `metadata` carries a token allowed to read.
    pub fn check(&self, metadata: &MetadataMap) -> Result<(), Status> {
        match (&self.read, &self.write) {
            (None, None) => Ok(()),
            (None, Some(write)) => write.check(metadata),
            (Some(read), None) => read.check(metadata),
            (Some(read), Some(write)) => read.check(metadata).or_else(|first| write.check(metadata).map_err(|_| first)),
        }
    }
}

fn read(path: &Path, what: &str) -> Result<Vec<u8>, AuthError> {
    std::fs::read(path).map_err(|e| AuthError::Tls(format!("reading the {what} {}: {e}", path.display())))
}

/// The TLS settings of a server with the PEM certificate chain `cert` and key `key`.
pub fn server_tls(cert: &Path, key: &Path) -> Result<ServerTlsConfig, AuthError> {
    Ok(ServerTlsConfig::new().identity(Identity::from_pem(read(cert, "certificate")?, read(key, "key")?)))
}

/// An endpoint for `url`: `https://` verifies the server against the PEM CA
/// certificate `ca` (required), `http://` is plain.
pub fn client_endpoint(url: &str, ca: Option<&Path>) -> Result<Endpoint, AuthError> {
    let endpoint = Endpoint::from_shared(url.to_owned()).map_err(|e| AuthError::Tls(format!("address {url}: {e}")))?;
    if !url.starts_with("https://") {
        return Ok(endpoint);
    }
    let ca = ca.ok_or_else(|| AuthError::Tls(format!("{url} is https but no CA certificate (`tls_ca`) is given")))?;
    let tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca, "CA certificate")?));
    endpoint.tls_config(tls).map_err(|e| AuthError::Tls(format!("{url}: {e}")))
}

/// The TLS failure somewhere in `err`'s chain, if any: a handshake that
/// rejected the peer's certificate (or spoke no TLS). A client treats it as
/// final, since retrying the same certificate cannot succeed; a refused
/// connection or a timeout is not one.
pub fn tls_rejection(err: &(dyn std::error::Error + 'static)) -> Option<String> {
    let mut next = Some(err);
    while let Some(e) = next {
        if let Some(tls) = e.downcast_ref::<rustls::Error>() {
            return Some(tls.to_string());
        }
        // `io::Error::source` skips the error it wraps, so look inside.
        if let Some(tls) = e
            .downcast_ref::<std::io::Error>()
            .and_then(|io| io.get_ref())
            .and_then(|i| i.downcast_ref::<rustls::Error>())
        {
            return Some(tls.to_string());
        }
        next = e.source();
    }
    None
}

/// How a service is reached: TLS files and whether it has a token.
#[derive(Debug, Clone, Copy)]
pub struct Exposure<'a> {
    /// PEM certificate chain and key, if the service speaks TLS.
    pub tls: Option<(&'a Path, &'a Path)>,
    /// Whether a bearer token is required.
    pub token: bool,
    /// Allow a non-loopback address without TLS and a token.
    pub insecure: bool,
}

/// The gRPC server builder of `service` bound to `addr`: TLS set up if
/// configured, after [`check_exposure`]; a warning when `insecure` lets it
/// listen beyond loopback unprotected.
pub fn server_builder(
    service: &str,
    addr: SocketAddr,
    exposure: Exposure<'_>,
) -> Result<tonic::transport::Server, AuthError> {
    let tls = exposure.tls.map(|(cert, key)| server_tls(cert, key)).transpose()?;
    let secured = tls.is_some() && exposure.token;
    check_exposure(service, addr, secured, exposure.insecure).map_err(AuthError::Tls)?;
    if !secured && !addr.ip().is_loopback() {
        tracing::warn!(service, %addr, tls = tls.is_some(), token = exposure.token, "listening beyond loopback without TLS and a token (--insecure)");
    }
    let builder = tonic::transport::Server::builder();
    match tls {
        Some(tls) => builder.tls_config(tls).map_err(|e| AuthError::Tls(e.to_string())),
        None => Ok(builder),
    }
}

/// A service bound to `addr`: loopback is always allowed; any other address
/// only with TLS and a token (`secured`), or with `insecure`.
pub fn check_exposure(service: &str, addr: SocketAddr, secured: bool, insecure: bool) -> Result<(), String> {
    if addr.ip().is_loopback() || secured || insecure {
        return Ok(());
    }
    Err(format!(
        "{service}: refusing to listen on {addr}, which is not a loopback address, without TLS and a bearer token: \
         every host that reaches this port could use it. Give tls_cert, tls_key and token_file, listen on \
         127.0.0.1, or pass --insecure (config `insecure = true`) on a network you trust"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_checked_and_never_printed() {
        let token = BearerToken::new("s3cret-token-0123456789").expect("valid");
        assert_eq!(format!("{token:?}"), "BearerToken(<redacted>)");
        let mut good = Request::new(());
        token.attach(&mut good);
        assert!(token.check(good.metadata()).is_ok());
        let missing = token.check(Request::new(()).metadata()).unwrap_err();
        assert_eq!(missing.code(), tonic::Code::Unauthenticated);
        assert!(missing.message().contains("missing"), "{}", missing.message());
        let mut wrong = Request::new(());
        BearerToken::new("another-token-0123456789").expect("valid").attach(&mut wrong);
        assert_eq!(token.check(wrong.metadata()).unwrap_err().message(), "invalid bearer token");
        assert!(BearerToken::new("short").is_err());
        assert!(BearerToken::new("with a space in it 123456").is_err());
        assert!(check_optional(None, Request::new(()).metadata()).is_ok());
    }

    #[test]
    fn only_loopback_without_insecure() {
        assert!(check_exposure("replay", "127.0.0.1:1".parse().unwrap(), false, false).is_ok());
        assert!(check_exposure("replay", "[::1]:1".parse().unwrap(), false, false).is_ok());
        let err = check_exposure("replay", "0.0.0.0:1".parse().unwrap(), false, false).unwrap_err();
        assert!(err.contains("--insecure") && err.contains("0.0.0.0:1"), "{err}");
        assert!(check_exposure("replay", "0.0.0.0:1".parse().unwrap(), true, false).is_ok());
        assert!(check_exposure("replay", "0.0.0.0:1".parse().unwrap(), false, true).is_ok());
        assert!(client_endpoint("https://127.0.0.1:1", None).is_err(), "https needs a CA");
        assert!(client_endpoint("http://127.0.0.1:1", None).is_ok());
    }
}
