"""gRPC channels from Python to a learner (the ONNX export's ``GetPolicy``):
``http://host:port`` plain, ``https://host:port`` TLS verified against a CA
certificate, as the Rust clients' ``stride_service::auth::client_endpoint``
(``service/src/auth.rs``) does. Actors do not use it: their replay channel and policy
watch are Rust's (``stride_actor._native``), and ``_native.check_endpoint`` checks
their addresses by the Rust rule itself. The bearer token is not part of the
channel: callers attach it as ``authorization`` metadata on each call.

Rules, the Rust ones (``docs/DATA_PLANE.md``, "Who may write"):

- ``https://host:port`` — TLS, the server verified against ``tls_ca`` (PEM); without
  a CA it is a configuration error (the Rust actor refuses it too, rather than falling
  back to the system's roots), so one actor config means the same in both languages.
- ``http://host:port`` or a bare ``host:port`` — plain text; ``tls_ca`` unused.
- Any other ``scheme://`` is refused.

The CA file is read once, when the :class:`Endpoint` is made, so a missing or
unreadable file is reported at start-up and not at every reconnect.
"""

from __future__ import annotations

import os

import grpc


class EndpointError(ValueError):
    """A bad address or CA file: a configuration error (the CLI exits 2)."""


class Endpoint:
    """Where a service is and how to reach it; :meth:`channel` opens a new channel."""

    def __init__(self, addr: str, tls_ca: str | os.PathLike | None = None):
        self.addr = addr
        self.tls_ca = os.fspath(tls_ca) if tls_ca is not None else None
        scheme, sep, rest = addr.partition("://")
        if not sep:
            scheme, rest = "http", addr
        if scheme not in ("http", "https"):
            raise EndpointError(f"{addr}: not an http(s)://host:port address")
        self.target = rest.rstrip("/")
        if not self.target or "/" in self.target:
            raise EndpointError(f"{addr}: not an http(s)://host:port address")
        self.tls = scheme == "https"
        self._root_certificates: bytes | None = None
        if self.tls:
            if self.tls_ca is None:
                raise EndpointError(f"{addr} is https but no CA certificate (--tls-ca, `tls_ca`) is given")
            try:
                with open(self.tls_ca, "rb") as f:
                    self._root_certificates = f.read()
            except OSError as e:
                raise EndpointError(f"CA certificate {self.tls_ca}: {e.strerror or e}") from e
            if b"-----BEGIN CERTIFICATE-----" not in self._root_certificates:
                raise EndpointError(f"CA certificate {self.tls_ca}: no PEM certificate in it")

    def channel(self) -> grpc.Channel:
        """A new channel (connects lazily, on the first call)."""
        if self.tls:
            credentials = grpc.ssl_channel_credentials(root_certificates=self._root_certificates)
            return grpc.secure_channel(self.target, credentials)
        return grpc.insecure_channel(self.target)

    def explain(self, details: str) -> str:
        """`details` of a failed call, with a hint when it looks like a TLS mismatch
        (gRPC reports all of these as UNAVAILABLE, like a service that is down)."""
        if self.tls and "CERTIFICATE_VERIFY_FAILED" in details:
            return f"{details} (TLS: the certificate of {self.target} is not verified by the CA {self.tls_ca})"
        if self.tls and "handshake" in details.lower():
            return f"{details} (TLS handshake with {self.target} failed: does it speak TLS?)"
        if not self.tls and "Socket closed" in details:
            return f"{details} (is {self.target} TLS-only? then use https:// and --tls-ca)"
        return details

    def __repr__(self) -> str:
        return f"Endpoint({self.addr!r}, tls_ca={self.tls_ca!r})"
